/* pool.c - fork, channels, reaping and respawn of the worker processes, and
 * the worker's own job loop (what a child runs after fork). */
#define _GNU_SOURCE
#include "server/pool.h"

#include <errno.h>
#include <fcntl.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "proto/proto.h"
#include "server/frame.h"
#include "server/state.h"
#include "server/log.h"

#define CHILD_FD 3 /* the worker's channel, after it drops every other descriptor */

static void fail(char *err, const char *what)
{
    if (err)
        snprintf(err, BT_ERR_LEN, "%s: %s", what, strerror(errno));
}

/* Entry 0 of buffer k of slot i. */
static uint64_t *buf_base(const bt_pool *p, int i, int k)
{
    return p->shm.addr + ((size_t)i * 2 + (size_t)k) * p->shm.slot_px;
}

bt_zbuf bt_pool_zbuf(const bt_pool *p, int i, int k, uint32_t width, uint32_t height)
{
    bt_zbuf zb = {buf_base(p, i, k), width, height};
    return zb;
}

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

/* A run word: epoch (16 bits) | lo (24) | hi (24). */
static inline uint64_t pack(uint32_t epoch, uint32_t lo, uint32_t hi)
{
    return ((uint64_t)(epoch & 0xffffu) << 48) | ((uint64_t)(lo & 0xffffffu) << 24) |
           (hi & 0xffffffu);
}
static inline uint32_t r_epoch(uint64_t r) { return (uint32_t)(r >> 48); }
static inline uint32_t r_lo(uint64_t r) { return (uint32_t)(r >> 24) & 0xffffffu; }
static inline uint32_t r_hi(uint64_t r) { return (uint32_t)r & 0xffffffu; }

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
        snprintf(err, BT_ERR_LEN,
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

static void worker_main(bt_pool *p, int slot, int chan)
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

    bt_board *b = p->shm.board;
    bt_job job;
    bt_job_done done;
    /* per buffer: the box its last CLEAR covered, and that frame's width */
    bt_rect warm[2] = {bt_rect_empty(), bt_rect_empty()};
    uint32_t warm_w[2] = {0, 0};
    for (;;) {
        ssize_t n = read(chan, &job, sizeof job);
        if (n == 0)
            _exit(0); /* the parent closed the channel: stop */
        if (n < 0) {
            if (errno == EINTR)
                continue;
            _exit(1);
        }
        if (n != (ssize_t)sizeof job)
            _exit(1);
        if (job.buf > 1)
            _exit(1);
        if (job.kind == BT_JOB_CLEAR) {
            if ((size_t)job.width * job.height <= p->shm.slot_px) {
                bt_zbuf zb = bt_pool_zbuf(p, slot, (int)job.buf, job.width, job.height);
                warm[job.buf] = bt_rect_empty();
                for (uint32_t k = 0; k < job.nrects && k < BT_DIRTY_MAX; k++) {
                    bt_zbuf_clear(&zb, job.rects[k]);
                    warm[job.buf] = bt_rect_union(warm[job.buf], job.rects[k]);
                }
                warm_w[job.buf] = job.width;
            }
            continue;
        }
        memset(&done, 0, sizeof done);
        done.frame_id = job.frame_id;
        done.round = job.round;
        bt_stats_init(&done.st);
        if (job.kind == BT_JOB_SHADE) {
            shade_rows(p, &job, &done);
            write_done(chan, &done);
            continue;
        }
        bt_view view;
        if (bt_view_init(&view, &job.scene, &p->lim, done.err) != 0) {
            done.rc = -1;
            write_done(chan, &done);
            continue;
        }
        size_t px = (size_t)view.width * view.height;
        if (px > p->shm.slot_px) {
            done.rc = -1;
            snprintf(done.err, sizeof done.err, "frame of %ux%u is over the slot", view.width,
                     view.height);
            write_done(chan, &done);
            continue;
        }
        if (job.init_from < px)
            memset(buf_base(p, slot, (int)job.buf) + job.init_from, 0xff,
                   (px - job.init_from) * sizeof(uint64_t));
        bt_zbuf zb = bt_pool_zbuf(p, slot, (int)job.buf, view.width, view.height);
        /* The last frame in this buffer is the best guess of where this
           one's samples land.  Since its CLEAR, other frames and processes
           may have pushed those lines out of the caches, so they are asked
           back first, unless there are too many to stay (PREFETCH_MAX). */
        bt_rect wr = bt_rect_clip(warm[job.buf], bt_zbuf_full(&zb));
        if (warm_w[job.buf] == view.width && !bt_rect_is_empty(wr) &&
            (uint64_t)(wr.x1 - wr.x0) * (uint64_t)(wr.y1 - wr.y0) * sizeof(uint64_t) <=
                PREFETCH_MAX)
            bt_zbuf_prefetch(&zb, wr);
        int k;
        while (!atomic_load(&b->cancel) && (k = take(b, slot, job.epoch)) >= 0) {
            atomic_store(&b->owner[k], (int16_t)slot);
            fault_point(&p->fault, b->id[k], job.frame_id, view.width);
            bt_stats st;
            bt_stats_init(&st);
            int rc = bt_render_tile(&view, &b->tiles[k], &zb, &st, done.err);
            if (rc != 0) { /* it may have written anywhere in the frame */
                st.bbox = bt_zbuf_full(&zb);
            }
            if (!bt_rect_is_empty(st.bbox)) {
                if (done.nrects < BT_DIRTY_MAX)
                    done.rects[done.nrects++] = st.bbox;
                else
                    done.rects[BT_DIRTY_MAX - 1] =
                        bt_rect_union(done.rects[BT_DIRTY_MAX - 1], st.bbox);
            }
            bt_stats_add(&done.st, &st);
            if (rc != 0) {
                done.rc = -1;
                break;
            }
            done.tiles++;
        }
        write_done(chan, &done);
    }
}

/* ---- the parent's side ----------------------------------------------- */

static int spawn(bt_pool *p, int i, char err[BT_ERR_LEN])
{
    bt_worker *w = &p->w[i];
    int sv[2];
    if (socketpair(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0, sv) != 0) {
        fail(err, "socketpair");
        return -1;
    }
    /* no handler of the parent's may run in the child before it resets them */
    sigset_t all, old;
    sigfillset(&all);
    sigprocmask(SIG_BLOCK, &all, &old);
    pid_t pid = fork();
    if (pid != 0)
        sigprocmask(SIG_SETMASK, &old, NULL);
    if (pid < 0) {
        fail(err, "fork");
        close(sv[0]);
        close(sv[1]);
        return -1;
    }
    if (pid == 0) {
        close(sv[0]);
        worker_main(p, i, sv[1]);
        _exit(1);
    }
    close(sv[1]);
    int fl = fcntl(sv[0], F_GETFL);
    if (fl < 0 || fcntl(sv[0], F_SETFL, fl | O_NONBLOCK) < 0)
        bt_warn("fcntl O_NONBLOCK on worker %d channel: %s", i, strerror(errno));
    w->pid = pid;
    w->fd = sv[0];
    w->owed = 0;
    w->started_ms = bt_now_ms();
    w->respawn_at = 0;
    p->spawned++;
    /* pinned by the parent, so it holds before the port file says "ready" */
    if (p->cpu[i] >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(p->cpu[i], &set);
        if (sched_setaffinity(pid, sizeof set, &set) != 0)
            bt_warn("pinning worker %d to CPU %d: %s (it runs unpinned)", i, p->cpu[i],
                    strerror(errno));
        else
            bt_debug("worker %d started, pid %d, on CPU %d", i, (int)pid, p->cpu[i]);
    } else {
        bt_debug("worker %d started, pid %d", i, (int)pid);
    }
    return 0;
}

/* The CPU plan.  cpu[i] for n workers: with fewer workers than allowed
 * CPUs, worker i gets the (i+1)-th CPU to itself and *parent the rest
 * (the first among them), so that the parent, which shades a band next to
 * the workers in that case, never waits for a worker's core or holds one
 * up: left to the scheduler, a lone worker woken by the parent was queued
 * behind it on the parent's core and the two bands were shaded one after
 * the other.  With as many workers as CPUs or more, the CPUs in turn and
 * the parent unpinned (*parent empty).  All -1 and *parent empty when not
 * pinning or with one CPU. */
static void choose_cpus(int *cpu, cpu_set_t *parent, int n, int pin)
{
    cpu_set_t set;
    int have[CPU_SETSIZE], m = 0;
    for (int i = 0; i < n; i++)
        cpu[i] = -1;
    CPU_ZERO(parent);
    if (!pin || sched_getaffinity(0, sizeof set, &set) != 0)
        return;
    for (int c = 0; c < CPU_SETSIZE; c++)
        if (CPU_ISSET(c, &set))
            have[m++] = c;
    if (m < 2) /* one CPU: nothing to spread over */
        return;
    if (n < m) {
        *parent = set;
        for (int i = 0; i < n; i++) {
            cpu[i] = have[i + 1];
            CPU_CLR(cpu[i], parent);
        }
        return;
    }
    for (int i = 0; i < n; i++)
        cpu[i] = have[i % m];
}

int bt_pool_init(bt_pool *p, int n, const bt_limits *lim, int pin, char err[BT_ERR_LEN])
{
    memset(p, 0, sizeof *p);
    if (n < 1 || n > BT_POOL_MAX_WORKERS) {
        if (err)
            snprintf(err, BT_ERR_LEN, "workers: %d is not in 1..%d", n, BT_POOL_MAX_WORKERS);
        return -1;
    }
    char ferr[BT_ERR_LEN];
    if (bt_fault_parse(getenv("BT_FAULT"), &p->fault, ferr) != 0) {
        if (err)
            snprintf(err, BT_ERR_LEN, "%s", ferr);
        return -1;
    }
    if (p->fault.act != BT_FAULT_NONE)
        bt_warn("fault injection is on (BT_FAULT=%s): for tests only", getenv("BT_FAULT"));
    p->n = n;
    p->lim = *lim;
    choose_cpus(p->cpu, &p->parent_cpus, n, pin);
    p->parent = getpid();
    p->shm.slot_px = (size_t)lim->max_pixels;
    p->shm.slots = n;
    p->shm.bytes = p->shm.slot_px * sizeof(uint64_t) * 2 * (size_t)n;
    void *a = mmap(NULL, p->shm.bytes, PROT_READ | PROT_WRITE,
                   MAP_SHARED | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
    if (a == MAP_FAILED) {
        fail(err, "mmap of the depth buffers");
        p->shm.addr = NULL;
        return -1;
    }
    p->shm.addr = a;
    void *bd = mmap(NULL, sizeof(bt_board), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS,
                    -1, 0);
    if (bd == MAP_FAILED) {
        fail(err, "mmap of the tile board");
        munmap(p->shm.addr, p->shm.bytes);
        p->shm.addr = NULL;
        return -1;
    }
    p->shm.board = bd;
    /* the scratch, the shading's floats, then depth, rgb, runs and the
       linear plane (x2): 8 + 16 + 2 * (4 + 3 + 3 + 16) bytes a pixel.  Pages
       are only backed once written: the linear ones by frames that ask. */
    size_t px = p->shm.slot_px;
    p->shm.out_bytes = px * (sizeof(uint64_t) + 4 * sizeof(float) +
                             2 * (sizeof(float) + 3 + 3 + BT_LINEAR_PX));
    void *o = mmap(NULL, p->shm.out_bytes, PROT_READ | PROT_WRITE,
                   MAP_SHARED | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
    if (o == MAP_FAILED) {
        fail(err, "mmap of the frame planes");
        munmap(p->shm.addr, p->shm.bytes);
        munmap(p->shm.board, sizeof(bt_board));
        p->shm.addr = NULL;
        p->shm.board = NULL;
        return -1;
    }
    p->shm.out = o;
    p->shm.scratch = o; /* 8-byte entries first, then the floats, then the bytes */
    p->shm.lin = (float *)(p->shm.scratch + px);
    p->shm.alpha = p->shm.lin + 3 * px;
    p->shm.depth[0] = p->shm.alpha + px;
    p->shm.depth[1] = p->shm.depth[0] + px;
    p->shm.rgb[0] = (uint8_t *)(p->shm.depth[1] + px);
    p->shm.rgb[1] = p->shm.rgb[0] + 3 * px;
    p->shm.runs[0] = p->shm.rgb[1] + 3 * px;
    p->shm.runs[1] = p->shm.runs[0] + 3 * px;
    p->shm.linear[0] = p->shm.runs[1] + 3 * px;
    p->shm.linear[1] = p->shm.linear[0] + BT_LINEAR_PX * px;
    for (int i = 0; i < n; i++)
        p->w[i].fd = -1;
    for (int i = 0; i < n; i++)
        if (spawn(p, i, err) != 0) {
            bt_pool_stop(p, 0);
            return -1;
        }
    if (CPU_COUNT(&p->parent_cpus) > 0) {
        if (sched_setaffinity(0, sizeof p->parent_cpus, &p->parent_cpus) != 0)
            bt_warn("pinning the server off its workers' CPUs: %s (it runs unpinned)",
                    strerror(errno));
        else
            bt_debug("server on the %d CPU(s) no worker has", CPU_COUNT(&p->parent_cpus));
    }
    return 0;
}

int bt_pool_alive(const bt_pool *p)
{
    int k = 0;
    for (int i = 0; i < p->n; i++)
        k += p->w[i].pid > 0 && p->w[i].fd >= 0;
    return k;
}

int bt_pool_viable(const bt_pool *p)
{
    for (int i = 0; i < p->n; i++)
        if ((p->w[i].pid > 0 && p->w[i].fd >= 0) || (!p->w[i].no_respawn && p->w[i].respawn_at > 0))
            return 1;
    return 0;
}

int bt_pool_wake_order(const bt_pool *p, int *order)
{
    int here = sched_getcpu(), k = 0;
    for (int last = 0; last < 2; last++)
        for (int i = 0; i < p->n; i++)
            if ((here >= 0 && p->cpu[i] == here) == last)
                order[k++] = i;
    return k;
}

int bt_pool_up(const bt_pool *p, int i) { return p->w[i].pid > 0 && p->w[i].fd >= 0; }

/* One job down the channel; closes it if that fails (the reap follows). */
static int send_job(bt_pool *p, int i, const bt_job *job)
{
    bt_worker *w = &p->w[i];
    if (w->fd < 0)
        return -1;
    for (;;) {
        ssize_t n = send(w->fd, job, sizeof *job, MSG_NOSIGNAL | MSG_DONTWAIT);
        if (n == (ssize_t)sizeof *job)
            return 0;
        if (n < 0 && errno == EINTR)
            continue;
        bt_warn("send to worker %d: %s", i, n < 0 ? strerror(errno) : "short write");
        close(w->fd);
        w->fd = -1;
        return -1;
    }
}

void bt_pool_publish(bt_pool *p, uint32_t frame_id, uint32_t round, const bt_tile *tiles,
                     const double *cost, const uint32_t *ids, uint32_t n, const int *up)
{
    bt_board *b = p->shm.board;
    if (n > BT_BOARD_MAX_TILES)
        n = BT_BOARD_MAX_TILES;
    b->frame_id = frame_id;
    b->round = round;
    b->epoch++;
    b->ntiles = n;
    b->nslots = (uint32_t)p->n;
    atomic_store(&b->cancel, 0);
    b->prefix[0] = 0;
    for (uint32_t k = 0; k < n; k++) {
        b->tiles[k] = tiles[k];
        b->id[k] = ids ? ids[k] : k;
        b->prefix[k + 1] = b->prefix[k] + (cost[k] > 0 ? cost[k] : 0);
        atomic_store(&b->owner[k], (int16_t)-1);
    }
    /* runs of equal expected cost over the live slots, in tile order: slot
     * number j of m gets the tiles whose cost midpoint falls in the j-th
     * m-th of the total */
    int m = 0;
    for (int i = 0; i < p->n; i++)
        m += up[i] != 0;
    double total = b->prefix[n];
    if (!(total > 0)) { /* no usable costs: equal counts */
        for (uint32_t q = 0; q <= n; q++)
            b->prefix[q] = q;
        total = n;
    }
    uint32_t k = 0;
    int j = 0;
    for (int i = 0; i < p->n; i++) {
        if (!up[i]) {
            atomic_store(&b->run[i], pack(b->epoch, 0, 0));
            continue;
        }
        uint32_t lo = k;
        j++;
        if (j == m) {
            k = n;
        } else {
            while (k < n && (b->prefix[k] + b->prefix[k + 1]) * 0.5 < total * j / m)
                k++;
        }
        atomic_store(&b->run[i], pack(b->epoch, lo, k));
    }
    atomic_thread_fence(memory_order_seq_cst);
}

void bt_pool_cancel(bt_pool *p) { atomic_store(&p->shm.board->cancel, 1); }

int bt_pool_owner(const bt_pool *p, uint32_t k)
{
    if (k >= p->shm.board->ntiles)
        return -1;
    return atomic_load(&p->shm.board->owner[k]);
}

void bt_pool_begin_frame(bt_pool *p) { p->cur ^= 1; }

/* Buffer k of slot i could not be sent its CLEAR: it is forgotten instead
 * (nothing tracked, nothing known EMPTY), and the next FRAME job into it
 * fills it whole before rendering (init_from 0).  Nothing reads a buffer
 * outside its tracked rectangles meanwhile. */
static void forget_buf(bt_pool *p, int i, int k)
{
    bt_slotbuf *b = &p->w[i].buf[k];
    b->hwm = 0;
    b->ndirty = 0;
}

/* Queues CLEAR for buffer k's rectangles (if it has any) and forgets them. */
static void clear_buf(bt_pool *p, int i, int k)
{
    bt_slotbuf *b = &p->w[i].buf[k];
    if (b->ndirty == 0)
        return;
    bt_job job;
    memset(&job, 0, sizeof job);
    job.kind = BT_JOB_CLEAR;
    job.buf = (uint32_t)k;
    job.width = b->dirty_w;
    job.height = b->dirty_h;
    job.nrects = (uint32_t)b->ndirty;
    memcpy(job.rects, b->dirty, (size_t)b->ndirty * sizeof job.rects[0]);
    if (send_job(p, i, &job) != 0)
        forget_buf(p, i, k);
    b->ndirty = 0;
}

int bt_pool_send_frame(bt_pool *p, int i, const bt_scene *s, uint32_t frame_id, uint32_t round)
{
    bt_worker *w = &p->w[i];
    bt_slotbuf *b = &w->buf[p->cur];
    /* Samples of an older frame still in this buffer (its CLEAR could not be
     * queued behind a frame): cleared first, on this frame's time. */
    if (b->ndirty > 0 && b->frame_id != frame_id)
        clear_buf(p, i, p->cur);
    b->frame_id = frame_id;
    bt_job job;
    memset(&job, 0, sizeof job);
    job.kind = BT_JOB_FRAME;
    job.frame_id = frame_id;
    job.round = round;
    job.epoch = p->shm.board->epoch;
    job.buf = (uint32_t)p->cur;
    job.scene = *s;
    job.init_from = b->hwm;
    if (send_job(p, i, &job) != 0)
        return -1;
    size_t px = (size_t)s->cam.width * s->cam.height;
    if (px > b->hwm)
        b->hwm = px;
    if (w->owed++ == 0)
        w->owed_since = bt_now_ms();
    w->frame_id = frame_id;
    w->round = round;
    return 0;
}

void bt_pool_clear_other(bt_pool *p, int i) { clear_buf(p, i, p->cur ^ 1); }

void bt_pool_publish_rects(bt_pool *p)
{
    bt_board *b = p->shm.board;
    b->nslots = (uint32_t)p->n;
    for (int i = 0; i < p->n; i++) {
        const bt_slotbuf *sb = &p->w[i].buf[p->cur];
        b->nrects[i] = (uint32_t)sb->ndirty;
        memcpy(b->rects[i], sb->dirty, (size_t)sb->ndirty * sizeof sb->dirty[0]);
    }
    atomic_thread_fence(memory_order_seq_cst);
}

bt_fr_out bt_pool_fr_out(const bt_pool *p, int plane, int linear)
{
    bt_fr_out o = {p->shm.rgb[plane], p->shm.depth[plane], NULL, NULL, NULL};
    if (linear) {
        o.lin = p->shm.lin;
        o.alpha = p->shm.alpha;
        o.linear = p->shm.linear[plane];
    }
    return o;
}

int bt_pool_send_shade(bt_pool *p, int i, const bt_scene *s, uint32_t frame_id, uint32_t round,
                       int plane, uint32_t y0, uint32_t y1, bt_rect prev, int linear)
{
    bt_worker *w = &p->w[i];
    bt_job job;
    memset(&job, 0, sizeof job);
    job.kind = BT_JOB_SHADE;
    job.frame_id = frame_id;
    job.round = round;
    job.buf = (uint32_t)p->cur;
    job.plane = (uint32_t)plane;
    job.y0 = y0;
    job.y1 = y1;
    job.prev = prev;
    job.linear = linear != 0;
    job.scene = *s;
    if (send_job(p, i, &job) != 0)
        return -1;
    if (w->owed++ == 0)
        w->owed_since = bt_now_ms();
    w->frame_id = frame_id;
    w->round = round;
    return 0;
}

int bt_pool_owes(const bt_pool *p, int i, uint32_t frame_id, uint32_t round)
{
    const bt_worker *w = &p->w[i];
    return w->owed > 0 && w->frame_id == frame_id && w->round == round;
}

void bt_pool_dirty(bt_pool *p, int i, bt_rect r, uint32_t width, uint32_t height)
{
    bt_slotbuf *b = &p->w[i].buf[p->cur];
    if (bt_rect_is_empty(r))
        return;
    if (b->ndirty > 0 && (b->dirty_w != width || b->dirty_h != height)) {
        bt_warn("worker %d: dirty rects of a %ux%u frame left over; clearing", i, b->dirty_w,
                b->dirty_h);
        clear_buf(p, i, p->cur);
    }
    b->dirty_w = width;
    b->dirty_h = height;
    for (int k = 0; k < b->ndirty; k++) /* already inside one: nothing new */
        if (b->dirty[k].x0 <= r.x0 && b->dirty[k].y0 <= r.y0 && r.x1 <= b->dirty[k].x1 &&
            r.y1 <= b->dirty[k].y1)
            return;
    if (b->ndirty < BT_DIRTY_MAX)
        b->dirty[b->ndirty++] = r;
    else
        b->dirty[BT_DIRTY_MAX - 1] = bt_rect_union(b->dirty[BT_DIRTY_MAX - 1], r);
}

int bt_pool_recv(bt_pool *p, int i, bt_job_done *d)
{
    bt_worker *w = &p->w[i];
    if (w->fd < 0)
        return -1;
    for (;;) {
        ssize_t n = recv(w->fd, d, sizeof *d, MSG_DONTWAIT);
        if (n == (ssize_t)sizeof *d) {
            if (w->owed > 0 && --w->owed > 0)
                w->owed_since = bt_now_ms(); /* roughly: the next one is owed from now */
            w->tiles_done += d->tiles;
            return 1;
        }
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK))
            return 0;
        if (n > 0)
            bt_warn("worker %d sent a %zd-byte message; dropping its channel", i, n);
        else if (n < 0)
            bt_warn("recv from worker %d: %s", i, strerror(errno));
        close(w->fd);
        w->fd = -1;
        return -1;
    }
}

int bt_pool_reap(bt_pool *p, bt_pool_death_fn dead, void *ctx)
{
    int reaped = 0;
    for (;;) {
        int st;
        pid_t pid = waitpid(-1, &st, WNOHANG);
        if (pid == 0)
            break;
        if (pid < 0) {
            if (errno == EINTR)
                continue;
            if (errno != ECHILD)
                bt_warn("waitpid: %s", strerror(errno));
            break;
        }
        int i;
        for (i = 0; i < p->n && p->w[i].pid != pid; i++)
            ;
        if (i == p->n) {
            bt_debug("reaped unknown child %d", (int)pid);
            continue;
        }
        reaped++;
        bt_worker *w = &p->w[i];
        double now = bt_now_ms(), lived = now - w->started_ms;
        if (WIFEXITED(st) && WEXITSTATUS(st) == BT_WORKER_EXIT_FATAL) {
            bt_error("worker %d (pid %d) exited with code %d: not respawning", i, (int)pid,
                     WEXITSTATUS(st));
            w->no_respawn = 1;
        } else if (WIFEXITED(st)) {
            bt_warn("worker %d (pid %d) exited with code %d after %.0f ms", i, (int)pid,
                    WEXITSTATUS(st), lived);
        } else if (WIFSIGNALED(st)) {
            bt_warn("worker %d (pid %d) killed by signal %d (%s) after %.0f ms", i, (int)pid,
                    WTERMSIG(st), strsignal(WTERMSIG(st)), lived);
        }
        p->died++;
        if (w->fd >= 0) {
            close(w->fd);
            w->fd = -1;
        }
        w->pid = 0;
        if (dead)
            dead(ctx, i);
        w->owed = 0;
        /* Whatever it was writing, and whatever CLEAR it did not get to, is
         * forgotten: its replacement fills each buffer with EMPTY up to the
         * size of its first frame there (init_from 0).  The parent clearing
         * them here took 0.3 s per buffer at 7680x4320, on the loop. */
        forget_buf(p, i, 0);
        forget_buf(p, i, 1);
        if (!w->no_respawn)
            w->respawn_at = lived < BT_POOL_RESPAWN_MIN_MS && !w->killed
                                ? now + BT_POOL_RESPAWN_MIN_MS
                                : now;
        w->killed = 0;
    }
    return reaped;
}

void bt_pool_kill(bt_pool *p, int i)
{
    bt_worker *w = &p->w[i];
    if (w->pid <= 0)
        return;
    w->killed = 1;
    kill(w->pid, SIGKILL);
}

int bt_pool_respawn(bt_pool *p, double now)
{
    double next = -1;
    for (int i = 0; i < p->n; i++) {
        bt_worker *w = &p->w[i];
        if (w->pid > 0 || w->no_respawn || w->respawn_at <= 0)
            continue;
        if (w->respawn_at <= now) {
            char err[BT_ERR_LEN];
            if (spawn(p, i, err) == 0) {
                bt_info("worker %d respawned, pid %d", i, (int)w->pid);
                continue;
            }
            bt_error("respawn of worker %d: %s", i, err);
            w->respawn_at = now + BT_POOL_RESPAWN_MIN_MS;
        }
        double d = w->respawn_at - now;
        if (next < 0 || d < next)
            next = d;
    }
    return next < 0 ? -1 : (int)next + 1;
}

static void sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    while (nanosleep(&ts, &ts) != 0 && errno == EINTR)
        ;
}

void bt_pool_stop(bt_pool *p, int grace_ms)
{
    int left = 0;
    for (int i = 0; i < p->n; i++) {
        bt_worker *w = &p->w[i];
        w->respawn_at = 0;
        w->no_respawn = 1;
        if (w->fd >= 0) {
            close(w->fd);
            w->fd = -1;
        }
        if (w->pid > 0) {
            if (kill(w->pid, SIGTERM) != 0 && errno != ESRCH)
                bt_warn("kill(%d, SIGTERM): %s", (int)w->pid, strerror(errno));
            left++;
        }
    }
    double deadline = bt_now_ms() + grace_ms;
    while (left > 0) {
        int st;
        pid_t pid = waitpid(-1, &st, WNOHANG);
        if (pid < 0 && errno == EINTR)
            continue;
        if (pid < 0)
            break; /* ECHILD: nobody left */
        if (pid > 0) {
            for (int i = 0; i < p->n; i++)
                if (p->w[i].pid == pid) {
                    p->w[i].pid = 0;
                    left--;
                }
            continue;
        }
        if (bt_now_ms() >= deadline)
            break;
        sleep_ms(5);
    }
    for (int i = 0; i < p->n; i++) {
        bt_worker *w = &p->w[i];
        if (w->pid <= 0)
            continue;
        bt_warn("worker %d (pid %d) did not stop within %d ms: SIGKILL", i, (int)w->pid,
                grace_ms);
        kill(w->pid, SIGKILL);
        while (waitpid(w->pid, NULL, 0) < 0 && errno == EINTR)
            ;
        w->pid = 0;
    }
    if (p->shm.addr) {
        munmap(p->shm.addr, p->shm.bytes);
        p->shm.addr = NULL;
    }
    if (p->shm.board) {
        munmap(p->shm.board, sizeof(bt_board));
        p->shm.board = NULL;
    }
    if (p->shm.out) {
        munmap(p->shm.out, p->shm.out_bytes);
        p->shm.out = NULL;
    }
}
