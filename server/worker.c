/* worker.c - a worker process's life, from fork to exit: it drops what it
 * inherited (signal handlers, descriptors), then reads jobs from its
 * channel: CLEAR its buffer's last rectangles, FRAME (take tiles from the
 * shared board and render them into its buffer), SHADE (merge and shade a
 * band of rows into the frame planes); one answer per FRAME or SHADE job.
 * The fault injection of the tests (BT_FAULT, pool.h) acts here. */
#define _GNU_SOURCE
#include "server/pool.h"

#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

#include "server/frame.h"
#include "server/log.h"
#include "server/state.h"

#define CHILD_FD 3 /* the worker's channel, after it drops every other descriptor */

/* ---- the worker process ---------------------------------------------- */

/* Closes every descriptor from lo up. */
static void close_from(int lo)
{
#ifdef SYS_close_range
    if (syscall(SYS_close_range, (unsigned)lo, ~0u, 0u) == 0)
        return;
#endif
    long max = sysconf(_SC_OPEN_MAX);
    if (max < 0 || max > 65536)
        max = 65536;
    for (int fd = lo; fd < max; fd++)
        close(fd);
}

static void write_done(int fd, const bt_job_done *d)
{
    for (;;) {
        ssize_t n = send(fd, d, sizeof *d, MSG_NOSIGNAL);
        if (n == (ssize_t)sizeof *d)
            return;
        if (n < 0 && errno == EINTR)
            continue;
        _exit(n < 0 && errno == EPIPE ? 0 : 1); /* the parent is gone or the channel broke */
    }
}

/* A tile of publication `epoch` for slot: the front of its own run, else
 * the back of the run with the most expected cost left.  -1 when every run
 * is empty or the board has moved on to another publication. */
static int take(bt_board *b, int slot, uint32_t epoch)
{
    epoch &= 0xffffu;
    if ((uint32_t)slot < b->nslots) {
        uint64_t r = atomic_load(&b->run[slot]);
        for (;;) {
            uint32_t lo = r_lo(r), hi = r_hi(r);
            if (r_epoch(r) != epoch)
                return -1;
            if (lo >= hi)
                break;
            if (atomic_compare_exchange_weak(&b->run[slot], &r, pack(epoch, lo + 1, hi)))
                return (int)lo;
        }
    }
    for (;;) {
        int victim = -1;
        double most = -1;
        uint64_t vr = 0;
        for (uint32_t s = 0; s < b->nslots; s++) {
            uint64_t r = atomic_load(&b->run[s]);
            uint32_t lo = r_lo(r), hi = r_hi(r);
            if (r_epoch(r) != epoch)
                return -1;
            if (lo >= hi)
                continue;
            double c = b->prefix[hi] - b->prefix[lo];
            if (c > most) {
                most = c;
                victim = (int)s;
                vr = r;
            }
        }
        if (victim < 0)
            return -1;
        uint32_t lo = r_lo(vr), hi = r_hi(vr);
        if (atomic_compare_exchange_strong(&b->run[victim], &vr, pack(epoch, lo, hi - 1)))
            return (int)(hi - 1);
        /* someone moved that run meanwhile: look again */
    }
}

/* ---- fault injection (tests only; inert unless BT_FAULT is set) -------- */

int bt_fault_parse(const char *spec, bt_fault *f, char err[BT_ERR_LEN])
{
    memset(f, 0, sizeof *f);
    if (!spec || !*spec)
        return 0;
    static const struct { const char *name; bt_fault_act act; } acts[] = {
        {"crash", BT_FAULT_SEGV}, {"segv", BT_FAULT_SEGV}, {"abort", BT_FAULT_ABORT},
        {"exit", BT_FAULT_EXIT},  {"hang", BT_FAULT_HANG},  {"stall", BT_FAULT_STALL},
    };
    const char *colon = strchr(spec, ':');
    size_t alen = colon ? (size_t)(colon - spec) : strlen(spec);
    for (size_t i = 0; i < sizeof acts / sizeof acts[0]; i++)
        if (strlen(acts[i].name) == alen && strncmp(spec, acts[i].name, alen) == 0)
            f->act = acts[i].act;
    int have_tile = 0, have_ms = 0;
    const char *q = colon ? colon + 1 : "";
    while (f->act != BT_FAULT_NONE && *q) {
        char key[8];
        unsigned long v;
        int used = 0;
        if (sscanf(q, "%7[a-z]=%lu%n", key, &v, &used) != 2 || v > UINT32_MAX ||
            (q[used] != ',' && q[used] != '\0'))
            break;
        if (strcmp(key, "tile") == 0)
            f->tile = (uint32_t)v, have_tile = 1;
        else if (strcmp(key, "frame") == 0 && v > 0)
            f->frame = (uint32_t)v;
        else if (strcmp(key, "width") == 0 && v > 0)
            f->width = (uint32_t)v;
        else if (strcmp(key, "ms") == 0 && f->act == BT_FAULT_STALL && v <= 3600000)
            f->ms = (uint32_t)v, have_ms = 1;
        else if (strcmp(key, "shade") == 0 && v == 1)
            f->shade = 1;
        else
            break;
        q += used + (q[used] == ',');
    }
    if (f->act == BT_FAULT_NONE || *q || have_tile == f->shade) {
        bt_fail(err,
                 "BT_FAULT=\"%.100s\": expected ACTION:tile=N or ACTION:shade=1, then "
                 "[,frame=F][,width=W][,ms=M], with ACTION crash, segv, abort, exit, hang or stall",
                 spec);
        memset(f, 0, sizeof *f);
        return -1;
    }
    if (f->act == BT_FAULT_STALL && !have_ms)
        f->ms = 1000;
    return 0;
}

/* Does what BT_FAULT says, at `what` of frame frame_id. */
static void fault_act(const bt_fault *f, const char *what, uint32_t frame_id)
{
    bt_warn("BT_FAULT: %s on %s of frame %u (pid %d)",
            f->act == BT_FAULT_HANG ? "hanging" : f->act == BT_FAULT_STALL ? "stalling" : "crashing",
            what, frame_id, (int)getpid());
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = SIG_DFL; /* no sanitizer handler: die as an unguarded crash would */
    switch (f->act) {
    case BT_FAULT_SEGV:
        sigaction(SIGSEGV, &sa, NULL);
        raise(SIGSEGV);
        break;
    case BT_FAULT_ABORT:
        sigaction(SIGABRT, &sa, NULL);
        raise(SIGABRT);
        break;
    case BT_FAULT_EXIT:
        _exit(1);
    case BT_FAULT_HANG:
        for (;;)
            pause(); /* SIGTERM and SIGKILL still end it */
    case BT_FAULT_STALL: {
        struct timespec ts = {f->ms / 1000, (long)(f->ms % 1000) * 1000000L};
        while (nanosleep(&ts, &ts) != 0 && errno == EINTR)
            ;
        return;
    }
    case BT_FAULT_NONE:
        break;
    }
    _exit(1);
}

/* Called by a worker before it renders frame tile `id`. */
static void fault_point(const bt_fault *f, uint32_t id, uint32_t frame_id, uint32_t width)
{
    if (f->act == BT_FAULT_NONE || f->shade || id != f->tile || (f->frame && f->frame != frame_id) ||
        (f->width && f->width != width))
        return;
    char what[32];
    snprintf(what, sizeof what, "tile %u", id);
    fault_act(f, what, frame_id);
}

/* Called by a worker before it shades its rows of a frame. */
static void fault_shade(const bt_fault *f, uint32_t frame_id, uint32_t width)
{
    if (f->act == BT_FAULT_NONE || !f->shade || (f->frame && f->frame != frame_id) ||
        (f->width && f->width != width))
        return;
    fault_act(f, "its rows", frame_id);
}

/* A SHADE job: rows of the merged frame into the shared planes. */
static void shade_rows(bt_pool *p, const bt_job *job, bt_job_done *done)
{
    done->t_start = bt_now_ms();
    bt_view view;
    if (bt_view_init(&view, &job->scene, &p->lim, done->err) != 0) {
        done->rc = -1;
        return;
    }
    size_t px = (size_t)view.width * view.height;
    bt_board *b = p->shm.board;
    if (px > p->shm.slot_px || job->plane > 1 || job->y0 > job->y1 || job->y1 > view.height ||
        b->nslots > (uint32_t)p->n) {
        done->rc = -1;
        snprintf(done->err, sizeof done->err, "bad SHADE job");
        return;
    }
    fault_shade(&p->fault, job->frame_id, view.width);
    bt_fr_src src[BT_POOL_MAX_WORKERS];
    for (uint32_t i = 0; i < b->nslots; i++) {
        src[i].zb = bt_pool_zbuf(p, (int)i, (int)job->buf, view.width, view.height);
        src[i].rects = b->rects[i];
        src[i].n = (int)(b->nrects[i] < BT_DIRTY_MAX ? b->nrects[i] : BT_DIRTY_MAX);
    }
    bt_rect shown = job->prev;
    double merge_ms = 0, shade_ms = 0;
    uint64_t covered = 0;
    const bt_fr_out out = bt_pool_fr_out(p, (int)job->plane, (int)job->linear);
    bt_fr_merge_shade(&view, src, (int)b->nslots, p->shm.scratch, &out, job->y0, job->y1, &shown,
                      &merge_ms, &shade_ms, &covered);
    double t0 = bt_now_ms();
    done->runs_len = bt_planes_code_rows(p->shm.rgb[job->plane], view.width, job->y0, job->y1,
                                         shown, p->shm.runs[job->plane]);
    shade_ms += bt_now_ms() - t0;
    done->shown = shown;
    done->merge_ms = merge_ms;
    done->st.shade_ms = merge_ms + shade_ms;
    done->st.covered = covered;
    done->t_done = bt_now_ms();
}

/* The most depth-buffer bytes a worker asks back into the caches before
 * sampling (bt_zbuf_prefetch).  Measured with srvbench on the 2-core VM,
 * 1 worker, the first frame of a burst: the 1080p box (3.8 MB) took the
 * render stage from 3.40-3.57 ms to 3.22-3.43 ms; 1440p (6.7 MB) gained
 * nothing; the 4K box (15 MB) lost 0.45-2.2 ms, its lines pushed out again
 * before the sampler reached them. */
#define PREFETCH_MAX (8u << 20)

/* What the child inherited from the parent: its signal handlers and mask
 * back to the defaults, every descriptor but its channel (moved to
 * CHILD_FD, blocking) closed.  Returns the channel. */
static int worker_setup(bt_pool *p, int slot, int chan)
{
    char tag[32];
    snprintf(tag, sizeof tag, "worker %d", slot);
    bt_log_set_tag(tag);

    /* die with the parent; if it is already gone, do not linger */
    if (prctl(PR_SET_PDEATHSIG, SIGKILL) != 0 || getppid() != p->parent)
        _exit(BT_WORKER_EXIT_FATAL);

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = SIG_DFL;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGCHLD, &sa, NULL);
    sigaction(SIGHUP, &sa, NULL);
    sa.sa_handler = SIG_IGN;
    sigaction(SIGINT, &sa, NULL); /* a terminal's ^C goes to the group; the parent stops us */
    sigaction(SIGPIPE, &sa, NULL);
    sigset_t none;
    sigemptyset(&none);
    sigprocmask(SIG_SETMASK, &none, NULL);

    if (chan != CHILD_FD) {
        if (dup2(chan, CHILD_FD) < 0)
            _exit(BT_WORKER_EXIT_FATAL);
        chan = CHILD_FD;
    }
    /* listening sockets, clients, the self-pipe, other workers' channels */
    close_from(CHILD_FD + 1);
    int fl = fcntl(chan, F_GETFL);
    if (fl >= 0)
        fcntl(chan, F_SETFL, fl & ~O_NONBLOCK);
    return chan;
}

/* Per buffer: the box its last CLEAR covered, and that frame's width (where
 * the next frame's samples are likely to land). */
typedef struct warm_box {
    bt_rect r[2];
    uint32_t w[2];
} warm_box;

/* A CLEAR job: the rectangles the buffer's last frame wrote back to EMPTY. */
static void job_clear(bt_pool *p, int slot, const bt_job *job, warm_box *warm)
{
    if ((size_t)job->width * job->height > p->shm.slot_px)
        return;
    bt_zbuf zb = bt_pool_zbuf(p, slot, (int)job->buf, job->width, job->height);
    warm->r[job->buf] = bt_rect_empty();
    for (uint32_t k = 0; k < job->nrects && k < BT_DIRTY_MAX; k++) {
        bt_zbuf_clear(&zb, job->rects[k]);
        warm->r[job->buf] = bt_rect_union(warm->r[job->buf], job->rects[k]);
    }
    warm->w[job->buf] = job->width;
}

/* A FRAME job: tiles from the board into the buffer until the board is
 * empty, cancelled or moved on; their counters and rectangles into done. */
static void job_frame(bt_pool *p, int slot, const bt_job *job, const warm_box *warm,
                      bt_job_done *done)
{
    bt_board *b = p->shm.board;
    bt_view view;
    if (bt_view_init(&view, &job->scene, &p->lim, done->err) != 0) {
        done->rc = -1;
        return;
    }
    size_t px = (size_t)view.width * view.height;
    if (px > p->shm.slot_px) {
        done->rc = -1;
        snprintf(done->err, sizeof done->err, "frame of %ux%u is over the slot", view.width,
                 view.height);
        return;
    }
    bt_zbuf zb = bt_pool_zbuf(p, slot, (int)job->buf, view.width, view.height);
    if (job->init_from < px)
        memset(zb.px + job->init_from, 0xff, (px - job->init_from) * sizeof(uint64_t));
    /* The last frame in this buffer is the best guess of where this one's
       samples land.  Since its CLEAR, other frames and processes may have
       pushed those lines out of the caches, so they are asked back first,
       unless there are too many to stay (PREFETCH_MAX). */
    bt_rect wr = bt_rect_clip(warm->r[job->buf], bt_zbuf_full(&zb));
    if (warm->w[job->buf] == view.width && !bt_rect_is_empty(wr) &&
        (uint64_t)(wr.x1 - wr.x0) * (uint64_t)(wr.y1 - wr.y0) * sizeof(uint64_t) <= PREFETCH_MAX)
        bt_zbuf_prefetch(&zb, wr);
    int k;
    while (!atomic_load(&b->cancel) && (k = take(b, slot, job->epoch)) >= 0) {
        atomic_store(&b->owner[k], (int16_t)slot);
        fault_point(&p->fault, b->id[k], job->frame_id, view.width);
        bt_stats st;
        bt_stats_init(&st);
        int rc = bt_render_tile(&view, &b->tiles[k], &zb, &st, done->err);
        if (rc != 0) /* it may have written anywhere in the frame */
            st.bbox = bt_zbuf_full(&zb);
        if (!bt_rect_is_empty(st.bbox)) {
            if (done->nrects < BT_DIRTY_MAX)
                done->rects[done->nrects++] = st.bbox;
            else
                done->rects[BT_DIRTY_MAX - 1] = bt_rect_union(done->rects[BT_DIRTY_MAX - 1], st.bbox);
        }
        bt_stats_add(&done->st, &st);
        if (rc != 0) {
            done->rc = -1;
            break;
        }
        done->tiles++;
    }
}

void bt_worker_main(bt_pool *p, int slot, int chan)
{
    chan = worker_setup(p, slot, chan);
    bt_job job;
    bt_job_done done;
    warm_box warm = {{bt_rect_empty(), bt_rect_empty()}, {0, 0}};
    for (;;) {
        ssize_t n = read(chan, &job, sizeof job);
        if (n == 0)
            _exit(0); /* the parent closed the channel: stop */
        if (n < 0 && errno == EINTR)
            continue;
        if (n != (ssize_t)sizeof job || job.buf > 1)
            _exit(1);
        if (job.kind == BT_JOB_CLEAR) {
            job_clear(p, slot, &job, &warm);
            continue;
        }
        memset(&done, 0, sizeof done);
        done.frame_id = job.frame_id;
        done.round = job.round;
        bt_stats_init(&done.st);
        if (job.kind == BT_JOB_SHADE)
            shade_rows(p, &job, &done);
        else
            job_frame(p, slot, &job, &warm, &done);
        write_done(chan, &done);
    }
}
