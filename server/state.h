/* state.h - what the server remembers between requests: the current scene
 * (with a generation counter) and the last frame it rendered.
 *
 * One instance lives in the parent process and is touched only from the
 * poll loop, so nothing here locks.  The protocol door (SET_SCENE,
 * RENDER_CURRENT, WAIT_SCENE, GET_LAST_FRAME) and the Modbus door read and
 * write the same instance; whoever changes the scene calls bt_state_set_scene,
 * which validates it and bumps the generation, and the loop wakes the
 * WAIT_SCENE waiters when it sees the generation move.
 */
#ifndef BT_SRV_STATE_H
#define BT_SRV_STATE_H

#include <stdint.h>
#include "worker/render.h"

/* One of the two plane sets frames alternate between: the last frame stays
 * whole in one while the next frame is shaded into the other. */
typedef struct bt_planes {
    uint8_t *rgb;          /* the pool's shared planes (bt_shm), max_pixels each */
    float *depth;
    uint32_t width, height; /* of the frame they hold (0: nothing known) */
    bt_rect shown;         /* its non-background pixels lie inside (bt_fr_merge_shade) */
    /* rgb run-coded for the wire (BT_OUT_RUNS), into the pool's shared runs
     * area of the set (3 bytes a pixel): coded band by band by the shaders
     * and joined by bt_planes_join_runs, or coded whole when first asked
     * for.  0 = not made yet, 1 = in runs (runs_len bytes), 2 = no smaller
     * than raw */
    int runs_state;
    uint8_t *runs;
    size_t runs_len;
    /* The linear plane (PROTOCOL.md 6.6, BT_LINEAR_PX bytes a pixel, in wire
     * form), shaded only for a frame whose requester asked for it: has_linear
     * says whether the frame the set holds has it. */
    uint8_t *linear;
    int has_linear;
} bt_planes;

typedef struct bt_state {
    bt_scene scene;        /* the current scene, always valid against lim */
    uint32_t generation;   /* bumped by every successful set; starts at 1 */
    bt_limits lim;         /* the server's limits (--max-pixels) */

    /* The last frame rendered (RENDER or RENDER_CURRENT), RGB and depth:
     * last.rgb and last.depth are set[cur]'s planes. */
    int has_last;
    bt_frame last;
    bt_planes set[2];
    int cur;
    uint32_t last_generation; /* generation of the scene it came from (0: an explicit RENDER) */
    double last_stage_ms[6];  /* dispatch, render, merge, shade, send, total of that frame */
    uint64_t last_samples;
    uint32_t last_tiles, last_workers;
} bt_state;

/* Default scene, generation 1, no last frame, no planes. */
void bt_state_init(bt_state *st, const bt_limits *lim);
void bt_state_free(bt_state *st);
/* Marks what p holds as unknown: its next frame paints every pixel. */
void bt_planes_unknown(bt_planes *p);
/* The two plane sets, their runs areas and linear planes (the pool's shared
 * memory). */
void bt_state_planes(bt_state *st, uint8_t *rgb[2], float *depth[2], uint8_t *runs[2],
                     uint8_t *linear[2]);
/* The last frame's linear plane, or NULL when it was shaded without one. */
const uint8_t *bt_state_last_linear(const bt_state *st);

/* Run-codes rows [y0, y1) of a w-wide plane set once they are shaded
 * (shown: what bt_fr_merge_shade says they painted; nothing outside it is
 * read) into runs + 3 * y0 * w, the rows' own stretch of the set's runs
 * area, so each shader codes its band while it is still in its cache.
 * Returns the bytes, or 0 if they would fill the stretch (then the frame
 * goes raw).  bt_planes_join_runs puts the bands together. */
size_t bt_planes_code_rows(const uint8_t *rgb, uint32_t w, uint32_t y0, uint32_t y1, bt_rect shown,
                           uint8_t *runs);

/* One band's runs in a set's runs area: rows [y0, y1), coded at byte
 * 3 * y0 * width (bt_planes_code_rows), len bytes (0: not coded). */
typedef struct bt_runs_piece {
    uint32_t y0, y1;
    size_t len;
} bt_runs_piece;
/* Joins the bands' runs into the runs of the whole plane set (moving each
 * down behind the one before): pieces sorted by y0 and covering rows
 * [0, height) one after the other, each shorter than its stretch, so the
 * whole is shorter than the raw plane (runs_state 1).  A piece not coded,
 * too long, or a gap: runs_state 0 (coded whole if asked for). */
void bt_planes_join_runs(bt_planes *p, const bt_runs_piece *pieces, int n);

/* Validates s against st->lim; on success makes it current (the new
 * generation in st->generation, never 0) and returns 0.  On failure returns
 * -1 with err set, state unchanged. */
int bt_state_set_scene(bt_state *st, const bt_scene *s, char err[BT_ERR_LEN]);

/* The plane set the next frame, w x h, is shaded into (not the last
 * frame's).  If it held another size, its shown becomes the whole frame (it
 * holds nothing known).  Its runs are forgotten; whoever still sends from
 * it must have been detached. */
bt_planes *bt_state_next(bt_state *st, uint32_t w, uint32_t h);
/* The next plane set, now shaded, becomes the last frame (has_last). */
void bt_state_publish(bt_state *st);

/* The last frame's RGB plane run-coded: the shaders' runs if they were
 * joined, else coded now (bt_runs_encode, reading only inside its shown);
 * NULL when the runs are no smaller than the raw plane (send it raw).  The
 * bytes stay put until bt_state_next hands their set out again. */
const uint8_t *bt_state_last_runs(bt_state *st, size_t *len);

#endif
