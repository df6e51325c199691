/* hybrid.c - recursive sampling, then a per-pixel fill (paper sections 4, 5).
 *
 * Section 4 observes that recursive sampling stores most of its data early
 * and spends the rest of its run on little; section 5 suggests finishing
 * with another method.  Phase 1 is worker/paper.c's run, stopped once its
 * queue has fallen from its peak to switch_drop times the peak; phase 2 casts
 * the analytic ray (worker/analytic.c) at every pixel that a square left in
 * the queue may reach (paper.h, bt_paper_opts), filled or not: a filled one
 * may hold a sample of a farther sheet whose nearer sheet is still queued
 * (measured: depth errors up to 27x before this rule).  Pixels no queued
 * square reaches had all their samples from squares that were finished, so
 * the fill covers exactly what the stop left open.
 * The default switch point is chosen by measurement: docs/RESULTS.md and
 * figures/hybrid_switch.csv.
 */
#include "sampling.h"

#include <stdio.h>
#include <stdlib.h>

#include "paper.h"

int bt_hybrid_render(const bt_view *v, bt_zbuf *zb, bt_stats *st, uint32_t level, double drop,
                     char err[BT_ERR_LEN])
{
    size_t n = (size_t)v->width * v->height;
    uint8_t *pending = calloc(n, 1);
    if (!pending) {
        if (err)
            snprintf(err, BT_ERR_LEN, "hybrid: out of memory for a %ux%u mask", v->width,
                     v->height);
        return -1;
    }
    bt_paper_opts opt = {0};
    if (level > 0)
        opt.stop_level = level;
    else
        opt.stop_drop = drop > 0.0 && drop <= 1.0 ? drop : 1.0;
    opt.pending = pending;
    bt_tile t = {0, 0, 0, 0};
    bt_paper_domain(v, &t.u1, &t.v1);
    /* the paper run fills in a copy of the view with policy depth: the
     * fill's z-min must be the only rule */
    bt_view pv = *v;
    pv.s.policy = BT_POLICY_DEPTH;
    pv.s.method = BT_METHOD_PAPER;
    if (bt_paper_render_ex(&pv, &t, zb, st, &opt, NULL, err) != 0) {
        free(pending);
        return -1;
    }
    bt_local_cam lc;
    bt_view_local_cam(v, &lc);
    uint64_t rays = 0, hits = 0;
    bt_rect bb = bt_rect_empty();
    for (uint32_t j = 0; j < v->height; j++) {
        const uint8_t *row = pending + (size_t)j * v->width;
        uint64_t *out = zb->px + (size_t)j * v->width;
        for (uint32_t i = 0; i < v->width; i++) {
            if (!row[i])
                continue;
            uint64_t z;
            rays++;
            if (bt_analytic_pixel(v, &lc, i, j, &z)) {
                bt_z_put(&out[i], z);
                hits++;
                bt_rect_add(&bb, (int32_t)i, (int32_t)j);
            }
        }
    }
    free(pending);
    st->samples += rays;
    st->written += hits;
    st->bbox = bt_rect_union(st->bbox, bb);
    return 0;
}

int bt_hybrid_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    if (t->u0 >= t->u1 || t->v0 >= t->v1)
        return 0;
    return bt_hybrid_render(v, zb, st, BT_HYBRID_LEVEL, 0.0, err);
}
