/* render.c - method dispatch, statistics, deferred shading, in-process frames. */
#include "render.h"
#include "sampling.h"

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

/* cos and sin at every quantised theta (zbuf.h; phi's steps are every
 * other one), filled on first use.  The project has no threads; each worker
 * process fills its own copy. */
static float cos_tab[BT_THETA_STEPS], sin_tab[BT_THETA_STEPS];
static int tabs_ready;

static void fill_tables(void)
{
    if (tabs_ready)
        return;
    /* a rotation by one step, re-seeded exactly every 256 steps: 128 libm
     * calls instead of 32768, and the error stays far below float's */
    const double step = 1.0 / BT_THETA_SCALE, cd = cos(step), sd = sin(step);
    for (uint32_t i0 = 0; i0 < BT_THETA_STEPS; i0 += 256) {
        double c = cos(i0 * step), sn = sin(i0 * step);
        for (uint32_t i = i0; i < i0 + 256; i++) {
            cos_tab[i] = (float)c;
            sin_tab[i] = (float)sn;
            double cn = c * cd - sn * sd;
            sn = sn * cd + c * sd;
            c = cn;
        }
    }
    tabs_ready = 1;
}
#define PHI_TAB_SHIFT 1 /* phi step k is theta-table entry k << 1 */

/* One torus's shading constants, in float, relative to its centre. */
typedef struct tshade {
    float b1x, b1y, b1z, b2x, b2y, b2z, b3x, b3y, b3z;
    float ex, ey, ez, lx, ly, lz, R, r;
    float col[3];
} tshade;

static void tshade_init(tshade *T, const bt_view *v, uint32_t k)
{
    const bt_torus *t = &v->s.tori[k];
    bt_vec3 b1, b2, b3;
    bt_torus_basis(t, &b1, &b2, &b3);
    *T = (tshade){(float)b1.x, (float)b1.y, (float)b1.z, (float)b2.x, (float)b2.y, (float)b2.z,
                  (float)b3.x, (float)b3.y, (float)b3.z,
                  (float)(v->eye.x - t->center.x), (float)(v->eye.y - t->center.y),
                  (float)(v->eye.z - t->center.z), (float)(v->s.light.x - t->center.x),
                  (float)(v->s.light.y - t->center.y), (float)(v->s.light.z - t->center.z),
                  (float)t->R, (float)t->r, {t->color[0], t->color[1], t->color[2]}};
}

/* The Lambert factor of the torus point at (theta, phi), seen from the eye
 * (paper 2.1: n = u cos phi + b3 sin phi, x = u (R + r cos phi) + b3 r sin phi). */
static inline float torus_lambert(const tshade *T, float ct, float st, float cp, float sp)
{
    float ux = T->b1x * ct + T->b2x * st, uy = T->b1y * ct + T->b2y * st,
          uz = T->b1z * ct + T->b2z * st;
    float nx = ux * cp + T->b3x * sp, ny = uy * cp + T->b3y * sp, nz = uz * cp + T->b3z * sp;
    float rc = T->R + T->r * cp, rs = T->r * sp;
    float px = ux * rc + T->b3x * rs, py = uy * rc + T->b3y * rs, pz = uz * rc + T->b3z * rs;
    float Lx = T->lx - px, Ly = T->ly - py, Lz = T->lz - pz;
    float k = (nx * Lx + ny * Ly + nz * Lz) / sqrtf(Lx * Lx + Ly * Ly + Lz * Lz);
    /* shade the side that faces the eye */
    float away = nx * (px - T->ex) + ny * (py - T->ey) + nz * (pz - T->ez);
    k = away > 0.0f ? -k : k;
    k = k > 0.0f ? k : 0.0f; /* also turns NaN (light on the point) into 0 */
    return k < 1.0f ? k : 1.0f; /* float error in huge scenes */
}

/* The same for a sphere or plane hit at distance d along the centre ray of
 * pixel (i, j): the point is rebuilt from the ray, the normal from the
 * object. */
static float prim_lambert(const bt_view *v, uint32_t obj, uint32_t i, uint32_t j, double d)
{
    bt_vec3 p = v3_add(v->eye, v3_scale(bt_view_ray(v, i, j), d)), n;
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

static const uint8_t *prim_color(const bt_view *v, uint32_t obj)
{
    uint32_t k = obj - BT_MAX_TORI;
    return k < v->s.nspheres ? v->s.spheres[k].color : v->s.planes[k - v->s.nspheres].color;
}

/* Pixels [a, b) of row j, with any object in the entries. */
static uint64_t shade_multi(const bt_view *v, const tshade *T, const uint64_t *row, uint32_t j,
                            int32_t a, int32_t b, uint8_t *out, float *drow)
{
    uint64_t covered = 0;
    for (int32_t x = a; x < b; x++) {
        uint64_t z = row[x];
        uint8_t *o = out + 3 * (size_t)x;
        if (z == BT_Z_EMPTY) {
            o[0] = o[1] = o[2] = 0;
            if (drow)
                drow[x] = INFINITY;
            continue;
        }
        covered++;
        uint32_t obj = bt_z_obj(z), dbits = (uint32_t)(z >> 32);
        float d2, k;
        memcpy(&d2, &dbits, sizeof d2);
        float d = sqrtf(d2);
        const uint8_t *col;
        if (obj < BT_MAX_TORI) {
            uint32_t tq = bt_z_theta(z), pq = bt_z_phi(z) << PHI_TAB_SHIFT;
            k = torus_lambert(&T[obj], cos_tab[tq], sin_tab[tq], cos_tab[pq], sin_tab[pq]);
            col = v->s.tori[obj].color;
        } else {
            k = prim_lambert(v, obj, (uint32_t)x, j, d);
            col = prim_color(v, obj);
        }
        for (int ch = 0; ch < 3; ch++)
            o[ch] = (uint8_t)((float)col[ch] * k + 0.5f);
        if (drow)
            drow[x] = d;
    }
    return covered;
}

uint64_t bt_shade_region(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                         uint8_t *rgb, float *depth)
{
    fill_tables();
    const float inf = INFINITY;
    const int single = bt_scene_single(&v->s);
    tshade T[BT_MAX_TORI];
    for (uint32_t k = 0; k < (single ? 1 : bt_scene_ntori(&v->s)); k++)
        tshade_init(&T[k], v, k);
    const float cr = T[0].col[0], cg = T[0].col[1], cb = T[0].col[2];
    uint64_t covered = 0;
    bt_zbuf frame = {NULL, v->width, v->height};
    region = bt_rect_clip(region, bt_zbuf_full(&frame));
    live = bt_rect_clip(live, region);
    for (int32_t j = region.y0; j < region.y1; j++) {
        const uint64_t *row = zb->px + (size_t)j * v->width;
        uint8_t *out = rgb + (size_t)j * v->width * 3;
        float *drow = depth ? depth + (size_t)j * v->width : NULL;
        /* pixels outside `live` are background without a look at the buffer */
        int32_t a = region.x0, b = region.x1;
        if (j >= live.y0 && j < live.y1 && !bt_rect_is_empty(live)) {
            a = live.x0;
            b = live.x1;
        } else {
            a = b = region.x1;
        }
        memset(out + 3 * (size_t)region.x0, 0, 3 * (size_t)(a - region.x0));
        memset(out + 3 * (size_t)b, 0, 3 * (size_t)(region.x1 - b));
        if (drow) {
            for (int32_t x = region.x0; x < a; x++)
                drow[x] = inf;
            for (int32_t x = b; x < region.x1; x++)
                drow[x] = inf;
        }
        if (!single) {
            covered += shade_multi(v, T, row, (uint32_t)j, a, b, out, drow);
            continue;
        }
        /* One torus: the live span in chunks: gather the table values
         * (scalar), then the arithmetic over plain arrays (the compiler
         * vectorises it), then the bytes.  Empty pixels ride along and come
         * out black. */
        enum { CH = 64 };
        for (int32_t c0 = a; c0 < b; c0 += CH) {
            int n = b - c0 < CH ? b - c0 : CH;
            /* a chunk with no sample (the hole, the corners) is background:
             * EMPTY is all ones, so their AND is all ones only then */
            uint64_t all = BT_Z_EMPTY;
            for (int q = 0; q < n; q++)
                all &= row[c0 + q];
            if (all == BT_Z_EMPTY) {
                memset(out + 3 * (size_t)c0, 0, 3 * (size_t)n);
                if (drow)
                    for (int q = 0; q < n; q++)
                        drow[c0 + q] = inf;
                continue;
            }
            float tct[CH], tst[CH], tcp[CH], tsp[CH], d2[CH], kk[CH];
            int32_t hit[CH];
            for (int q = 0; q < n; q++) {
                uint64_t z = row[c0 + q];
                int h = z != BT_Z_EMPTY;
                uint32_t tq = bt_z_theta(z), pq = bt_z_phi(z) << PHI_TAB_SHIFT;
                uint32_t dbits = (uint32_t)(z >> 32);
                hit[q] = h;
                covered += (uint64_t)h;
                tct[q] = cos_tab[tq];
                tst[q] = sin_tab[tq];
                tcp[q] = cos_tab[pq];
                tsp[q] = sin_tab[pq];
                memcpy(&d2[q], &dbits, sizeof dbits);
            }
            for (int q = 0; q < n; q++) {
                float k = torus_lambert(&T[0], tct[q], tst[q], tcp[q], tsp[q]);
                kk[q] = hit[q] ? k : 0.0f;
                d2[q] = hit[q] ? sqrtf(d2[q]) : inf;
            }
            uint8_t *o = out + 3 * (size_t)c0;
            for (int q = 0; q < n; q++) {
                o[3 * q] = (uint8_t)(cr * kk[q] + 0.5f);
                o[3 * q + 1] = (uint8_t)(cg * kk[q] + 0.5f);
                o[3 * q + 2] = (uint8_t)(cb * kk[q] + 0.5f);
            }
            if (drow)
                memcpy(drow + c0, d2, (size_t)n * sizeof(float));
        }
    }
    return covered;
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
    free(rd->zb.px);
    bt_frame_free(&rd->frame);
    bt_renderer_init(rd);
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
        if (!rd->zb.px || !rd->frame.rgb || !rd->frame.depth) {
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
    /* Rewrite what the last frame showed and what this one covers. */
    double t0 = bt_now_ms();
    st->covered = bt_shade_region(&v, &rd->zb, bt_rect_union(rd->shown, st->bbox), st->bbox,
                                  rd->frame.rgb, rd->frame.depth);
    st->shade_ms = bt_now_ms() - t0;
    rd->shown = st->bbox;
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
    f->rgb = NULL;
    f->depth = NULL;
}
