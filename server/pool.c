/* pool.c - the parent's side of the worker processes: the shared mappings,
 * fork, channels, jobs, reaping and respawn.  What a child runs after fork
 * is worker.c (as nginx keeps the worker's cycle in ngx_process_cycle.c). */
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
#include "server/shm.h"

/* Entry 0 of buffer k of slot i. */
bt_zbuf bt_pool_zbuf(const bt_pool *p, int i, int k, uint32_t width, uint32_t height)
{
    bt_zbuf zb = {p->shm.addr + ((size_t)i * 2 + (size_t)k) * p->shm.slot_px, width, height};
    return zb;
}

/* ---- the parent's side ----------------------------------------------- */

static int spawn(bt_pool *p, int i, char err[BT_ERR_LEN])
{
    bt_worker *w = &p->w[i];
    int sv[2];
    if (socketpair(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0, sv) != 0) {
        bt_fail(err, "socketpair: %s", strerror(errno));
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
        bt_fail(err, "fork: %s", strerror(errno));
        close(sv[0]);
        close(sv[1]);
        return -1;
    }
    if (pid == 0) {
        close(sv[0]);
        bt_worker_main(p, i, sv[1]);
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

/* Every shared mapping of the pool, unmapped (those made). */
static void shm_free(bt_pool *p)
{
    bt_shm_unmap(p->shm.addr, p->shm.bytes);
    bt_shm_unmap(p->shm.board, sizeof(bt_board));
    bt_shm_unmap(p->shm.out, p->shm.out_bytes);
    p->shm.addr = NULL;
    p->shm.board = NULL;
    p->shm.out = NULL;
}

int bt_pool_init(bt_pool *p, int n, const bt_limits *lim, int pin, char err[BT_ERR_LEN])
{
    memset(p, 0, sizeof *p);
    if (n < 1 || n > BT_POOL_MAX_WORKERS) {
        if (err)
            bt_fail(err, "workers: %d is not in 1..%d", n, BT_POOL_MAX_WORKERS);
        return -1;
    }
    char ferr[BT_ERR_LEN];
    if (bt_fault_parse(getenv("BT_FAULT"), &p->fault, ferr) != 0) {
        if (err)
            bt_fail(err, "%s", ferr);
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
    /* the scratch, the shading's floats, then depth, rgb, runs and the
       linear plane (x2): 8 + 16 + 2 * (4 + 3 + 3 + 16) bytes a pixel.  Pages
       are only backed once written: the linear ones by frames that ask. */
    size_t px = p->shm.slot_px;
    p->shm.out_bytes = px * (sizeof(uint64_t) + 4 * sizeof(float) +
                             2 * (sizeof(float) + 3 + 3 + BT_LINEAR_PX));
    p->shm.addr = bt_shm_map(p->shm.bytes, 1, "the depth buffers", err);
    p->shm.board = p->shm.addr ? bt_shm_map(sizeof(bt_board), 0, "the tile board", err) : NULL;
    void *o = p->shm.board ? bt_shm_map(p->shm.out_bytes, 1, "the frame planes", err) : NULL;
    if (!o) {
        shm_free(p);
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
    shm_free(p);
}
