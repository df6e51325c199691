/* gsdf.c - scenes of several objects (paper 1.1 and 3.1): the tori by the
 * scene's method, spheres and planes by their closed-form intersection per
 * pixel, all combined by per-pixel depth in the one buffer (zbuf.h carries
 * each entry's object index).  The domain layout is in render.h. */
#include "render.h"
#include "hit.h"
#include "clones.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* One section of the domain: torus k's method domain, or (k == ntori) the
 * pixels of the spheres and planes. */
typedef struct section {
    uint32_t off, nu, nv;
} section;

/* The sections in domain order; returns how many. */
static uint32_t sections(const bt_view *v, section *sec)
{
    uint32_t n = 0, off = 0;
    for (uint32_t k = 0; k < bt_scene_ntori(&v->s); k++) {
        bt_view vk;
        bt_view_torus(v, k, &vk);
        bt_method_domain(&vk, &sec[n].nu, &sec[n].nv);
        sec[n].off = off;
        off += sec[n++].nu;
    }
    if (v->s.nspheres + v->s.nplanes > 0) {
        sec[n] = (section){off, v->width, v->height};
        n++;
    }
    return n;
}

void bt_multi_domain(const bt_view *v, uint32_t *nu, uint32_t *nv)
{
    section sec[BT_MAX_TORI + 1];
    uint32_t n = sections(v, sec);
    *nu = sec[n - 1].off + sec[n - 1].nu;
    *nv = 0;
    for (uint32_t k = 0; k < n; k++)
        *nv = sec[k].nv > *nv ? sec[k].nv : *nv;
}

double bt_sphere_ray(const bt_sphere *sp, bt_vec3 eye, bt_vec3 d)
{
    bt_vec3 oc = v3_sub(eye, sp->center);
    double b = v3_dot(d, oc), c = v3_dot(oc, oc) - sp->radius * sp->radius;
    double disc = b * b - c;
    if (!(disc >= 0.0))
        return -1.0;
    /* the root of larger magnitude first, the other from the product c */
    double q = b > 0.0 ? -b - sqrt(disc) : -b + sqrt(disc);
    double t1 = q, t2 = q != 0.0 ? c / q : 0.0;
    double lo = fmin(t1, t2), hi = fmax(t1, t2);
    return lo > 0.0 ? lo : hi > 0.0 ? hi : -1.0; /* the far side from inside */
}

double bt_plane_ray(const bt_plane *pl, bt_vec3 eye, bt_vec3 d)
{
    double den = v3_dot(pl->normal, d);
    if (den == 0.0)
        return -1.0;
    double t = v3_dot(pl->normal, v3_sub(pl->point, eye)) / den;
    return t > 0.0 ? t : -1.0;
}


/* Pixels [u0, u1) x [v0, v1) of the sphere-and-plane section, in runs of
 * PRUN pixels of a row: each object over the whole run, then the buffer,
 * in loops the compiler vectorises (the branches written as selects).
 *
 * A sphere's depth is bt_sphere_ray's, operation for operation, from
 * bt_view_ray's direction, in double: the difference of squares at its
 * silhouette needs it.  A plane needs neither the normalised ray nor a
 * square root: along D = bt_view_row's vector the hit is at t = num / (n.D)
 * and the entry holds the squared depth, t^2 |D|^2, computed in float (the
 * buffer's own precision).  Measured on the chain scene at 1080p: 0.29 ns
 * a pixel for the sphere and the plane each this way, 0.83 ns in double
 * through the normalised ray, 22 ns one at a time through the functions. */
#define PRUN 64

/* The pixels whose centre rays may meet sphere sp: bt_torus_screen_rect of
 * a view whose "torus" box is the sphere's bounding cube (R 0, r the
 * radius, the world axes for b1 b2 b3). */
static bt_rect sphere_screen_rect(const bt_view *v, const bt_sphere *sp)
{
    bt_view vs = *v;
    vs.c = sp->center;
    vs.b1 = v3(1, 0, 0);
    vs.b2 = v3(0, 1, 0);
    vs.b3 = v3(0, 0, 1);
    vs.R = 0.0;
    vs.r = sp->radius;
    return bt_torus_screen_rect(&vs);
}

/* Sphere sp's entries (object bits) for pixels i0 .. i0 + n of row j,
 * kept in best where nearer. */
static inline void sphere_run(const bt_view *v, const bt_sphere *sp, uint32_t bits, uint32_t i0,
                              uint32_t j, int n, uint64_t *best)
{
    double dx[PRUN], dy[PRUN], dz[PRUN];
    for (int q = 0; q < n; q++) {
        bt_vec3 d = bt_view_ray(v, i0 + (uint32_t)q, j);
        dx[q] = d.x;
        dy[q] = d.y;
        dz[q] = d.z;
    }
    const bt_vec3 oc = v3_sub(v->eye, sp->center);
    const double c = v3_dot(oc, oc) - sp->radius * sp->radius;
    for (int q = 0; q < n; q++) {
        double b = dx[q] * oc.x + dy[q] * oc.y + dz[q] * oc.z;
        double disc = b * b - c;
        double sq = sqrt(disc >= 0.0 ? disc : 0.0);
        double qq = b > 0.0 ? -b - sq : -b + sq;
        double t1 = qq, t2 = c / qq; /* a select, not a branch */
        t2 = qq != 0.0 ? t2 : 0.0;
        double lo = t1 < t2 ? t1 : t2, hi = t1 < t2 ? t2 : t1;
        double th = lo > 0.0 ? lo : hi > 0.0 ? hi : -1.0;
        th = disc >= 0.0 ? th : -1.0;
        uint64_t z = bt_z_pack((float)th, bits);
        z = ((th > 0.0) & (th < BT_MAX_HIT_DEPTH)) ? z : BT_Z_EMPTY;
        best[q] = z < best[q] ? z : best[q];
    }
}

/* Plane pl's entries for pixels i0 .. i0 + n of row j (rays rr), kept in
 * best where nearer or (fresh) whatever best held. */
static inline void plane_run(const bt_view *v, const bt_plane *pl, uint32_t bits,
                             const bt_row_rays *rr, uint32_t i0, int n, int fresh, uint64_t *best)
{
    uint64_t zs[PRUN];
    const bt_vec3 nn = pl->normal;
    const double num = v3_dot(nn, v3_sub(pl->point, v->eye));
    /* n.D(i) = n.a + i n.right, a line along the row */
    const double na = nn.x * rr->ax + nn.y * rr->ay + nn.z * rr->az;
    const double nr = v3_dot(nn, v->right);
    const float fnum = (float)num, num2 = (float)(num * num), fna = (float)na, fnr = (float)nr;
    const float far2 = (float)(BT_MAX_HIT_DEPTH * BT_MAX_HIT_DEPTH);
    for (int q = 0; q < n; q++) {
        const float fi = (float)(int32_t)(i0 + (uint32_t)q);
        float Dx = rr->ax + fi * rr->rx, Dy = rr->ay + fi * rr->ry, Dz = rr->az + fi * rr->rz;
        float nd = fna + fi * fnr;
        float t2 = num2 * (Dx * Dx + Dy * Dy + Dz * Dz) / (nd * nd);
        uint32_t tb;
        memcpy(&tb, &t2, sizeof tb);
        uint64_t z = (uint64_t)tb << 32 | bits;
        z = ((fnum * nd > 0.0f) & (t2 < far2)) ? z : BT_Z_EMPTY;
        zs[q] = z;
    }
    if (fresh) /* the run's first object: no compare (AVX2 has no unsigned 64-bit one) */
        memcpy(best, zs, (size_t)n * sizeof *best);
    else
        for (int q = 0; q < n; q++)
            best[q] = zs[q] < best[q] ? zs[q] : best[q];
}

BT_CLONES static void prims_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st)
{
    const bt_scene *s = &v->s;
    const uint32_t nprim = s->nspheres + s->nplanes;
    bt_rect bb = bt_rect_empty();
    uint64_t hits = 0;
    uint64_t best[PRUN];
    bt_rect srect[BT_MAX_PRIMS]; /* a sphere's rays miss outside its rect */
    for (uint32_t k = 0; k < s->nspheres; k++)
        srect[k] = sphere_screen_rect(v, &s->spheres[k]);
    for (uint32_t j = t->v0; j < t->v1; j++) {
        uint64_t *row = zb->px + (size_t)j * v->width;
        const bt_row_rays rr = bt_view_row(v, j);
        for (uint32_t i0 = t->u0; i0 < t->u1; i0 += PRUN) {
            const int n = t->u1 - i0 < PRUN ? (int)(t->u1 - i0) : PRUN;
            int fresh = 1; /* nothing in best yet */
            for (uint32_t k = 0; k < nprim; k++) {
                const uint32_t bits = bt_obj_bits(BT_MAX_TORI + k);
                if (k < s->nspheres) {
                    const bt_rect sr = srect[k];
                    if ((int32_t)j < sr.y0 || (int32_t)j >= sr.y1 || (int32_t)i0 >= sr.x1 ||
                        (int32_t)i0 + n <= sr.x0)
                        continue;
                    if (fresh)
                        for (int q = 0; q < n; q++)
                            best[q] = BT_Z_EMPTY;
                    sphere_run(v, &s->spheres[k], bits, i0, j, n, best);
                } else {
                    plane_run(v, &s->planes[k - s->nspheres], bits, &rr, i0, n, fresh, best);
                }
                fresh = 0;
            }
            if (fresh)
                continue; /* no sphere near the run, and no plane */
            uint64_t *slot = row + i0;
            int nh = 0;
            for (int q = 0; q < n; q++) {
                slot[q] = best[q] < slot[q] ? best[q] : slot[q];
                nh += best[q] != BT_Z_EMPTY;
            }
            if (nh == 0)
                continue;
            hits += (uint64_t)nh;
            int first = 0, last = n - 1;
            while (best[first] == BT_Z_EMPTY)
                first++;
            while (best[last] == BT_Z_EMPTY)
                last--;
            bt_rect_add(&bb, (int32_t)(i0 + (uint32_t)first), (int32_t)j);
            bt_rect_add(&bb, (int32_t)(i0 + (uint32_t)last), (int32_t)j);
        }
    }
    st->samples += (uint64_t)(t->u1 - t->u0) * (t->v1 - t->v0);
    st->written += hits;
    st->bbox = bt_rect_union(st->bbox, bb);
}

/* paper with an order-dependent policy fills only the pixels its buffer
 * does not hold yet (paper.c): across objects depth must decide, so each
 * torus gets a buffer of its own, min-merged afterwards. */
static int paper_own_buffer(const bt_view *vk, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                            char *err)
{
    bt_zbuf own = {malloc((size_t)zb->width * zb->height * sizeof(uint64_t)), zb->width,
                   zb->height};
    if (!own.px) {
        if (err)
            snprintf(err, BT_ERR_LEN, "out of memory for a %ux%u torus buffer", zb->width,
                     zb->height);
        return -1;
    }
    bt_zbuf_clear(&own, bt_zbuf_full(&own));
    bt_stats mine;
    bt_stats_init(&mine);
    int rc = bt_method_tile(vk, t, &own, &mine, err);
    bt_zbuf_merge(zb, &own, mine.bbox);
    free(own.px);
    bt_stats_add(st, &mine);
    return rc;
}

int bt_multi_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    section sec[BT_MAX_TORI + 1];
    uint32_t n = sections(v, sec), ntori = bt_scene_ntori(&v->s);
    for (uint32_t k = 0; k < n; k++) {
        uint32_t a = t->u0 > sec[k].off ? t->u0 : sec[k].off;
        uint32_t b = t->u1 < sec[k].off + sec[k].nu ? t->u1 : sec[k].off + sec[k].nu;
        uint32_t v1 = t->v1 < sec[k].nv ? t->v1 : sec[k].nv;
        if (a >= b || t->v0 >= v1)
            continue;
        bt_tile sub = {a - sec[k].off, b - sec[k].off, t->v0, v1};
        if (k == ntori) {
            prims_tile(v, &sub, zb, st);
            continue;
        }
        bt_view vk;
        bt_view_torus(v, k, &vk);
        int rc = v->s.method == BT_METHOD_PAPER && v->s.policy != BT_POLICY_DEPTH
                     ? paper_own_buffer(&vk, &sub, zb, st, err)
                     : bt_method_tile(&vk, &sub, zb, st, err);
        if (rc != 0)
            return rc;
    }
    return 0;
}
