/* conn.c - one client connection: its input and output buffers, the
 * request parser, and the replies that need no worker.
 *
 * Input: a fixed buffer holds at most one whole request (BT_HDR_SIZE +
 * BT_MAX_REQUEST); bt_hdr_parse bounds every length before anything else
 * looks at it.  Output: a bt_buf capped at one max FRAME plus
 * BT_SRV_OUT_LOW; the next request is parsed only while less than
 * BT_SRV_OUT_LOW is unsent, so a client that pipelines but does not read
 * stops being served (and after BT_SRV_SEND_STALL_MS is dropped) instead of
 * growing the buffer.
 */
#define _GNU_SOURCE
#include "server/server.h"

#include <errno.h>
#include <poll.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <unistd.h>

#include "proto/token.h"
#include "server/sock.h"

/* ---- blobs: planes kept once for every connection still sending them -- */

static size_t page_round(size_t n)
{
    size_t pg = 4096;
    return (n + pg - 1) / pg * pg;
}

/* A blob of len bytes (one reference), from a spare mapping when one is big
 * enough (its pages are already faulted in), else a fresh one: a mapping of
 * its own when it is over BT_SRV_OUT_KEEP (freeing it gives the pages back
 * at once), from the heap when smaller. */
static bt_blob *blob_new(bt_server *s, size_t len)
{
    bt_blob *b = calloc(1, sizeof *b);
    if (!b)
        return NULL;
    int best = -1;
    for (int i = 0; i < BT_SRV_SPARES; i++)
        if (len > BT_SRV_OUT_KEEP && s->bspare[i].data && s->bspare[i].map >= len &&
            (best < 0 || s->bspare[i].map < s->bspare[best].map))
            best = i;
    if (best >= 0) {
        b->data = s->bspare[best].data;
        b->map = s->bspare[best].map;
        s->bspare[best].data = NULL;
        s->bspare[best].map = 0;
    } else if (len <= BT_SRV_OUT_KEEP) { /* small: the heap reuses it without a fault */
        b->map = len ? len : 1;
        b->data = malloc(b->map);
        if (!b->data) {
            free(b);
            return NULL;
        }
    } else {
        b->map = page_round(len);
        void *m = mmap(NULL, b->map, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
        if (m == MAP_FAILED) {
            free(b);
            return NULL;
        }
        b->data = m;
    }
    b->refs = 1;
    b->len = len;
    s->blob_bytes += b->map;
    return b;
}

/* Drops one reference; the last one frees it, its mapping kept as a spare
 * when it is big and bigger than the smallest spare. */
static void blob_unref(bt_server *s, bt_blob *b)
{
    if (!b || --b->refs > 0)
        return;
    s->blob_bytes -= b->map;
    if (b->map > BT_SRV_OUT_KEEP) {
        int k = 0;
        for (int i = 1; i < BT_SRV_SPARES; i++)
            if (s->bspare[i].map < s->bspare[k].map)
                k = i;
        if (s->bspare[k].map < b->map) {
            if (s->bspare[k].data)
                munmap(s->bspare[k].data, s->bspare[k].map);
            s->bspare[k].data = b->data;
            s->bspare[k].map = b->map;
            b->data = NULL;
        }
    }
    if (b->data && b->map > BT_SRV_OUT_KEEP)
        munmap(b->data, b->map);
    else
        free(b->data);
    free(b);
}

/* ---- a connection's segments ------------------------------------------- */

static size_t segs_left(const bt_client *c)
{
    size_t n = 0;
    for (int k = c->seg_i; k < c->nseg; k++)
        n += c->seg[k].len;
    return n - c->seg_off;
}

size_t bt_client_pending(const bt_client *c)
{
    return c->out.len - c->out_off + (c->nseg ? segs_left(c) : 0);
}

/* c's segments are done with (sent, copied or dropped). */
static void segs_done(bt_server *s, bt_client *c)
{
    if (!c->nseg)
        return;
    for (int k = 0; k < c->nseg; k++) {
        blob_unref(s, c->seg[k].blob);
        c->seg[k].blob = NULL;
    }
    c->nseg = c->seg_i = 0;
    c->seg_off = 0;
    s->n_ext--;
}

int bt_client_detach(bt_server *s, bt_client *c)
{
    if (!c->nseg)
        return 0;
    size_t left = segs_left(c), tail = c->out.len - c->ext_at;
    char err[BT_ERR_LEN];
    if (bt_buf_reserve(&c->out, left, err) != 0) {
        bt_warn("client %llu: cannot keep its frame: %s", (unsigned long long)c->id, err);
        segs_done(s, c);
        c->state = BT_CS_DEAD;
        return -1;
    }
    uint8_t *at = c->out.data + c->ext_at;
    memmove(at + left, at, tail);
    for (int k = c->seg_i; k < c->nseg; k++) {
        size_t off = k == c->seg_i ? c->seg_off : 0;
        memcpy(at, c->seg[k].p + off, c->seg[k].len - off);
        at += c->seg[k].len - off;
    }
    c->out.len += left;
    segs_done(s, c);
    return 0;
}

/* 1 if p lies in [base, base + n). */
static int within(const uint8_t *p, const uint8_t *base, size_t n)
{
    return base && (uintptr_t)p >= (uintptr_t)base && (uintptr_t)p - (uintptr_t)base < n;
}

void bt_server_detach_frames(bt_server *s, const bt_planes *set)
{
    size_t n = 3 * s->pool.shm.slot_px; /* each plane, and its runs area */
    /* one blob per distinct stretch of the set (the raw plane, the runs),
       shared by every connection sending it */
    struct { const uint8_t *p; size_t len; bt_blob *b; } copy[2 * BT_SRV_SEGS];
    int ncopy = 0;
    for (bt_client *c = s->clients; c && s->n_ext > 0; c = c->next) {
        if (!c->nseg || c->state == BT_CS_DEAD)
            continue;
        for (int k = c->seg_i; k < c->nseg && c->nseg; k++) {
            bt_seg *g = &c->seg[k];
            if (g->blob || !(within(g->p, set->rgb, n) || within(g->p, set->runs, n) ||
                             within(g->p, set->linear, BT_LINEAR_PX * s->pool.shm.slot_px)))
                continue;
            bt_blob *b = NULL;
            for (int j = 0; j < ncopy && !b; j++)
                if (copy[j].p == g->p && copy[j].len == g->len)
                    b = copy[j].b;
            if (!b && ncopy < 2 * BT_SRV_SEGS && bt_server_output_fit(s, g->len, c) == 0 &&
                (b = blob_new(s, g->len)) != NULL) {
                memcpy(b->data, g->p, g->len);
                copy[ncopy].p = g->p;
                copy[ncopy].len = g->len;
                copy[ncopy++].b = b;
            }
            if (c->state == BT_CS_DEAD) /* dropped to make room */
                break;
            if (!b) {
                bt_client_detach(s, c); /* no blob: its own copy, or it is dropped */
                break;
            }
            b->refs++;
            g->blob = b;
            g->p = b->data;
        }
    }
    for (int j = 0; j < ncopy; j++) /* the table's own references */
        blob_unref(s, copy[j].b);
}

void bt_server_forget_depth(bt_server *s)
{
    blob_unref(s, s->depth_blob);
    s->depth_blob = NULL;
}

/* ---- the output budget ------------------------------------------------- */

uint64_t bt_server_output_bytes(const bt_server *s)
{
    uint64_t n = s->blob_bytes;
    for (int i = 0; i < BT_SRV_SPARES; i++)
        n += s->bspare[i].map;
    for (const bt_client *c = s->clients; c; c = c->next)
        n += c->out.cap;
    return n;
}

/* What c holds: its buffer, and its part of every blob it shares. */
static double charge(const bt_client *c)
{
    double n = (double)c->out.cap;
    for (int k = 0; k < c->nseg; k++)
        if (c->seg[k].blob)
            n += (double)c->seg[k].blob->map / (double)c->seg[k].blob->refs;
    return n;
}

/* Frees what c holds at once (it is closed at the end of the loop's turn). */
static void drop_output(bt_server *s, bt_client *c)
{
    segs_done(s, c);
    bt_buf_free(&c->out);
    c->out_off = 0;
    c->send_t0 = 0;
    c->state = BT_CS_DEAD;
}

int bt_server_output_fit(bt_server *s, size_t extra, bt_client *self)
{
    for (;;) {
        uint64_t total = bt_server_output_bytes(s) + extra;
        if (total <= s->max_output)
            return 0;
        int freed = 0;
        for (int i = 0; i < BT_SRV_SPARES; i++) {
            freed |= s->bspare[i].data != NULL;
            if (s->bspare[i].data)
                munmap(s->bspare[i].data, s->bspare[i].map);
            s->bspare[i].data = NULL;
            s->bspare[i].map = 0;
        }
        if (s->depth_blob && s->depth_blob->refs == 1) { /* nobody sends it */
            blob_unref(s, s->depth_blob);
            s->depth_blob = NULL;
            freed = 1;
        }
        if (freed)
            continue;
        bt_client *v = NULL;
        double most = 0;
        int n = 0;
        for (bt_client *c = s->clients; c; c = c->next) {
            if (c->state == BT_CS_DEAD || (c != self && bt_client_pending(c) == 0))
                continue;
            n++;
            double h = charge(c) + (c == self ? (double)extra : 0.0);
            if (!v || h > most || (h == most && c->last_progress < v->last_progress)) {
                v = c;
                most = h;
            }
        }
        double share = n ? (double)s->max_output / n : 0;
        if (!v || most <= share)
            return 0; /* nobody over its share: the rest is fixed cost */
        bt_warn("client %llu (%s) holds %.1f MB of output it has not taken, over its share of "
                "%.1f MB (--max-output-bytes %.1f MB over %d connections with output unsent); "
                "dropping it",
                (unsigned long long)v->id, v->peer, most / 1048576.0, share / 1048576.0,
                (double)s->max_output / 1048576.0, n);
        s->c.dropped_output++;
        drop_output(s, v);
        if (v == self)
            return -1;
    }
}

bt_client *bt_client_new(bt_server *s, int fd, const char *peer)
{
    bt_client *c = calloc(1, sizeof *c);
    if (!c)
        return NULL;
    c->fd = fd;
    c->id = ++s->next_id;
    snprintf(c->peer, sizeof c->peer, "%s", peer);
    bt_buf_init(&c->out, s->max_frame_bytes + BT_SRV_OUT_LOW + 65536);
    c->last_progress = c->last_active = c->last_request = bt_now_ms();
    c->next = s->clients;
    if (s->clients)
        s->clients->prev = c;
    s->clients = c;
    s->nclients++;
    s->c.clients_total++;
    return c;
}

void bt_client_free(bt_server *s, bt_client *c)
{
    if (c->queued)
        bt_server_dequeue(s, c);
    bt_server_cancel_frame(s, c, "client left");
    if (c->prev)
        c->prev->next = c->next;
    else
        s->clients = c->next;
    if (c->next)
        c->next->prev = c->prev;
    s->nclients--;
    if (c->refused)
        s->nrefused--;
    if (c->evicted)
        s->nevicted--;
    close(c->fd);
    c->out.len = c->out_off = 0;
    segs_done(s, c);
    bt_client_shed(s, c);
    bt_buf_free(&c->out);
    bt_debug("client %llu (%s) closed", (unsigned long long)c->id, c->peer);
    free(c);
}

void bt_client_shed(bt_server *s, bt_client *c)
{
    (void)s;
    if (c->out.len != 0 || c->out.cap <= BT_SRV_OUT_KEEP)
        return;
    /* frames' planes travel as segments (blobs keep their spares), so a big
       buffer was a one-off: give its memory back */
    bt_buf_free(&c->out);
}

/* A reply was appended to out, its header at out[before]: the stall clock
 * starts if out was empty, and the reply to a request that carried CLOSE
 * carries CLOSE too, the server closing after it (PROTOCOL.md 3). */
static void reply_appended(bt_client *c, size_t before)
{
    if (bt_client_pending(c) == c->out.len - before) /* was empty: the stall clock starts now */
        c->last_progress = bt_now_ms();
    if (c->close_req && c->out.len >= before + BT_HDR_SIZE) {
        _Static_assert(BT_HF_CLOSE == 1, "CLOSE is the low bit of the header's flags");
        c->out.data[before + 7] |= BT_HF_CLOSE; /* flags: u16, big-endian, at offset 6 */
        c->close_req = 0;
    }
}

static void send_error(bt_server *s, bt_client *c, uint32_t rid, uint16_t code, int close_after,
                       const char *msg)
{
    char err[BT_ERR_LEN];
    size_t before = c->out.len;
    close_after = close_after || bt_err_fatal(code);
    s->c.errors++;
    bt_debug("client %llu: ERROR %s: %s", (unsigned long long)c->id, bt_err_name(code), msg);
    if (bt_enc_error(&c->out, rid, close_after ? BT_HF_CLOSE : 0, code, msg, err) != 0) {
        bt_warn("client %llu: cannot queue an ERROR (%s); closing", (unsigned long long)c->id,
                err);
        c->state = BT_CS_DEAD;
        return;
    }
    reply_appended(c, before);
    if (close_after)
        c->state = BT_CS_CLOSING; /* what else is buffered is never read */
}

void bt_client_refuse(bt_server *s, bt_client *c, const char *why)
{
    send_error(s, c, 0, BT_E_BUSY, 1, why);
}

void bt_client_error(bt_server *s, bt_client *c, uint32_t rid, uint16_t code, const char *fmt, ...)
{
    char msg[BT_ERR_LEN];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    send_error(s, c, rid, code, 0, msg);
}

/* A reply failed to encode: only possible if the output cap is hit. */
static void enc_failed(bt_server *s, bt_client *c, const char *what, const char *err)
{
    bt_warn("client %llu: cannot queue %s (%s); closing", (unsigned long long)c->id, what, err);
    s->c.dropped_slow++;
    c->state = BT_CS_DEAD;
}

static void reply_scene(bt_server *s, bt_client *c, uint32_t rid)
{
    char err[BT_ERR_LEN];
    size_t before = c->out.len;
    if (bt_enc_scene_reply(&c->out, rid, s->state.generation, &s->state.scene, err) != 0)
        enc_failed(s, c, "SCENE", err);
    else
        reply_appended(c, before);
}

void bt_client_wake(bt_server *s, bt_client *c)
{
    if (c->state != BT_CS_WAIT)
        return;
    c->state = BT_CS_READY;
    reply_scene(s, c, c->rid);
}

int bt_server_reply_frame(bt_server *s, bt_client *c, uint32_t rid, uint32_t want)
{
    char err[BT_ERR_LEN];
    const bt_state *st = &s->state;
    bt_wire_stats ws;
    memset(&ws, 0, sizeof ws);
    ws.dispatch_ms = st->last_stage_ms[0];
    ws.render_ms = st->last_stage_ms[1];
    ws.merge_ms = st->last_stage_ms[2];
    ws.shade_ms = st->last_stage_ms[3];
    ws.total_ms = st->last_stage_ms[5];
    ws.samples = st->last_samples;
    ws.covered = st->last.stats.covered;
    ws.tiles = st->last_tiles;
    ws.workers = st->last_workers;
    uint32_t planes = want & (BT_PLANE_DEPTH | BT_PLANE_STATS | BT_PLANE_RUNS | BT_PLANE_LINEAR);
    size_t px = (size_t)st->last.width * st->last.height;
    const uint8_t *linear = bt_state_last_linear(st);
    if (!linear) /* a frame shaded for someone who did not ask (GET_LAST_FRAME) */
        planes &= ~BT_PLANE_LINEAR;
    const uint8_t *plane = st->last.rgb;
    size_t plane_len = 3 * px, runs_len = 0;
    if (planes & BT_PLANE_RUNS) {
        const uint8_t *runs = bt_state_last_runs(&s->state, &runs_len);
        if (runs) {
            plane = runs;
            plane_len = runs_len;
        } else {
            planes &= ~BT_PLANE_RUNS; /* no smaller: raw, which the client also reads */
        }
    }
    /* one set of segments per client at a time: an earlier one (a small
     * frame: requests are parsed only below BT_SRV_OUT_LOW unsent) is copied */
    if (c->nseg && bt_client_detach(s, c) != 0)
        return -1;
    bt_blob *db = NULL;
    if (planes & BT_PLANE_DEPTH) {
        /* encoded once per frame, shared by every reader of it */
        if (!s->depth_blob || s->depth_blob_frame != s->c.frames) {
            bt_server_forget_depth(s);
            if (bt_server_output_fit(s, 4 * px, c) != 0)
                return -1;
            bt_blob *b = blob_new(s, 4 * px);
            if (!b) {
                enc_failed(s, c, "FRAME", "no memory for its depth plane");
                return -1;
            }
            bt_buf view = {.data = b->data, .len = 0, .cap = b->map, .max = b->map};
            if (bt_enc_depth_plane(&view, st->last.depth, px, err) != 0) { /* cannot: it fits */
                blob_unref(s, b);
                enc_failed(s, c, "FRAME", err);
                return -1;
            }
            s->depth_blob = b;
            s->depth_blob_frame = s->c.frames;
        }
        db = s->depth_blob;
    }
    size_t before = c->out.len;
    if (bt_enc_frame_head(&c->out, rid, &st->last, planes, st->last_generation,
                          (planes & BT_PLANE_STATS) ? &ws : NULL, runs_len, err) != 0) {
        enc_failed(s, c, "FRAME", err);
        return -1;
    }
    c->ext_at = c->out.len;
    c->seg[0] = (bt_seg){plane, plane_len, NULL};
    c->nseg = 1;
    if (db) {
        db->refs++;
        c->seg[c->nseg++] = (bt_seg){db->data, 4 * px, db};
    }
    if (planes & BT_PLANE_LINEAR) /* where the shaders left it, like the RGB plane */
        c->seg[c->nseg++] = (bt_seg){linear, BT_LINEAR_PX * px, NULL};
    c->seg_i = 0;
    c->seg_off = 0;
    s->n_ext++;
    reply_appended(c, before);
    c->send_t0 = bt_now_ms();
    return 0;
}

/* ---- the requests: one function each ------------------------------------ */

/* The want bits a request of h's version may carry: version 3 had no
 * linear plane. */
static int want_known(const bt_hdr *h, uint32_t want, char err[BT_ERR_LEN])
{
    if ((want & BT_OUT_LINEAR) && h->version < BT_PROTO_LINEAR_VERSION)
        return bt_fail(err, "want bit 0x%x (LINEAR) needs protocol version %u, not %u",
                       BT_OUT_LINEAR, BT_PROTO_LINEAR_VERSION, h->version);
    return 0;
}

/* Each serves one decoded-to-be request of its type (payload p, h->len
 * bytes) and returns 0, or -1 with err set when the payload does not
 * decode (answered MALFORMED).  A reply goes through reply_appended. */
typedef int (*req_fn)(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                      char err[BT_ERR_LEN]);

static int req_hello(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                     char err[BT_ERR_LEN])
{
    bt_hello m;
    if (bt_dec_hello(p, h->len, &m, err) != 0)
        return -1;
    if (m.version < BT_PROTO_MIN_VERSION || m.version > BT_PROTO_VERSION) {
        /* as the header's version byte is refused (PROTOCOL.md 6.2) */
        char msg[BT_ERR_LEN];
        snprintf(msg, sizeof msg, "protocol version %u not supported (this side speaks %u..%u)",
                 m.version, BT_PROTO_MIN_VERSION, BT_PROTO_VERSION);
        send_error(s, c, h->rid, BT_E_BAD_VERSION, 1, msg);
        return 0;
    }
    if (s->o.token_len > 0) { /* a server without a token ignores one */
        uint8_t given[BT_MAX_TOKEN] = {0};
        size_t glen = m.token_len <= BT_MAX_TOKEN ? m.token_len : 0;
        memcpy(given, m.token, glen);
        c->authed = bt_token_equal(given, m.token_len, s->o.token, s->o.token_len);
        explicit_bzero(given, sizeof given);
        explicit_bzero(m.token, sizeof m.token);
        if (m.token_len > 0 && !c->authed) {
            s->c.auth_refused++;
            bt_warn("client %llu (%s): HELLO with a wrong token; closing",
                    (unsigned long long)c->id, c->peer);
            send_error(s, c, h->rid, BT_E_AUTH_FAILED, 1, "wrong token");
            return 0;
        }
    }
    bt_hello_ok ok;
    memset(&ok, 0, sizeof ok);
    ok.version = BT_PROTO_VERSION;
    ok.min_version = BT_PROTO_MIN_VERSION;
    ok.flags = (s->o.token_len ? BT_SRV_TOKEN_REQUIRED : 0u) | (c->authed ? BT_SRV_AUTHENTICATED : 0u);
    ok.max_width = s->lim.max_width;
    ok.max_height = s->lim.max_height;
    ok.max_pixels = s->lim.max_pixels;
    ok.max_request = BT_MAX_REQUEST;
    size_t before = c->out.len;
    if (bt_enc_hello_ok(&c->out, h->rid, &ok, err) != 0)
        enc_failed(s, c, "HELLO_OK", err);
    else
        reply_appended(c, before);
    return 0;
}

static int req_ping(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                    char err[BT_ERR_LEN])
{
    if (bt_dec_empty(p, h->len, err) != 0)
        return -1;
    size_t before = c->out.len;
    if (bt_enc_empty(&c->out, BT_MSG_PONG, h->rid, err) != 0)
        enc_failed(s, c, "PONG", err);
    else
        reply_appended(c, before);
    return 0;
}

/* c's scene, generation and want are filled: the frame queue takes it. */
static void queue_render(bt_server *s, bt_client *c, const bt_hdr *h, uint32_t want)
{
    if (s->stopping) {
        send_error(s, c, h->rid, BT_E_SHUTDOWN, 1, "server is stopping");
        return;
    }
    c->req_type = h->type;
    c->rid = h->rid;
    c->want = want;
    c->t_req = bt_now_ms();
    c->state = BT_CS_FRAME;
    bt_server_enqueue(s, c);
}

static int req_render(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                      char err[BT_ERR_LEN])
{
    uint32_t want;
    if (bt_dec_render(p, h->len, &want, &c->scene, err) != 0 || want_known(h, want, err) != 0)
        return -1;
    if (bt_scene_validate(&c->scene, &s->lim, err) != 0) {
        send_error(s, c, h->rid, BT_E_INVALID_SCENE, 0, err);
        return 0;
    }
    c->generation = 0;
    queue_render(s, c, h, want);
    return 0;
}

static int req_render_current(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                              char err[BT_ERR_LEN])
{
    uint32_t want;
    if (bt_dec_want(p, h->len, &want, err) != 0 || want_known(h, want, err) != 0)
        return -1;
    c->scene = s->state.scene;
    c->generation = s->state.generation;
    queue_render(s, c, h, want);
    return 0;
}

static int req_get_scene(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                         char err[BT_ERR_LEN])
{
    if (bt_dec_empty(p, h->len, err) != 0)
        return -1;
    reply_scene(s, c, h->rid);
    return 0;
}

static int req_set_scene(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                         char err[BT_ERR_LEN])
{
    bt_scene sc;
    if (bt_dec_set_scene(p, h->len, &sc, err) != 0)
        return -1;
    if (bt_state_set_scene(&s->state, &sc, err) != 0) {
        send_error(s, c, h->rid, BT_E_INVALID_SCENE, 0, err);
        return 0;
    }
    bt_info("scene set by client %llu: generation %u", (unsigned long long)c->id,
            s->state.generation);
    reply_scene(s, c, h->rid);
    return 0;
}

static int req_wait_scene(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                          char err[BT_ERR_LEN])
{
    uint32_t known, timeout_ms;
    if (bt_dec_wait_scene(p, h->len, &known, &timeout_ms, err) != 0)
        return -1;
    if (known != s->state.generation || timeout_ms == 0 || s->stopping) {
        reply_scene(s, c, h->rid);
        return 0;
    }
    c->req_type = h->type;
    c->rid = h->rid;
    c->generation = known;
    c->deadline = bt_now_ms() + timeout_ms;
    c->state = BT_CS_WAIT;
    return 0;
}

static int req_get_last_frame(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                              char err[BT_ERR_LEN])
{
    uint32_t want;
    if (bt_dec_want(p, h->len, &want, err) != 0 || want_known(h, want, err) != 0)
        return -1;
    if (!s->state.has_last)
        send_error(s, c, h->rid, BT_E_NO_FRAME, 0, "no frame rendered yet");
    else
        bt_server_reply_frame(s, c, h->rid, want);
    return 0;
}

static int req_stats(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p,
                     char err[BT_ERR_LEN])
{
    bt_stat_kv kv[64];
    if (bt_dec_empty(p, h->len, err) != 0)
        return -1;
    uint32_t n = bt_server_stats(s, kv, 64);
    size_t before = c->out.len;
    if (bt_enc_stats_reply(&c->out, h->rid, kv, n, err) != 0)
        enc_failed(s, c, "STATS_REPLY", err);
    else
        reply_appended(c, before);
    return 0;
}

/* The requests: their handler, and whether a token-protected server wants
 * the token first (what renders or changes state, PROTOCOL.md 6.1). */
static const struct {
    uint8_t type;
    uint8_t needs_token;
    req_fn serve;
} requests[] = {
    {BT_MSG_HELLO, 0, req_hello},
    {BT_MSG_PING, 0, req_ping},
    {BT_MSG_RENDER, 1, req_render},
    {BT_MSG_RENDER_CURRENT, 1, req_render_current},
    {BT_MSG_GET_SCENE, 0, req_get_scene},
    {BT_MSG_SET_SCENE, 1, req_set_scene},
    {BT_MSG_WAIT_SCENE, 0, req_wait_scene},
    {BT_MSG_GET_LAST_FRAME, 0, req_get_last_frame},
    {BT_MSG_STATS, 0, req_stats},
};

/* Serves one whole request whose header h passed bt_hdr_parse. */
static void serve(bt_server *s, bt_client *c, const bt_hdr *h, const uint8_t *p)
{
    s->c.requests++;
    bt_debug("client %llu: %s rid %u len %u", (unsigned long long)c->id, bt_msg_name(h->type),
             h->rid, h->len);
    size_t k = 0;
    while (k < sizeof requests / sizeof requests[0] && requests[k].type != h->type)
        k++;
    if (k == sizeof requests / sizeof requests[0]) { /* bt_hdr_parse lets none through */
        send_error(s, c, h->rid, BT_E_UNKNOWN_TYPE, 0, "not a request type");
        return;
    }
    if (requests[k].needs_token && s->o.token_len > 0 && !c->authed) {
        s->c.auth_refused++;
        send_error(s, c, h->rid, BT_E_AUTH_REQUIRED, 0,
                   "this server needs a token: send HELLO with it first (btclient --token-file)");
        return;
    }
    char err[BT_ERR_LEN];
    if (requests[k].serve(s, c, h, p, err) != 0)
        send_error(s, c, h->rid, BT_E_MALFORMED, 0, err);
}

void bt_client_process(bt_server *s, bt_client *c)
{
    while (c->state == BT_CS_READY && bt_client_pending(c) < BT_SRV_OUT_LOW) {
        bt_hdr h;
        uint16_t code = BT_E_MALFORMED;
        char err[BT_ERR_LEN];
        bt_parse r = bt_hdr_parse(c->in, c->in_len, BT_ROLE_SERVER, &h, &code, err);
        if (r == BT_PARSE_NEED_MORE)
            break;
        if (r == BT_PARSE_FATAL) {
            bt_info("client %llu (%s): %s; closing", (unsigned long long)c->id, c->peer, err);
            send_error(s, c, h.rid, code, 1, err);
            return;
        }
        size_t total = (size_t)BT_HDR_SIZE + h.len;
        if (total > sizeof c->in) { /* the codec's caps keep this from happening */
            send_error(s, c, h.rid, BT_E_TOO_BIG, 1, "request over the input buffer");
            return;
        }
        if (c->in_len < total)
            break;
        /* replies go in headers of the request's version (3 or 4: the
           codec accepted it), so a version 3 client reads them */
        c->out.version = h.version;
        if (r == BT_PARSE_OK && (h.flags & BT_HF_CLOSE))
            c->close_req = 1; /* its reply is the last message */
        if (r == BT_PARSE_SKIP)
            send_error(s, c, h.rid, code, 0, err);
        else
            serve(s, c, &h, c->in + BT_HDR_SIZE);
        memmove(c->in, c->in + total, c->in_len - total);
        c->in_len -= total;
        c->last_request = bt_now_ms();
        if (c->in_len > 0) /* the next request has begun */
            c->req_t0 = c->last_request;
        if (c->state == BT_CS_CLOSING)
            c->in_len = 0;
        if (r == BT_PARSE_OK && (h.flags & BT_HF_CLOSE)) {
            c->read_eof = 1; /* the peer says it sends nothing more */
            c->in_len = 0;
        }
    }
    if (c->read_eof && c->state == BT_CS_READY) {
        if (c->in_len > 0) {
            /* a whole header names the request cut off: its id goes back
               (PROTOCOL.md 6.9); before that there is none */
            bt_hdr h;
            uint32_t need = BT_HDR_SIZE, rid = 0;
            if (bt_hdr_parse(c->in, c->in_len, BT_ROLE_SERVER, &h, NULL, NULL) == BT_PARSE_OK) {
                need += h.len;
                rid = h.rid;
            }
            char msg[BT_ERR_LEN];
            snprintf(msg, sizeof msg, "truncated message: connection closed after %zu of %u bytes",
                     c->in_len, need);
            send_error(s, c, rid, BT_E_MALFORMED, 1, msg);
        } else if (bt_client_pending(c) == 0) {
            c->state = BT_CS_DEAD;
        } else {
            c->state = BT_CS_CLOSING;
        }
    }
}

short bt_client_events(const bt_server *s, const bt_client *c)
{
    (void)s;
    short ev = 0;
    switch (c->state) {
    case BT_CS_READY:
    case BT_CS_FRAME:
    case BT_CS_WAIT:
        if (!c->read_eof && c->in_len < sizeof c->in)
            ev |= POLLIN;
        if (bt_client_pending(c))
            ev |= POLLOUT;
        break;
    case BT_CS_CLOSING:
        if (bt_client_pending(c))
            ev |= POLLOUT;
        break;
    case BT_CS_LINGER:
        ev |= POLLIN;
        break;
    case BT_CS_DEAD:
        break;
    }
    return ev;
}

void bt_client_on_read(bt_server *s, bt_client *c)
{
    if (c->state == BT_CS_LINGER) {
        if (bt_sock_drain(c->fd) != BT_SOCK_AGAIN)
            c->state = BT_CS_DEAD;
        return;
    }
    if (c->read_eof)
        return;
    size_t before = c->in_len, got;
    bt_sock_rd r = bt_sock_read(c->fd, c->in, &c->in_len, sizeof c->in, &got);
    if (got > 0) {
        c->last_active = bt_now_ms();
        if (before == 0)
            c->req_t0 = c->last_active;
        s->c.bytes_in += got;
    }
    if (r == BT_SOCK_EOF) {
        c->read_eof = 1;
    } else if (r == BT_SOCK_ERROR) {
        bt_debug("client %llu: read: %s", (unsigned long long)c->id, strerror(errno));
        c->state = BT_CS_DEAD;
    }
}

void bt_client_on_write(bt_server *s, bt_client *c)
{
    while (bt_client_pending(c) > 0) {
        /* the stream in order: out up to the segments, the segments, the rest */
        struct iovec iov[2 + BT_SRV_SEGS];
        int k = 0;
        size_t cut = c->nseg ? c->ext_at : c->out.len;
        if (c->out_off < cut)
            iov[k++] = (struct iovec){c->out.data + c->out_off, cut - c->out_off};
        if (c->nseg) {
            for (int j = c->seg_i; j < c->nseg; j++) {
                size_t off = j == c->seg_i ? c->seg_off : 0;
                iov[k++] = (struct iovec){(void *)(c->seg[j].p + off), c->seg[j].len - off};
            }
            if (c->out.len > cut)
                iov[k++] = (struct iovec){c->out.data + cut, c->out.len - cut};
        }
        struct msghdr mh = {.msg_iov = iov, .msg_iovlen = (size_t)k};
        ssize_t n = sendmsg(c->fd, &mh, MSG_NOSIGNAL | MSG_DONTWAIT);
        if (n > 0) {
            s->c.bytes_out += (uint64_t)n;
            c->last_progress = bt_now_ms();
            size_t m = (size_t)n, a = c->out_off < cut ? cut - c->out_off : 0;
            size_t t = a < m ? a : m;
            c->out_off += t;
            m -= t;
            while (c->nseg && m > 0 && c->seg_i < c->nseg) {
                size_t e = c->seg[c->seg_i].len - c->seg_off;
                t = e < m ? e : m;
                c->seg_off += t;
                m -= t;
                if (c->seg_off == c->seg[c->seg_i].len) {
                    c->seg_i++;
                    c->seg_off = 0;
                }
            }
            if (c->nseg && c->seg_i == c->nseg)
                segs_done(s, c); /* the rest of out follows on from cut */
            c->out_off += m;
            continue;
        }
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK))
            return;
        bt_debug("client %llu: send: %s", (unsigned long long)c->id, strerror(errno));
        c->state = BT_CS_DEAD;
        return;
    }
    /* drained: reuse the buffer from the start */
    segs_done(s, c); /* (only empty ones can be left) */
    c->out.len = 0;
    c->out_off = 0;
    c->last_active = bt_now_ms();
    bt_client_shed(s, c);
    if (c->send_t0 > 0) {
        s->stage_ms[4] = bt_now_ms() - c->send_t0;
        c->send_t0 = 0;
    }
    if (c->state == BT_CS_CLOSING) {
        shutdown(c->fd, SHUT_WR);
        c->state = BT_CS_LINGER;
        c->deadline = bt_now_ms() + BT_SRV_LINGER_MS;
    }
}
