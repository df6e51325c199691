/* render.h - the four methods behind one interface, and shading.
 *
 * A frame is rendered in two stages that may run in different processes:
 *   1. sampling: each method fills a bt_zbuf (see zbuf.h) for one tile of its
 *      work domain; tiles may go to different workers, each with its own buffer;
 *   2. shading: the buffers are merged (unsigned min) and bt_shade turns the
 *      merged buffer into RGB8 and float32 depth.
 *
 * Work domain.  Every method exposes a grid of nu x nv work units and renders
 * any half-open sub-rectangle of it (a tile):
 *   - backtrace, paper: the base grid of cells in (theta, phi); a unit is one
 *     base cell.  The samples a cell produces depend only on the scene and the
 *     cell, so the merged image is bit-identical however the domain is tiled;
 *   - analytic, march: pixels; a unit is one pixel column (u) / row (v).
 *   - constgrid, iterative, hybrid: one unit, the whole frame (sampling.h).
 * Exception: paper with policy center or first is order-dependent by nature
 * (paper 3.1); it is only deterministic when rendered as one tile.
 *
 * A scene of several objects (scene.h; gsdf.c) has the domains of its tori
 * side by side along u, torus 0 first, each torus's own method domain, and
 * then, if it has spheres or planes, a width x height section of pixels
 * (columns along u, rows along v) where every sphere and plane is
 * intersected per pixel.  nv is the largest section's; a section's units
 * past its own nv are empty.  Each unit still yields the same samples
 * whatever the tiling, and entries carry their object's index (zbuf.h),
 * so the min-merged image is again tiling-independent.  A single-torus
 * scene's domain is its method's, as before.
 */
#ifndef BT_RENDER_H
#define BT_RENDER_H

#include <stdint.h>
#include "scene.h"
#include "view.h"
#include "zbuf.h"

typedef struct bt_tile {
    uint32_t u0, u1; /* [u0, u1) */
    uint32_t v0, v1; /* [v0, v1) */
} bt_tile;

/* Counters one tile (or a whole frame, summed) produced.  All are additive
 * except bbox, which is a union. */
typedef struct bt_stats {
    uint64_t samples;      /* surface points evaluated (backtracing) or rays cast (per pixel) */
    uint64_t written;      /* samples that reached the buffer (passed culling and clipping) */
    uint64_t cells;        /* parametric cells diced (backtrace) or queue pops (paper) */
    uint64_t covered;      /* pixels with a sample, set by bt_shade */
    double sample_ms;      /* wall time in the sampling stage */
    double bound_ms;       /* of it, backtrace's per-cell work: bounds, rates, culling */
    double shade_ms;       /* wall time in bt_shade */
    bt_rect bbox;          /* every pixel written lies inside */
} bt_stats;

void bt_stats_init(bt_stats *st);
/* acc += add (bbox: union). */
void bt_stats_add(bt_stats *acc, const bt_stats *add);

/* Size of the method's work domain for this view. */
void bt_domain(const bt_view *v, uint32_t *nu, uint32_t *nv);

/* How s's domain may be cut into tiles for several workers (tiling.c):
 * BT_TILING_ONE, one tile only (paper with policy center or first, above);
 * BT_TILING_PARAM, slices along u of the whole v range, so that neighbouring
 * tiles are neighbouring arcs of the ring (backtrace, paper); BT_TILING_ROWS,
 * bands of whole rows (the per-pixel methods; a one-unit domain stays one
 * tile whatever is asked). */
typedef enum bt_tiling { BT_TILING_ONE, BT_TILING_PARAM, BT_TILING_ROWS } bt_tiling;
bt_tiling bt_method_tiling(const bt_scene *s);

/* Renders one tile of v->s.method into zb (which must be v->width x
 * v->height and hold BT_Z_EMPTY or earlier samples of the same frame).
 * Adds to *st.  Returns 0, or -1 with err set (bad tile, out of memory). */
int bt_render_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                   char err[BT_ERR_LEN]);

/* Where shading writes: frame-sized planes, row-major.  Only rgb is
 * required.  With anti-aliasing (scene.h aa > 1) a pixel is the average
 * over its square (a box filter); background counts as black, so the
 * colours are premultiplied by the coverage. */
typedef struct bt_shade_out {
    uint8_t *rgb;  /* 3 bytes a pixel: the linear value * 255, rounded */
    float *depth;  /* distance from the eye to the nearest surface seen in the pixel
                      (to the sample; on an edge pixel, the nearest of its rays);
                      +inf where nothing is seen */
    float *alpha;  /* coverage in [0, 1]: 1 inside, fractional on edges, 0 background */
    float *lin;    /* 3 floats a pixel: the value before rounding, in [0, 1] */
} bt_shade_out;

/* The merged entry of any pixel of the frame, for shading that reads past
 * the rectangle its buffer holds (the server: the nearest over every
 * worker's buffer, render.h's merge).  Pixels outside the frame are never
 * asked for. */
typedef struct bt_zlook {
    uint64_t (*at)(const void *ctx, int32_t x, int32_t y);
    const void *ctx;
} bt_zlook;

/* Shades the pixels of `region` (clipped to the frame) into o.  zb holds
 * the merged entries inside region, EMPTY outside `live` (a rectangle
 * inside region holding every entry of it); the exact pass (edge.h) also
 * reads the neighbours just outside region: from `outside`, or from zb
 * when outside is NULL (zb then holds the whole merged frame).  Nothing
 * outside region is written, so processes may shade disjoint regions of
 * one frame side by side.  Returns the covered pixels of region (alpha >
 * 0). */
uint64_t bt_shade_region_ex(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                            const bt_zlook *outside, const bt_shade_out *o);

/* Shades the rows [y0, y1) of a merged frame (zb holds all of it): Lambert,
 * colour * max(0, cos incidence) rounded, background black.  rgb has 3 * width bytes per row;
 * depth (may be NULL) one float per pixel, +inf where nothing was hit.
 * Returns the number of covered pixels in those rows. */
uint64_t bt_shade(const bt_view *v, const bt_zbuf *zb, uint32_t y0, uint32_t y1, uint8_t *rgb,
                  float *depth);

/* bt_shade_region_ex with rgb and depth only and zb holding the whole
 * merged frame (every entry outside `live` EMPTY).  bt_shade is this over
 * whole rows. */
uint64_t bt_shade_region(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                         uint8_t *rgb, float *depth);

/* A whole frame in this process: the in-process path of btclient. */
typedef struct bt_frame {
    uint32_t width, height;
    uint8_t *rgb;    /* 3 * width * height, owned */
    float *depth;    /* width * height, owned; +inf for background */
    bt_stats stats;
    /* With bt_renderer's BT_FRAME_LINEAR, else NULL (bt_shade_out): */
    float *lin;      /* 3 * width * height: the value before rounding, 0..1 */
    float *alpha;    /* width * height: coverage */
} bt_frame;

/* Validates s, renders its whole domain as one tile and shades it.  On
 * success the caller frees with bt_frame_free. */
int bt_render_frame(const bt_scene *s, const bt_limits *lim, bt_frame *out, char err[BT_ERR_LEN]);
void bt_frame_free(bt_frame *f);

/* A renderer that keeps its buffers between frames of the same size, and
 * clears and reshades only the rectangles the frames touched: what a
 * real-time loop, `btclient --repeat` and the benchmark use. */
#define BT_FRAME_LINEAR 1u /* also the frame's lin and alpha planes */
typedef struct bt_renderer {
    bt_zbuf zb;
    bt_frame frame;  /* the last frame; valid until the next call */
    bt_rect dirty;   /* pixels of zb the last frame wrote */
    bt_rect shown;   /* pixels of frame the last frame painted non-background */
    unsigned planes; /* BT_FRAME_*: set by the caller before the first frame */
} bt_renderer;

void bt_renderer_init(bt_renderer *rd);
void bt_renderer_free(bt_renderer *rd);
/* Renders s; returns the renderer's frame, or NULL with err set. */
const bt_frame *bt_renderer_frame(bt_renderer *rd, const bt_scene *s, const bt_limits *lim,
                                  char err[BT_ERR_LEN]);

/* Milliseconds on the monotonic clock. */
double bt_now_ms(void);

/* One torus view's method (v->s.method), whatever the scene holds. */
void bt_method_domain(const bt_view *v, uint32_t *nu, uint32_t *nv);
int bt_method_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);
/* The domain of a scene of several objects, and one tile of it (gsdf.c). */
void bt_multi_domain(const bt_view *v, uint32_t *nu, uint32_t *nv);
int bt_multi_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);

/* Per-method entry points, dispatched by bt_domain / bt_render_tile. */
void bt_backtrace_domain(const bt_view *v, uint32_t *nu, uint32_t *nv);
int bt_backtrace_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);
/* For tests and studies only: the sub-cell extent bound T of backtrace.c's
 * rule (1), default 0.98.  Above 1 the no-hole guarantee is gone. */
void bt_backtrace_set_extent(double T);
/* For benchmarks only: with on = 0, cells are bounded and their rates
 * chosen but nothing is diced (nothing is drawn), so the sampling stage
 * times the per-cell work alone.  Default 1. */
void bt_backtrace_set_dicing(int on);
void bt_paper_domain(const bt_view *v, uint32_t *nu, uint32_t *nv);
int bt_paper_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);
int bt_analytic_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);
int bt_march_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err);

#endif
