/* frame.h - one frame through the pool: tiles, who renders which, their
 * fate, and the merge + shade step that turns the workers' buffers into RGB
 * and depth.
 *
 * Planning.  bt_domain gives nu x nv work units, cut into about
 * BT_TILES_PER_WORKER tiles per worker (one tile for one worker, and for
 * `paper` with an order-dependent policy): slices of theta for the
 * parametric methods (neighbouring tiles are neighbouring arcs of the
 * ring), bands of rows for the per-pixel ones.  Each tile gets an expected
 * cost:
 *   - backtrace, paper: the projected screen area (pixels, clipped to the
 *     screen) of its cells, plus a constant per cell;
 *   - analytic, march: pixels, weighted up inside the torus's screen bbox.
 * The tile sequence is cut into one run per worker of equal expected cost.
 *
 * Scheduling happens on the shared tile board (pool.h): the tiles not yet
 * done are published as a round, cut into one contiguous run per live
 * worker of equal expected cost; each worker takes the front of its own run
 * and, when that is empty, steals from the back of the run with the most
 * expected work left.  So every worker stays busy to the end, and each one's
 * samples mostly lie in one region of the screen: the merge only has to
 * min() where two workers' tiles overlap (the seams and the stolen tiles).
 * Any tiling and any assignment give the same image (render.h); costs only
 * steer balance.
 *
 * Fate.  A tile is pending or done by a slot (its samples sit in that
 * slot's buffer).  When a worker dies, bt_fr_lost makes every tile it had
 * done pending again (its buffer is cleared) and charges the tiles it had
 * taken in the unanswered round; the next round hands the pending tiles to
 * the others.  A tile that has killed BT_TILE_MAX_TRIES workers fails the
 * frame.
 */
#ifndef BT_SRV_FRAME_H
#define BT_SRV_FRAME_H

#include <stdint.h>
#include "worker/render.h"

#define BT_TILES_PER_WORKER 16
#define BT_TILE_MAX_TRIES 3
#define BT_FR_MAX_TILES 1024 /* = BT_BOARD_MAX_TILES */

typedef struct bt_fr {
    uint32_t id;
    bt_view view;
    uint32_t ntiles, ndone;
    bt_tile *tiles;     /* ntiles, in domain order */
    double *cost;       /* expected cost of each */
    int16_t *slot;      /* slot whose buffer holds its samples, or -1 (pending) */
    uint8_t *tries;     /* workers that died holding it */
    uint32_t round;     /* rounds published so far */
    uint32_t *map;      /* board index of the current round -> tile index */
    uint32_t nmap;
    bt_stats st;        /* sum over answered rounds */
    int failed;         /* a tile failed or the frame was cancelled: err says why */
    char err[BT_ERR_LEN];
} bt_fr;

/* Plans the frame for view v (copied) on `workers` slots.  0, or -1 with err
 * (out of memory). */
int bt_fr_plan(bt_fr *f, const bt_view *v, uint32_t id, int workers, char err[BT_ERR_LEN]);
void bt_fr_free(bt_fr *f);

/* Starts the next round: the pending tiles and their costs into tiles/cost
 * (room for ntiles each), in domain order.  Returns how many. */
uint32_t bt_fr_round(bt_fr *f, bt_tile *tiles, double *cost);
/* Board tile j of the current round was taken (and rendered) by slot. */
void bt_fr_took(bt_fr *f, uint32_t j, int slot);
/* Adds a worker's answer: its counters, and a failure (rc -1, msg). */
void bt_fr_add(bt_fr *f, const bt_stats *st, int rc, const char *msg);
/* The worker in slot died.  in_round: it had not answered the current
 * round; owner(ctx, j) says which slot took board tile j. */
void bt_fr_lost(bt_fr *f, int slot, int in_round, int (*owner)(void *, uint32_t), void *ctx);

/* One worker slot's part of a frame: its buffer (frame geometry) and the
 * rectangles outside which it holds BT_Z_EMPTY (its tiles' stats.bbox). */
typedef struct bt_fr_src {
    bt_zbuf zb;
    const bt_rect *rects;
    int n;
} bt_fr_src;

/* Merge + shade of the rows [y0, y1).  scratch is a buffer of at least
 * width * height entries that is all EMPTY over those rows and is left so.
 * rgb and depth hold a previous frame of the same size whose non-background
 * pixels lie inside *shown (pass the whole frame when that is unknown);
 * pixels of the rows outside both *shown and the sources' rectangles are
 * left alone (background), the rest is painted.  When one source alone
 * wrote in the rows, they are cut into bands between rectangle edges and
 * segments between span edges: background where it did not write, else
 * shaded straight from its buffer.  When several did, the rows go in pieces
 * of 32, min-merged into the scratch with their neighbouring rows, shaded in
 * one call each, cleared.
 * Nothing outside the rows is written (the sources are read there, for the
 * exact pass's neighbours), so processes may shade disjoint rows of one
 * frame side by side.  On return
 * *shown bounds the non-background pixels this call painted.  Adds the time
 * spent merging (with clearing the scratch) and shading. */
typedef struct bt_fr_out {
    uint8_t *rgb;   /* the plane set's, frame-sized */
    float *depth;
    /* For a frame with the linear plane, else all NULL: the floats the
     * shading leaves (frame-sized scratch; each shader writes only its rows)
     * and the set's linear plane they are then written to, in wire form. */
    float *lin, *alpha;
    uint8_t *linear;
} bt_fr_out;
/* With o->linear every pixel of the rows is painted, whatever *shown says
 * (the linear plane may hold an older frame than rgb), and the rows go on
 * into o->linear. */
void bt_fr_merge_shade(const bt_view *v, const bt_fr_src *src, int n, uint64_t *scratch,
                       const bt_fr_out *o, uint32_t y0, uint32_t y1, bt_rect *shown,
                       double *merge_ms, double *shade_ms, uint64_t *covered);

#define BT_FR_MAX_SHADERS 65 /* the most workers (pool.h) and the parent */

/* Cuts rows [0, rows) into `bands` runs, top to bottom, band k getting
 * weight[k] / (sum of weights) of the cost: pre[y] is the cost of rows
 * [0, y), non-decreasing, pre[rows] the total.  end[k] is one past band k's
 * last row; end[bands - 1] = rows.  Band k ends at the first row where the
 * running share reaches its goal, so it is off by at most one row's cost.
 * A weight of 0 gets no rows; weights that are negative, not finite or
 * all 0 count as equal. */
void bt_fr_cut_bands(const double *pre, uint32_t rows, const double *weight, int bands,
                     uint32_t *end);

/* One shader of the shade stage, as measured on the last frames: when it
 * starts on its rows (ms after the stage began: the parent first sends
 * the jobs, a worker first wakes up) and how fast it works then, in
 * row-cost units (pre[] above) per ms.  Running averages, forgotten when
 * the area to shade changes a lot. */
typedef struct bt_shade_rate {
    double start;  /* ms */
    double rate;   /* units per ms; 0: not measured */
    double area;   /* pixels to shade of the frames it was measured on */
} bt_shade_rate;

/* Folds one band into r: it started `start` ms into the stage and did
 * `units` of cost in `ms`, in a frame with `area` pixels to shade. */
void bt_shade_rate_add(bt_shade_rate *r, double start, double units, double ms, double area);

/* The split that lets n shaders finish together: given `units` of cost in
 * all, weight[k] is shader k's share (for bt_fr_cut_bands).  Every weight
 * is 0 (equal shares) unless each shader has been measured on frames of
 * about this area; one that would start after the others are done gets 0
 * rows. */
void bt_shade_split(const bt_shade_rate *const *r, int n, double units, double area,
                    double *weight);


#endif
