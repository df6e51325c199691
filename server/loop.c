/* loop.c - the poll loop: listener, self-pipe for signals, worker channels,
 * client sockets; the frame queue and the frame in the pool; shutdown. */
#define _GNU_SOURCE
#include "server/server.h"
#include "server/listen.h"
#include "server/priv.h"
#include "server/sock.h"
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
        bt_fail(err, "pipe2: %s", strerror(errno));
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
            bt_fail(err, "sigaction: %s", strerror(errno));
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
        bt_fail(err, "port file name too long");
        return -1;
    }
    FILE *f = fopen(tmp, "w");
    if (!f) {
        bt_fail(err, "open %.200s: %s", tmp, strerror(errno));
        return -1;
    }
    fprintf(f, "proto=%d\n", s->port);
    if (s->mb)
        fprintf(f, "modbus=%d\n", bt_mb_port(s->mb));
    if (s->http)
        fprintf(f, "http=%d\n", bt_http_port(s->http));
    if (fclose(f) != 0 || rename(tmp, s->o.port_file) != 0) {
        bt_fail(err, "write %.200s: %s", s->o.port_file, strerror(errno));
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
        if (bt_pool_owes(&s->pool, i, s->fl.fr.id, s->fl.fr.round))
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
    if (s->fl.fr.round == 0)
        return 0;
    int owed = round_owed(s);
    for (uint32_t j = 0; j < s->fl.fr.nmap; j++) {
        int o = bt_pool_owner(&s->pool, j);
        if (o < 0 ? owed : bt_pool_owes(&s->pool, o, s->fl.fr.id, s->fl.fr.round))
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
    if (s->fl.stage != BT_FL_RENDER || round_open(s) || s->fl.fr.ndone == s->fl.fr.ntiles)
        return;
    for (int i = 0; i < s->pool.n; i++)
        nup += (up[i] = bt_pool_up(&s->pool, i));
    if (nup == 0)
        return;
    uint32_t n = bt_fr_round(&s->fl.fr, tiles, cost);
    bt_pool_publish(&s->pool, s->fl.fr.id, s->fl.fr.round, tiles, cost, s->fl.fr.map, n, up);
    s->fl.t_round = bt_now_ms();
    if (s->fl.fr.round == 1)
        s->fl.t_disp = s->fl.t_round; /* the render stage starts with the first job */
    int order[BT_POOL_MAX_WORKERS];
    for (int k = 0, m = bt_pool_wake_order(&s->pool, order); k < m; k++)
        if (up[order[k]])
            bt_pool_send_frame(&s->pool, order[k], &s->fl.fr.view.s, s->fl.fr.id, s->fl.fr.round);
    if (s->fl.fr.round > 1)
        bt_debug("frame %u: round %u with %u tiles", s->fl.fr.id, s->fl.fr.round, n);
}

/* Plans a frame of scene for client c (NULL: the Modbus render coil, the
 * current scene) and starts its first round.  Returns 0, or the bt_errcode
 * to answer with (err set). */
static uint16_t begin_frame(bt_server *s, bt_client *c, const bt_scene *scene, double t_req,
                            uint32_t generation, char err[BT_ERR_LEN])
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
    if (bt_fr_plan(&s->fl.fr, &v, s->frame_seq, s->pool.n, err) != 0)
        return BT_E_INTERNAL;
    bt_fl_begin(&s->fl, c, t0, t_req, generation,
                s->o.frame_timeout_ms > 0 ? t0 + s->o.frame_timeout_ms : 0);
    bt_pool_begin_frame(&s->pool); /* the other buffer of every slot, clean */
    s->fl.t_disp = bt_now_ms(); /* if no worker is up yet, from now */
    start_round(s);
    return 0;
}

/* http hook: a frame the HTTP door wants (http.h), taken when the queue is
 * empty or had the last turn.  1 if one was taken (started or refused).
 * The flight counts it as a door's (no client, bt_flight.modbus set);
 * s->fr_http tells it from the render coil's. */
static int start_http_frame(bt_server *s)
{
    bt_scene scene;
    uint32_t gen;
    char err[BT_ERR_LEN];
    if (!s->http || s->stopping || (s->http_prev && s->qhead) ||
        !bt_http_take_render(s->http, bt_now_ms(), &scene, &gen))
        return 0;
    s->http_prev = 1;
    uint16_t code = begin_frame(s, NULL, &scene, bt_now_ms(), gen, err);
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
    while (!bt_fl_busy(&s->fl)) {
        if (s->mb && !s->stopping && (!s->mb_prev || !s->qhead) && bt_mb_take_render(s->mb)) {
            uint16_t code =
                begin_frame(s, NULL, &s->state.scene, bt_now_ms(), s->state.generation, err);
            s->mb_prev = 1;
            if (code == 0) {
                bt_debug("frame %u: %ux%u %s, %u tiles, for the modbus render coil", s->fl.fr.id,
                         s->fl.fr.view.width, s->fl.fr.view.height, bt_method_name(s->fl.fr.view.s.method),
                         s->fl.fr.ntiles);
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
        uint16_t code = begin_frame(s, c, &c->scene, c->t_req, c->generation, err);
        if (code != 0) {
            c->state = BT_CS_READY;
            bt_client_error(s, c, c->rid, code, "%s", err);
            bt_metrics_error(&s->met, code);
            s->more = 1;
            continue;
        }
        if (c->want & BT_OUT_LINEAR)
            bt_fl_want_linear(&s->fl);
        bt_debug("frame %u: %ux%u %s, %u tiles, for client %llu", s->fl.fr.id, s->fl.fr.view.width,
                 s->fl.fr.view.height, bt_method_name(s->fl.fr.view.s.method), s->fl.fr.ntiles,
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

/* The shade stage's plan: what the workers' buffers hold, which rows need
 * painting, who shades and where each band ends. */
typedef struct shade_plan {
    bt_fr_src src[BT_POOL_MAX_WORKERS];
    bt_rect need;                    /* this frame's rectangles and what the set painted last */
    uint32_t y0, rows;               /* need's rows */
    int order[BT_POOL_MAX_WORKERS], norder; /* the workers in wake order */
    int who[BT_POOL_MAX_WORKERS], nup; /* the workers that get a band */
    int bands;                       /* nup, and one for the parent if it takes one */
    uint32_t end[BT_FR_MAX_SHADERS]; /* band k ends at row y0 + end[k] */
    double *rowcost;                 /* prefix costs of need's rows (bands > 1) */
} shade_plan;

/* The workers' buffers as merge sources, and the rows they and the plane
 * set's last frame cover. */
static void shade_sources(bt_server *s, const bt_planes *out, shade_plan *p)
{
    const bt_view *v = &s->fl.fr.view;
    const bt_zbuf frame = {NULL, v->width, v->height};
    /* with the linear plane every pixel is painted (bt_fr_merge_shade) */
    p->need = bt_rect_clip(s->fl.linear ? bt_zbuf_full(&frame) : out->shown, bt_zbuf_full(&frame));
    for (int i = 0; i < s->pool.n; i++) {
        const bt_slotbuf *b = &s->pool.w[i].buf[s->pool.cur];
        p->src[i].zb = bt_pool_zbuf(&s->pool, i, s->pool.cur, v->width, v->height);
        p->src[i].rects = b->dirty;
        p->src[i].n = b->ndirty;
        for (int k = 0; k < b->ndirty; k++)
            p->need = bt_rect_union(p->need, bt_rect_clip(b->dirty[k], bt_zbuf_full(&frame)));
    }
    p->y0 = bt_rect_is_empty(p->need) ? 0 : (uint32_t)p->need.y0;
    p->rows = bt_rect_is_empty(p->need) ? 0 : (uint32_t)p->need.y1 - p->y0;
}

/* Who shades: every live worker when there is enough to paint, and the
 * parent while there is a core for it. */
static void shade_shaders(bt_server *s, shade_plan *p)
{
    const bt_view *v = &s->fl.fr.view;
    p->nup = 0;
    p->norder = bt_pool_wake_order(&s->pool, p->order);
    /* after a worker died shading this frame, the parent shades it alone:
       whatever killed it (a fault that follows the frame) cannot again */
    if ((uint64_t)p->rows * v->width >= SHADE_SPLIT_MIN_PX && !s->fl.parent_shades)
        for (int k = 0; k < p->norder; k++)
            if (bt_pool_up(&s->pool, p->order[k]))
                p->who[p->nup++] = p->order[k];
    /* The parent takes a band too only while there is a core for it: with
     * a worker on every core it would only slow one of them down. */
    int parent = p->nup == 0 || p->nup < s->ncpu;
    p->bands = p->nup + parent;
}

/* Bands of equal time: a row costs the width of the rectangles over it
 * (the samples to shade), plus a little for its background; each shader
 * gets a share of that cost in proportion to its measured speed (equal
 * shares until every one has been measured on frames of about this size).
 * The CPUs need not be equally fast, and the parent reads the workers'
 * samples from another core's cache. */
static void shade_cut(bt_server *s, shade_plan *p)
{
    static double rowcost[BT_WIRE_MAX_DIM + 1];
    p->rowcost = rowcost;
    if (p->bands <= 1) {
        p->end[0] = p->rows;
        return;
    }
    uint32_t rows = p->rows;
    memset(rowcost, 0, (rows + 1) * sizeof rowcost[0]);
    for (int i = 0; i < s->pool.n; i++)
        for (int k = 0; k < p->src[i].n; k++) {
            bt_rect r = bt_rect_clip(p->src[i].rects[k], p->need);
            if (bt_rect_is_empty(r))
                continue;
            rowcost[r.y0 - (int32_t)p->y0] += r.x1 - r.x0;
            rowcost[r.y1 - (int32_t)p->y0] -= r.x1 - r.x0;
        }
    double run = 0, acc = 0;
    for (uint32_t y = 0; y < rows; y++) { /* prefix: rowcost[y] = cost of rows [0, y) */
        run += rowcost[y];
        double c = run + 0.1 * (p->need.x1 - p->need.x0);
        rowcost[y] = acc;
        acc += c;
    }
    rowcost[rows] = acc;
    double weight[BT_FR_MAX_SHADERS];
    const bt_shade_rate *rate[BT_FR_MAX_SHADERS];
    for (int k = 0; k < p->bands; k++)
        rate[k] = &s->shade_rate[k < p->nup ? p->who[k] : s->pool.n];
    bt_shade_split(rate, p->bands, acc, s->fl.shade_area, weight);
    bt_fr_cut_bands(rowcost, rows, weight, p->bands, p->end);
}

/* The workers' SHADE jobs.  The bands cover every row, the first from row
 * 0 and the last to the bottom (rows outside need cost nothing to shade,
 * and little to code), so that their runs join into the frame's.  Returns
 * the first row left to the parent. */
static uint32_t shade_send(bt_server *s, const bt_planes *out, const shade_plan *p)
{
    bt_flight *fl = &s->fl;
    const bt_view *v = &fl->fr.view;
    uint32_t at = 0;
    fl->npieces = 0;
    for (int k = 0; k < p->nup; k++) {
        uint32_t e = k + 1 < p->bands ? p->y0 + p->end[k] : v->height;
        if (e > at && bt_pool_send_shade(&s->pool, p->who[k], &v->s, fl->fr.id, fl->fr.round,
                                         s->state.cur ^ 1, at, e, out->shown, fl->linear) != 0)
            e = at; /* gone: its rows fall to the next band */
        if (e > at) {
            fl->piece_of[p->who[k]] = fl->npieces;
            fl->pieces[fl->npieces++] = (bt_runs_piece){at, e, 0};
            if (p->bands > 1)
                fl->band_units[p->who[k]] = band_units(p->rowcost, p->rows, p->y0, at, e);
        }
        at = e;
    }
    /* the previous frame's samples, cleared by each worker after its rows
       (while the parent encodes and sends) */
    for (int k = 0; k < p->norder; k++)
        if (bt_pool_up(&s->pool, p->order[k]))
            bt_pool_clear_other(&s->pool, p->order[k]);
    return at;
}

/* The parent's band: rows [at, height), whatever was not handed out. */
static void shade_own(bt_server *s, bt_planes *out, const shade_plan *p, uint32_t at)
{
    bt_flight *fl = &s->fl;
    const bt_view *v = &fl->fr.view;
    if (p->bands > 1 && at < v->height)
        fl->band_units[s->pool.n] = band_units(p->rowcost, p->rows, p->y0, at, v->height);
    bt_rect shown = out->shown;
    double merge_ms = 0, shade_ms = 0, t_band = bt_now_ms();
    const bt_fr_out fo = bt_pool_fr_out(&s->pool, s->state.cur ^ 1, fl->linear);
    bt_fr_merge_shade(v, p->src, s->pool.n, s->pool.shm.scratch, &fo, at, v->height, &shown,
                      &merge_ms, &shade_ms, &fl->covered);
    if (at < v->height)
        fl->pieces[fl->npieces++] = (bt_runs_piece){
            at, v->height,
            bt_planes_code_rows(out->rgb, v->width, at, v->height, shown, out->runs)};
    fl->shown = bt_rect_union(fl->shown, shown);
    fl->merge_ms = merge_ms;
    if (fl->band_units[s->pool.n] > 0)
        bt_shade_rate_add(&s->shade_rate[s->pool.n], t_band - fl->t_shade,
                          fl->band_units[s->pool.n], bt_now_ms() - t_band, fl->shade_area);
}

/* Every tile is in: the shade stage.  The rows that need painting (this
 * frame's rectangles and what the plane set's last frame painted) are cut
 * into one band per live worker plus one for the parent; the workers get
 * SHADE jobs, the parent shades its band meanwhile, and the frame settles
 * when every worker has answered (finish_frame). */
static void begin_shade(bt_server *s)
{
    bt_fr *f = &s->fl.fr;
    const bt_view *v = &f->view;
    bt_planes *out = bt_state_next(&s->state, v->width, v->height);
    bt_fl_shade(&s->fl, out, bt_now_ms());
    /* the set about to be painted may still be on its way to a client */
    bt_server_detach_frames(s, out);
    out->has_linear = s->fl.linear;
    scratch_ready(s, (size_t)v->width * v->height);
    bt_pool_publish_rects(&s->pool);
    f->round++; /* the SHADE round: a late answer of the last render round is stale */

    shade_plan p;
    shade_sources(s, out, &p);
    shade_shaders(s, &p);
    for (int k = 0; k <= s->pool.n; k++)
        s->fl.band_units[k] = 0;
    s->fl.shade_area = (double)p.rows * v->width;
    shade_cut(s, &p);
    uint32_t at = shade_send(s, out, &p);
    shade_own(s, out, &p, at);
}

/* The shade stage went wrong (a worker died in it or failed its rows):
 * whatever the planes and the scratch hold is unknown, and once everyone
 * has answered the frame is shaded again, by the parent alone (unless it
 * failed meanwhile). */
static void shade_spoiled(bt_server *s)
{
    if (s->fl.stage == BT_FL_SHADE)
        bt_fl_spoil(&s->fl);
    s->scratch_ready = 0;
    if (s->fl.out)
        bt_planes_unknown(s->fl.out);
}

/* A worker's answer to the SHADE round. */
static void shade_answer(bt_server *s, int slot, const bt_job_done *d)
{
    if (d->rc != 0) {
        bt_warn("worker %d: shading frame %u failed: %s", slot, d->frame_id, d->err);
        shade_spoiled(s);
        return;
    }
    s->fl.shown = bt_rect_union(s->fl.shown, d->shown);
    s->fl.covered += d->st.covered;
    s->fl.pieces[s->fl.piece_of[slot]].len = (size_t)d->runs_len;
    if (s->fl.band_units[slot] > 0)
        bt_shade_rate_add(&s->shade_rate[slot], d->t_start - s->fl.t_shade, s->fl.band_units[slot],
                          d->t_done - d->t_start, s->fl.shade_area);
    if (d->merge_ms > s->fl.merge_ms)
        s->fl.merge_ms = d->merge_ms;
}

/* A frame shaded whole becomes the state's last frame, with its figures. */
static void publish_frame(bt_server *s)
{
    bt_flight *fl = &s->fl;
    bt_fr *f = &fl->fr;
    double merge_ms = fl->merge_ms, shade_ms = bt_now_ms() - fl->t_shade - merge_ms;
    fl->out->shown = fl->shown;
    bt_planes_join_runs(fl->out, fl->pieces, fl->npieces);
    bt_state_publish(&s->state);
    bt_server_forget_depth(s); /* the last frame's, encoded for its readers */
    bt_state *st = &s->state;
    st->last.stats = f->st;
    st->last.stats.covered = fl->covered;
    st->last.stats.shade_ms = shade_ms;
    st->has_last = 1;
    st->last_generation = fl->generation;
    st->last_samples = f->st.samples;
    st->last_tiles = f->ntiles;
    st->last_workers = (uint32_t)s->pool.n;
    s->stage_ms[0] = fl->t_disp - fl->t0;
    s->stage_ms[1] = fl->t_done - fl->t_disp;
    s->stage_ms[2] = merge_ms;
    s->stage_ms[3] = shade_ms;
    s->stage_ms[5] = bt_now_ms() - fl->t_req;
    memcpy(st->last_stage_ms, s->stage_ms, sizeof st->last_stage_ms);
    s->c.frames++;
    s->last_error = 0;
    bt_debug("frame %u done: dispatch %.2f render %.2f (workers busy %.2f) merge %.2f "
             "shade %.2f ms",
             f->id, s->stage_ms[0], s->stage_ms[1], f->st.sample_ms, merge_ms, shade_ms);
}

/* The code a failed frame is answered with. */
static uint16_t fail_code(bt_fl_why why, const char *err)
{
    if (why == BT_FL_TIMEOUT)
        return BT_E_TIMEOUT;
    /* a method's own refusal, from a worker */
    return bt_work_refused(err) ? BT_E_CANNOT_RENDER : BT_E_INTERNAL;
}

/* The frame is settled: every tile done and shaded (or the frame failed)
 * and no worker still owes an answer. */
static void finish_frame(bt_server *s)
{
    bt_flight *fl = &s->fl;
    int ok = fl->stage == BT_FL_SHADE;
    bt_fl_why why = fl->why;
    char err[BT_ERR_LEN];
    snprintf(err, sizeof err, "%s", fl->fr.err);
    if (!fl->t_done)
        fl->t_done = bt_now_ms();
    if (ok) {
        publish_frame(s);
        bt_metrics_frame(&s->met, s->stage_ms);
    } else {
        if (fl->out) /* half painted: nothing known of it */
            bt_planes_unknown(fl->out);
        if (why != BT_FL_CANCELLED) {
            bt_warn("frame %u failed: %s", fl->fr.id, err);
            s->last_error = fail_code(why, err);
        }
    }
    /* the buffers keep this frame's samples until the next frame's jobs
     * queue their CLEAR (bt_pool_send_frame) */
    bt_client *c = bt_fl_release(fl);
    int web = s->fr_http, modbus = fl->modbus && !web;
    bt_fl_end(fl);
    if (modbus) /* the render coil clears (unless it was set again meanwhile) */
        bt_mb_render_done(s->mb, ok);
    if (!ok && why != BT_FL_CANCELLED)
        bt_metrics_error(&s->met, s->last_error);
    s->fr_http = 0;
    if (web && s->http) /* http hook: encoded before the next frame starts */
        bt_http_render_done(s->http, ok ? &s->state.last : NULL, s->last_error, err);

    start_frame(s); /* the workers start on the next one while we encode this */

    if (c) {
        c->state = BT_CS_READY;
        if (ok)
            bt_server_reply_frame(s, c, c->rid, c->want);
        else if (s->stopping)
            bt_client_error(s, c, c->rid, BT_E_SHUTDOWN, "server is stopping");
        else if (fail_code(why, err) == BT_E_INTERNAL)
            bt_client_error(s, c, c->rid, BT_E_INTERNAL, "render failed: %s", err);
        else
            bt_client_error(s, c, c->rid, fail_code(why, err), "%s", err);
        if (serve_client(s, c))
            s->more = 1;
    }
}

void bt_server_cancel_frame(bt_server *s, const bt_client *c, const char *why)
{
    if (!c || s->fl.client != c)
        return;
    bt_fl_cancel(&s->fl, why);
    bt_pool_cancel(&s->pool); /* no more tiles for it; the running ones settle */
}

static int board_owner(void *ctx, uint32_t j) { return bt_pool_owner(ctx, j); }

static void on_worker_death(void *ctx, int slot)
{
    bt_server *s = ctx;
    bt_worker *w = &s->pool.w[slot];
    if (!bt_fl_busy(&s->fl))
        return;
    if (bt_fl_shade_round(&s->fl)) {
        /* Its buffer is about to be cleared, under the others' feet, and its
         * rows of the planes and the scratch may be half written: its tiles
         * are rendered again and every row shaded again (reshade). */
        bt_fr_lost(&s->fl.fr, slot, 0, board_owner, &s->pool);
        if (bt_fl_sync(&s->fl)) /* out of tries: the frame fails */
            bt_pool_cancel(&s->pool);
        shade_spoiled(s); /* either way, the planes and the scratch are unknown */
        return;
    }
    bt_fr_lost(&s->fl.fr, slot,
               w->owed > 0 && w->frame_id == s->fl.fr.id && w->round == s->fl.fr.round,
               board_owner, &s->pool);
    if (bt_fl_sync(&s->fl)) /* out of tries: the frame fails, the others stop taking tiles */
        bt_pool_cancel(&s->pool);
}

static void on_worker_readable(bt_server *s, int slot)
{
    bt_job_done d;
    int r;
    while ((r = bt_pool_recv(&s->pool, slot, &d)) == 1) {
        s->c.tiles += d.tiles;
        if (!bt_fl_busy(&s->fl) || d.frame_id != s->fl.fr.id || d.round != s->fl.fr.round) {
            bt_debug("worker %d: stale answer for frame %u round %u", slot, d.frame_id, d.round);
            continue;
        }
        if (bt_fl_shade_round(&s->fl)) {
            shade_answer(s, slot, &d);
            continue;
        }
        const bt_view *v = &s->fl.fr.view;
        for (uint32_t k = 0; k < d.nrects && k < BT_DIRTY_MAX; k++)
            bt_pool_dirty(&s->pool, slot, d.rects[k], v->width, v->height);
        for (uint32_t j = 0; j < s->fl.fr.nmap; j++)
            if (bt_pool_owner(&s->pool, j) == slot)
                bt_fr_took(&s->fl.fr, j, slot);
        bt_fr_add(&s->fl.fr, &d.st, d.rc, d.err);
        if (d.rc != 0 && s->fl.why != BT_FL_CANCELLED)
            bt_warn("worker %d: frame %u failed: %s", slot, d.frame_id, d.err);
        if (bt_fl_sync(&s->fl))
            bt_pool_cancel(&s->pool); /* the others stop taking tiles */
    }
}

/* No worker may still change the frame: every tile is done and none is
 * running (render stage), or every band is answered (shade stage), or the
 * frame failed and nobody owes it anything. */
static int frame_settled(const bt_server *s)
{
    if (!bt_fl_busy(&s->fl))
        return 0;
    if (!bt_fl_live(&s->fl) || bt_fl_shading(&s->fl)) /* tiles may be left untaken: wait for
                                                          every answer */
        return !round_owed(s);
    return s->fl.fr.ndone == s->fl.fr.ntiles && !round_open(s);
}

/* Moves a settled frame on: from rendering to shading, from shading back to
 * rendering (a worker died meanwhile), or to its reply. */
static void settle(bt_server *s)
{
    while (frame_settled(s)) {
        switch (s->fl.stage) {
        case BT_FL_RENDER:
            begin_shade(s);
            continue; /* settled at once if the parent shaded alone */
        case BT_FL_SHADE:
        case BT_FL_FAILED:
            finish_frame(s);
            return;
        case BT_FL_SPOILED:
            break;
        case BT_FL_IDLE:
            return;
        }
        bt_fl_rerender(&s->fl); /* its tiles go out again (start_round), then shade again */
        bt_info("frame %u: a worker died while shading; its tiles are rendered again and the "
                "parent shades the frame", s->fl.fr.id);
        if (s->fl.fr.ndone < s->fl.fr.ntiles)
            return;
    }
}

/* The frame in the pool missed --frame-timeout: it fails with
 * BT_E_TIMEOUT, no more tiles are handed out, and every worker that still
 * owes its round is killed (it may be stuck; the reap requeues nothing, the
 * frame being failed, and respawns it).  Nothing here waits. */
static void frame_timeout(bt_server *s, double now)
{
    if (!bt_fl_live(&s->fl) || s->fl.deadline <= 0 || now < s->fl.deadline)
        return;
    s->c.frame_timeouts++;
    bt_fl_fail(&s->fl, BT_FL_TIMEOUT,
               "frame %u not done within %d ms (--frame-timeout); its workers were restarted",
               s->fl.fr.id, s->o.frame_timeout_ms);
    bt_pool_cancel(&s->pool);
    for (int i = 0; i < s->pool.n; i++) {
        bt_worker *w = &s->pool.w[i];
        if (w->pid > 0 && bt_pool_owes(&s->pool, i, s->fl.fr.id, s->fl.fr.round)) {
            bt_warn("frame %u: deadline of %d ms passed; killing worker %d (pid %d)", s->fl.fr.id,
                    s->o.frame_timeout_ms, i, (int)w->pid);
            bt_pool_kill(&s->pool, i);
        }
    }
    /* The client is answered now, not when the killed workers have been
     * reaped: a process with a big buffer takes tens of ms to exit.  The
     * pool stays busy until they are. */
    bt_client *c = bt_fl_release(&s->fl);
    if (c) {
        c->state = BT_CS_READY;
        bt_client_error(s, c, c->rid, BT_E_TIMEOUT, "%s", s->fl.fr.err);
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
    KV("frame_in_flight", bt_fl_busy(&s->fl));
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
        char peer[64];
        int fd = bt_sock_accept(s->lfd, "proto", bt_now_ms(), &s->accept_paused_until, &ss, peer,
                                sizeof peer);
        if (fd < 0)
            return;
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
        bt_sock_nodelay(fd);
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
    for (int d = 0; d < s->ndoors; d++)
        s->doors[d].stop_listening(s->doors[d].ctx);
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
    if (bt_fl_busy(&s->fl))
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
    bt_client *c = s->fl.client;
    if (bt_fl_cancel(&s->fl, "the server stopped"))
        bt_pool_cancel(&s->pool);
    if (c) {
        c->state = BT_CS_READY;
        bt_warn("stopping: frame %u not done within %.0f s; dropping it (client %llu gets "
                "ERROR SHUTDOWN)",
                s->fl.fr.id, BT_SRV_SHUTDOWN_MS / 1000, (unsigned long long)c->id);
        bt_client_error(s, c, c->rid, BT_E_SHUTDOWN, "server is stopping: frame dropped");
    }
    for (c = s->clients; c; c = c->next)
        if (c->state != BT_CS_DEAD && bt_client_pending(c) > 0)
            bt_client_on_write(s, c);
}

/* ---- the Modbus door ------------------------------------------------- */

/* What the input registers show (modbus.h), fresh for every request. */
static void modbus_status(void *ctx, bt_mb_status *out)
{
    const bt_server *s = ctx;
    const bt_state *st = &s->state;
    out->rendering = bt_fl_busy(&s->fl);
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

int bt_server_add_door(bt_server *s, const bt_door *d)
{
    if (s->ndoors >= BT_SRV_MAX_DOORS)
        return -1;
    s->doors[s->ndoors++] = *d;
    return 0;
}

static size_t mb_poll_max(void *ctx) { return bt_mb_poll_max(ctx); }
static size_t mb_poll_fill(void *ctx, struct pollfd *pfd, double now, double *deadline)
{
    return bt_mb_poll_fill(ctx, pfd, now, deadline);
}
static void mb_poll_done(void *ctx, const struct pollfd *pfd, size_t n, double now)
{
    bt_mb_poll_done(ctx, pfd, n, now);
}
static void mb_stop_listening(void *ctx) { bt_mb_stop_listening(ctx); }

/* The door over s->state.  The default port being taken is not fatal (a
 * second server on this machine, e.g. in tests): it runs without the door. */
static int open_modbus(bt_server *s, char err[BT_ERR_LEN])
{
    s->mb = bt_mb_new(&s->o.mb, &s->state, modbus_status, s, err);
    if (!s->mb)
        return -1;
    if (bt_mb_listen(s->mb, err) == 0) {
        bt_door d = {"modbus", s->mb, mb_poll_max, mb_poll_fill, mb_poll_done, mb_stop_listening};
        return bt_server_add_door(s, &d);
    }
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

/* One turn's poll set: entry 0 the self-pipe, then the listener, the
 * workers and the clients (kind and ref say which), then each door's own
 * entries, in its own order. */
enum { K_SIG, K_LISTEN, K_WORKER, K_CLIENT, K_DOOR };

typedef struct poll_set {
    size_t cap, n;
    struct pollfd *pfd;
    int *kind;
    void **ref;
    size_t door_at[BT_SRV_MAX_DOORS], door_n[BT_SRV_MAX_DOORS];
    double deadline;                 /* -1: none */
    int ready;                       /* poll's count */
} poll_set;

static void poll_set_free(poll_set *ps)
{
    free(ps->pfd);
    free(ps->kind);
    free(ps->ref);
}

static int poll_set_room(bt_server *s, poll_set *ps)
{
    size_t need = 2 + (size_t)s->pool.n + (size_t)s->nclients;
    for (int d = 0; d < s->ndoors; d++)
        need += s->doors[d].poll_max(s->doors[d].ctx);
    if (need <= ps->cap)
        return 0;
    ps->cap = need * 2;
    struct pollfd *pfd = realloc(ps->pfd, ps->cap * sizeof *pfd);
    if (pfd)
        ps->pfd = pfd;
    int *kind = realloc(ps->kind, ps->cap * sizeof *kind);
    if (kind)
        ps->kind = kind;
    void **ref = realloc(ps->ref, ps->cap * sizeof *ref);
    if (ref)
        ps->ref = ref;
    if (!pfd || !kind || !ref) {
        bt_error("out of memory for the poll set");
        return -1;
    }
    return 0;
}

static void poll_add(poll_set *ps, int fd, short ev, int kind, void *ref)
{
    ps->pfd[ps->n] = (struct pollfd){fd, ev, 0};
    ps->kind[ps->n] = kind;
    ps->ref[ps->n++] = ref;
}

static void poll_due(poll_set *ps, double t) { ps->deadline = min_deadline(ps->deadline, t); }

/* Phase 1: what to wait for, and until when.  Respawns workers that are
 * due (a frame waiting for them gets its round in this turn). */
static int phase_prepare(bt_server *s, poll_set *ps)
{
    if (poll_set_room(s, ps) != 0)
        return -1;
    double now = bt_now_ms();
    ps->n = 0;
    ps->deadline = -1;
    poll_add(ps, s->sig_r, POLLIN, K_SIG, NULL);
    if (s->lfd >= 0 && s->accept_paused_until <= now)
        poll_add(ps, s->lfd, POLLIN, K_LISTEN, NULL);
    else if (s->lfd >= 0)
        poll_due(ps, s->accept_paused_until);
    for (int i = 0; i < s->pool.n; i++)
        if (s->pool.w[i].fd >= 0)
            poll_add(ps, s->pool.w[i].fd, POLLIN, K_WORKER, &s->pool.w[i]);
    if (bt_fl_live(&s->fl) && s->fl.deadline > 0)
        poll_due(ps, s->fl.deadline);
    for (bt_client *c = s->clients; c; c = c->next) {
        poll_due(ps, idle_due(s, c));
        poll_due(ps, request_due(s, c));
        if (c->state == BT_CS_WAIT || c->state == BT_CS_LINGER)
            poll_due(ps, c->deadline);
        if (bt_client_pending(c))
            poll_due(ps, c->last_progress + BT_SRV_SEND_STALL_MS);
        short ev = bt_client_events(s, c);
        if (ev)
            poll_add(ps, c->fd, ev, K_CLIENT, c);
    }
    for (int d = 0; d < s->ndoors; d++) {
        ps->door_at[d] = ps->n;
        ps->door_n[d] = s->doors[d].poll_fill(s->doors[d].ctx, ps->pfd + ps->n, now, &ps->deadline);
        for (size_t k = 0; k < ps->door_n[d]; k++)
            ps->kind[ps->n + k] = K_DOOR;
        ps->n += ps->door_n[d];
    }
    int alive = bt_pool_alive(&s->pool);
    int respawn = bt_pool_respawn(&s->pool, now);
    if (respawn >= 0)
        poll_due(ps, now + respawn);
    /* Workers just forked: a frame waiting for them gets its round in this
     * turn (start_round below), not after whatever poll would sleep for
     * (with every worker respawned at once, that was the frame's deadline) */
    if (bt_pool_alive(&s->pool) > alive)
        s->more = 1;
    if (s->stopping)
        poll_due(ps, s->stop_deadline);
    for (int i = 0; i < s->pool.n; i++)
        if (s->pool.w[i].owed > 0)
            poll_due(ps, s->pool.w[i].owed_since + BT_SRV_ROUND_TIMEOUT_MS);
    return 0;
}

/* Phase 2: poll, not sleeping when some client has work left. */
static int phase_poll(bt_server *s, poll_set *ps)
{
    double now = bt_now_ms();
    int timeout = ps->deadline < 0 ? -1 : (int)ceil(ps->deadline - now);
    if ((ps->deadline >= 0 && timeout < 0) || s->more)
        timeout = 0;
    int pr = poll(ps->pfd, ps->n, timeout);
    if (pr < 0 && errno != EINTR) {
        bt_error("poll: %s", strerror(errno));
        return -1;
    }
    ps->ready = pr < 0 ? 0 : pr;
    return 0;
}

/* Phase 3: signals first (the self-pipe only wakes us, the flags say
 * what): dead workers are reaped, a stop begins. */
static void phase_signals(bt_server *s, const poll_set *ps)
{
    if (ps->ready > 0 && (ps->pfd[0].revents & POLLIN)) {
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
}

/* Phase 4: the sockets poll reported, then each door's. */
static void phase_io(bt_server *s, poll_set *ps)
{
    for (size_t k = 1; ps->ready > 0 && k < ps->n; k++) {
        short rev = ps->pfd[k].revents;
        if (!rev)
            continue;
        if (ps->kind[k] == K_LISTEN && s->lfd >= 0) {
            on_accept(s);
        } else if (ps->kind[k] == K_WORKER) {
            bt_worker *w = ps->ref[k];
            on_worker_readable(s, (int)(w - s->pool.w));
        } else if (ps->kind[k] == K_CLIENT) {
            bt_client *c = ps->ref[k];
            if (rev & (POLLIN | POLLHUP | POLLERR))
                bt_client_on_read(s, c);
            if ((rev & POLLOUT) && c->state != BT_CS_DEAD)
                bt_client_on_write(s, c);
            if (rev & POLLNVAL)
                c->state = BT_CS_DEAD;
        }
    }
    for (int d = 0; d < s->ndoors; d++) { /* each answers its requests, minds its timeouts */
        struct pollfd *p = ps->pfd + ps->door_at[d];
        if (ps->ready <= 0)
            for (size_t k = 0; k < ps->door_n[d]; k++)
                p[k].revents = 0;
        s->doors[d].poll_done(s->doors[d].ctx, p, ps->door_n[d], bt_now_ms());
    }
}

/* Why c is closed by the clock now, or NULL: a request not whole in time,
 * silence, output not taken. */
static const char *client_overdue(bt_server *s, bt_client *c, double now)
{
    double rq = request_due(s, c);
    if (rq >= 0 && now >= rq) {
        bt_info("client %llu (%s) sent %zu bytes of a request in %d ms (--request-timeout); "
                "closing",
                (unsigned long long)c->id, c->peer, c->in_len, s->o.request_timeout_ms);
        s->c.slow_request++;
        return "request";
    }
    double idle = idle_due(s, c);
    if (idle >= 0 && now >= idle) {
        bt_info("client %llu (%s) silent for %d ms (--idle-timeout); closing",
                (unsigned long long)c->id, c->peer, s->o.idle_timeout_ms);
        s->c.idle_closed++;
        return "idle";
    }
    if (bt_client_pending(c) && now - c->last_progress >= BT_SRV_SEND_STALL_MS) {
        bt_warn("client %llu (%s) took no output for %.0f s; dropping it",
                (unsigned long long)c->id, c->peer, BT_SRV_SEND_STALL_MS / 1000);
        s->c.dropped_slow++;
        return "stalled";
    }
    return NULL;
}

/* Phase 5: every client's requests, wake-ups and clocks; then the output
 * budget over all of them. */
static void phase_clients(bt_server *s)
{
    double now = bt_now_ms();
    s->more = 0;
    for (bt_client *c = s->clients; c; c = c->next) {
        if (c->state == BT_CS_DEAD)
            continue;
        if (c->state == BT_CS_WAIT && (c->generation != s->state.generation || now >= c->deadline))
            bt_client_wake(s, c);
        /* serve, write, and serve again: the write may have made room
         * for the next pipelined request, and no poll event would say so */
        if (serve_client(s, c))
            s->more = 1; /* its turn is over; poll without sleeping */
        if (c->state == BT_CS_LINGER && now >= c->deadline)
            c->state = BT_CS_DEAD;
        if (c->state != BT_CS_DEAD && client_overdue(s, c, now))
            c->state = BT_CS_DEAD;
    }
    /* replies of every size, added up: over --max-output-bytes, the
     * connection that holds the most is dropped */
    bt_server_output_fit(s, 0, NULL);
}

/* Phase 6: the frame in the pool moves on; the next one starts. */
static void phase_frames(bt_server *s)
{
    double now = bt_now_ms();
    for (int i = 0; i < s->pool.n; i++) {
        bt_worker *w = &s->pool.w[i];
        if (w->owed > 0 && w->pid > 0 && now - w->owed_since >= BT_SRV_ROUND_TIMEOUT_MS) {
            bt_warn("worker %d (pid %d) has not answered for %.0f s: killing it", i, (int)w->pid,
                    (now - w->owed_since) / 1000);
            bt_pool_kill(&s->pool, i);
            w->owed_since = now; /* once per timeout; the reap does the rest */
        }
    }
    frame_timeout(s, now);
    if (bt_fl_live(&s->fl) && !round_owed(s) && !bt_pool_viable(&s->pool))
        bt_fl_fail(&s->fl, BT_FL_ERROR, "no worker left (they exit with code %d)",
                   BT_WORKER_EXIT_FATAL);
    settle(s);
    start_frame(s);
    start_round(s); /* a lost worker's tiles, or workers back after a respawn */
    settle(s);      /* e.g. a frame cancelled before any tile ran */
}

/* Phase 7: the connections marked dead are freed. */
static void phase_close(bt_server *s)
{
    for (bt_client *c = s->clients, *nx; c; c = nx) {
        nx = c->next;
        if (c->state == BT_CS_DEAD)
            bt_client_free(s, c);
    }
}

/* The turns of the loop, as libuv's uv_run: each phase named, in order. */
static int loop(bt_server *s)
{
    poll_set ps = {0};
    int rc = 0;
    for (;;) {
        if (phase_prepare(s, &ps) != 0 || phase_poll(s, &ps) != 0) {
            rc = 1;
            break;
        }
        phase_signals(s, &ps);
        phase_io(s, &ps);
        phase_clients(s);
        phase_frames(s);
        phase_close(s);
        if (s->stopping && stop_done(s)) {
            stop_now(s);
            break;
        }
    }
    poll_set_free(&ps);
    return rc;
}

/* The server's limits and budgets from the options, and the state with a
 * default scene that fits them. */
static void server_init(bt_server *s, const bt_srv_opts *o)
{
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
        bt_info("default scene reduced to %llux%llu to fit --max-pixels", (unsigned long long)w,
                (unsigned long long)h);
    }
}

/* Both ports are bound: root is no longer needed, and no worker exists yet. */
static int drop_root(const bt_srv_opts *o, char err[BT_ERR_LEN])
{
    if (geteuid() == 0 && o->user) {
        if (bt_priv_drop(o->user, err) != 0)
            return -1;
        bt_info("dropped root: running as %s (uid %u, gid %u)", o->user, (unsigned)getuid(),
                (unsigned)getgid());
    } else if (geteuid() == 0) {
        bt_warn("RUNNING AS ROOT: the server and every worker keep full privileges; "
                "start it with --user NAME to drop them after binding");
    } else if (o->user) {
        bt_warn("--user %s ignored: not started as root (running as uid %u)", o->user,
                (unsigned)geteuid());
    }
    return 0;
}

/* Signals, the doors, the workers, the port file: in that order (the port
 * file says the server is ready).  0, or -1 with err. */
static int server_open(bt_server *s, char err[BT_ERR_LEN])
{
    const bt_srv_opts *o = &s->o;
    if (setup_signals(s, err) != 0 || open_listener(s, err) != 0)
        return -1;
    if (o->modbus && open_modbus(s, err) != 0)
        return -1;
    if (o->http && bt_server_open_http(s, err) != 0)
        return -1;
    if (drop_root(o, err) != 0)
        return -1;
    if (bt_pool_init(&s->pool, o->workers, &s->lim, o->cpu_affinity, err) != 0)
        return -1;
    bt_state_planes(&s->state, s->pool.shm.rgb, s->pool.shm.depth, s->pool.shm.runs,
                    s->pool.shm.linear);
    s->ncpu = (int)sysconf(_SC_NPROCESSORS_ONLN);
    if (o->port_file && write_port_file(s, err) != 0)
        return -1;
    bt_info("listening proto=%s modbus=%s http=%s workers=%d max-pixels=%llu max-clients=%d "
            "frame-timeout=%d idle-timeout=%d request-timeout=%d max-output-bytes=%llu token=%s",
            s->listen_addr, s->mb ? bt_mb_addr(s->mb) : "off",
            s->http ? bt_http_addr(s->http) : "off", o->workers,
            (unsigned long long)o->max_pixels, o->max_clients, o->frame_timeout_ms,
            o->idle_timeout_ms, o->request_timeout_ms, (unsigned long long)s->max_output,
            o->token_len ? "required" : "none");
    return 0;
}

/* Everything server_open made and the loop left, let go of (whatever got
 * made: it is also the cleanup of a failed start). */
static void server_close(bt_server *s, int rc)
{
    while (s->clients)
        bt_client_free(s, s->clients);
    bt_mb_free(s->mb);
    s->mb = NULL;
    bt_http_free(s->http);
    s->http = NULL;
    s->ndoors = 0;
    if (bt_fl_cancel(&s->fl, "the server stopped"))
        bt_pool_cancel(&s->pool);
    if (bt_fl_busy(&s->fl))
        bt_fl_end(&s->fl);
    if (s->pool.n)
        bt_pool_stop(&s->pool, BT_SRV_WORKER_GRACE_MS);
    bt_server_forget_depth(s);
    for (int i = 0; i < BT_SRV_SPARES; i++)
        if (s->bspare[i].data)
            munmap(s->bspare[i].data, s->bspare[i].map);
    if (s->lfd >= 0)
        close(s->lfd);
    if (s->o.port_file && s->port > 0 && rc == 0)
        unlink(s->o.port_file);
    bt_state_free(&s->state);
    if (s->sig_r >= 0)
        close(s->sig_r);
    if (s->sig_w >= 0)
        close(s->sig_w);
}

int bt_server_run(const bt_srv_opts *o)
{
    static bt_server srv; /* large (the pool table); one per process */
    bt_server *s = &srv;
    char err[BT_ERR_LEN];
    server_init(s, o);
    int rc = 1;
    if (server_open(s, err) != 0) {
        bt_error("%s", err);
    } else {
        rc = loop(s);
        bt_info("stopped: %llu frames, %llu clients served", (unsigned long long)s->c.frames,
                (unsigned long long)s->c.clients_total);
    }
    server_close(s, rc);
    return rc;
}
