/* edge.h - the exact pass: pixels whose one depth-buffer entry cannot stand
 * for the pixel are rendered again from rays.
 *
 * An entry stands for its pixel where the picture is smooth across the
 * pixel's square.  It does not where an edge crosses the square: a
 * silhouette (a surface turning away from the eye), the border between two
 * objects or with the background, the curve where two objects cut each
 * other.  There
 *   - a backtraced sample may lie on the near side of an inner silhouette
 *     while the pixel's centre ray passes that side and meets the surface
 *     behind it: the pixel would show the wrong surface;
 *   - with anti-aliasing (scene.h aa = N > 1) the pixel is a mix of what
 *     lies on both sides.
 * So those pixels are rendered from rays intersected exactly (hit.h) with
 * every torus whose screen box holds the pixel and with every sphere and
 * plane, shaded like an entry (shade.h) and averaged with equal weights: a
 * box filter.  The pixels wait in a queue of eight, and the rays of one
 * step below (the corners, the rest of the grid, the Gauss points, the
 * centre) of all of them are cast together, a torus at a time
 * (bt_torus_rays, a vector of rays at a time: one ray a pixel at N = 1
 * would leave a vector's other lanes empty).  At N = 1 that is the one
 * ray through the centre.  With N > 1:
 *   - a pixel an edge may cross (rules 1, 2) first gets the rays of the
 *     four corner sub-squares of an N x N grid (N >= 4).  When they all see
 *     the pixel's own surface at about one depth, no edge crosses its
 *     inside, and the corners and the centre, weighted to be exact for a
 *     quadratic picture, stand for it.  Otherwise (and at N = 2) it gets the
 *     whole grid, at the centres of its sub-squares.  (A sheared grid, N^2
 *     distinct columns and rows, measured worse against the box-filtered
 *     references of tests/unit/test_aa.c: 1.51 levels of mean edge error at
 *     N = 4 against 0.85 for this grid.)
 *   - a pixel of one surface whose shade only turns fast (rule 3) gets the
 *     2 x 2 Gauss points, exact for a cubic picture.
 *
 * Which pixels (P, its entry e):
 *   1. two entries of P's 3 x 3 neighbourhood differ in object (an empty
 *      entry counts as one more object).  A straight edge that crosses P's
 *      square leaves the centre of some 8-neighbour on its other side, so
 *      every border between objects or with the background is seen.  At
 *      N = 1 a torus sample with only background beside it and no mark of
 *      rule 2 or 3 is left: it lies farther from the contour than its
 *      pixel's centre can, so the centre ray meets the same surface;
 *   2. e is a torus sample near the torus's contour, where the view ray
 *      grazes the surface, and an entry of the neighbourhood lies more than
 *      BT_EDGE_JUMP deeper or nearer (another part of the same torus).
 *      Near a contour point, a surface of normal curvature k seen at
 *      distance d has the cosine c between ray and normal at about
 *      s = c^2 focal / (2 k d) pixels from the contour (the osculating
 *      circle; exact for a circle).  A sample that shares a pixel with the
 *      contour lies at most BT_EDGE_REACH pixels from it, so it has
 *      c^2 <= 2 BT_EDGE_REACH k d / focal, with k at most the torus's larger
 *      principal curvature, max(1 / r, |cos phi| / |R + r cos phi|).  This
 *      rule finds the near side of an inner silhouette, where both sides
 *      are the same torus and rule 1 sees nothing;
 *   3. e is a torus sample whose normal turns by more than BT_EDGE_TURN a
 *      pixel: c focal BT_EDGE_TURN < k d, the same bound on the footprint.
 *      The sample lies anywhere in its pixel, so its shade may be 24 levels
 *      or more from the centre's (or from the box average).
 *
 * Which methods: at aa 1 only the sampled tori need it (backtrace, paper
 * with policy depth, hybrid): the per-pixel methods' entries are their
 * centre rays already.  With aa > 1 every method takes it; constgrid,
 * iterative and paper's center and first policies refuse aa > 1 (scene.c)
 * and never take the pass, since they are studies of the paper's text.
 *
 * The pass reads entries only (never writes the buffer) and is a function
 * of the merged frame and the scene, so the picture does not depend on the
 * tiling, the workers, or the regions the frame is shaded in.
 */
#ifndef BT_EDGE_H
#define BT_EDGE_H

#include <stdint.h>
#include "render.h"
#include "shade.h"

/* How far (pixels) a sample may lie from a contour that crosses its pixel
 * (aa > 1: the pixel's diagonal), or from one that passes between it and
 * the pixel's centre (aa 1: half the diagonal), with a margin for the
 * curvature model. */
#define BT_EDGE_REACH 2.0
#define BT_EDGE_REACH_CENTRE 1.0
/* Depths of neighbouring entries of one torus that differ by more than
 * this fraction belong to different parts of it (edge.h rule 2). */
#define BT_EDGE_JUMP 0.03
/* A normal that turns by more than this (radians) between neighbouring
 * samples of one torus: a sample's shade may then lie more than 24 levels
 * from the centre's (edge.h rule 3). */
#define BT_EDGE_TURN 0.09


/* What the shading leaves for the pass, over `box` (live grown by one
 * pixel, within region): each pixel's object key (object + 1, 0 for
 * background) with a one-pixel apron, and its marks. */
#define BT_EDGE_GRAZE 1u /* rule 2: a torus sample near its contour */
#define BT_EDGE_STEEP 2u /* rule 3: the normal turns fast across the pixel */
typedef struct bt_edge_marks {
    bt_rect box;
    int32_t stride;  /* box width + 2: a row of key */
    uint8_t *key;    /* (box width + 2) x (box height + 2), zeroed; [1][1] is box's corner */
    uint8_t *mark;   /* box width x box height, zeroed */
    int owned;       /* key and mark were allocated for this call (else the scratch) */
    float graze;     /* 2 reach / focal: rule 2 is c^2 < graze k d */
    float turn2;     /* (focal BT_EDGE_TURN)^2: rule 3 is c^2 turn2 < k^2 d^2 */
} bt_edge_marks;

/* Allocates m for a shading of region whose entries lie in live; with
 * nothing to mark (no pass, no entries) m->key stays NULL.  0, or -1 when
 * out of memory (then the frame keeps its entries' shading). */
int bt_edge_marks_init(bt_edge_marks *m, const bt_view *v, bt_rect region, bt_rect live);
void bt_edge_marks_free(bt_edge_marks *m);

/* The marks of a torus sample: k its larger principal curvature bound,
 * c2 the squared cosine between the ray and the normal, d2 the squared
 * distance. */
static inline uint8_t bt_edge_mark(const bt_edge_marks *m, float k, float c2, float d2)
{
    float d = sqrtf(d2);
    return (uint8_t)((c2 < m->graze * k * d ? BT_EDGE_GRAZE : 0u) |
                     (c2 * m->turn2 < k * k * d2 ? BT_EDGE_STEEP : 0u));
}

/* Runs the pass over `region` after its entries were shaded into o with
 * their marks in m (bt_shade_region_ex's contract).  Returns the change in
 * covered pixels (an edge pixel may gain or lose its coverage). */
int64_t bt_edge_pass(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                     const bt_zlook *outside, const bt_edge_marks *m, const bt_shade_out *o);

/* 1 when the scene's method takes the pass at its aa (above). */
int bt_edge_wanted(const bt_scene *s);

#endif
