/* sampling.h - the paper's other backtracing methods: the constant grid
 * (section 2.3), iterative sampling (2.4) and the hybrid of recursive
 * sampling with a per-pixel fill that sections 4 and 5 suggest.
 *
 * All three have a work domain of one unit (the whole frame is one tile):
 * their sampling is planned from one point of the torus (the PLC) or runs as
 * one queue, so there is nothing to split.  Contracts of the tile functions
 * are bt_render_tile's (render.h).
 *
 * The point of least convergence (PLC, paper 2.3) can only be found in the
 * case the paper solves, its three conditions:
 *   1. at the PLC the torus normal is parallel to the screen normal: solved
 *      as the paper does, a 3x3 system for (cos theta cos phi, sin theta cos
 *      phi, sin phi), then a 2x2 one for (theta, phi);
 *   2. the PLC is the point of the torus closest to the focus, i.e. the
 *      camera looks at it straight along its normal (the SDF at the focus
 *      equals the distance to it, and the focus is outside the solid);
 *   3. the PLC is on the exterior of the tube, cos(phi) >= 0.
 * Elsewhere bt_plc_find fails and says which condition did not hold.
 * Example that holds: the figure 4.3 torus, eye (0,-8,6), target (0,-3,0)
 * (the near tube's centre, so the view ray meets the tube along its normal).
 */
#ifndef BT_SAMPLING_H
#define BT_SAMPLING_H

#include <stdint.h>
#include "render.h"

/* The PLC and the constant grid derived from it (paper 2.3). */
typedef struct bt_plc {
    double theta, phi;    /* parameters of the PLC */
    bt_vec3 p;            /* the point (world) */
    double dist;          /* Phi(p_PLC): the torus SDF at the focus = |p - eye| */
    double dtheta, dphi;  /* the paper's steps: dist h / ((R + r cos phi) l_f), dist h / (r l_f) */
    uint32_t ntheta, nphi;/* grid lines: ceil(2 pi / step); the grid used is 2 pi / n */
} bt_plc;

/* Refuses grids of more points than this, or than max(2^20, 256 per pixel)
 * (a close-up makes the steps tiny). */
#define BT_CONSTGRID_MAX_POINTS (1ull << 28)

/* Finds the PLC of v (conditions above) and the grid.  Returns 0, or -1 with
 * err naming the failed condition ("constgrid: condition 2 ..."). */
int bt_plc_find(const bt_view *v, bt_plc *out, char err[BT_ERR_LEN]);

/* For studies and tests only: scales both steps by k in (0, 1] (default 1,
 * the paper's steps; other values reset to 1). */
void bt_constgrid_set_step_scale(double k);

int bt_constgrid_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);

/* Iterative sampling (paper 2.4): from the PLC, one walk along phi (the tube
 * circle through the PLC), then from every point of it a walk along theta.
 * Each step is the law-of-sines distance D on the tangent that moves the
 * projection by one pixel; a walk stops where the point turns away from the
 * eye, or where the method's condition fails (the next tangent is not less
 * parallel to the screen than the last one).  What the walks cover is the
 * sector below; the rest of the torus is not drawn. */
typedef struct bt_iter_row {
    double phi;                 /* the row's tube angle */
    double theta_lo, theta_hi;  /* the theta range its walk reached (theta_lo <= PLC theta <= theta_hi) */
} bt_iter_row;

typedef struct bt_iter_info {
    uint32_t nrows;             /* rows in `rows`, sorted by phi */
    bt_iter_row *rows;          /* owned; bt_iter_info_free */
    uint64_t stops_back;        /* walks ended because the point faced away */
    uint64_t stops_condition;   /* walks ended because the condition failed */
    uint64_t stops_cap;         /* walks ended at the step cap */
} bt_iter_info;

/* Renders the sector into zb (may be NULL: plan only) and describes it in
 * *info (may be NULL).  Returns 0, or -1 with err set (bt_plc_find's
 * conditions, or out of memory). */
int bt_iterative_render(const bt_view *v, bt_zbuf *zb, bt_stats *st, bt_iter_info *info,
                        char err[BT_ERR_LEN]);
void bt_iter_info_free(bt_iter_info *info);
int bt_iterative_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);

/* Hybrid (sections 4, 5): recursive sampling (worker/paper.c), stopped
 * early, then the per-pixel analytic intersection (worker/analytic.c) for
 * every pixel that a square left in the queue may reach (z-tested with what
 * is there: the nearer sheet may be the one still queued).  Every
 * visible point lies in a square that was accepted (its pixel has a sample),
 * culled (invisible), or still queued (its screen footprint is filled per
 * pixel), so no pixel the reference covers is left empty.
 * The stop: `level` > 0 stops after the breadth-first layers above that
 * level; otherwise `drop` in (0, 1] stops once the queue, past its peak, has
 * fallen to drop times the peak (the paper's suggestion is the peak itself).
 * The method uses BT_HYBRID_LEVEL, chosen by measurement (docs/RESULTS.md,
 * figures/hybrid_switch.csv). */
#define BT_HYBRID_LEVEL 2
int bt_hybrid_render(const bt_view *v, bt_zbuf *zb, bt_stats *st, uint32_t level, double drop,
                     char err[BT_ERR_LEN]);
int bt_hybrid_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);

/* The analytic method's intersection for one pixel (i, j): 1 and *z set
 * (packed as zbuf.h says) on a hit, 0 on a miss.  lc from bt_view_local_cam. */
int bt_analytic_pixel(const bt_view *v, const bt_local_cam *lc, uint32_t i, uint32_t j,
                      uint64_t *z);

#endif
