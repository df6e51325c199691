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

typedef struct bt_state {
    bt_scene scene;        /* the current scene, always valid against lim */
    uint32_t generation;   /* bumped by every successful set; starts at 1 */
    bt_limits lim;         /* the server's limits (--max-pixels) */

    /* The last frame rendered (RENDER or RENDER_CURRENT), RGB and depth. */
    int has_last;
    bt_frame last;         /* rgb, depth: capacity last_cap pixels, owned */
    size_t last_cap;       /* pixels the last.rgb / last.depth allocations hold */
    bt_rect last_shown;    /* non-background pixels of last lie inside (see bt_fr_merge_shade) */
    uint32_t last_generation; /* generation of the scene it came from (0: an explicit RENDER) */
    /* last.rgb run-coded for the wire (BT_OUT_RUNS), made when first asked
     * for and kept until the next frame: 0 = not made yet, 1 = in last_runs
     * (last_runs_len bytes), 2 = no smaller than raw */
    int last_runs_state;
    uint8_t *last_runs;
    size_t last_runs_len, last_runs_cap;
    double last_stage_ms[6];  /* dispatch, render, merge, shade, send, total of that frame */
    uint64_t last_samples;
    uint32_t last_tiles, last_workers;
} bt_state;

/* Default scene, generation 1, no last frame. */
void bt_state_init(bt_state *st, const bt_limits *lim);
void bt_state_free(bt_state *st);

/* Validates s against st->lim; on success makes it current and returns the
 * new generation (> 0).  On failure returns 0 with err set, state unchanged. */
uint32_t bt_state_set_scene(bt_state *st, const bt_scene *s, char err[BT_ERR_LEN]);

/* Makes room in st->last for a w x h frame and clears has_last until the
 * caller fills it.  If the size changed, last_shown becomes the whole frame
 * (the planes hold nothing known).  Returns 0, or -1 (out of memory, err set). */
int bt_state_last_reserve(bt_state *st, uint32_t w, uint32_t h, char err[BT_ERR_LEN]);

/* The last frame's RGB plane run-coded (bt_runs_encode, reading only inside
 * last_shown), made on the first call after a frame; NULL when the runs are
 * no smaller than the raw plane or memory is short (send it raw).  The bytes
 * stay put until the next bt_state_last_reserve. */
const uint8_t *bt_state_last_runs(bt_state *st, size_t *len);

#endif
