/* loop.c - the poll loop: listener, self-pipe for signals, worker channels,
 * client sockets; the frame queue and the frame in the pool; shutdown. */
#define _GNU_SOURCE
#include "server/server.h"
#include "server/listen.h"
#include "server/priv.h"
#include "worker/budget.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <unistd.h>

static double min_deadline(double a, double b) { return a < 0 ? b : (b < 0 ? a : (a < b ? a : b)); }

/* ---- signals: a flag and a byte into the self-pipe, nothing else ------- */

static int g_sig_w = -1;
static volatile sig_atomic_t g_term, g_chld;

static void on_signal(int sig)
{
    int saved = errno;
    if (sig == SIGCHLD)
        g_chld = 1;
    else
        g_term = 1;
    char b = (char)sig;
    ssize_t n = write(g_sig_w, &b, 1);
    (void)n;
    errno = saved;
}

static int setup_signals(bt_server *s, char err[BT_ERR_LEN])
{
    int p[2];
    if (pipe2(p, O_NONBLOCK | O_CLOEXEC) != 0) {
        snprintf(err, BT_ERR_LEN, "pipe2: %s", strerror(errno));
        return -1;
    }
    s->sig_r = p[0];
    s->sig_w = p[1];
    g_sig_w = p[1];
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sa.sa_flags = SA_RESTART | SA_NOCLDSTOP;
    sigemptyset(&sa.sa_mask);
    int sigs[] = {SIGINT, SIGTERM, SIGCHLD};
    for (size_t i = 0; i < sizeof sigs / sizeof sigs[0]; i++)
        if (sigaction(sigs[i], &sa, NULL) != 0) {
            snprintf(err, BT_ERR_LEN, "sigaction: %s", strerror(errno));
            return -1;
        }
    sa.sa_handler = SIG_IGN;
    sa.sa_flags = 0;
    sigaction(SIGPIPE, &sa, NULL);
    return 0;
}

/* ---- listener and port file ------------------------------------------ */

static int open_listener(bt_server *s, char err[BT_ERR_LEN])
{
    /* the kernel's cap (somaxconn): a burst of connects that overflows the
     * queue has its SYNs dropped, and each costs its client 1 s */
    s->lfd = bt_listen(s->o.bind, s->o.port, SOMAXCONN, "", &s->port, s->listen_addr,
                       sizeof s->listen_addr, err);
    return s->lfd < 0 ? -1 : 0;
}

/* Written once listening: temp file + rename, so a reader never sees half. */
static int write_port_file(const bt_server *s, char err[BT_ERR_LEN])
{
    char tmp[4096];
    if (snprintf(tmp, sizeof tmp, "%s.tmp.%d", s->o.port_file, (int)getpid()) >= (int)sizeof tmp) {
        snprintf(err, BT_ERR_LEN, "port file name too long");
        return -1;
    }
    FILE *f = fopen(tmp, "w");
    if (!f) {
        snprintf(err, BT_ERR_LEN, "open %.200s: %s", tmp, strerror(errno));
        return -1;
    }
    fprintf(f, "proto=%d\n", s->port);
    if (s->mb)
        fprintf(f, "modbus=%d\n", bt_mb_port(s->mb));
    if (s->http)
        fprintf(f, "http=%d\n", bt_http_port(s->http));
    if (fclose(f) != 0 || rename(tmp, s->o.port_file) != 0) {
        snprintf(err, BT_ERR_LEN, "write %.200s: %s", s->o.port_file, strerror(errno));
        unlink(tmp);
        return -1;
    }
    return 0;
}

/* ---- the frame queue ------------------------------------------------- */

void bt_server_enqueue(bt_server *s, bt_client *c)
{
    if (c->queued)
        return;
    c->queued = 1;
    c->qnext = NULL;
    if (s->qtail)
        s->qtail->qnext = c;
    else
        s->qhead = c;
    s->qtail = c;
}

void bt_server_dequeue(bt_server *s, bt_client *c)
{
    bt_client **pp = &s->qhead, *prev = NULL;
    while (*pp && *pp != c) {
        prev = *pp;
        pp = &(*pp)->qnext;
    }
    if (*pp) {
        *pp = c->qnext;
        if (s->qtail == c)
            s->qtail = prev;
    }
    c->queued = 0;
    c->qnext = NULL;
}

static bt_client *queue_pop(bt_server *s)
{
    bt_client *c = s->qhead;
    if (c)
        bt_server_dequeue(s, c);
    return c;
}

/* ---- serving a client ------------------------------------------------ */

/* Serve, write, and serve again while that makes progress: a write may make
 * room for the next pipelined request, and no poll event would say so.
 * Returns 1 if the client's turn ended with work left. */
static int serve_client(bt_server *s, bt_client *c)
{
    for (int round = 0; round < 32; round++) {
        if (c->state == BT_CS_DEAD)
            return 0;
        size_t in0 = c->in_len;
        bt_cstate st0 = c->state;
        int full0 = bt_client_pending(c) >= BT_SRV_OUT_LOW;
        bt_client_process(s, c);
        if (bt_client_pending(c))
            bt_client_on_write(s, c);
        int room = full0 && bt_client_pending(c) < BT_SRV_OUT_LOW;
        if (c->in_len == in0 && c->state == st0 && !room)
            return 0;
    }
    return 1;
}

/* ---- the frame in the pool ------------------------------------------- */

/* 1 while some worker owes an answer to the current round at all (for a
 * failed or cancelled frame, whose tiles are not all taken). */
static int round_owed(const bt_server *s)
{
    for (int i = 0; i < s->pool.n; i++)
        if (bt_pool_owes(&s->pool, i, s->fr.id, s->fr.round))
            return 1;
    return 0;
}

/* 1 while the frame's current round may still change a slot: a tile was
 * taken by a worker that has not answered, or one is not taken yet and
 * some worker of the round could still take it.  A worker that took
 * nothing is not waited for; when every worker of the round died, the
 * tiles nobody took go into the next round. */
static int round_open(const bt_server *s)
{
    if (s->fr.round == 0)
        return 0;
    int owed = round_owed(s);
    for (uint32_t j = 0; j < s->fr.nmap; j++) {
        int o = bt_pool_owner(&s->pool, j);
        if (o < 0 ? owed : bt_pool_owes(&s->pool, o, s->fr.id, s->fr.round))
            return 1;
    }
    return 0;
}

/* Publishes the frame's pending tiles as a new round and sends every live
 * worker its FRAME job.  Does nothing while a round is open or no worker
 * is up (a respawn will come, or the frame fails in the loop). */
static void start_round(bt_server *s)
{
    static bt_tile tiles[BT_FR_MAX_TILES];
    static double cost[BT_FR_MAX_TILES];
    int up[BT_POOL_MAX_WORKERS], nup = 0;
    if (!s->busy || s->fr.failed || s->fr_shading || round_open(s) || s->fr.ndone == s->fr.ntiles)
        return;
    for (int i = 0; i < s->pool.n; i++)
        nup += (up[i] = bt_pool_up(&s->pool, i));
    if (nup == 0)
        return;
    uint32_t n = bt_fr_round(&s->fr, tiles, cost);
    bt_pool_publish(&s->pool, s->fr.id, s->fr.round, tiles, cost, s->fr.map, n, up);
    s->fr_t_round = bt_now_ms();
    if (s->fr.round == 1)
        s->fr_t_disp = s->fr_t_round; /* the render stage starts with the first job */
    int order[BT_POOL_MAX_WORKERS];
    for (int k = 0, m = bt_pool_wake_order(&s->pool, order); k < m; k++)
        if (up[order[k]])
            bt_pool_send_frame(&s->pool, order[k], &s->fr.view.s, s->fr.id, s->fr.round);
    if (s->fr.round > 1)
        bt_debug("frame %u: round %u with %u tiles", s->fr.id, s->fr.round, n);
}

/* Plans a frame of scene (a client's, or the current one for the Modbus
 * render coil) and starts its first round.  Returns 0, or the bt_errcode to
 * answer with (err set). */
static uint16_t begin_frame(bt_server *s, const bt_scene *scene, double t_req, uint32_t generation,
                            char err[BT_ERR_LEN])
{
    bt_view v;
    double t0 = bt_now_ms();
    if (bt_view_init(&v, scene, &s->lim, err) != 0)
        return BT_E_INVALID_SCENE;
    /* over a method's work budget or outside its condition: refused before
     * any worker spends time on it */
    if (bt_work_check(&v, err) != 0)
        return BT_E_CANNOT_RENDER;
    if (++s->frame_seq == 0)
        s->frame_seq = 1;
    if (bt_fr_plan(&s->fr, &v, s->frame_seq, s->pool.n, err) != 0)
        return BT_E_INTERNAL;
    s->busy = 1;
    s->fr_client = NULL;
    s->fr_modbus = 0;
    s->fr_linear = 0;
    s->fr_http = 0;
    s->fr_cancelled = 0;
    s->fr_timed_out = 0;
    s->fr_deadline = s->o.frame_timeout_ms > 0 ? t0 + s->o.frame_timeout_ms : 0;
    s->fr_t0 = t0;
    s->fr_t_req = t_req;
    s->fr_generation = generation;
    s->fr_shading = 0;
    s->fr_reshade = 0;
    s->fr_shade_lost = 0;
    s->fr_out = NULL;
    s->fr_t_done = 0;
    bt_pool_begin_frame(&s->pool); /* the other buffer of every slot, clean */
    s->fr_t_disp = bt_now_ms(); /* if no worker is up yet, from now */
    start_round(s);
    return 0;
}

/* http hook: a frame the HTTP door wants (http.h), taken when the queue is
 * empty or had the last turn.  1 if one was taken (started or refused). */
static int start_http_frame(bt_server *s)
{
    bt_scene scene;
    uint32_t gen;
    char err[BT_ERR_LEN];
    if (!s->http || s->stopping || (s->http_prev && s->qhead) ||
        !bt_http_take_render(s->http, bt_now_ms(), &scene, &gen))
        return 0;
    s->http_prev = 1;
    uint16_t code = begin_frame(s, &scene, bt_now_ms(), gen, err);
    if (code == 0) {
        s->fr_http = 1;
    } else {
        bt_metrics_error(&s->met, code);
        bt_http_render_done(s->http, NULL, code, err);
    }
    return 1;
}

/* Starts the next frame while the pool is free: the Modbus render coil's
 * (it alternates with the queue, so it is one more round-robin turn), else
 * the queue's head. */
static void start_frame(bt_server *s)
{
    char err[BT_ERR_LEN];
    while (!s->busy) {
        if (s->mb && !s->stopping && (!s->mb_prev || !s->qhead) && bt_mb_take_render(s->mb)) {
            uint16_t code = begin_frame(s, &s->state.scene, bt_now_ms(), s->state.generation, err);
            s->mb_prev = 1;
            if (code == 0) {
                s->fr_modbus = 1;
                bt_debug("frame %u: %ux%u %s, %u tiles, for the modbus render coil", s->fr.id,
                         s->fr.view.width, s->fr.view.height, bt_method_name(s->fr.view.s.method),
                         s->fr.ntiles);
            } else {
                bt_warn("modbus render: %s", err);
                s->last_error = code;
                bt_mb_render_done(s->mb, 0);
            }
            continue;
        }
        if (start_http_frame(s))
            continue;
        if (!s->qhead)
            break;
        s->mb_prev = 0;
        s->http_prev = 0;
        bt_client *c = queue_pop(s);
        uint16_t code = begin_frame(s, &c->scene, c->t_req, c->generation, err);
        if (code != 0) {
            c->state = BT_CS_READY;
            bt_client_error(s, c, c->rid, code, "%s", err);
            bt_metrics_error(&s->met, code);
            s->more = 1;
            continue;
        }
        s->fr_client = c;
        s->fr_linear = (c->want & BT_OUT_LINEAR) != 0;
        bt_debug("frame %u: %ux%u %s, %u tiles, for client %llu", s->fr.id, s->fr.view.width,
                 s->fr.view.height, bt_method_name(s->fr.view.s.method), s->fr.ntiles,
                 (unsigned long long)c->id);
    }
}

/* Makes sure the first n entries of the merge scratch hold EMPTY. */
static void scratch_ready(bt_server *s, size_t n)
{
    if (n > s->scratch_ready) {
        memset(s->pool.shm.scratch + s->scratch_ready, 0xff,
               (n - s->scratch_ready) * sizeof(uint64_t));
        s->scratch_ready = n;
    }
}

/* Below this many pixels to paint, the parent shades alone: handing out
 * rows costs a wake-up per worker, more than it saves. */
#define SHADE_SPLIT_MIN_PX (128u * 1024u)

_Static_assert(BT_FR_MAX_SHADERS == BT_POOL_MAX_WORKERS + 1, "a shader per worker, and the parent");

/* The cost of frame rows [a, b) (prefix costs pre[] over rows [y0, y0 +
 * rows), nothing outside them). */
static double band_units(const double *pre, uint32_t rows, uint32_t y0, uint32_t a, uint32_t b)
{
    uint32_t lo = a > y0 ? a - y0 : 0, hi = b > y0 ? b - y0 : 0;
    if (lo > rows)
        lo = rows;
    if (hi > rows)
        hi = rows;
    return pre[hi] - pre[lo];
}

/* Every tile is in: the shade stage.  The rows that need painting (this
 * frame's rectangles and what the plane set's last frame painted) are cut
 * into one band per live worker plus one for the parent; the workers get
 * SHADE jobs, the parent shades its band meanwhile, and the frame settles
 * when every worker has answered (finish_frame). */
static void begin_shade(bt_server *s)
{
    bt_fr *f = &s->fr;
    const bt_view *v = &f->view;
    if (!s->fr_reshade)
        s->fr_t_done = bt_now_ms();
    s->fr_reshade = 0;
    s->fr_shading = 1;
    s->fr_t_shade = bt_now_ms();
    s->fr_merge_ms = 0;
    s->fr_covered = 0;
    s->fr_shown = bt_rect_empty();
    bt_planes *out = s->fr_out = bt_state_next(&s->state, v->width, v->height);
    /* the set about to be painted may still be on its way to a client */
    bt_server_detach_frames(s, out);
    out->has_linear = s->fr_linear;
    scratch_ready(s, (size_t)v->width * v->height);
    bt_pool_publish_rects(&s->pool);
    f->round++; /* the SHADE round: a late answer of the last render round is stale */

    const bt_zbuf frame = {NULL, v->width, v->height};
    /* with the linear plane every pixel is painted (bt_fr_merge_shade) */
    bt_rect need = bt_rect_clip(s->fr_linear ? bt_zbuf_full(&frame) : out->shown,
                                bt_zbuf_full(&frame));
    bt_fr_src src[BT_POOL_MAX_WORKERS];
    for (int i = 0; i < s->pool.n; i++) {
        const bt_slotbuf *b = &s->pool.w[i].buf[s->pool.cur];
        src[i].zb = bt_pool_zbuf(&s->pool, i, s->pool.cur, v->width, v->height);
        src[i].rects = b->dirty;
        src[i].n = b->ndirty;
        for (int k = 0; k < b->ndirty; k++)
            need = bt_rect_union(need, bt_rect_clip(b->dirty[k], bt_zbuf_full(&frame)));
    }
    uint32_t y0 = 0, y1 = 0;
    if (!bt_rect_is_empty(need)) {
        y0 = (uint32_t)need.y0;
        y1 = (uint32_t)need.y1;
    }
    int order[BT_POOL_MAX_WORKERS], who[BT_POOL_MAX_WORKERS], nup = 0;
    int norder = bt_pool_wake_order(&s->pool, order);
    /* after a worker died shading this frame, the parent shades it alone:
       whatever killed it (a fault that follows the frame) cannot again */
    if ((uint64_t)(y1 - y0) * v->width >= SHADE_SPLIT_MIN_PX && !s->fr_shade_lost)
        for (int k = 0; k < norder; k++)
            if (bt_pool_up(&s->pool, order[k]))
                who[nup++] = order[k];
    /* The parent takes a band too only while there is a core for it: with
     * a worker on every core it would only slow one of them down. */
    int parent = nup == 0 || nup < s->ncpu;
    int bands = nup + parent;
    /* Bands of equal time: a row costs the width of the rectangles over it
     * (the samples to shade), plus a little for its background; each
     * shader gets a share of that cost in proportion to its measured speed
     * (equal shares until every one has been measured on frames of about
     * this size).  The CPUs need not be equally fast, and the parent reads
     * the workers' samples from another core's cache. */
    static double rowcost[BT_WIRE_MAX_DIM + 1];
    uint32_t rows = y1 - y0;
    double area = (double)rows * v->width;
    uint32_t end[BT_FR_MAX_SHADERS];
    for (int k = 0; k <= s->pool.n; k++)
        s->fr_band_units[k] = 0;
    s->fr_shade_area = area;
    if (bands > 1) {
        memset(rowcost, 0, (rows + 1) * sizeof rowcost[0]);
        for (int i = 0; i < s->pool.n; i++)
            for (int k = 0; k < src[i].n; k++) {
                bt_rect r = bt_rect_clip(src[i].rects[k], need);
                if (bt_rect_is_empty(r))
                    continue;
                rowcost[r.y0 - (int32_t)y0] += r.x1 - r.x0;
                rowcost[r.y1 - (int32_t)y0] -= r.x1 - r.x0;
            }
        double run = 0, acc = 0;
        for (uint32_t y = 0; y < rows; y++) { /* prefix: rowcost[y] = cost of rows [0, y) */
            run += rowcost[y];
            double c = run + 0.1 * (need.x1 - need.x0);
            rowcost[y] = acc;
            acc += c;
        }
        rowcost[rows] = acc;
        double weight[BT_FR_MAX_SHADERS];
        const bt_shade_rate *rate[BT_FR_MAX_SHADERS];
        for (int k = 0; k < bands; k++)
            rate[k] = &s->shade_rate[k < nup ? who[k] : s->pool.n];
        bt_shade_split(rate, bands, acc, area, weight);
        bt_fr_cut_bands(rowcost, rows, weight, bands, end);
    } else {
        end[0] = rows;
    }
    /* The bands cover every row, the first from row 0 and the last to the
     * bottom (rows outside need cost nothing to shade, and little to code),
     * so that their runs join into the frame's. */
    uint32_t at = 0;
    s->fr_npieces = 0;
    for (int k = 0; k < nup; k++) {
        uint32_t e = k + 1 < bands ? y0 + end[k] : v->height;
        if (e > at && bt_pool_send_shade(&s->pool, who[k], &v->s, f->id, f->round,
                                         s->state.cur ^ 1, at, e, out->shown, s->fr_linear) != 0)
            e = at; /* gone: its rows fall to the next band */
        if (e > at) {
            s->fr_piece_of[who[k]] = s->fr_npieces;
            s->fr_pieces[s->fr_npieces++] = (bt_runs_piece){at, e, 0};
            if (bands > 1)
                s->fr_band_units[who[k]] = band_units(rowcost, rows, y0, at, e);
        }
        at = e;
    }
    /* the previous frame's samples, cleared by each worker after its rows
       (while the parent encodes and sends) */
    for (int k = 0; k < norder; k++)
        if (bt_pool_up(&s->pool, order[k]))
            bt_pool_clear_other(&s->pool, order[k]);
    /* whatever is not handed out: the parent's */
    if (bands > 1 && at < v->height)
        s->fr_band_units[s->pool.n] = band_units(rowcost, rows, y0, at, v->height);
    bt_rect shown = out->shown;
    double merge_ms = 0, shade_ms = 0, t_band = bt_now_ms();
    const bt_fr_out fo = bt_pool_fr_out(&s->pool, s->state.cur ^ 1, s->fr_linear);
    bt_fr_merge_shade(v, src, s->pool.n, s->pool.shm.scratch, &fo, at, v->height, &shown,
                      &merge_ms, &shade_ms, &s->fr_covered);
    if (at < v->height)
        s->fr_pieces[s->fr_npieces++] = (bt_runs_piece){
            at, v->height,
            bt_planes_code_rows(out->rgb, v->width, at, v->height, shown, out->runs)};
    s->fr_shown = bt_rect_union(s->fr_shown, shown);
    s->fr_merge_ms = merge_ms;
    if (s->fr_band_units[s->pool.n] > 0)
        bt_shade_rate_add(&s->shade_rate[s->pool.n], t_band - s->fr_t_shade,
                          s->fr_band_units[s->pool.n], bt_now_ms() - t_band, area);
}

/* The shade stage went wrong (a worker died in it or failed its rows):
 * whatever the planes and the scratch hold is unknown, and once everyone
 * has answered the frame is shaded again, by the parent alone. */
static void shade_spoiled(bt_server *s)
{
    s->fr_reshade = 1;
    s->fr_shade_lost = 1;
    s->scratch_ready = 0;
    if (s->fr_out)
        bt_planes_unknown(s->fr_out);
}

/* A worker's answer to the SHADE round. */
static void shade_answer(bt_server *s, int slot, const bt_job_done *d)
{
    if (d->rc != 0) {
        bt_warn("worker %d: shading frame %u failed: %s", slot, d->frame_id, d->err);
        shade_spoiled(s);
        return;
    }
    s->fr_shown = bt_rect_union(s->fr_shown, d->shown);
    s->fr_covered += d->st.covered;
    s->fr_pieces[s->fr_piece_of[slot]].len = (size_t)d->runs_len;
    if (s->fr_band_units[slot] > 0)
        bt_shade_rate_add(&s->shade_rate[slot], d->t_start - s->fr_t_shade, s->fr_band_units[slot],
                          d->t_done - d->t_start, s->fr_shade_area);
    if (d->merge_ms > s->fr_merge_ms)
        s->fr_merge_ms = d->merge_ms;
}

/* The frame is settled: every tile done and shaded (or the frame failed)
 * and no worker still owes an answer. */
static void finish_frame(bt_server *s)
{
    bt_fr *f = &s->fr;
    bt_client *c = s->fr_client;
    char err[BT_ERR_LEN] = "";
    int ok = !f->failed;
    if (!s->fr_t_done)
        s->fr_t_done = bt_now_ms();
    if (!ok && s->fr_out) /* half painted: nothing known of it */
        bt_planes_unknown(s->fr_out);
    if (ok) {
        double merge_ms = s->fr_merge_ms, shade_ms = bt_now_ms() - s->fr_t_shade - merge_ms;
        uint64_t covered = s->fr_covered;
        s->fr_out->shown = s->fr_shown;
        bt_planes_join_runs(s->fr_out, s->fr_pieces, s->fr_npieces);
        bt_state_publish(&s->state);
        bt_server_forget_depth(s); /* the last frame's, encoded for its readers */
        bt_state *st = &s->state;
        st->last.stats = f->st;
        st->last.stats.covered = covered;
        st->last.stats.shade_ms = shade_ms;
        st->has_last = 1;
        st->last_generation = s->fr_generation;
        st->last_samples = f->st.samples;
        st->last_tiles = f->ntiles;
        st->last_workers = (uint32_t)s->pool.n;
        s->stage_ms[0] = s->fr_t_disp - s->fr_t0;
        s->stage_ms[1] = s->fr_t_done - s->fr_t_disp;
        s->stage_ms[2] = merge_ms;
        s->stage_ms[3] = shade_ms;
        s->stage_ms[5] = bt_now_ms() - s->fr_t_req;
        memcpy(st->last_stage_ms, s->stage_ms, sizeof st->last_stage_ms);
        s->c.frames++;
        s->last_error = 0;
        bt_metrics_frame(&s->met, s->stage_ms);
        bt_debug("frame %u done: dispatch %.2f render %.2f (workers busy %.2f) merge %.2f "
                 "shade %.2f ms",
                 f->id, s->stage_ms[0], s->stage_ms[1], f->st.sample_ms, merge_ms, shade_ms);
    } else if (!s->fr_cancelled) {
        bt_warn("frame %u failed: %s", f->id, f->err);
        s->last_error = s->fr_timed_out         ? BT_E_TIMEOUT
                        : bt_work_refused(f->err) ? BT_E_CANNOT_RENDER
                                                  : BT_E_INTERNAL;
    }
    /* the buffers keep this frame's samples until the next frame's jobs
     * queue their CLEAR (bt_pool_send_frame) */
    snprintf(err, sizeof err, "%s", f->err);
    int timed_out = s->fr_timed_out;
    bt_fr_free(f);
    s->busy = 0;
    s->fr_client = NULL;
    if (s->fr_modbus) { /* the render coil clears (unless it was set again meanwhile) */
        s->fr_modbus = 0;
        bt_mb_render_done(s->mb, ok);
    }
    if (!ok && !s->fr_cancelled)
        bt_metrics_error(&s->met, s->last_error);
    if (s->fr_http) { /* http hook: encoded before the next frame starts */
        s->fr_http = 0;
        if (s->http)
            bt_http_render_done(s->http, ok ? &s->state.last : NULL, s->last_error, err);
    }

    start_frame(s); /* the workers start on the next one while we encode this */

    if (c) {
        c->state = BT_CS_READY;
        if (ok)
            bt_server_reply_frame(s, c, c->rid, c->want);
        else if (s->stopping && !s->fr_cancelled)
            bt_client_error(s, c, c->rid, BT_E_SHUTDOWN, "server is stopping");
        else if (timed_out)
            bt_client_error(s, c, c->rid, BT_E_TIMEOUT, "%s", err);
        else if (bt_work_refused(err)) /* a method's own refusal, from a worker */
            bt_client_error(s, c, c->rid, BT_E_CANNOT_RENDER, "%s", err);
        else
            bt_client_error(s, c, c->rid, BT_E_INTERNAL, "render failed: %s", err);
        if (serve_client(s, c))
            s->more = 1;
    }
}

static int board_owner(void *ctx, uint32_t j) { return bt_pool_owner(ctx, j); }

static void on_worker_death(void *ctx, int slot)
{
    bt_server *s = ctx;
    bt_worker *w = &s->pool.w[slot];
    if (!s->busy)
        return;
    if (s->fr_shading) {
        /* Its buffer is about to be cleared, under the others' feet, and its
         * rows of the planes and the scratch may be half written: its tiles
         * are rendered again and every row shaded again (reshade). */
        bt_fr_lost(&s->fr, slot, 0, board_owner, &s->pool);
        shade_spoiled(s);
        return;
    }
    bt_fr_lost(&s->fr, slot, w->owed > 0 && w->frame_id == s->fr.id && w->round == s->fr.round,
               board_owner, &s->pool);
}

static void on_worker_readable(bt_server *s, int slot)
{
    bt_job_done d;
    int r;
    while ((r = bt_pool_recv(&s->pool, slot, &d)) == 1) {
        s->c.tiles += d.tiles;
        if (!s->busy || d.frame_id != s->fr.id || d.round != s->fr.round) {
            bt_debug("worker %d: stale answer for frame %u round %u", slot, d.frame_id, d.round);
            continue;
        }
        if (s->fr_shading) {
            shade_answer(s, slot, &d);
            continue;
        }
        const bt_view *v = &s->fr.view;
        for (uint32_t k = 0; k < d.nrects && k < BT_DIRTY_MAX; k++)
            bt_pool_dirty(&s->pool, slot, d.rects[k], v->width, v->height);
        for (uint32_t j = 0; j < s->fr.nmap; j++)
            if (bt_pool_owner(&s->pool, j) == slot)
                bt_fr_took(&s->fr, j, slot);
        bt_fr_add(&s->fr, &d.st, d.rc, d.err);
        if (d.rc != 0 && !s->fr_cancelled)
            bt_warn("worker %d: frame %u failed: %s", slot, d.frame_id, d.err);
        if (s->fr.failed)
            bt_pool_cancel(&s->pool); /* the others stop taking tiles */
    }
}

/* No worker may still change the frame: every tile is done and none is
 * running (render stage), or every band is answered (shade stage), or the
 * frame failed and nobody owes it anything. */
static int frame_settled(const bt_server *s)
{
    if (!s->busy)
        return 0;
    if (s->fr.failed || s->fr_shading) /* tiles may be left untaken: wait for every answer */
        return !round_owed(s);
    return s->fr.ndone == s->fr.ntiles && !round_open(s);
}

/* Moves a settled frame on: from rendering to shading, from shading back to
 * rendering (a worker died meanwhile), or to its reply. */
static void settle(bt_server *s)
{
    while (frame_settled(s)) {
        if (s->fr.failed) {
            finish_frame(s);
            return;
        }
        if (!s->fr_shading) {
            begin_shade(s);
            continue; /* settled at once if the parent shaded alone */
        }
        if (!s->fr_reshade) {
            finish_frame(s);
            return;
        }
        s->fr_shading = 0; /* its tiles go out again (start_round), then shade again */
        bt_info("frame %u: a worker died while shading; its tiles are rendered again and the "
                "parent shades the frame", s->fr.id);
        if (s->fr.ndone < s->fr.ntiles)
            return;
    }
}

/* The frame in the pool missed --frame-timeout: it fails with
 * BT_E_TIMEOUT, no more tiles are handed out, and every worker that still
 * owes its round is killed (it may be stuck; the reap requeues nothing, the
 * frame being failed, and respawns it).  Nothing here waits. */
static void frame_timeout(bt_server *s, double now)
{
    if (!s->busy || s->fr.failed || s->fr_deadline <= 0 || now < s->fr_deadline)
        return;
    s->fr.failed = 1;
    s->fr_timed_out = 1;
    s->c.frame_timeouts++;
    snprintf(s->fr.err, sizeof s->fr.err,
             "frame %u not done within %d ms (--frame-timeout); its workers were restarted",
             s->fr.id, s->o.frame_timeout_ms);
    bt_pool_cancel(&s->pool);
    for (int i = 0; i < s->pool.n; i++) {
        bt_worker *w = &s->pool.w[i];
        if (w->pid > 0 && bt_pool_owes(&s->pool, i, s->fr.id, s->fr.round)) {
            bt_warn("frame %u: deadline of %d ms passed; killing worker %d (pid %d)", s->fr.id,
                    s->o.frame_timeout_ms, i, (int)w->pid);
            bt_pool_kill(&s->pool, i);
        }
    }
    /* The client is answered now, not when the killed workers have been
     * reaped: a process with a big buffer takes tens of ms to exit.  The
     * pool stays busy until they are. */
    bt_client *c = s->fr_client;
    if (c) {
        s->fr_client = NULL;
        c->state = BT_CS_READY;
        bt_client_error(s, c, c->rid, BT_E_TIMEOUT, "%s", s->fr.err);
        s->more = 1;
    }
}

/* When c counts as idle (--idle-timeout): nothing asked, nothing owed, no
 * byte read since last_active.  -1: it is not idle, or no timeout. */
static double idle_due(const bt_server *s, const bt_client *c)
{
    if (s->o.idle_timeout_ms <= 0 || c->state != BT_CS_READY || c->queued ||
        bt_client_pending(c) > 0)
        return -1;
    return c->last_active + s->o.idle_timeout_ms;
}

/* When c's request in progress is due whole (--request-timeout): it has
 * begun one, and the server is waiting for the rest (not for its own
 * frame, or for c to take its output).  -1: none due, or no timeout. */
static double request_due(const bt_server *s, const bt_client *c)
{
    if (s->o.request_timeout_ms <= 0 || c->state != BT_CS_READY || c->in_len == 0 ||
        c->read_eof || bt_client_pending(c) >= BT_SRV_OUT_LOW)
        return -1;
    return c->req_t0 + s->o.request_timeout_ms;
}

/* Every slot is taken: the connection that has sent the least for the
 * longest, i.e. whose last whole request (or connect) is the oldest, and
 * that is owed nothing (no frame queued or rendering, no WAIT_SCENE, no
 * output unsent), is dropped so that a new one gets in (nginx drops idle
 * keep-alive connections so).  A trickler that sends a byte now and then
 * has no whole request to show.  Returns 1 if one was dropped. */
static int evict_one(bt_server *s, const char *peer)
{
    double now = bt_now_ms();
    bt_client *v = NULL;
    for (bt_client *c = s->clients; c; c = c->next) {
        if (c->refused || c->evicted || c->state != BT_CS_READY || c->queued ||
            bt_client_pending(c) > 0 || now - c->last_request < BT_SRV_EVICT_MIN_MS)
            continue;
        if (!v || c->last_request < v->last_request ||
            (c->last_request == v->last_request && c->in_len < v->in_len))
            v = c;
    }
    if (!v)
        return 0;
    bt_info("client %llu (%s) dropped for %s: every slot taken (--max-clients %d), and no whole "
            "request from it for %.0f ms (%zu bytes of one)",
            (unsigned long long)v->id, v->peer, peer, s->o.max_clients, now - v->last_request,
            v->in_len);
    bt_client_error(s, v, 0, BT_E_BUSY, "dropped for a new connection: every slot is taken and "
                    "no whole request came from this one for %.0f ms", now - v->last_request);
    bt_client_on_write(s, v); /* what fits now; it is closed at the end of this turn */
    v->evicted = 1;
    v->state = BT_CS_DEAD;
    s->nevicted++;
    s->c.evicted++;
    return 1;
}

/* ---- STATS ----------------------------------------------------------- */

uint32_t bt_server_stats(const bt_server *s, bt_stat_kv *kv, uint32_t cap)
{
    uint32_t n = 0;
#define KV(nm, val)                                                              \
    do {                                                                         \
        if (n < cap) {                                                           \
            snprintf(kv[n].name, sizeof kv[n].name, "%s", nm);                   \
            kv[n].value = (uint64_t)(val);                                       \
            n++;                                                                 \
        }                                                                        \
    } while (0)
    uint32_t queued = 0;
    for (const bt_client *c = s->qhead; c; c = c->qnext)
        queued++;
    KV("protocol_version", BT_PROTO_VERSION);
    KV("uptime_ms", bt_now_ms() - s->t_start);
    KV("frames", s->c.frames);
    KV("errors", s->c.errors);
    KV("requests", s->c.requests);
    KV("clients_connected", s->nclients - s->nrefused - s->nevicted);
    KV("clients_total", s->c.clients_total);
    KV("clients_rejected", s->c.rejected);
    KV("clients_dropped_slow", s->c.dropped_slow);
    KV("clients_idle_closed", s->c.idle_closed);
    KV("clients_slow_request", s->c.slow_request);
    KV("clients_evicted", s->c.evicted);
    KV("clients_dropped_output", s->c.dropped_output);
    KV("output_bytes", bt_server_output_bytes(s));
    KV("max_output_bytes", s->max_output);
    KV("auth_refused", s->c.auth_refused);
    KV("frame_timeouts", s->c.frame_timeouts);
    KV("bytes_in", s->c.bytes_in);
    KV("bytes_out", s->c.bytes_out);
    KV("workers", s->pool.n);
    KV("workers_alive", bt_pool_alive(&s->pool));
    KV("worker_deaths", s->pool.died);
    KV("tiles_done", s->c.tiles);
    KV("frames_queued", queued);
    KV("frame_in_flight", s->busy);
    KV("scene_generation", s->state.generation);
    KV("max_pixels", s->lim.max_pixels);
    KV("last_width", s->state.has_last ? s->state.last.width : 0);
    KV("last_height", s->state.has_last ? s->state.last.height : 0);
    KV("last_tiles", s->state.last_tiles);
    KV("last_dispatch_us", llround(s->stage_ms[0] * 1e3));
    KV("last_render_us", llround(s->stage_ms[1] * 1e3));
    KV("last_merge_us", llround(s->stage_ms[2] * 1e3));
    KV("last_shade_us", llround(s->stage_ms[3] * 1e3));
    KV("last_send_us", llround(s->stage_ms[4] * 1e3));
    KV("last_total_us", llround(s->stage_ms[5] * 1e3));
    if (s->mb) {
        const bt_mb_counters *m = bt_mb_counts(s->mb);
        KV("modbus_clients", bt_mb_nclients(s->mb));
        KV("modbus_clients_total", m->clients_total);
        KV("modbus_rejected", m->rejected);
        KV("modbus_requests", m->requests);
        KV("modbus_exceptions", m->exceptions);
        KV("modbus_writes", m->writes);
        KV("modbus_renders", m->renders);
        KV("modbus_bad_frames", m->bad_frames);
        KV("modbus_idle_closed", m->idle_closed);
    }
#undef KV
    return n;
}

/* ---- accepting ------------------------------------------------------- */

static void reject(bt_server *s, int fd, const char *why)
{
    bt_buf b;
    bt_buf_init(&b, 1024);
    if (bt_enc_error(&b, 0, BT_HF_CLOSE, BT_E_BUSY, why, NULL) == 0) {
        ssize_t n = send(fd, b.data, b.len, MSG_NOSIGNAL | MSG_DONTWAIT);
        (void)n;
    }
    bt_buf_free(&b);
    close(fd);
    s->c.rejected++;
}

static void on_accept(bt_server *s)
{
    for (;;) {
        struct sockaddr_storage ss;
        socklen_t sl = sizeof ss;
        int fd = accept4(s->lfd, (struct sockaddr *)&ss, &sl, SOCK_NONBLOCK | SOCK_CLOEXEC);
        if (fd < 0) {
            if (errno == EINTR || errno == ECONNABORTED)
                continue;
            if (errno == EMFILE || errno == ENFILE || errno == ENOBUFS || errno == ENOMEM) {
                bt_warn("accept: %s; pausing the listener for 100 ms", strerror(errno));
                s->accept_paused_until = bt_now_ms() + 100;
            } else if (errno != EAGAIN && errno != EWOULDBLOCK) {
                bt_warn("accept: %s", strerror(errno));
            }
            return;
        }
        char peer[64];
        bt_fmt_addr((struct sockaddr *)&ss, peer, sizeof peer);
        int live = s->nclients - s->nrefused - s->nevicted;
        if (live >= s->o.max_clients && evict_one(s, peer))
            live--;
        if (live >= s->o.max_clients) {
            char why[128];
            snprintf(why, sizeof why, "too many clients: %d connected (--max-clients %d); try later",
                     live, s->o.max_clients);
            bt_warn("client %s rejected: %s", peer, why);
            /* as a connection of its own it flushes the ERROR and drains the peer's
             * first request, so no reset destroys the ERROR; a few at a time */
            bt_client *r = s->nrefused < BT_SRV_MAX_REJECTING ? bt_client_new(s, fd, peer) : NULL;
            if (r) {
                r->refused = 1;
                s->nrefused++;
                s->c.rejected++;
                s->c.clients_total--; /* not served */
                bt_client_refuse(s, r, why);
            } else {
                reject(s, fd, why);
            }
            continue;
        }
        int one = 1;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        bt_client *c = bt_client_new(s, fd, peer);
        if (!c) {
            bt_warn("client %s rejected: out of memory", peer);
            reject(s, fd, "out of memory");
            continue;
        }
        bt_debug("client %llu connected from %s", (unsigned long long)c->id, peer);
    }
}

/* ---- shutdown -------------------------------------------------------- */

static void begin_stop(bt_server *s)
{
    double now = bt_now_ms();
    if (s->stopping) { /* a second signal: stop now */
        s->stop_deadline = now;
        return;
    }
    s->stopping = 1;
    s->stop_deadline = now + BT_SRV_SHUTDOWN_MS;
    bt_info("stopping: no new connections; finishing the frame in flight");
    if (s->lfd >= 0) {
        close(s->lfd);
        s->lfd = -1;
    }
    if (s->mb)
        bt_mb_stop_listening(s->mb);
    if (s->http) /* http hook: the door closes at once */
        bt_http_stop(s->http);
    bt_client *c;
    while ((c = queue_pop(s))) {
        c->state = BT_CS_READY;
        bt_client_error(s, c, c->rid, BT_E_SHUTDOWN, "server is stopping");
    }
    for (c = s->clients; c; c = c->next)
        if (c->state == BT_CS_WAIT)
            bt_client_wake(s, c);
}

/* Stopping and nothing left to finish: no frame in flight, nothing unsent. */
static int stop_done(const bt_server *s)
{
    if (bt_now_ms() >= s->stop_deadline)
        return 1;
    if (s->busy)
        return 0;
    for (const bt_client *c = s->clients; c; c = c->next)
        if (c->state != BT_CS_DEAD && c->state != BT_CS_LINGER && bt_client_pending(c) > 0)
            return 0;
    return 1;
}

/* The shutdown bound is over: the frame still in the pool is dropped, and
 * its client is told so (ERROR SHUTDOWN) instead of seeing a bare EOF.
 * What every connection has unsent gets one last non-blocking write. */
static void stop_now(bt_server *s)
{
    if (s->busy && s->fr_client) {
        bt_client *c = s->fr_client;
        s->fr_client = NULL;
        s->fr_cancelled = 1;
        c->state = BT_CS_READY;
        bt_warn("stopping: frame %u not done within %.0f s; dropping it (client %llu gets "
                "ERROR SHUTDOWN)",
                s->fr.id, BT_SRV_SHUTDOWN_MS / 1000, (unsigned long long)c->id);
        bt_client_error(s, c, c->rid, BT_E_SHUTDOWN, "server is stopping: frame dropped");
    }
    for (bt_client *c = s->clients; c; c = c->next)
        if (c->state != BT_CS_DEAD && bt_client_pending(c) > 0)
            bt_client_on_write(s, c);
}

/* ---- the Modbus door ------------------------------------------------- */

/* What the input registers show (modbus.h), fresh for every request. */
static void modbus_status(void *ctx, bt_mb_status *out)
{
    const bt_server *s = ctx;
    const bt_state *st = &s->state;
    out->rendering = s->busy;
    out->last_error = s->last_error;
    out->frames = s->c.frames;
    out->last_render_ms = st->has_last ? st->last_stage_ms[5] : 0;
    out->workers_alive = bt_pool_alive(&s->pool);
    out->proto_clients = s->nclients;
    out->has_last = st->has_last;
    out->last_generation = st->last_generation;
    out->last_width = st->has_last ? st->last.width : 0;
    out->last_height = st->has_last ? st->last.height : 0;
}

/* The door over s->state.  The default port being taken is not fatal (a
 * second server on this machine, e.g. in tests): it runs without the door. */
static int open_modbus(bt_server *s, char err[BT_ERR_LEN])
{
    s->mb = bt_mb_new(&s->o.mb, &s->state, modbus_status, s, err);
    if (!s->mb)
        return -1;
    if (bt_mb_listen(s->mb, err) == 0)
        return 0;
    if (errno == EADDRINUSE && !s->o.modbus_port_set) {
        bt_warn("%s: running without the Modbus door (--modbus-port P makes this fatal, "
                "--modbus-port 0 picks a free port)",
                err);
        bt_mb_free(s->mb);
        s->mb = NULL;
        return 0;
    }
    bt_mb_free(s->mb);
    s->mb = NULL;
    return -1;
}

/* ---- the loop -------------------------------------------------------- */

enum { K_SIG, K_LISTEN, K_WORKER, K_CLIENT, K_MODBUS, K_HTTP };

static int loop(bt_server *s)
{
    size_t cap = 0;
    struct pollfd *pfd = NULL;
    int *kind = NULL;
    void **ref = NULL;

    for (;;) {
        size_t need = 2 + (size_t)s->pool.n + (size_t)s->nclients +
                      (s->mb ? bt_mb_poll_max(s->mb) : 0) + 1 /* http */;
        if (need > cap) {
            cap = need * 2;
            pfd = realloc(pfd, cap * sizeof *pfd);
            kind = realloc(kind, cap * sizeof *kind);
            ref = realloc(ref, cap * sizeof *ref);
            if (!pfd || !kind || !ref) {
                bt_error("out of memory for the poll set");
                return 1;
            }
        }
        double now = bt_now_ms(), deadline = -1;
        size_t n = 0;
        pfd[n] = (struct pollfd){s->sig_r, POLLIN, 0};
        kind[n++] = K_SIG;
        if (s->lfd >= 0) {
            if (s->accept_paused_until <= now) {
                pfd[n] = (struct pollfd){s->lfd, POLLIN, 0};
                kind[n++] = K_LISTEN;
            } else {
                deadline = min_deadline(deadline, s->accept_paused_until);
            }
        }
        for (int i = 0; i < s->pool.n; i++)
            if (s->pool.w[i].fd >= 0) {
                pfd[n] = (struct pollfd){s->pool.w[i].fd, POLLIN, 0};
                kind[n] = K_WORKER;
                ref[n++] = &s->pool.w[i];
            }
        if (s->busy && !s->fr.failed && s->fr_deadline > 0)
            deadline = min_deadline(deadline, s->fr_deadline);
        for (bt_client *c = s->clients; c; c = c->next) {
            short ev = bt_client_events(s, c);
            deadline = min_deadline(deadline, idle_due(s, c));
            deadline = min_deadline(deadline, request_due(s, c));
            if (c->state == BT_CS_WAIT || c->state == BT_CS_LINGER)
                deadline = min_deadline(deadline, c->deadline);
            if (bt_client_pending(c))
                deadline = min_deadline(deadline, c->last_progress + BT_SRV_SEND_STALL_MS);
            if (!ev)
                continue;
            pfd[n] = (struct pollfd){c->fd, ev, 0};
            kind[n] = K_CLIENT;
            ref[n++] = c;
        }
        size_t mb_at = n, mb_n = 0; /* the Modbus door's entries, in its own order */
        if (s->mb) {
            mb_n = bt_mb_poll_fill(s->mb, pfd + n, now, &deadline);
            for (size_t k = 0; k < mb_n; k++)
                kind[n + k] = K_MODBUS;
            n += mb_n;
        }
        size_t web_at = n, web_n = s->http ? bt_http_poll_fill(s->http, pfd + n, now, &deadline) : 0;
        for (size_t k = 0; k < web_n; k++)
            kind[n + k] = K_HTTP;
        n += web_n;
        int alive = bt_pool_alive(&s->pool);
        int respawn = bt_pool_respawn(&s->pool, now);
        if (respawn >= 0)
            deadline = min_deadline(deadline, now + respawn);
        /* Workers just forked: a frame waiting for them gets its round in this
         * turn (start_round below), not after whatever poll would sleep for
         * (with every worker respawned at once, that was the frame's deadline) */
        if (bt_pool_alive(&s->pool) > alive)
            s->more = 1;
        if (s->stopping)
            deadline = min_deadline(deadline, s->stop_deadline);
        for (int i = 0; i < s->pool.n; i++)
            if (s->pool.w[i].owed > 0)
                deadline = min_deadline(deadline,
                                        s->pool.w[i].owed_since + BT_SRV_ROUND_TIMEOUT_MS);
        int timeout = deadline < 0 ? -1 : (int)ceil(deadline - now);
        if ((deadline >= 0 && timeout < 0) || s->more)
            timeout = 0;

        int pr = poll(pfd, n, timeout);
        if (pr < 0 && errno != EINTR) {
            bt_error("poll: %s", strerror(errno));
            return 1;
        }
        if (pr < 0)
            pr = 0;

        /* signals first: the self-pipe only wakes us, the flags say what */
        if (pr > 0 && (pfd[0].revents & POLLIN)) {
            char buf[64];
            while (read(s->sig_r, buf, sizeof buf) > 0)
                ;
        }
        if (g_chld) {
            g_chld = 0;
            bt_pool_reap(&s->pool, on_worker_death, s);
        }
        if (g_term) {
            g_term = 0;
            begin_stop(s);
        }

        for (size_t k = 1; pr > 0 && k < n; k++) {
            if (!pfd[k].revents)
                continue;
            if (kind[k] == K_LISTEN && s->lfd >= 0) {
                on_accept(s);
            } else if (kind[k] == K_WORKER) {
                bt_worker *w = ref[k];
                on_worker_readable(s, (int)(w - s->pool.w));
            } else if (kind[k] == K_CLIENT) {
                bt_client *c = ref[k];
                if (pfd[k].revents & (POLLIN | POLLHUP | POLLERR))
                    bt_client_on_read(s, c);
                if ((pfd[k].revents & POLLOUT) && c->state != BT_CS_DEAD)
                    bt_client_on_write(s, c);
                if (pfd[k].revents & POLLNVAL)
                    c->state = BT_CS_DEAD;
            }
        }
        if (s->mb) { /* Modbus requests are answered here, with its idle timeouts */
            if (pr <= 0)
                for (size_t k = 0; k < mb_n; k++)
                    pfd[mb_at + k].revents = 0;
            bt_mb_poll_done(s->mb, pfd + mb_at, mb_n, bt_now_ms());
        }
        if (s->http) { /* http hook: MHD_run when its epoll fd or its timeout says */
            if (pr <= 0)
                for (size_t k = 0; k < web_n; k++)
                    pfd[web_at + k].revents = 0;
            bt_http_poll_done(s->http, pfd + web_at, web_n, bt_now_ms());
        }

        /* requests, timers, writes */
        now = bt_now_ms();
        s->more = 0;
        for (bt_client *c = s->clients; c; c = c->next) {
            if (c->state == BT_CS_DEAD)
                continue;
            if (c->state == BT_CS_WAIT &&
                (c->generation != s->state.generation || now >= c->deadline))
                bt_client_wake(s, c);
            /* serve, write, and serve again: the write may have made room
             * for the next pipelined request, and no poll event would say so */
            if (serve_client(s, c))
                s->more = 1; /* its turn is over; poll without sleeping */
            if (c->state == BT_CS_LINGER && now >= c->deadline)
                c->state = BT_CS_DEAD;
            double rq = request_due(s, c);
            if (rq >= 0 && now >= rq) {
                bt_info("client %llu (%s) sent %zu bytes of a request in %d ms "
                        "(--request-timeout); closing",
                        (unsigned long long)c->id, c->peer, c->in_len, s->o.request_timeout_ms);
                s->c.slow_request++;
                c->state = BT_CS_DEAD;
            }
            double idle = idle_due(s, c);
            if (idle >= 0 && now >= idle && c->state != BT_CS_DEAD) {
                bt_info("client %llu (%s) silent for %d ms (--idle-timeout); closing",
                        (unsigned long long)c->id, c->peer, s->o.idle_timeout_ms);
                s->c.idle_closed++;
                c->state = BT_CS_DEAD;
            }
            if (bt_client_pending(c) && c->state != BT_CS_DEAD) {
                if (bt_client_pending(c) && now - c->last_progress >= BT_SRV_SEND_STALL_MS) {
                    bt_warn("client %llu (%s) took no output for %.0f s; dropping it",
                            (unsigned long long)c->id, c->peer, BT_SRV_SEND_STALL_MS / 1000);
                    s->c.dropped_slow++;
                    c->state = BT_CS_DEAD;
                }
            }
        }

        /* replies of every size, added up: over --max-output-bytes, the
         * connection that holds the most is dropped */
        bt_server_output_fit(s, 0, NULL);

        /* frames */
        for (int i = 0; i < s->pool.n; i++) {
            bt_worker *w = &s->pool.w[i];
            if (w->owed > 0 && w->pid > 0 && now - w->owed_since >= BT_SRV_ROUND_TIMEOUT_MS) {
                bt_warn("worker %d (pid %d) has not answered for %.0f s: killing it", i,
                        (int)w->pid, (now - w->owed_since) / 1000);
                bt_pool_kill(&s->pool, i);
                w->owed_since = now; /* once per timeout; the reap does the rest */
            }
        }
        frame_timeout(s, now);
        if (s->busy && !s->fr.failed && !round_owed(s) && !bt_pool_viable(&s->pool)) {
            s->fr.failed = 1;
            snprintf(s->fr.err, sizeof s->fr.err, "no worker left (they exit with code %d)",
                     BT_WORKER_EXIT_FATAL);
        }
        settle(s);
        start_frame(s);
        start_round(s); /* a lost worker's tiles, or workers back after a respawn */
        settle(s); /* e.g. a frame cancelled before any tile ran */

        /* the dead */
        for (bt_client *c = s->clients, *nx; c; c = nx) {
            nx = c->next;
            if (c->state == BT_CS_DEAD)
                bt_client_free(s, c);
        }

        if (s->stopping && stop_done(s)) {
            stop_now(s);
            break;
        }
    }
    free(pfd);
    free(kind);
    free(ref);
    return 0;
}

int bt_server_run(const bt_srv_opts *o)
{
    static bt_server srv; /* large (the pool table); one per process */
    bt_server *s = &srv;
    char err[BT_ERR_LEN];
    memset(s, 0, sizeof *s);
    s->o = *o;
    s->lfd = -1;
    s->sig_r = s->sig_w = -1;
    s->t_start = bt_now_ms();
    bt_limits_default(&s->lim);
    if (s->lim.max_width > BT_WIRE_MAX_DIM)
        s->lim.max_width = BT_WIRE_MAX_DIM;
    if (s->lim.max_height > BT_WIRE_MAX_DIM)
        s->lim.max_height = BT_WIRE_MAX_DIM;
    s->lim.max_pixels = o->max_pixels;
    s->max_frame_bytes = bt_srv_max_frame_bytes(o->max_pixels);
    s->max_output = o->max_output_bytes;
    if (!s->max_output) { /* a quarter of the RAM, and at least two largest frames */
        long pages = sysconf(_SC_PHYS_PAGES), pg = sysconf(_SC_PAGESIZE);
        uint64_t ram = pages > 0 && pg > 0 ? (uint64_t)pages * (uint64_t)pg : 0;
        s->max_output = ram / 4;
        if (s->max_output < 2 * (uint64_t)s->max_frame_bytes)
            s->max_output = 2 * (uint64_t)s->max_frame_bytes;
    }
    bt_state_init(&s->state, &s->lim);
    {
        bt_scene d;
        bt_scene_default(&d);
        if (bt_scene_validate(&d, &s->lim, err) != 0) { /* e.g. --max-pixels under 1280x720 */
            bt_scene_default(&s->state.scene);
            uint64_t w = s->state.scene.cam.width, h = s->state.scene.cam.height;
            while (w * h > s->lim.max_pixels && w > 16 && h > 9) {
                w /= 2;
                h /= 2;
            }
            s->state.scene.cam.width = (uint32_t)w;
            s->state.scene.cam.height = (uint32_t)h;
            bt_info("default scene reduced to %llux%llu to fit --max-pixels",
                    (unsigned long long)w, (unsigned long long)h);
        }
    }

    int rc = 1;
    if (setup_signals(s, err) != 0 || open_listener(s, err) != 0) {
        bt_error("%s", err);
        goto out;
    }
    if (o->modbus && open_modbus(s, err) != 0) {
        bt_error("%s", err);
        goto out;
    }
    if (o->http && bt_server_open_http(s, err) != 0) {
        bt_error("%s", err);
        goto out;
    }
    /* both ports are bound: root is no longer needed, and no worker exists yet */
    if (geteuid() == 0 && o->user) {
        if (bt_priv_drop(o->user, err) != 0) {
            bt_error("%s", err);
            goto out;
        }
        bt_info("dropped root: running as %s (uid %u, gid %u)", o->user, (unsigned)getuid(),
                (unsigned)getgid());
    } else if (geteuid() == 0) {
        bt_warn("RUNNING AS ROOT: the server and every worker keep full privileges; "
                "start it with --user NAME to drop them after binding");
    } else if (o->user) {
        bt_warn("--user %s ignored: not started as root (running as uid %u)", o->user,
                (unsigned)geteuid());
    }
    if (bt_pool_init(&s->pool, o->workers, &s->lim, o->cpu_affinity, err) != 0) {
        bt_error("%s", err);
        goto out;
    }
    bt_state_planes(&s->state, s->pool.shm.rgb, s->pool.shm.depth, s->pool.shm.runs,
                    s->pool.shm.linear);
    s->ncpu = (int)sysconf(_SC_NPROCESSORS_ONLN);
    if (o->port_file && write_port_file(s, err) != 0) {
        bt_error("%s", err);
        goto out;
    }
    bt_info("listening proto=%s modbus=%s http=%s workers=%d max-pixels=%llu max-clients=%d "
            "frame-timeout=%d idle-timeout=%d request-timeout=%d max-output-bytes=%llu token=%s",
            s->listen_addr, s->mb ? bt_mb_addr(s->mb) : "off",
            s->http ? bt_http_addr(s->http) : "off", o->workers,
            (unsigned long long)o->max_pixels, o->max_clients, o->frame_timeout_ms,
            o->idle_timeout_ms, o->request_timeout_ms, (unsigned long long)s->max_output,
            o->token_len ? "required" : "none");
    rc = loop(s);
    bt_info("stopped: %llu frames, %llu clients served", (unsigned long long)s->c.frames,
            (unsigned long long)s->c.clients_total);
out:
    while (s->clients)
        bt_client_free(s, s->clients);
    bt_mb_free(s->mb);
    s->mb = NULL;
    bt_http_free(s->http);
    s->http = NULL;
    if (s->busy)
        bt_fr_free(&s->fr);
    if (s->pool.n)
        bt_pool_stop(&s->pool, BT_SRV_WORKER_GRACE_MS);
    bt_server_forget_depth(s);
    for (int i = 0; i < BT_SRV_SPARES; i++)
        if (s->bspare[i].data)
            munmap(s->bspare[i].data, s->bspare[i].map);
    if (s->lfd >= 0)
        close(s->lfd);
    if (o->port_file && s->port > 0 && rc == 0)
        unlink(o->port_file);
    bt_state_free(&s->state);
    if (s->sig_r >= 0)
        close(s->sig_r);
    if (s->sig_w >= 0)
        close(s->sig_w);
    return rc;
}
