/* edge.c - the exact pass (contract and reasoning in edge.h). */
#include "edge.h"
#include "hit.h"

#include <stdlib.h>
#include <string.h>

typedef struct edge_ctx {
    const bt_view *v;
    const bt_zbuf *zb;
    bt_rect region, live;
    const bt_zlook *outside;
    const bt_shade_out *o;
    uint32_t n;          /* rays per side */
    int all;             /* aa > 1: every flagged pixel; else torus samples only */
    uint32_t ntori, nprims;
    bt_local_cam lc[BT_MAX_TORI];
    bt_vec3 light[BT_MAX_TORI]; /* the light in each torus's frame */
    bt_rect sbox[BT_MAX_TORI];  /* where each torus may be seen (hit.h) */
    double R[BT_MAX_TORI], r[BT_MAX_TORI];
} edge_ctx;

int bt_edge_wanted(const bt_scene *s)
{
    switch (s->method) {
    case BT_METHOD_BACKTRACE:
    case BT_METHOD_HYBRID:
        return 1;
    case BT_METHOD_PAPER:
        return s->policy == BT_POLICY_DEPTH;
    case BT_METHOD_ANALYTIC:
    case BT_METHOD_MARCH:
        return bt_scene_aa(s) > 1;
    default:
        return 0;
    }
}

static inline int in_rect(bt_rect r, int32_t x, int32_t y)
{
    return x >= r.x0 && x < r.x1 && y >= r.y0 && y < r.y1;
}

/* The merged entry of any pixel (edge.h: EMPTY outside the frame). */
static uint64_t entry_at(const edge_ctx *c, int32_t x, int32_t y)
{
    const bt_view *v = c->v;
    if (x < 0 || y < 0 || x >= (int32_t)v->width || y >= (int32_t)v->height)
        return BT_Z_EMPTY;
    if (in_rect(c->region, x, y))
        return in_rect(c->live, x, y) ? c->zb->px[(size_t)y * v->width + (size_t)x] : BT_Z_EMPTY;
    if (c->outside)
        return c->outside->at(c->outside->ctx, x, y);
    return c->zb->px[(size_t)y * v->width + (size_t)x];
}

/* Object index + 1, or 0 for an empty entry. */
static inline uint8_t key_of(uint64_t z)
{
    return z == BT_Z_EMPTY ? 0 : (uint8_t)(bt_z_obj(z) + 1);
}

/* Lambert at the local point p of torus k (its frame: centre at the
 * origin, axis z), the side facing the eye: the same rule as shade.h,
 * from the exact point instead of the quantised parameters. */
static float torus_lambert_at(const edge_ctx *c, uint32_t k, bt_vec3 p)
{
    double R = c->R[k], r = c->r[k], rho = sqrt(p.x * p.x + p.y * p.y);
    /* the tube circle's centre: on p's side of the axis, or on the far side
     * for the lemon of a spindle torus (view.h, bt_local_point_bits) */
    double side = (r > R && v3_dot(p, p) < r * r - R * R) ? -1.0 : 1.0;
    bt_vec3 n = rho > 0.0 ? v3(p.x - side * R * p.x / rho, p.y - side * R * p.y / rho, p.z)
                          : v3(0.0, 0.0, p.z);
    double nl = v3_len(n);
    if (!(nl > 0.0))
        return 0.0f;
    n = v3_scale(n, 1.0 / nl);
    bt_vec3 L = v3_sub(c->light[k], p);
    double kk = v3_dot(n, L) / v3_len(L);
    if (v3_dot(n, v3_sub(p, c->lc[k].eye)) > 0.0)
        kk = -kk;
    kk = kk > 0.0 ? kk : 0.0; /* NaN too */
    return (float)(kk < 1.0 ? kk : 1.0);
}

/* The most rays a pixel casts at once: the n x n grid at aa 8. */
#define BATCH 64

/* What a bunch of rays saw: per ray, 0 for a miss or the nearest hit's
 * object + 1, its distance and its colour (0..255, unrounded). */
typedef struct seen {
    int who[BATCH];
    float depth[BATCH], rgb[BATCH][3];
} seen;

/* The rays through screen points (sx[i], sy[i]), i < nr, intersected with
 * the tori in `tori` (a bit per torus) a torus at a time, all of its rays
 * together (bt_torus_rays), and with every sphere and plane.  near[k]:
 * where torus k was met nearby (0: unknown), where its search starts
 * (hit.h); updated with these rays' hits. */
static void cast(const edge_ctx *c, int nr, const double *sx, const double *sy, uint32_t tori,
                 double near[BT_MAX_TORI], seen *out)
{
    const bt_view *v = c->v;
    const bt_scene *s = &v->s;
    double px[BATCH], py[BATCH], best[BATCH];
    int who[BATCH]; /* torus index, or BT_MAX_TORI + prim; -1 */
    bt_vec3 bestp[BATCH];
    for (int i = 0; i < nr; i++) {
        px[i] = sx[i] - v->cx;
        py[i] = sy[i] - v->cy;
        best[i] = INFINITY;
        who[i] = -1;
    }
    for (uint32_t k = 0; k < c->ntori; k++) {
        if (!(tori >> k & 1u))
            continue;
        const bt_local_cam *lc = &c->lc[k];
        double dx[BATCH], dy[BATCH], dz[BATCH], t[BATCH];
        for (int i = 0; i < nr; i++) {
            bt_vec3 d = v3_norm(
                v3_add(v3_scale(lc->fwd, v->focal), v3_lin(lc->right, px[i], lc->up, -py[i])));
            dx[i] = d.x;
            dy[i] = d.y;
            dz[i] = d.z;
        }
        bt_torus_rays(lc->eye, dx, dy, dz, nr, c->R[k], c->r[k], near[k], t);
        for (int i = 0; i < nr; i++) {
            if (!(t[i] > 0.0))
                continue;
            near[k] = t[i];
            if (!(t[i] < best[i]))
                continue;
            best[i] = t[i];
            who[i] = (int)k;
            bestp[i] = v3_lin(lc->eye, 1.0, v3(dx[i], dy[i], dz[i]), t[i]);
        }
    }
    for (int i = 0; i < nr; i++) {
        bt_vec3 dir = v3(0, 0, 0); /* only the spheres and planes need the world ray */
        if (c->nprims)
            dir = v3_norm(v3_add(v3_scale(v->fwd, v->focal), v3_lin(v->right, px[i], v->up, -py[i])));
        for (uint32_t k = 0; k < c->nprims; k++) {
            double t = k < s->nspheres ? bt_sphere_ray(&s->spheres[k], v->eye, dir)
                                       : bt_plane_ray(&s->planes[k - s->nspheres], v->eye, dir);
            if (t > 0.0 && t < best[i]) {
                best[i] = t;
                who[i] = (int)(BT_MAX_TORI + k);
            }
        }
        out->who[i] = 0;
        if (who[i] < 0 || !(best[i] < BT_MAX_HIT_DEPTH))
            continue;
        float kk;
        const uint8_t *col;
        if (who[i] < BT_MAX_TORI) {
            kk = torus_lambert_at(c, (uint32_t)who[i], bestp[i]);
            col = s->tori[who[i]].color;
        } else {
            kk = bt_prim_lambert(v, (uint32_t)who[i], v3_add(v->eye, v3_scale(dir, best[i])));
            col = bt_prim_color(v, (uint32_t)who[i]);
        }
        for (int ch = 0; ch < 3; ch++)
            out->rgb[i][ch] = (float)col[ch] * kk;
        out->depth[i] = (float)best[i];
        out->who[i] = who[i] + 1;
    }
}

/* The running box average of a pixel's rays. */
typedef struct pix_acc {
    float sum[3], dmin, dmax;
    uint32_t hits, rays;
    int first, same; /* the first ray's object + 1 (0 a miss); all rays saw it */
} pix_acc;

static void acc_add(pix_acc *a, int nr, const seen *sn)
{
    for (int i = 0; i < nr; i++) {
        int who = sn->who[i];
        a->rays++;
        if (a->first < 0)
            a->first = who;
        a->same &= who == a->first;
        if (!who)
            continue;
        for (int ch = 0; ch < 3; ch++)
            a->sum[ch] += sn->rgb[i][ch];
        a->dmin = sn->depth[i] < a->dmin ? sn->depth[i] : a->dmin;
        a->dmax = sn->depth[i] > a->dmax ? sn->depth[i] : a->dmax;
        a->hits++;
    }
}

/* The rays of pixel (x, y) into *a, and their box average into the
 * output planes (edge.h says which rays). */
static void pixel_rays(const edge_ctx *c, int32_t x, int32_t y, uint32_t tori, uint64_t e,
                       int smooth, pix_acc *a)
{
    const uint32_t n = c->n;
    double sx[BATCH], sy[BATCH];
    seen sn;
    int nr = 0;
    /* each torus's last hit in the pixel, from its entry first */
    double near[BT_MAX_TORI] = {0};
    if (e != BT_Z_EMPTY && bt_z_obj(e) < BT_MAX_TORI)
        near[bt_z_obj(e)] = bt_z_depth(e);
    if (smooth && n > 1) {
        /* No edge, only a shade that turns fast: the box average of a
         * smooth picture from the 2 x 2 Gauss points, exact for cubics. */
        const double g = 0.5 / sqrt(3.0);
        for (int q = 0; q < 4; q++, nr++) {
            sx[nr] = x + 0.5 + (q & 1 ? g : -g);
            sy[nr] = y + 0.5 + (q & 2 ? g : -g);
        }
        cast(c, nr, sx, sy, tori, near, &sn);
        acc_add(a, nr, &sn);
        return;
    }
    /* The four corner sub-squares first (n >= 4).  When they see one
     * object at about one depth, and it is the pixel's own, no edge
     * crosses the pixel's inside: their average stands for it. */
    const int probe = n >= 4;
    for (int pass = probe ? 0 : 1; pass < 2; pass++) {
        nr = 0;
        for (uint32_t u = 0; u < n; u++)
            for (uint32_t w = 0; w < n; w++) {
                int corner = (u == 0 || u == n - 1) && (w == 0 || w == n - 1);
                if (probe && corner != (pass == 0))
                    continue;
                /* the centres of an n x n grid of sub-squares (edge.h) */
                sx[nr] = x + (u + 0.5) / n;
                sy[nr++] = y + (w + 0.5) / n;
            }
        cast(c, nr, sx, sy, tori, near, &sn);
        acc_add(a, nr, &sn);
        if (pass == 1)
            break;
        int own = e == BT_Z_EMPTY ? a->first == 0 : a->first == (int)bt_z_obj(e) + 1;
        if (!(a->same && own && (a->first == 0 || a->dmax - a->dmin <= (float)BT_EDGE_JUMP * a->dmin)))
            continue;
        /* no edge inside: the box average of a smooth picture from the
         * corners and the centre, weighted to be exact for quadratics (each
         * corner sits u = (n - 1) / 2n off the centre in x and y; a box has
         * second moment 1/12) */
        if (a->first != 0) {
            double u = (n - 1) / (2.0 * n), wq = 1.0 / (48.0 * u * u);
            float cs[3] = {a->sum[0], a->sum[1], a->sum[2]};
            a->sum[0] = a->sum[1] = a->sum[2] = 0.0f;
            a->hits = 0;
            sx[0] = x + 0.5;
            sy[0] = y + 0.5;
            cast(c, 1, sx, sy, tori, near, &sn);
            acc_add(a, 1, &sn);
            if (a->hits == 1) {
                for (int ch = 0; ch < 3; ch++)
                    a->sum[ch] = (float)(wq * cs[ch] + (1.0 - 4.0 * wq) * a->sum[ch]);
                a->hits = a->rays = 1; /* the weights sum to one */
            } else {
                for (int ch = 0; ch < 3; ch++)
                    a->sum[ch] += cs[ch];
                a->hits = 4;
            }
        }
        break;
    }
}

/* Renders pixel (x, y) from its rays into the output planes.  Returns 1
 * when something was hit. */
static int resolve(const edge_ctx *c, int32_t x, int32_t y, uint32_t tori, uint64_t e,
                   int smooth)
{
    pix_acc a = {{0, 0, 0}, INFINITY, 0.0f, 0, 0, -1, 1};
    pixel_rays(c, x, y, tori, e, smooth, &a);
    const bt_view *v = c->v;
    const float inv = 1.0f / (float)a.rays;
    size_t px = (size_t)y * v->width + (size_t)x;
    const bt_shade_out *o = c->o;
    for (int ch = 0; ch < 3; ch++) {
        float m = a.sum[ch] * inv;
        o->rgb[3 * px + ch] = (uint8_t)(m + 0.5f);
        if (o->lin)
            o->lin[3 * px + ch] = m * (1.0f / 255.0f);
    }
    if (o->depth)
        o->depth[px] = a.dmin;
    if (o->alpha)
        o->alpha[px] = (float)a.hits * inv;
    return a.hits > 0;
}

/* Pixel (x, y), a candidate (its neighbourhood holds two objects, or the
 * shading marked it), given its 3 x 3 neighbourhood's entries (row-major;
 * the centre is its own) and its marks: applies edge.h's rules and
 * resolves it.  Returns the change in coverage. */
static int check(const edge_ctx *c, int32_t x, int32_t y, const uint64_t z9[9], uint8_t mark)
{
    const uint64_t e = z9[4];
    if (!c->all && (e == BT_Z_EMPTY || bt_z_obj(e) >= BT_MAX_TORI))
        return 0; /* aa 1: only a torus sample can be on the wrong surface */
    const uint8_t own = key_of(e);
    uint8_t lo = 255, hi = 0;
    int other = 0; /* an object besides e's own in the neighbourhood */
    for (int q = 0; q < 9; q++) {
        uint8_t k = key_of(z9[q]);
        lo = k < lo ? k : lo;
        hi = k > hi ? k : hi;
        other |= k != 0 && k != own;
    }
    if (hi == 0)
        return 0; /* background all round */
    if (!c->all && lo == 0 && !other && !(mark & (BT_EDGE_GRAZE | BT_EDGE_STEEP)))
        return 0; /* aa 1, a torus sample beside background only: unmarked, it lies
                     farther from the contour than its pixel's centre can (rule 2 at
                     the centre's reach), so the centre ray meets this surface too */
    int smooth = 0;
    if (lo == hi) {
        /* one object all round: an edge only where a grazing sample sits
         * beside a jump in depth to another part of the same torus;
         * otherwise only a steep shade (rule 3) is left to take care of */
        int jump = 0;
        if (mark & BT_EDGE_GRAZE) {
            float d = bt_z_depth(e), tol = (float)BT_EDGE_JUMP * d;
            for (int q = 0; q < 9; q++)
                jump |= fabsf(bt_z_depth(z9[q]) - d) > tol;
        }
        if (!jump && !(mark & BT_EDGE_STEEP))
            return 0;
        smooth = !jump;
    }
    /* every torus that may be seen here, not only those sampled around:
     * one may show at the centre and nowhere else in the neighbourhood */
    uint32_t tori = 0;
    for (uint32_t k = 0; k < c->ntori; k++)
        if (in_rect(c->sbox[k], x, y))
            tori |= 1u << k;
    int was = e != BT_Z_EMPTY;
    return resolve(c, x, y, tori, e, smooth) - was;
}

/* The marks' memory for boxes up to BT_EDGE_SCRATCH bytes (a 1080p frame's
 * box takes about 2 MB), kept for the process's next frame; one shading at
 * a time per thread. */
#define BT_EDGE_SCRATCH ((size_t)8 << 20)
static _Thread_local uint8_t *scratch;
static _Thread_local size_t scratch_cap;

int bt_edge_marks_init(bt_edge_marks *m, const bt_view *v, bt_rect region, bt_rect live)
{
    memset(m, 0, sizeof *m);
    if (!bt_edge_wanted(&v->s) || bt_rect_is_empty(live))
        return 0;
    m->box = bt_rect_clip((bt_rect){live.x0 - 1, live.y0 - 1, live.x1 + 1, live.y1 + 1}, region);
    m->stride = m->box.x1 - m->box.x0 + 2;
    size_t bw = (size_t)(m->box.x1 - m->box.x0), bh = (size_t)(m->box.y1 - m->box.y0);
    const size_t nkey = (bw + 2) * (bh + 2), need = nkey + bw * bh;
    if (need <= BT_EDGE_SCRATCH) {
        /* Kept from call to call: a fresh calloc of this size is fresh
         * pages, and their faults cost more than zeroing warm memory
         * (measured: 0.2 ms of a 1080p frame). */
        if (scratch_cap < need) {
            free(scratch);
            scratch = malloc(need);
            scratch_cap = scratch ? need : 0;
            if (!scratch)
                return -1;
        }
        memset(scratch, 0, need);
        m->key = scratch;
        m->mark = scratch + nkey;
    } else {
        m->key = calloc(nkey, 1);
        m->mark = calloc(bw * bh, 1);
        m->owned = 1;
        if (!m->key || !m->mark) {
            bt_edge_marks_free(m);
            return -1;
        }
    }
    const double aa = bt_scene_aa(&v->s);
    m->graze = (float)(2.0 * (aa > 1 ? BT_EDGE_REACH : BT_EDGE_REACH_CENTRE) / v->focal);
    m->turn2 = (float)(v->focal * BT_EDGE_TURN * v->focal * BT_EDGE_TURN);
    return 0;
}

void bt_edge_marks_free(bt_edge_marks *m)
{
    if (m->owned) {
        free(m->key);
        free(m->mark);
    }
    m->key = m->mark = NULL;
    m->owned = 0;
}

/* The per-frame part of the context: each torus's camera, light, radii and
 * screen box. */
static void ctx_init(edge_ctx *c, const bt_view *v, const bt_zbuf *zb, bt_rect region,
                     bt_rect live, const bt_zlook *outside, const bt_shade_out *o)
{
    memset(c, 0, sizeof *c);
    c->v = v;
    c->zb = zb;
    c->region = region;
    c->live = live;
    c->outside = outside;
    c->o = o;
    c->n = bt_scene_aa(&v->s);
    c->all = c->n > 1;
    c->ntori = bt_scene_ntori(&v->s);
    c->nprims = v->s.nspheres + v->s.nplanes;
    for (uint32_t k = 0; k < c->ntori; k++) {
        bt_view vk;
        bt_view_torus(v, k, &vk);
        bt_view_local_cam(&vk, &c->lc[k]);
        bt_vec3 l = v3_sub(v->s.light, vk.c);
        c->light[k] = v3(v3_dot(l, vk.b1), v3_dot(l, vk.b2), v3_dot(l, vk.b3));
        c->R[k] = vk.R;
        c->r[k] = vk.r;
        c->sbox[k] = bt_torus_screen_rect(&vk);
    }
}

/* The apron: keys of the pixels around box that lie outside region (inside
 * region they are background). */
static void fill_apron(const edge_ctx *c, const bt_edge_marks *m, bt_rect box)
{
    const int32_t S = m->stride;
    for (int32_t y = box.y0 - 1; y <= box.y1; y++)
        for (int32_t x = box.x0 - 1; x <= box.x1; x++) {
            if (y >= box.y0 && y < box.y1 && x == box.x0) {
                x = box.x1 - 1; /* on to the right column */
                continue;
            }
            if (!in_rect(c->region, x, y))
                m->key[(size_t)(y - box.y0 + 1) * (size_t)S + (size_t)(x - box.x0 + 1)] =
                    key_of(entry_at(c, x, y));
        }
}

/* Candidate t of row y (x = box.x0 + t): its 3 x 3 entries, then check. */
static int check_at(const edge_ctx *c, int32_t x, int32_t y, uint8_t mark)
{
    const bt_view *v = c->v;
    const bt_rect live = c->live;
    uint64_t z9[9];
    if (x > live.x0 && x + 1 < live.x1 && y > live.y0 && y + 1 < live.y1) {
        /* all nine inside live (so inside region): read them */
        const uint64_t *r = c->zb->px + (size_t)(y - 1) * v->width + (size_t)x;
        for (int u = 0; u < 3; u++, r += v->width) {
            z9[3 * u] = r[-1];
            z9[3 * u + 1] = r[0];
            z9[3 * u + 2] = r[1];
        }
    } else {
        for (int u = 0; u < 9; u++)
            z9[u] = entry_at(c, x + u % 3 - 1, y + u / 3 - 1);
    }
    return check(c, x, y, z9, mark);
}

/* The pixels of box: candidates where the 3 x 3 holds two keys or the
 * shading marked them, a row at a time, first as bytes (the compiler
 * vectorises these loops), then scanned a word at a time. */
static int64_t pass_box(const edge_ctx *c, const bt_edge_marks *m, bt_rect box)
{
    const int32_t S = m->stride, bw = box.x1 - box.x0;
    uint8_t *vlo = malloc(3 * (size_t)S + 8);
    if (!vlo)
        return 0; /* the frame keeps its entries' shading */
    uint8_t *vhi = vlo + S, *cand = vhi + S;
    int64_t delta = 0;
    for (int32_t y = box.y0; y < box.y1; y++) {
        const uint8_t *k0 = m->key + (size_t)(y - box.y0) * (size_t)S, *k1 = k0 + S, *k2 = k1 + S;
        for (int32_t q = 0; q < S; q++) {
            uint8_t a = k0[q], b = k1[q], d = k2[q];
            uint8_t l = a < b ? a : b, h = a > b ? a : b;
            vlo[q] = l < d ? l : d;
            vhi[q] = h > d ? h : d;
        }
        const uint8_t *mk = m->mark + (size_t)(y - box.y0) * (size_t)bw;
        for (int32_t q = 0; q < bw; q++) {
            uint8_t l = vlo[q] < vlo[q + 1] ? vlo[q] : vlo[q + 1];
            uint8_t h = vhi[q] > vhi[q + 1] ? vhi[q] : vhi[q + 1];
            l = vlo[q + 2] < l ? vlo[q + 2] : l;
            h = vhi[q + 2] > h ? vhi[q + 2] : h;
            cand[q] = (uint8_t)((l != h) | (mk[q] != 0));
        }
        memset(cand + bw, 0, 8);
        for (int32_t q = 0; q < bw; q += 8) {
            uint64_t w8;
            memcpy(&w8, cand + q, 8);
            if (w8 == 0)
                continue;
            for (int32_t t = q; t < q + 8 && t < bw; t++)
                if (cand[t])
                    delta += check_at(c, box.x0 + t, y, mk[t]);
        }
    }
    free(vlo);
    return delta;
}

/* The region's border outside the box: empty itself, but a neighbour
 * outside region may hold an entry. */
static int64_t pass_border(const edge_ctx *c, bt_rect box)
{
    const bt_rect region = c->region;
    int64_t delta = 0;
    for (int32_t y = region.y0; y < region.y1; y++) {
        int edge_row = y == region.y0 || y == region.y1 - 1;
        for (int32_t x = region.x0; x < region.x1; x++) {
            if (!edge_row && x != region.x0 && x != region.x1 - 1) {
                x = region.x1 - 2; /* on to the last column */
                continue;
            }
            if (in_rect(box, x, y))
                continue;
            uint64_t z9[9], all = BT_Z_EMPTY;
            for (int q = 0; q < 9; q++) {
                int32_t xx = x + q % 3 - 1, yy = y + q / 3 - 1;
                z9[q] = in_rect(region, xx, yy) ? BT_Z_EMPTY : entry_at(c, xx, yy);
                all &= z9[q];
            }
            if (all != BT_Z_EMPTY)
                delta += check(c, x, y, z9, 0);
        }
    }
    return delta;
}

int64_t bt_edge_pass(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                     const bt_zlook *outside, const bt_edge_marks *m, const bt_shade_out *o)
{
    if (!bt_edge_wanted(&v->s) || bt_rect_is_empty(region))
        return 0;
    edge_ctx c;
    ctx_init(&c, v, zb, region, live, outside, o);
    int64_t delta = 0;
    const bt_rect box = m->key ? m->box : (bt_rect){0, 0, 0, 0};
    if (!bt_rect_is_empty(box)) {
        fill_apron(&c, m, box);
        delta += pass_box(&c, m, box);
    }
    return delta + pass_border(&c, box);
}
