/* pixloop.h - what the per-pixel methods (analytic, march) share: a tile of
 * pixels clipped to the box the object can cover on screen, each pixel's
 * ray direction formed one way (bt_view_ray's, in the torus's local frame,
 * so the intersection works where the quartic or the SDF lives), and the
 * counters a tile reports.  Inline: the loops stay the methods' own. */
#ifndef BT_PIXLOOP_H
#define BT_PIXLOOP_H

#include "render.h"

typedef struct bt_pixspan {
    uint32_t i0, i1, j0, j1; /* columns [i0, i1), rows [j0, j1) */
    bt_local_cam lc;         /* the camera in torus coordinates */
} bt_pixspan;

/* The pixels of tile t (domain: u = columns, v = rows) inside box.  0 when
 * there are none (nothing to render), else 1 with sp filled. */
static inline int bt_pixspan_init(bt_pixspan *sp, const bt_view *v, const bt_tile *t, bt_rect box)
{
    bt_rect tr = {(int32_t)t->u0, (int32_t)t->v0, (int32_t)t->u1, (int32_t)t->v1};
    bt_rect span = bt_rect_clip(box, tr);
    if (bt_rect_is_empty(span))
        return 0;
    sp->i0 = (uint32_t)span.x0;
    sp->i1 = (uint32_t)span.x1;
    sp->j0 = (uint32_t)span.y0;
    sp->j1 = (uint32_t)span.y1;
    bt_view_local_cam(v, &sp->lc);
    return 1;
}

/* Row j's part of every direction in it. */
static inline bt_vec3 bt_pix_row(const bt_view *v, const bt_local_cam *lc, uint32_t j)
{
    double py = (double)j + 0.5 - v->cy;
    return v3_lin(lc->fwd, v->focal, lc->up, -py);
}

/* The unit direction through pixel (i, j) of row (bt_pix_row's). */
static inline bt_vec3 bt_pix_dir(const bt_view *v, const bt_local_cam *lc, bt_vec3 row, uint32_t i)
{
    double px = (double)i + 0.5 - v->cx;
    return v3_norm(v3_lin(row, 1.0, lc->right, px));
}

/* A tile's counters: rays cast, hits written, the box of the hits. */
static inline void bt_pix_report(bt_stats *st, uint64_t rays, uint64_t hits, bt_rect bb)
{
    st->samples += rays;
    st->written += hits;
    st->bbox = bt_rect_union(st->bbox, bb);
}

#endif
