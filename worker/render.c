/* render.c - method dispatch, statistics, deferred shading, in-process frames. */
#include "render.h"
#include "sampling.h"
#include "shade.h"
#include "edge.h"
#include "clones.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

double bt_now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

void bt_stats_init(bt_stats *st)
{
    memset(st, 0, sizeof *st);
    st->bbox = bt_rect_empty();
}

void bt_stats_add(bt_stats *acc, const bt_stats *add)
{
    acc->samples += add->samples;
    acc->written += add->written;
    acc->cells += add->cells;
    acc->covered += add->covered;
    acc->sample_ms += add->sample_ms;
    acc->bound_ms += add->bound_ms;
    acc->shade_ms += add->shade_ms;
    acc->bbox = bt_rect_union(acc->bbox, add->bbox);
}

void bt_method_domain(const bt_view *v, uint32_t *nu, uint32_t *nv)
{
    switch (v->s.method) {
    case BT_METHOD_BACKTRACE:
        bt_backtrace_domain(v, nu, nv);
        return;
    case BT_METHOD_PAPER:
        bt_paper_domain(v, nu, nv);
        return;
    case BT_METHOD_CONSTGRID:
    case BT_METHOD_ITERATIVE:
    case BT_METHOD_HYBRID:
        *nu = *nv = 1; /* one tile: sampling.h */
        return;
    default:
        *nu = v->width;
        *nv = v->height;
        return;
    }
}

int bt_method_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    switch (v->s.method) {
    case BT_METHOD_BACKTRACE: return bt_backtrace_tile(v, t, zb, st, err);
    case BT_METHOD_PAPER: return bt_paper_tile(v, t, zb, st, err);
    case BT_METHOD_ANALYTIC: return bt_analytic_tile(v, t, zb, st, err);
    case BT_METHOD_MARCH: return bt_march_tile(v, t, zb, st, err);
    case BT_METHOD_CONSTGRID: return bt_constgrid_tile(v, t, zb, st, err);
    case BT_METHOD_ITERATIVE: return bt_iterative_tile(v, t, zb, st, err);
    case BT_METHOD_HYBRID: return bt_hybrid_tile(v, t, zb, st, err);
    default:
        if (err)
            snprintf(err, BT_ERR_LEN, "method: unknown method %d", (int)v->s.method);
        return -1;
    }
}

void bt_domain(const bt_view *v, uint32_t *nu, uint32_t *nv)
{
    if (bt_scene_single(&v->s))
        bt_method_domain(v, nu, nv);
    else
        bt_multi_domain(v, nu, nv);
}

int bt_render_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                   char err[BT_ERR_LEN])
{
    uint32_t nu, nv;
    bt_domain(v, &nu, &nv);
    if (t->u0 > t->u1 || t->v0 > t->v1 || t->u1 > nu || t->v1 > nv) {
        if (err)
            snprintf(err, BT_ERR_LEN, "tile [%u,%u)x[%u,%u) is outside the %ux%u domain", t->u0,
                     t->u1, t->v0, t->v1, nu, nv);
        return -1;
    }
    if (zb->width != v->width || zb->height != v->height) {
        if (err)
            snprintf(err, BT_ERR_LEN, "depth buffer is %ux%u, the frame %ux%u", zb->width,
                     zb->height, v->width, v->height);
        return -1;
    }
    double t0 = bt_now_ms();
    int rc = bt_scene_single(&v->s) ? bt_method_tile(v, t, zb, st, err)
                                    : bt_multi_tile(v, t, zb, st, err);
    st->sample_ms += bt_now_ms() - t0;
    return rc;
}

float bt_cos_tab[BT_THETA_STEPS], bt_sin_tab[BT_THETA_STEPS];
static int tabs_ready; /* no threads: each worker process fills its own copy */

void bt_shade_tables(void)
{
    if (tabs_ready)
        return;
    /* a rotation by one step, re-seeded exactly every 256 steps: 128 libm
     * calls instead of 32768, and the error stays far below float's */
    const double step = 1.0 / BT_THETA_SCALE, cd = cos(step), sd = sin(step);
    for (uint32_t i0 = 0; i0 < BT_THETA_STEPS; i0 += 256) {
        double c = cos(i0 * step), sn = sin(i0 * step);
        for (uint32_t i = i0; i < i0 + 256; i++) {
            bt_cos_tab[i] = (float)c;
            bt_sin_tab[i] = (float)sn;
            double cn = c * cd - sn * sd;
            sn = sn * cd + c * sd;
            c = cn;
        }
    }
    tabs_ready = 1;
}

void bt_tshade_init(bt_tshade *T, const bt_view *v, uint32_t k)
{
    const bt_torus *t = &v->s.tori[k];
    bt_vec3 b1, b2, b3;
    bt_torus_basis(t, &b1, &b2, &b3);
    const bt_vec3 e = v3_sub(v->eye, t->center), l = v3_sub(v->s.light, t->center);
    *T = (bt_tshade){(float)v3_dot(e, b1), (float)v3_dot(e, b2), (float)v3_dot(e, b3),
                     (float)v3_dot(l, b1), (float)v3_dot(l, b2), (float)v3_dot(l, b3),
                     (float)t->R, (float)t->r, {t->color[0], t->color[1], t->color[2]}};
}

float bt_prim_lambert(const bt_view *v, uint32_t obj, bt_vec3 p)
{
    bt_vec3 n;
    uint32_t k = obj - BT_MAX_TORI;
    if (k < v->s.nspheres)
        n = v3_scale(v3_sub(p, v->s.spheres[k].center), 1.0 / v->s.spheres[k].radius);
    else
        n = v3_norm(v->s.planes[k - v->s.nspheres].normal);
    bt_vec3 L = v3_sub(v->s.light, p);
    double kk = v3_dot(n, L) / v3_len(L);
    if (v3_dot(n, v3_sub(p, v->eye)) > 0.0)
        kk = -kk;
    kk = kk > 0.0 ? kk : 0.0;
    return (float)(kk < 1.0 ? kk : 1.0);
}

const uint8_t *bt_prim_color(const bt_view *v, uint32_t obj)
{
    uint32_t k = obj - BT_MAX_TORI;
    return k < v->s.nspheres ? v->s.spheres[k].color : v->s.planes[k - v->s.nspheres].color;
}

/* +inf over d[0..n): a loop the compiler turns into vector stores (a
 * per-pixel loop that also tested which planes exist did not vectorise). */
static void fill_inf(float *d, size_t n)
{
    for (size_t i = 0; i < n; i++)
        d[i] = INFINITY;
}

/* Background over pixels [a, b) of row j: black, +inf, transparent; a
 * float 0.0f is all zero bytes, so memset writes it. */
BT_CLONES static void shade_background(const bt_shade_out *o, size_t row0, int32_t a, int32_t b)
{
    if (a >= b)
        return;
    const size_t p = row0 + (size_t)a, n = (size_t)(b - a);
    memset(o->rgb + 3 * p, 0, 3 * n);
    if (o->depth)
        fill_inf(o->depth + p, n);
    if (o->alpha)
        memset(o->alpha + p, 0, n * sizeof(float));
    if (o->lin)
        memset(o->lin + 3 * p, 0, 3 * n * sizeof(float));
}

/* One sphere's or plane's shading constants, in float, taken out of the
 * pixel loops once a region. */
typedef struct pshade {
    int sphere;
    float gx, gy, gz;    /* the light, from the eye */
    float ex, ey, ez, inv; /* sphere: the eye from the centre; 1 / radius */
    double nx, ny, nz;   /* plane: unit normal */
    double inv_num;      /* plane: 1 / n.(p - eye), the same for every p in it (0: the
                            eye is in the plane, which then holds no entry) */
    float lit;           /* plane: n.L, the same for every p, signed to the side that
                            faces the eye */
    float col[3];
} pshade;

static void pshade_init(pshade *P, const bt_view *v, uint32_t obj)
{
    const uint32_t k = obj - BT_MAX_TORI;
    const bt_vec3 G = v3_sub(v->s.light, v->eye);
    const uint8_t *col = bt_prim_color(v, obj);
    *P = (pshade){.sphere = k < v->s.nspheres, .gx = (float)G.x, .gy = (float)G.y,
                  .gz = (float)G.z, .col = {col[0], col[1], col[2]}};
    if (P->sphere) {
        const bt_sphere *sp = &v->s.spheres[k];
        const bt_vec3 E = v3_sub(v->eye, sp->center);
        P->ex = (float)E.x;
        P->ey = (float)E.y;
        P->ez = (float)E.z;
        P->inv = (float)(1.0 / sp->radius);
        return;
    }
    const bt_plane *pl = &v->s.planes[k - v->s.nspheres];
    const bt_vec3 n = v3_norm(pl->normal);
    const double hl = v3_dot(n, v3_sub(v->s.light, pl->point));
    const double num = v3_dot(n, v3_sub(pl->point, v->eye));
    P->nx = n.x;
    P->ny = n.y;
    P->nz = n.z;
    P->inv_num = num != 0.0 ? 1.0 / num : 0.0;
    P->lit = (float)(num > 0.0 ? -hl : hl);
}

/* The Lambert factors of sphere or plane P for the entries z[0..n) of
 * pixels i0 .. i0 + n of the row whose rays are rr: bt_prim_lambert's, in
 * float lanes (the buffer's depths are floats; the double form, two square
 * roots and two divisions a pixel, was two thirds of a chain frame's
 * shading).  Along the unnormalised D, a sphere's point is
 * p = eye + D depth / |D|.  A plane's point is where D meets it, and both
 * n.L and the side n.(p - eye) are the same for every pixel: only |L|
 * varies. */
BT_CLONES static void prim_lambert_run(const pshade *P, const bt_row_rays *rr, const uint64_t *z,
                                       uint32_t i0, int n, float *out)
{
    /* locals: out may alias *rr and *P as far as the compiler knows, and
     * reloading them each pixel stops the loops vectorising */
    const float gx = P->gx, gy = P->gy, gz = P->gz;
    const float ax = rr->ax, ay = rr->ay, az = rr->az, rx = rr->rx, ry = rr->ry, rz = rr->rz;
    if (P->sphere) {
        const float ex = P->ex, ey = P->ey, ez = P->ez, inv = P->inv;
        for (int q = 0; q < n; q++) {
            const float fi = (float)(int32_t)(i0 + (uint32_t)q);
            float Dx = ax + fi * rx, Dy = ay + fi * ry, Dz = az + fi * rz;
            uint32_t dbits = (uint32_t)(z[q] >> 32);
            float d2;
            memcpy(&d2, &dbits, sizeof d2);
            float sc = sqrtf(d2 / (Dx * Dx + Dy * Dy + Dz * Dz)); /* p - eye = D sc */
            float px = Dx * sc, py = Dy * sc, pz = Dz * sc;
            float nx = (ex + px) * inv, ny = (ey + py) * inv, nz = (ez + pz) * inv;
            float Lx = gx - px, Ly = gy - py, Lz = gz - pz;
            float kk = (nx * Lx + ny * Ly + nz * Lz) / sqrtf(Lx * Lx + Ly * Ly + Lz * Lz);
            float away = nx * px + ny * py + nz * pz;
            kk = away > 0.0f ? -kk : kk;
            kk = kk > 0.0f ? kk : 0.0f;
            out[q] = kk < 1.0f ? kk : 1.0f;
        }
        return;
    }
    /* The hit is at t = num / n.D; with u = 1/t = n.D / num, a line along
     * the row (n.D(i) = n.a + i n.right), L = G - t D = (u G - D) / u: one
     * square root and one division a pixel, and no difference of squares. */
    const float ua = (float)((P->nx * ax + P->ny * ay + P->nz * az) * P->inv_num);
    const float ur = (float)((P->nx * rx + P->ny * ry + P->nz * rz) * P->inv_num);
    const float lit = P->lit;
    for (int q = 0; q < n; q++) {
        const float fi = (float)(int32_t)(i0 + (uint32_t)q);
        float Dx = ax + fi * rx, Dy = ay + fi * ry, Dz = az + fi * rz;
        float u = ua + fi * ur;
        float Wx = u * gx - Dx, Wy = u * gy - Dy, Wz = u * gz - Dz;
        float kk = lit * u / sqrtf(Wx * Wx + Wy * Wy + Wz * Wz);
        kk = kk > 0.0f ? kk : 0.0f; /* also a NaN, where the entry is not this plane's */
        out[q] = kk < 1.0f ? kk : 1.0f;
    }
}

/* shade_multi's chunk: what each pixel holds and its colour so far. */
enum { MULTI_CH = 64 };
typedef struct multi_chunk {
    float cc[3][MULTI_CH]; /* colour, 0..255 before rounding; 0 until an object claims it */
    float dep[MULTI_CH];
    uint8_t set[MULTI_CH], key[MULTI_CH], mark[MULTI_CH];
} multi_chunk;

/* The chunk's entries rz[0..n): empty or not, depth, key (edge.h), no
 * colour yet.  Returns a bit per object seen (bit obj). */
BT_CLONES static uint32_t multi_scan(const uint64_t *rz, int n, multi_chunk *c)
{
    uint32_t seen = 0;
    for (int q = 0; q < n; q++) {
        uint64_t z = rz[q];
        uint32_t obj = bt_z_obj(z);
        const int set = z != BT_Z_EMPTY;
        c->set[q] = (uint8_t)set;
        c->key[q] = set ? (uint8_t)(obj + 1) : 0;
        c->mark[q] = 0;
        c->cc[0][q] = c->cc[1][q] = c->cc[2][q] = 0.0f;
        c->dep[q] = set ? bt_z_depth(z) : INFINITY;
        seen |= set ? 1u << obj : 0u;
    }
    return seen;
}

/* Torus obj (its constants *Tp) over the whole chunk, kept where it is
 * the entry's object: the colour and, with marks (m not NULL), the marks
 * single_chunk gives, the same floats. */
BT_CLONES static void multi_torus(const bt_tshade *Tp, uint32_t obj, const bt_edge_marks *m,
                                  const uint64_t *restrict rz, int n, multi_chunk *restrict c)
{
    const bt_tshade Tl = *Tp, *T = &Tl; /* restrict and a copy: as in single_chunk */
    const float c0f = T->col[0], c1f = T->col[1], c2f = T->col[2], kr = 1.0f / T->r;
    const uint8_t want = (uint8_t)(obj + 1);
    float cpv[MULTI_CH], awv[MULTI_CH];
    for (int q = 0; q < n; q++) {
        uint64_t z = rz[q];
        uint32_t tq = bt_z_theta(z), pq = bt_z_phi(z) << BT_PHI_TAB_SHIFT;
        float cp = bt_cos_tab[pq];
        float k = bt_torus_lambert(T, bt_cos_tab[tq], bt_sin_tab[tq], cp, bt_sin_tab[pq], &awv[q]);
        const int mine = c->key[q] == want;
        c->cc[0][q] = mine ? c0f * k : c->cc[0][q];
        c->cc[1][q] = mine ? c1f * k : c->cc[1][q];
        c->cc[2][q] = mine ? c2f * k : c->cc[2][q];
        cpv[q] = cp;
    }
    if (!m)
        return;
    /* a loop of its own: a test inside the one above stopped it vectorising */
    const float R = T->R, r = T->r;
    for (int q = 0; q < n; q++) {
        uint32_t dbits = (uint32_t)(rz[q] >> 32);
        float d2;
        memcpy(&d2, &dbits, sizeof d2);
        float kt = fabsf(cpv[q]) / fabsf(R + r * cpv[q]);
        float kk = kt > kr ? kt : kr; /* a plain max: fmaxf is a call */
        uint8_t mk = bt_edge_mark(m, kk, awv[q] * awv[q] / d2, d2);
        c->mark[q] = c->key[q] == want ? mk : c->mark[q];
    }
}

/* Sphere or plane P (object obj) over the whole chunk (prim_lambert_run),
 * kept where it is the entry's object. */
BT_CLONES static void multi_prim(const pshade *P, uint32_t obj, const bt_row_rays *rr,
                                 const uint64_t *rz, uint32_t i0, int n, multi_chunk *c)
{
    float kp[MULTI_CH];
    prim_lambert_run(P, rr, rz, i0, n, kp);
    const float c0f = P->col[0], c1f = P->col[1], c2f = P->col[2];
    const uint8_t want = (uint8_t)(obj + 1);
    for (int q = 0; q < n; q++) {
        int mine = c->key[q] == want;
        c->cc[0][q] = mine ? c0f * kp[q] : c->cc[0][q];
        c->cc[1][q] = mine ? c1f * kp[q] : c->cc[1][q];
        c->cc[2][q] = mine ? c2f * kp[q] : c->cc[2][q];
    }
}

/* The colour planes (8-bit, and linear when asked) of pixels p .. p + n
 * of one object of colour col, from their Lambert factors kf. */
static inline void lambert_out(const bt_shade_out *o, size_t p, int n, const float col[3],
                               const float *kf)
{
    const float cr = col[0], cg = col[1], cb = col[2];
    uint8_t *out = o->rgb + 3 * p;
    for (int q = 0; q < n; q++) {
        out[3 * q] = (uint8_t)(cr * kf[q] + 0.5f);
        out[3 * q + 1] = (uint8_t)(cg * kf[q] + 0.5f);
        out[3 * q + 2] = (uint8_t)(cb * kf[q] + 0.5f);
    }
    if (o->lin) {
        float *lo = o->lin + 3 * p;
        for (int q = 0; q < n; q++) {
            lo[3 * q] = cr * kf[q] * (1.0f / 255.0f);
            lo[3 * q + 1] = cg * kf[q] * (1.0f / 255.0f);
            lo[3 * q + 2] = cb * kf[q] * (1.0f / 255.0f);
        }
    }
}

/* The object of every entry of rz[0..n) when they all hold the same one,
 * else -1 (an empty entry among them too). */
BT_CLONES static int chunk_one_object(const uint64_t *rz, int n)
{
    const uint32_t obj_mask = ~0u << BT_OBJ_SHIFT, first = (uint32_t)rz[0] & obj_mask;
    uint32_t diff = 0, empty = 0;
    for (int q = 0; q < n; q++) {
        diff |= ((uint32_t)rz[q] & obj_mask) ^ first;
        empty |= rz[q] == BT_Z_EMPTY;
    }
    return diff || empty ? -1 : (int)bt_z_obj(rz[0]);
}

/* A chunk every entry of which is sphere or plane P: multi_prim and
 * multi_write's floats without the chunk (a plane fills most of a scene
 * it is in). */
BT_CLONES static void prim_chunk(const pshade *P, const bt_row_rays *rr, const uint64_t *rz,
                                 uint32_t i0, int n, const bt_shade_out *o, size_t p)
{
    float kp[MULTI_CH];
    prim_lambert_run(P, rr, rz, i0, n, kp);
    lambert_out(o, p, n, P->col, kp);
    if (o->depth)
        for (int q = 0; q < n; q++)
            o->depth[p + (size_t)q] = bt_z_depth(rz[q]);
    if (o->alpha)
        for (int q = 0; q < n; q++)
            o->alpha[p + (size_t)q] = 1.0f;
}

/* The chunk's output planes at pixel p = row0 + c0 on, n pixels; an empty
 * pixel comes out as background. */
BT_CLONES static void multi_write(const bt_shade_out *o, size_t p, int n, const multi_chunk *c)
{
    /* interleaved first, so the rounding runs over one flat array */
    float flat[3 * MULTI_CH];
    for (int q = 0; q < n; q++) {
        flat[3 * q] = c->cc[0][q];
        flat[3 * q + 1] = c->cc[1][q];
        flat[3 * q + 2] = c->cc[2][q];
    }
    uint8_t *out = o->rgb + 3 * p;
    for (int q = 0; q < 3 * n; q++)
        out[q] = (uint8_t)(flat[q] + 0.5f);
    if (o->lin)
        for (int q = 0; q < 3 * n; q++)
            o->lin[3 * p + (size_t)q] = flat[q] * (1.0f / 255.0f);
    if (o->depth)
        memcpy(o->depth + p, c->dep, (size_t)n * sizeof(float));
    if (o->alpha)
        for (int q = 0; q < n; q++)
            o->alpha[p + (size_t)q] = c->set[q] ? 1.0f : 0.0f;
}

/* Pixels [a, b) of row j, with any object in the entries; with marks
 * (key, mark not NULL) also edge.h's key and marks of each, from key[0]
 * and mark[0] for pixel a.  In chunks, each object seen in the chunk
 * shaded over the whole chunk in lanes and kept where it is the entry's
 * object: a chunk holds few objects, and lanes vectorise where a pixel at
 * a time (a call per torus entry, a branch per object) did not. */
BT_CLONES static uint64_t shade_multi(const bt_view *v, const bt_tshade *T, const pshade *P,
                                     const uint64_t *row, uint32_t j, int32_t a, int32_t b,
                                     const bt_shade_out *o, const bt_edge_marks *m, uint8_t *key,
                                     uint8_t *mark)
{
    uint64_t covered = 0;
    const size_t row0 = (size_t)j * v->width;
    const bt_row_rays rr = bt_view_row(v, j);
    multi_chunk c;
    for (int32_t c0 = a; c0 < b; c0 += MULTI_CH) {
        const int n = b - c0 < MULTI_CH ? b - c0 : MULTI_CH;
        const uint64_t *rz = row + c0;
        const int one = chunk_one_object(rz, n);
        if (one >= BT_MAX_TORI) {
            prim_chunk(&P[one - BT_MAX_TORI], &rr, rz, (uint32_t)c0, n, o, row0 + (size_t)c0);
            covered += (uint64_t)n;
            if (key) {
                memset(key + (c0 - a), one + 1, (size_t)n);
                memset(mark + (c0 - a), 0, (size_t)n);
            }
            continue;
        }
        uint32_t seen = multi_scan(rz, n, &c);
        for (uint32_t obj = 0; seen >> obj; obj++) {
            if (!(seen >> obj & 1u))
                continue;
            if (obj < BT_MAX_TORI)
                multi_torus(&T[obj], obj, key ? m : NULL, rz, n, &c);
            else
                multi_prim(&P[obj - BT_MAX_TORI], obj, &rr, rz, (uint32_t)c0, n, &c);
        }
        for (int q = 0; q < n; q++)
            covered += c.set[q];
        if (key) {
            memcpy(key + (c0 - a), c.key, (size_t)n);
            memcpy(mark + (c0 - a), c.mark, (size_t)n);
        }
        multi_write(o, row0 + (size_t)c0, n, &c);
    }
    return covered;
}

/* One torus: the live span [a, b) of row j in chunks of CH pixels.  A
 * chunk with no sample is background; in any other every pixel is shaded,
 * the empty ones riding along in their lanes (an empty entry's bits still
 * index the tables) and dropped by a select.  Lanes, not a packed list of
 * the samples: building that list was a scalar loop whose stores waited
 * on each other, and scattering the results back cost as much again
 * (measured: a third of the shading), while a chunk that holds a sample
 * has few empty pixels (CH is small next to the torus's runs). */
enum { SHADE_CH = 64 };

/* The shading of chunk rz[0..n): Lambert factor, depth (+inf when empty),
 * hit, and with marks (mk not NULL) edge.h's marks, 0 when empty. */
BT_CLONES static void single_chunk(const bt_tshade *Tp, const bt_edge_marks *m,
                                   const uint64_t *restrict rz, int n, float *restrict kf,
                                   float *restrict dep, uint8_t *restrict hit,
                                   uint8_t *restrict mk)
{
    /* Where this is not inlined (a generic build's clones), the byte stores
     * may alias anything as far as GCC knows: the entries, the tables, *Tp.
     * It then reloaded *Tp every pixel, and left the first loop scalar
     * ("versioning for alias required": bad data dependence).  So the
     * outputs are restrict (each is its own array), and T a local copy. */
    const bt_tshade Tl = *Tp, *T = &Tl;
    const float inv_r = 1.0f / T->r;
    float cpv[SHADE_CH], awv[SHADE_CH], d2v[SHADE_CH];
    for (int q = 0; q < n; q++) {
        uint64_t z = rz[q];
        uint32_t tq = bt_z_theta(z), pq = bt_z_phi(z) << BT_PHI_TAB_SHIFT;
        uint32_t dbits = (uint32_t)(z >> 32);
        float d2, aw, cp = bt_cos_tab[pq];
        memcpy(&d2, &dbits, sizeof d2);
        float k = bt_torus_lambert(T, bt_cos_tab[tq], bt_sin_tab[tq], cp, bt_sin_tab[pq], &aw);
        const int h = z != BT_Z_EMPTY;
        kf[q] = h ? k : 0.0f;
        dep[q] = h ? sqrtf(d2) : INFINITY;
        hit[q] = (uint8_t)h;
        cpv[q] = cp;
        awv[q] = aw;
        d2v[q] = d2;
    }
    if (!mk)
        return;
    for (int q = 0; q < n; q++) {
        /* a plain max, not fmaxf: a libm call would stop the loop vectorising */
        float kt = fabsf(cpv[q]) / fabsf(T->R + T->r * cpv[q]);
        float k = kt > inv_r ? kt : inv_r;
        uint8_t v = bt_edge_mark(m, k, awv[q] * awv[q] / d2v[q], d2v[q]);
        mk[q] = hit[q] ? v : 0;
    }
}

/* The output planes of chunk [c0, c0 + n) of the row at row0 from its
 * Lambert factors, depths and hits. */
BT_CLONES static void single_write(const bt_tshade *T, const bt_shade_out *o, size_t row0, int32_t c0,
                         int n, const float *kf, const float *dep, const uint8_t *hit)
{
    const size_t p = row0 + (size_t)c0;
    lambert_out(o, p, n, T->col, kf);
    if (o->depth)
        memcpy(o->depth + p, dep, (size_t)n * sizeof(float));
    if (o->alpha)
        for (int q = 0; q < n; q++)
            o->alpha[p + (size_t)q] = hit[q] ? 1.0f : 0.0f;
}

BT_CLONES static uint64_t shade_single(const bt_tshade *T, const uint64_t *row, size_t row0, int32_t a,
                             int32_t b, const bt_shade_out *o, const bt_edge_marks *m,
                             uint8_t *key, uint8_t *mark)
{
    uint64_t covered = 0;
    for (int32_t c0 = a; c0 < b; c0 += SHADE_CH) {
        const int n = b - c0 < SHADE_CH ? b - c0 : SHADE_CH;
        const uint64_t *rz = row + c0;
        int nh = 0;
        for (int q = 0; q < n; q++)
            nh += rz[q] != BT_Z_EMPTY;
        if (nh == 0) { /* the hole, the corners */
            shade_background(o, row0, c0, c0 + n);
            continue;
        }
        covered += (uint64_t)nh;
        float kf[SHADE_CH], dep[SHADE_CH];
        uint8_t hit[SHADE_CH];
        single_chunk(T, m, rz, n, kf, dep, hit, key ? mark + (c0 - a) : NULL);
        if (key)
            memcpy(key + (c0 - a), hit, (size_t)n);
        single_write(T, o, row0, c0, n, kf, dep, hit);
    }
    return covered;
}

uint64_t bt_shade_region_ex(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                            const bt_zlook *outside, const bt_shade_out *o)
{
    bt_shade_tables();
    const int single = bt_scene_single(&v->s);
    bt_tshade T[BT_MAX_TORI];
    for (uint32_t k = 0; k < bt_scene_ntori(&v->s); k++)
        bt_tshade_init(&T[k], v, k);
    pshade P[BT_MAX_PRIMS];
    for (uint32_t k = 0; k < v->s.nspheres + v->s.nplanes; k++)
        pshade_init(&P[k], v, BT_MAX_TORI + k);
    uint64_t covered = 0;
    bt_zbuf frame = {NULL, v->width, v->height};
    region = bt_rect_clip(region, bt_zbuf_full(&frame));
    live = bt_rect_clip(live, region);
    bt_edge_marks m;
    if (bt_edge_marks_init(&m, v, region, live) != 0)
        memset(&m, 0, sizeof m);
    const int32_t bw = m.box.x1 - m.box.x0;
    for (int32_t j = region.y0; j < region.y1; j++) {
        const uint64_t *row = zb->px + (size_t)j * v->width;
        size_t row0 = (size_t)j * v->width;
        /* pixels outside `live` are background without a look at the buffer */
        int32_t a, b;
        if (j >= live.y0 && j < live.y1 && !bt_rect_is_empty(live)) {
            a = live.x0;
            b = live.x1;
        } else {
            a = b = region.x1;
        }
        shade_background(o, row0, region.x0, a);
        shade_background(o, row0, b, region.x1);
        uint8_t *key = NULL, *mark = NULL;
        if (m.key && a < b) { /* live's rows lie inside box */
            key = m.key + (size_t)(j - m.box.y0 + 1) * (size_t)m.stride + (size_t)(a - m.box.x0 + 1);
            mark = m.mark + (size_t)(j - m.box.y0) * (size_t)bw + (size_t)(a - m.box.x0);
        }
        covered += single ? shade_single(&T[0], row, row0, a, b, o, &m, key, mark)
                          : shade_multi(v, T, P, row, (uint32_t)j, a, b, o, &m, key, mark);
    }
    /* the pixels one entry cannot stand for (edge.h) */
    int64_t delta = bt_edge_pass(v, zb, region, live, outside, &m, o);
    bt_edge_marks_free(&m);
    return (uint64_t)((int64_t)covered + delta);
}

uint64_t bt_shade_region(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                         uint8_t *rgb, float *depth)
{
    bt_shade_out o = {rgb, depth, NULL, NULL};
    return bt_shade_region_ex(v, zb, region, live, NULL, &o);
}

uint64_t bt_shade(const bt_view *v, const bt_zbuf *zb, uint32_t y0, uint32_t y1, uint8_t *rgb,
                  float *depth)
{
    bt_rect rows = {0, (int32_t)y0, (int32_t)v->width, (int32_t)(y1 > v->height ? v->height : y1)};
    return bt_shade_region(v, zb, rows, rows, rgb, depth);
}

void bt_renderer_init(bt_renderer *rd)
{
    memset(rd, 0, sizeof *rd);
    rd->dirty = bt_rect_empty();
    rd->shown = bt_rect_empty();
}

void bt_renderer_free(bt_renderer *rd)
{
    unsigned planes = rd->planes;
    free(rd->zb.px);
    bt_frame_free(&rd->frame);
    bt_renderer_init(rd);
    rd->planes = planes;
}

const bt_frame *bt_renderer_frame(bt_renderer *rd, const bt_scene *s, const bt_limits *lim,
                                  char err[BT_ERR_LEN])
{
    bt_view v;
    if (bt_view_init(&v, s, lim, err) != 0)
        return NULL;
    size_t n = (size_t)v.width * v.height;
    if (rd->zb.width != v.width || rd->zb.height != v.height) {
        /* new size: fresh buffers, all background */
        bt_renderer_free(rd);
        rd->zb.px = malloc(n * sizeof(uint64_t));
        rd->frame.rgb = malloc(n * 3);
        rd->frame.depth = malloc(n * sizeof(float));
        if (rd->planes & BT_FRAME_LINEAR) {
            rd->frame.lin = malloc(3 * n * sizeof(float));
            rd->frame.alpha = malloc(n * sizeof(float));
        }
        if (!rd->zb.px || !rd->frame.rgb || !rd->frame.depth ||
            ((rd->planes & BT_FRAME_LINEAR) && (!rd->frame.lin || !rd->frame.alpha))) {
            bt_renderer_free(rd);
            if (err)
                snprintf(err, BT_ERR_LEN, "out of memory for a %ux%u frame", v.width, v.height);
            return NULL;
        }
        rd->zb.width = rd->frame.width = v.width;
        rd->zb.height = rd->frame.height = v.height;
        bt_zbuf_clear(&rd->zb, bt_zbuf_full(&rd->zb));
        rd->shown = bt_zbuf_full(&rd->zb); /* every output pixel needs writing once */
    } else {
        bt_zbuf_clear(&rd->zb, rd->dirty); /* only what the last frame wrote */
    }
    bt_stats *st = &rd->frame.stats;
    bt_stats_init(st);
    bt_tile t = {0, 0, 0, 0};
    bt_domain(&v, &t.u1, &t.v1);
    int rc = bt_render_tile(&v, &t, &rd->zb, st, err);
    /* a tile that failed may have written anywhere, and stats.bbox need not
       say where: the next frame clears it all */
    rd->dirty = rc != 0 ? bt_zbuf_full(&rd->zb) : st->bbox;
    if (rc != 0)
        return NULL;
    /* Rewrite what the last frame showed and what this one covers: its
     * samples and the pixels around them, which an edge ray may reach. */
    double t0 = bt_now_ms();
    bt_rect paint = bt_rect_is_empty(st->bbox)
                        ? st->bbox
                        : bt_rect_clip((bt_rect){st->bbox.x0 - 1, st->bbox.y0 - 1, st->bbox.x1 + 1,
                                                 st->bbox.y1 + 1},
                                       bt_zbuf_full(&rd->zb));
    bt_shade_out o = {rd->frame.rgb, rd->frame.depth, rd->frame.alpha, rd->frame.lin};
    st->covered = bt_shade_region_ex(&v, &rd->zb, bt_rect_union(rd->shown, paint), st->bbox, NULL,
                                     &o);
    st->shade_ms = bt_now_ms() - t0;
    rd->shown = paint;
    return &rd->frame;
}

int bt_render_frame(const bt_scene *s, const bt_limits *lim, bt_frame *out, char err[BT_ERR_LEN])
{
    bt_renderer rd;
    bt_renderer_init(&rd);
    memset(out, 0, sizeof *out);
    if (!bt_renderer_frame(&rd, s, lim, err)) {
        bt_renderer_free(&rd);
        return -1;
    }
    *out = rd.frame; /* hand the buffers over */
    free(rd.zb.px);
    return 0;
}

void bt_frame_free(bt_frame *f)
{
    free(f->rgb);
    free(f->depth);
    free(f->lin);
    free(f->alpha);
    f->rgb = NULL;
    f->depth = NULL;
    f->lin = f->alpha = NULL;
}
