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

void bt_domain(const bt_view *v, uint32_t *nu, uint32_t *nv)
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
    int rc;
    switch (v->s.method) {
    case BT_METHOD_BACKTRACE: rc = bt_backtrace_tile(v, t, zb, st, err); break;
    case BT_METHOD_PAPER: rc = bt_paper_tile(v, t, zb, st, err); break;
    case BT_METHOD_ANALYTIC: rc = bt_analytic_tile(v, t, zb, st, err); break;
    case BT_METHOD_MARCH: rc = bt_march_tile(v, t, zb, st, err); break;
    case BT_METHOD_CONSTGRID: rc = bt_constgrid_tile(v, t, zb, st, err); break;
    case BT_METHOD_ITERATIVE: rc = bt_iterative_tile(v, t, zb, st, err); break;
    case BT_METHOD_HYBRID: rc = bt_hybrid_tile(v, t, zb, st, err); break;
    default:
        if (err)
            snprintf(err, BT_ERR_LEN, "method: unknown method %d", (int)v->s.method);
        return -1;
    }
    st->sample_ms += bt_now_ms() - t0;
    return rc;
}

/* cos and sin at every quantised angle (zbuf.h), filled on first use.  The
 * project has no threads; each worker process fills its own copy. */
static float cos_tab[BT_PARAM_STEPS], sin_tab[BT_PARAM_STEPS];
static int tabs_ready;

static void fill_tables(void)
{
    if (tabs_ready)
        return;
    /* a rotation by one step, re-seeded exactly every 256 steps: 512 libm
     * calls instead of 131072, and the error stays far below float's */
    const double step = 1.0 / BT_PARAM_SCALE, cd = cos(step), sd = sin(step);
    for (uint32_t i0 = 0; i0 < BT_PARAM_STEPS; i0 += 256) {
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

uint64_t bt_shade_region(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                         uint8_t *rgb, float *depth)
{
    fill_tables();
    const float inf = INFINITY;
    const float cr = v->s.torus.color[0], cg = v->s.torus.color[1], cb = v->s.torus.color[2];
    const float R = (float)v->R, r = (float)v->r;
    /* everything relative to the torus centre */
    const float b1x = (float)v->b1.x, b1y = (float)v->b1.y, b1z = (float)v->b1.z;
    const float b2x = (float)v->b2.x, b2y = (float)v->b2.y, b2z = (float)v->b2.z;
    const float b3x = (float)v->b3.x, b3y = (float)v->b3.y, b3z = (float)v->b3.z;
    const float ex = (float)(v->eye.x - v->c.x), ey = (float)(v->eye.y - v->c.y),
                ez = (float)(v->eye.z - v->c.z);
    const float lx = (float)(v->s.light.x - v->c.x), ly = (float)(v->s.light.y - v->c.y),
                lz = (float)(v->s.light.z - v->c.z);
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
        /* The live span in chunks: gather the table values (scalar), then
         * the arithmetic over plain arrays (the compiler vectorises it),
         * then the bytes.  Empty pixels ride along and come out black. */
        enum { CH = 64 };
        for (int32_t c0 = a; c0 < b; c0 += CH) {
            int n = b - c0 < CH ? b - c0 : CH;
            float tct[CH], tst[CH], tcp[CH], tsp[CH], d2[CH], kk[CH];
            int32_t hit[CH];
            for (int q = 0; q < n; q++) {
                uint64_t z = row[c0 + q];
                int h = z != BT_Z_EMPTY;
                uint32_t tq = (uint32_t)(z >> 16) & 0xffffu, pq = (uint32_t)z & 0xffffu;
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
                /* paper 2.1: n = u cos phi + b3 sin phi, x = u (R + r cos phi) + b3 r sin phi */
                float ct = tct[q], st = tst[q], cp = tcp[q], sp = tsp[q];
                float ux = b1x * ct + b2x * st, uy = b1y * ct + b2y * st, uz = b1z * ct + b2z * st;
                float nx = ux * cp + b3x * sp, ny = uy * cp + b3y * sp, nz = uz * cp + b3z * sp;
                float rc = R + r * cp, rs = r * sp;
                float px = ux * rc + b3x * rs, py = uy * rc + b3y * rs, pz = uz * rc + b3z * rs;
                float Lx = lx - px, Ly = ly - py, Lz = lz - pz;
                float k = (nx * Lx + ny * Ly + nz * Lz) / sqrtf(Lx * Lx + Ly * Ly + Lz * Lz);
                /* shade the side that faces the eye */
                float away = nx * (px - ex) + ny * (py - ey) + nz * (pz - ez);
                k = away > 0.0f ? -k : k;
                k = k > 0.0f ? k : 0.0f; /* also turns NaN (light on the point) into 0 */
                k = k < 1.0f ? k : 1.0f; /* float error in huge scenes */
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
    rd->dirty = st->bbox;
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
