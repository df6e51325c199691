/* render.c - method dispatch, statistics, deferred shading, in-process frames. */
#include "render.h"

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
    default:
        if (err)
            snprintf(err, BT_ERR_LEN, "method: unknown method %d", (int)v->s.method);
        return -1;
    }
    st->sample_ms += bt_now_ms() - t0;
    return rc;
}

uint64_t bt_shade(const bt_view *v, const bt_zbuf *zb, uint32_t y0, uint32_t y1, uint8_t *rgb,
                  float *depth)
{
    const float inf = INFINITY;
    const float cr = v->s.torus.color[0], cg = v->s.torus.color[1], cb = v->s.torus.color[2];
    const bt_vec3 L = v->s.light, E = v->eye;
    uint64_t covered = 0;
    if (y1 > v->height)
        y1 = v->height;
    for (uint32_t j = y0; j < y1; j++) {
        const uint64_t *row = zb->px + (size_t)j * v->width;
        uint8_t *out = rgb + (size_t)j * v->width * 3;
        float *drow = depth ? depth + (size_t)j * v->width : NULL;
        /* unnormalised centre ray of pixel (0, j); steps by `right` per pixel */
        bt_vec3 d0 = v3_add(v3_scale(v->fwd, v->focal),
                            v3_lin(v->right, 0.5 - v->cx, v->up, -((double)j + 0.5 - v->cy)));
        for (uint32_t i = 0; i < v->width; i++) {
            uint64_t z = row[i];
            if (z == BT_Z_EMPTY) {
                out[3 * i] = out[3 * i + 1] = out[3 * i + 2] = 0;
                if (drow)
                    drow[i] = inf;
                continue;
            }
            covered++;
            float dist = bt_z_depth(z);
            if (drow)
                drow[i] = dist;
            bt_vec3 d = v3_add(d0, v3_scale(v->right, (double)i));
            d = v3_scale(d, 1.0 / v3_len(d));
            bt_vec3 n = bt_oct_decode((uint32_t)z);
            if (v3_dot(n, d) > 0.0) /* shade the side that faces the eye */
                n = v3_neg(n);
            bt_vec3 p = v3_add(E, v3_scale(d, dist));
            bt_vec3 l = v3_sub(L, p);
            double k = v3_dot(n, l) / v3_len(l);
            if (k < 0.0)
                k = 0.0;
            out[3 * i] = (uint8_t)(cr * k + 0.5);
            out[3 * i + 1] = (uint8_t)(cg * k + 0.5);
            out[3 * i + 2] = (uint8_t)(cb * k + 0.5);
        }
    }
    return covered;
}

int bt_render_frame(const bt_scene *s, const bt_limits *lim, bt_frame *out, char err[BT_ERR_LEN])
{
    bt_view v;
    memset(out, 0, sizeof *out);
    if (bt_view_init(&v, s, lim, err) != 0)
        return -1;
    size_t n = (size_t)v.width * v.height;
    bt_zbuf zb = {malloc(n * sizeof(uint64_t)), v.width, v.height};
    out->rgb = malloc(n * 3);
    out->depth = malloc(n * sizeof(float));
    if (!zb.px || !out->rgb || !out->depth) {
        free(zb.px);
        bt_frame_free(out);
        if (err)
            snprintf(err, BT_ERR_LEN, "out of memory for a %ux%u frame", v.width, v.height);
        return -1;
    }
    out->width = v.width;
    out->height = v.height;
    bt_stats_init(&out->stats);
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));

    bt_tile t = {0, 0, 0, 0};
    bt_domain(&v, &t.u1, &t.v1);
    if (bt_render_tile(&v, &t, &zb, &out->stats, err) != 0) {
        free(zb.px);
        bt_frame_free(out);
        return -1;
    }
    double t0 = bt_now_ms();
    out->stats.covered = bt_shade(&v, &zb, 0, v.height, out->rgb, out->depth);
    out->stats.shade_ms = bt_now_ms() - t0;
    free(zb.px);
    return 0;
}

void bt_frame_free(bt_frame *f)
{
    free(f->rgb);
    free(f->depth);
    f->rgb = NULL;
    f->depth = NULL;
}
