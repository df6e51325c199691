/* flight.h - the frame in flight: the one frame in the worker pool, its
 * stage, who asked for it, and what its shade stage gathers.
 *
 * Stages and the only moves between them (bt_fl_go checks each, and the
 * invariant of the stage it enters, with assert):
 *
 *     IDLE --begin--> RENDER --every tile in--> SHADE --every band in--> IDLE
 *                      ^  |                      |
 *                      |  |          a worker died or failed its rows
 *                      |  |                      v
 *                      +--+------------------ SPOILED   (its tiles again,
 *                         |                      |       the parent shades)
 *                         v                      v
 *                       FAILED <-----------------+  (also from SHADE)
 *                         |
 *                         +--every owed answer in--> IDLE
 *
 * RENDER: tiles go out in rounds (frame.h).  SHADE: SHADE jobs are out, the
 * parent shades its band.  SPOILED: the shade stage went wrong; once every
 * answer is in, the lost worker's tiles are rendered again (RENDER, with
 * parent_shades set: the parent then shades the frame alone).  FAILED: a
 * tile failed, the frame was cancelled (its client left, the server is
 * stopping) or missed --frame-timeout; no tile is handed out, and the frame
 * waits for the workers that owe it an answer.
 *
 * Only the parent's loop thread touches it.  The fields below `asker` are
 * data of the stages, read and written by loop.c; the stage, the failure
 * and the asker change only through the functions here.
 */
#ifndef BT_SRV_FLIGHT_H
#define BT_SRV_FLIGHT_H

#include <stdint.h>
#include "server/frame.h"
#include "server/pool.h"
#include "server/state.h"

struct bt_client;

typedef enum bt_fl_stage {
    BT_FL_IDLE = 0,
    BT_FL_RENDER,
    BT_FL_SHADE,
    BT_FL_SPOILED,
    BT_FL_FAILED,
} bt_fl_stage;

/* Why a frame failed. */
typedef enum bt_fl_why {
    BT_FL_OK = 0,
    BT_FL_ERROR,     /* a tile failed, no worker is left, out of memory */
    BT_FL_CANCELLED, /* nobody wants it any more: no answer is owed */
    BT_FL_TIMEOUT,   /* missed --frame-timeout: answered BT_E_TIMEOUT */
} bt_fl_why;

typedef struct bt_flight {
    bt_fl_stage stage;
    bt_fl_why why;                   /* FAILED: why; else BT_FL_OK */
    int parent_shades;               /* a worker died shading it: the parent shades it alone */
    int failed_in_shade;             /* FAILED from SHADE or SPOILED */
    bt_fr fr;                        /* tiles and rounds (frame.h); fr.failed iff FAILED */
    /* who asked: a connection, or the Modbus render coil (exactly one while
       it renders; a failed frame may have lost its client) */
    struct bt_client *client;
    int modbus;
    int linear;                      /* its bands shade the linear plane too (BT_OUT_LINEAR) */

    double deadline;                 /* > 0: when the frame times out */
    double t0, t_disp, t_done;       /* planned; first round out; every tile in */
    double t_req;                    /* when its request was parsed */
    double t_round;                  /* when the current round was published */
    uint32_t generation;             /* scene generation (0: an explicit RENDER) */
    /* the shade stage: the rows are merged and shaded by the live workers
       and the parent side by side, into the plane set out */
    bt_planes *out;
    double t_shade, merge_ms;        /* the stage's start; its slowest band's merge time */
    uint64_t covered;
    bt_rect shown;                   /* what the bands painted */
    bt_runs_piece pieces[BT_POOL_MAX_WORKERS + 1]; /* the bands' runs, top to bottom */
    int npieces;
    int piece_of[BT_POOL_MAX_WORKERS]; /* a SHADE job's band in pieces, by slot */
    double band_units[BT_POOL_MAX_WORKERS + 1]; /* this frame's band cost of each shader */
    double shade_area;
} bt_flight;

/* 1 while a frame is in the pool (any stage but IDLE). */
static inline int bt_fl_busy(const bt_flight *f) { return f->stage != BT_FL_IDLE; }
/* 1 while it is still being rendered or shaded (not failed, not idle). */
static inline int bt_fl_live(const bt_flight *f)
{
    return f->stage == BT_FL_RENDER || f->stage == BT_FL_SHADE || f->stage == BT_FL_SPOILED;
}
/* 1 in the shade stage, spoiled or not. */
static inline int bt_fl_shading(const bt_flight *f)
{
    return f->stage == BT_FL_SHADE || f->stage == BT_FL_SPOILED;
}
/* 1 while the current round is a SHADE round: in the shade stage, or
 * failed in it (its answers and deaths are still the shade stage's). */
static inline int bt_fl_shade_round(const bt_flight *f)
{
    return bt_fl_shading(f) || (f->stage == BT_FL_FAILED && f->failed_in_shade);
}

/* IDLE -> RENDER for the frame planned in f->fr (bt_fr_plan), asked for by
 * client c, or by the Modbus coil when c is NULL.  deadline 0: none. */
void bt_fl_begin(bt_flight *f, struct bt_client *c, double t0, double t_req, uint32_t generation,
                 double deadline);
/* (In RENDER, before the shade stage) its requester wants the linear
 * plane. */
void bt_fl_want_linear(bt_flight *f);
/* RENDER -> SHADE (every tile is in). */
void bt_fl_shade(bt_flight *f, bt_planes *out, double now);
/* SHADE -> SPOILED; nothing in SPOILED. */
void bt_fl_spoil(bt_flight *f);
/* SPOILED -> RENDER: the lost tiles go out again. */
void bt_fl_rerender(bt_flight *f);
/* Any live stage -> FAILED, err from fmt; nothing if it failed already.
 * Returns 1 if this call failed it (the caller stops the pool's tiles). */
int bt_fl_fail(bt_flight *f, bt_fl_why why, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
/* Nobody wants the frame any more (its client left, the server stops): a
 * live frame fails (BT_FL_CANCELLED), a failed one only lets go of its
 * client and is not reported as a failure.  Returns 1 if it was live. */
int bt_fl_cancel(bt_flight *f, const char *why);
/* A call into frame.c (bt_fr_add, bt_fr_lost) may have failed the frame:
 * moves a live frame whose fr.failed is set to FAILED.  1 if it did. */
int bt_fl_sync(bt_flight *f);
/* The frame's client, let go of (it has been or will be answered by the
 * caller, or it left); NULL if none. */
struct bt_client *bt_fl_release(bt_flight *f);
/* SHADE or FAILED -> IDLE; frees the plan. */
void bt_fl_end(bt_flight *f);

/* Asserts what must hold in f's stage (a no-op under NDEBUG). */
void bt_fl_check(const bt_flight *f);
const char *bt_fl_stage_name(bt_fl_stage s);

#endif
