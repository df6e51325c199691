/* pool.h - the pre-forked worker processes, their shared depth buffers and
 * the shared tile board they pull work from.
 *
 * Memory.  bt_pool_init maps, before the first fork, one
 * MAP_SHARED|MAP_ANONYMOUS|MAP_NORESERVE region of depth buffers, two per
 * worker (max_pixels entries each, reshaped to the frame's width x height),
 * one small shared bt_board, and the frame's output: two plane sets (RGB8 +
 * float depth) and the merge scratch, shared so that workers shade rows of
 * the frame next to the parent.  Pages are touched only as frames use them,
 * nothing appears in /dev/shm, and the memory dies with the last process.
 * Frames alternate between a worker's two buffers (bt_pool_begin_frame), so
 * that clearing one frame's samples never sits on a frame's path: the CLEAR
 * for the previous frame's buffer is queued behind the frame's SHADE job
 * (bt_pool_clear_other), and the worker runs it when it has shaded its rows,
 * while the parent finishes, encodes and sends.  Invariant: buffer k of
 * slot i holds BT_Z_EMPTY outside the rectangles w[i].buf[k].dirty the
 * parent tracks; a FRAME job is only sent into a buffer whose rectangles
 * have been sent to be cleared.
 *
 * Shading.  Once every tile is in, the parent copies each slot's rectangles
 * to the board (bt_pool_publish_rects) and sends SHADE jobs: rows [y0, y1)
 * of the frame, which the worker merges from every slot's buffer and shades
 * into the plane set (bt_fr_merge_shade), then run-codes them into the
 * set's runs area (bt_planes_code_rows), answering once.

 * Tiles.  For each round of a frame the parent publishes the tiles on the
 * board (bt_pool_publish): the tile list, a prefix sum of their expected
 * costs and one contiguous run [lo, hi) per slot.  It then sends each live
 * worker one FRAME job; the worker takes the front tile of its own run with
 * a compare-and-swap on the packed (epoch, lo, hi) word, and when its run is empty
 * steals the back tile of the run with the most expected cost left.  It
 * records on the board which slot took each tile, renders it into its slot,
 * and when no tile is left answers once with its summed bt_stats and the
 * rectangles it wrote.  So the parent wakes twice per worker per frame, not
 * per tile, and the last tiles go to whoever is free.  A round is over when
 * every tile has been taken and every worker that took one has answered: a
 * worker that got no CPU in time and took nothing is not waited for (its
 * late answer, with no tiles, is recognised as stale; the epoch keeps it
 * from taking a tile of a later round with an old scene).
 *
 * Channels.  Each worker has a SOCK_SEQPACKET socketpair: the parent's end
 * is non-blocking and watched by the poll loop; the worker blocks in read()
 * on its end.  One message is one bt_job (parent -> worker) or one
 * bt_job_done (worker -> parent), answered in order.
 *
 * Processes.  A worker is forked from the single-threaded parent with every
 * signal blocked; it keeps only stdin/out/err and its channel, sets
 * PR_SET_PDEATHSIG(SIGKILL) (and checks getppid), ignores SIGINT (the parent
 * decides when to stop) and dies on SIGTERM or when its channel closes.
 * (Not SCHED_BATCH: a batch worker waits out the slice of whatever else runs
 * when it is woken, tens of ms on a busy machine.)  The parent reaps with bt_pool_reap (waitpid
 * WNOHANG in a loop) on SIGCHLD and respawns with a throttle.
 */
#ifndef BT_SRV_POOL_H
#define BT_SRV_POOL_H

#include <sched.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/types.h>
#include "server/frame.h"
#include "worker/render.h"

#define BT_POOL_MAX_WORKERS 64
#define BT_WORKER_EXIT_FATAL 2        /* worker exit code: do not respawn (nginx's 2) */
#define BT_POOL_RESPAWN_MIN_MS 1000.0 /* a worker that lived less than this waits this long */
#define BT_BOARD_MAX_TILES 1024       /* tiles one round can publish */
#define BT_DIRTY_MAX 32               /* rectangles tracked per slot; more fold into the last */

/* Job kinds (bt_job.kind). */
#define BT_JOB_FRAME 1 /* take tiles of `round` from the board until none is left; one answer */
#define BT_JOB_CLEAR 2 /* set rects of buffer `buf` (as width x height) to EMPTY; no answer */
#define BT_JOB_SHADE 3 /* merge + shade rows [y0, y1) of the frame into plane set `plane`,
                          reading every slot's buffer `buf` inside the rectangles on the
                          board; one answer */

typedef struct bt_job {
    uint32_t kind;
    uint32_t frame_id;
    uint32_t round;         /* FRAME: which round of the frame */
    uint32_t epoch;         /* FRAME: the board publication it is for (bt_board.epoch) */
    uint32_t buf;           /* which of the slot's two buffers (0 or 1) */
    uint32_t width, height; /* CLEAR: the geometry rects refer to */
    uint32_t nrects;        /* CLEAR */
    bt_rect rects[BT_DIRTY_MAX];
    uint64_t init_from;     /* FRAME: buffer entries from here to width*height were never
                               written: fill them with EMPTY first (fresh pages are 0) */
    uint32_t plane;         /* SHADE: which of the two plane sets (bt_shm.rgb/depth) */
    uint32_t y0, y1;        /* SHADE: the rows */
    bt_rect prev;           /* SHADE: what the plane set's last frame painted (bt_fr_merge_shade) */
    uint32_t linear;        /* SHADE: also the linear plane (a requester asked for it) */
    bt_scene scene;         /* FRAME, SHADE: validated by the parent, validated again by the
                               worker */
} bt_job;

typedef struct bt_job_done {
    uint32_t frame_id, round;
    int32_t rc;             /* 0, or -1 with err (the worker stopped at that tile) */
    uint32_t tiles;         /* tiles it rendered */
    bt_stats st;            /* their summed counters */
    uint32_t nrects;        /* st.bbox of each tile (folded past BT_DIRTY_MAX) */
    bt_rect rects[BT_DIRTY_MAX];
    double merge_ms;        /* SHADE: of st.shade_ms, the part spent merging */
    bt_rect shown;          /* SHADE: what its rows painted (st.covered: pixels hit) */
    uint64_t runs_len;      /* SHADE: bytes of its rows' runs (bt_planes_code_rows; 0: none) */
    double t_start, t_done; /* SHADE: bt_now_ms (one clock for all) when the job was read,
                               and when its rows were coded */
    char err[BT_ERR_LEN];
} bt_job_done;

/* The tile board, shared.  Written by the parent only while no worker
 * works on it (between rounds); during a round workers touch only `run`,
 * `owner` and `cancel` reads. */
typedef struct bt_board {
    uint32_t frame_id, round;
    uint32_t epoch;                              /* bumped by every publication */
    uint32_t ntiles, nslots;
    atomic_uint cancel;                          /* nonzero: take no more tiles */
    bt_tile tiles[BT_BOARD_MAX_TILES];
    double prefix[BT_BOARD_MAX_TILES + 1];       /* prefix[k]: cost of tiles [0, k) */
    _Atomic uint64_t run[BT_POOL_MAX_WORKERS];   /* epoch (16 bits) | lo (24) | hi (24): what
                                                    the slot has left; a worker holding an older
                                                    epoch can neither read nor take from it */
    _Atomic int16_t owner[BT_BOARD_MAX_TILES];   /* slot that took the tile, or -1 */
    uint32_t id[BT_BOARD_MAX_TILES];             /* the tile's index in its frame (stable
                                                    across rounds; the fault switch names it) */
    /* SHADE: where each slot's buffer holds samples (its dirty rectangles),
       written by the parent before it sends SHADE jobs */
    uint32_t nrects[BT_POOL_MAX_WORKERS];
    bt_rect rects[BT_POOL_MAX_WORKERS][BT_DIRTY_MAX];
} bt_board;

/* The shared regions: one struct says where they are and whose. */
typedef struct bt_shm {
    uint64_t *addr;         /* depth buffers: MAP_SHARED|MAP_ANONYMOUS, mapped by the parent */
    size_t bytes;
    size_t slot_px;         /* depth entries per buffer (= max_pixels) */
    int slots;              /* one per worker, of two buffers each */
    bt_board *board;        /* its own shared mapping */
    /* The frame's output, shared so that workers shade rows of it: two plane
       sets (frames alternate, so the last frame stays whole while the next
       is shaded) and the merge scratch (all EMPTY between uses; each shader
       touches only its own rows).  One mapping, slot_px pixels each. */
    uint8_t *rgb[2];
    float *depth[2];
    uint8_t *runs[2];       /* each set's rows run-coded, band by band (bt_planes_code_rows) */
    uint8_t *linear[2];     /* each set's linear plane, wire form (BT_LINEAR_PX bytes a pixel) */
    float *lin, *alpha;     /* the shading's floats on their way there (rows, like scratch) */
    uint64_t *scratch;
    void *out;
    size_t out_bytes;
} bt_shm;

/* What the parent knows of one depth buffer. */
typedef struct bt_slotbuf {
    bt_rect dirty[BT_DIRTY_MAX]; /* it holds EMPTY outside these (dirty_w x dirty_h) */
    int ndirty;
    uint32_t dirty_w, dirty_h;
    uint32_t frame_id;      /* the frame last sent to render into it */
    size_t hwm;             /* entries [0, hwm) hold EMPTY or tracked samples; the rest
                               hold anything (fresh zero pages, or what a dead worker
                               left) and are filled by the worker before use */
} bt_slotbuf;

typedef struct bt_worker {
    pid_t pid;              /* 0 while down */
    int fd;                 /* parent's channel end; -1 while down or closed */
    int owed;               /* FRAME jobs sent and not answered yet */
    uint32_t frame_id, round; /* of the last FRAME job sent */
    double owed_since;      /* when the oldest unanswered job was sent */
    bt_slotbuf buf[2];      /* its two depth buffers */
    double started_ms;
    double respawn_at;      /* > 0: due for respawn at this bt_now_ms() */
    int no_respawn;         /* exited with BT_WORKER_EXIT_FATAL */
    int killed;             /* killed by the parent (a deadline): respawned at once */
    uint64_t tiles_done;
} bt_worker;

/* Fault injection for tests (BT_FAULT, SERVER.md): a worker that reaches
 * frame tile `tile` (of a frame whose id and width match, when given)
 * crashes or hangs instead of rendering it, or stalls a while first.
 * Parsed once by bt_pool_init; the workers inherit it.  Inert unless
 * BT_FAULT is set. */
typedef enum bt_fault_act {
    BT_FAULT_NONE = 0,
    BT_FAULT_SEGV,  /* "crash" / "segv": SIGSEGV (default action, no handler) */
    BT_FAULT_ABORT, /* "abort": SIGABRT */
    BT_FAULT_EXIT,  /* "exit": _exit(1) */
    BT_FAULT_HANG,  /* "hang": sleep forever without answering */
    BT_FAULT_STALL, /* "stall": sleep `ms`, then render the tile as usual */
} bt_fault_act;

typedef struct bt_fault {
    bt_fault_act act;
    uint32_t tile;
    uint32_t frame;  /* 0: any frame */
    uint32_t width;  /* 0: any width */
    uint32_t ms;     /* stall: how long (default 1000) */
    int shade;       /* "shade=1": at the frame's SHADE job instead of a tile */
} bt_fault;

/* Parses "ACTION:tile=N[,frame=F][,width=W][,ms=M]" or "ACTION:shade=1[,...]"
 * (ACTION crash, segv, abort, exit, hang, stall).  NULL or "" leaves *f inert.  0, or -1 with
 * err. */
int bt_fault_parse(const char *spec, bt_fault *f, char err[BT_ERR_LEN]);

typedef struct bt_pool {
    int n;
    int cur;                /* the buffer (0 or 1) of every slot the current frame uses */
    bt_worker w[BT_POOL_MAX_WORKERS];
    bt_shm shm;
    bt_limits lim;          /* what workers validate scenes against */
    pid_t parent;
    uint64_t spawned, died; /* counters for STATS */
    bt_fault fault;         /* BT_FAULT, inert unless set */
    int cpu[BT_POOL_MAX_WORKERS]; /* the CPU worker i is pinned to, or -1 */
    cpu_set_t parent_cpus;        /* where the parent is pinned (empty: not pinned) */
} bt_pool;

/* Called by bt_pool_reap for each worker that exited, after its slot was
 * marked down and before its buffer is cleared and it is respawned
 * (w->owed and w->frame_id/round still say what it owed). */
typedef void (*bt_pool_death_fn)(void *ctx, int slot);

/* Parses BT_FAULT (a bad one is an error), maps the slots and the board and
 * forks n workers.  pin (and n > 1): worker i is pinned to the i-th CPU of
 * the parent's affinity set (round robin).  Pinned workers woken together
 * start together; left to the scheduler, two woken by the same process are
 * often queued on one core first, and one of them renders the whole frame
 * (seen on the 2-core machine in 3 to 9 frames of 50).  Stealing keeps
 * a pinned worker whose core is taken from holding a frame back.  0, or -1
 * with err (nothing left behind). */
int bt_pool_init(bt_pool *p, int n, const bt_limits *lim, int pin, char err[BT_ERR_LEN]);
/* Workers alive (forked, not yet reaped, channel open). */
int bt_pool_alive(const bt_pool *p);
/* 1 if worker i is alive. */
int bt_pool_up(const bt_pool *p, int i);
/* The order to send one job to each worker in: order[0..n) holds every
 * slot, those pinned to the CPU the caller runs on last.  Waking a worker
 * on the caller's own CPU lets it preempt the caller there for up to a
 * scheduler slice (milliseconds), and the jobs still unsent wait behind it.
 * Seen on the 2-core machine with the parent unpinned: the second worker's
 * FRAME job went out 3 ms late, after the first had sampled every tile
 * alone.  Returns n. */
int bt_pool_wake_order(const bt_pool *p, int *order);
/* 1 if some worker is alive or due for respawn (else frames cannot finish). */
int bt_pool_viable(const bt_pool *p);
/* Buffer k of slot i as a width x height bt_zbuf. */
bt_zbuf bt_pool_zbuf(const bt_pool *p, int i, int k, uint32_t width, uint32_t height);
/* A new frame: every slot switches to its other buffer (p->cur). */
void bt_pool_begin_frame(bt_pool *p);

/* Publishes a round: tiles[k] with expected cost cost[k] and frame tile
 * index ids[k] (NULL: k) (k < n <= BT_BOARD_MAX_TILES), cut into runs of
 * equal cost over the slots for which up[slot] is nonzero.  Only call while
 * no worker is busy. */
void bt_pool_publish(bt_pool *p, uint32_t frame_id, uint32_t round, const bt_tile *tiles,
                     const double *cost, const uint32_t *ids, uint32_t n, const int *up);
/* Asks the workers to stop taking tiles of the current round. */
void bt_pool_cancel(bt_pool *p);
/* Slot that took board tile k of the current round, or -1. */
int bt_pool_owner(const bt_pool *p, uint32_t k);

/* Sends a FRAME job for the published round to worker i (one more owed),
 * into buffer p->cur.  0, or -1 (the worker is gone; its death is reported
 * by bt_pool_reap). */
int bt_pool_send_frame(bt_pool *p, int i, const bt_scene *s, uint32_t frame_id, uint32_t round);
/* Queues the CLEAR of the rectangles of worker i's other buffer (the
 * previous frame's), if it has any: the parent calls it once the frame's
 * SHADE job is on its way, so the worker clears after shading. */
void bt_pool_clear_other(bt_pool *p, int i);
/* Copies every slot's rectangles of buffer p->cur to the board, for SHADE. */
void bt_pool_publish_rects(bt_pool *p);
/* Sends a SHADE job to worker i (one more owed): rows [y0, y1) of the frame
 * of scene s into plane set `plane`, prev as in bt_fr_merge_shade.  0, or -1
 * (the worker is gone). */
int bt_pool_send_shade(bt_pool *p, int i, const bt_scene *s, uint32_t frame_id, uint32_t round,
                       int plane, uint32_t y0, uint32_t y1, bt_rect prev, int linear);
/* Where a band of plane set `plane` is shaded (with the linear plane, or
 * without): the shared planes, for bt_fr_merge_shade. */
bt_fr_out bt_pool_fr_out(const bt_pool *p, int plane, int linear);
/* Records that slot i's worker wrote inside r of buffer p->cur (frame
 * geometry w x h). */
void bt_pool_dirty(bt_pool *p, int i, bt_rect r, uint32_t w, uint32_t h);
/* 1 if worker i still owes its answer to (frame_id, round). */
int bt_pool_owes(const bt_pool *p, int i, uint32_t frame_id, uint32_t round);
/* Reads one answer.  1: *d filled (one fewer owed); 0: nothing yet; -1:
 * the channel closed (fd closed and set to -1; the reap follows). */
int bt_pool_recv(bt_pool *p, int i, bt_job_done *d);
/* Reaps every exited worker (loop waitpid WNOHANG), logs exit code or
 * signal, calls dead() for each, then clears both its buffers and schedules
 * the respawn.  Returns how many were reaped. */
int bt_pool_reap(bt_pool *p, bt_pool_death_fn dead, void *ctx);
/* Respawns the workers whose time has come.  Returns the ms until the next
 * pending respawn, or -1 if none. */
int bt_pool_respawn(bt_pool *p, double now);
/* SIGKILL to worker i by the parent's own decision (a frame's or a round's
 * deadline): it is respawned as soon as it is reaped, without the
 * BT_POOL_RESPAWN_MIN_MS wait meant for workers that crash young. */
void bt_pool_kill(bt_pool *p, int i);
/* Stops every worker: close channels and SIGTERM, wait up to grace_ms, then
 * SIGKILL and reap.  Unmaps the shared regions. */
void bt_pool_stop(bt_pool *p, int grace_ms);

/* ---- the parent and the workers -------------------------------------- */

/* What a worker process runs after fork (worker.c): slot's job loop on the
 * channel chan.  Never returns. */
void bt_worker_main(bt_pool *p, int slot, int chan) __attribute__((noreturn));

/* A board run word: epoch (16 bits) | lo (24) | hi (24).  The parent
 * publishes runs, the workers take tiles from their fronts and backs. */
static inline uint64_t pack(uint32_t epoch, uint32_t lo, uint32_t hi)
{
    return ((uint64_t)(epoch & 0xffffu) << 48) | ((uint64_t)(lo & 0xffffffu) << 24) |
           (hi & 0xffffffu);
}
static inline uint32_t r_epoch(uint64_t r) { return (uint32_t)(r >> 48); }
static inline uint32_t r_lo(uint64_t r) { return (uint32_t)(r >> 24) & 0xffffffu; }
static inline uint32_t r_hi(uint64_t r) { return (uint32_t)r & 0xffffffu; }


#endif
