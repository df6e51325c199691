/* paper.h - the `paper` method's own API beyond render.h: limits, options and
 * a trace of one run for the figures of the paper's section 4.
 *
 * The method is recursive sampling as section 2.5 describes it: a starting
 * grid of (theta, phi) squares goes into a FIFO queue; a popped square whose
 * corners project close enough together is done, any other is cut into four
 * sub-squares pushed at the back, and every evaluated point that may be
 * visible is entered in the per-pixel table (section 3.1: the table is a flat
 * per-pixel array keyed by pixel coordinates).
 *
 * "Iteration" (PAPER-NOTES item 5) is one queue pop throughout: a trace's pop
 * indices, peak position and bt_stats.cells all count pops.
 */
#ifndef BT_PAPER_H
#define BT_PAPER_H

#include <stdint.h>
#include "render.h"

/* Deepest subdivision below a starting square; a square still failing the
 * adjacency test there is given up (counted in bt_paper_trace.max_level). */
#define BT_PAPER_MAX_LEVEL 20
/* Shallowest level at which the adjacency test may end a square: above it a
 * square is too curved for "corners close on screen" to bound its interior. */
#define BT_PAPER_MIN_LEVEL 3
/* Hard cap on queue entries (76 bytes each: about 1.3 GB at the cap).  The
 * queue grows 2 MB block by block as it needs, and reuses drained blocks. */
#define BT_PAPER_QUEUE_CAP (1u << 24)
/* Points a trace keeps; past that the sampling stride doubles. */
#define BT_PAPER_TRACE_POINTS 4096

/* Knobs for studies and tests; zero fields take the defaults above. */
typedef struct bt_paper_opts {
    uint32_t queue_cap; /* entries, 0: BT_PAPER_QUEUE_CAP */
    uint32_t max_level; /* 0: BT_PAPER_MAX_LEVEL; clamped to it */
    /* The hybrid's early stop (sampling.h).  stop_drop in (0, 1]: stop once
     * the queue, past its peak, is at most stop_drop times the peak length;
     * then every square still queued that may be visible marks the pixels
     * its surface can project to (the bounding box of its corners, grown by
     * the projection of its bulge) with 1 in `pending` (width * height
     * bytes, which must be given).  0: run to the end.
     * stop_level > 0 (instead): stop when the next square to pop is that many
     * levels below the starting grid, i.e. after whole breadth-first layers. */
    double stop_drop;
    uint32_t stop_level;
    uint8_t *pending;
} bt_paper_opts;

/* State after pop number `pop` (pop 0: after the starting grid was queued). */
typedef struct bt_paper_trace_point {
    uint64_t pop;
    uint64_t queue; /* queue length after that pop and its pushes */
    uint64_t table; /* pixels filled so far (see bt_paper_trace.final_table) */
} bt_paper_trace_point;

/* What one run did (figure 4.1 and the statistics of section 4).  Table size
 * counts pixels this run turned from empty to filled: under policy depth the
 * caller's buffer, under center/first the run's own table. */
typedef struct bt_paper_trace {
    uint32_t n;                  /* points in pt, at pops 0, stride, 2 stride, ... */
    uint64_t stride;             /* a power of two */
    bt_paper_trace_point pt[BT_PAPER_TRACE_POINTS];
    uint64_t pops;               /* all queue pops (= the run's bt_stats.cells) */
    uint64_t peak_queue;         /* longest queue seen */
    uint64_t peak_pop;           /* first pop after which the queue was that long */
    uint64_t peak_table;         /* table size at peak_pop */
    uint64_t final_table;        /* table size at the end */
    uint64_t accepted;           /* squares ended by the adjacency test */
    uint64_t culled_back;        /* squares dropped: back-facing beyond the band */
    uint64_t culled_off;         /* squares dropped: outside the view frustum */
    uint64_t max_level;          /* squares given up at the deepest level */
    uint64_t cap_drops;          /* squares not queued because the queue was full */
    uint32_t deepest;            /* deepest level popped */
} bt_paper_trace;

/* bt_paper_tile with a trace (tr may be NULL) and options (opt may be NULL).
 * Same contract as bt_render_tile: zb is v->width x v->height, t lies inside
 * bt_paper_domain; adds to *st; returns 0, or -1 with err set.  When the
 * queue cap is hit the run still completes (tr->cap_drops > 0) but the image
 * may have holes and no longer is independent of the tiling. */
int bt_paper_render_ex(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                       const bt_paper_opts *opt, bt_paper_trace *tr, char err[BT_ERR_LEN]);

/* The same with default options. */
int bt_paper_render_traced(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                           bt_paper_trace *tr, char err[BT_ERR_LEN]);

#endif
