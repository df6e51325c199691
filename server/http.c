/* http.c - the HTTP door over libmicrohttpd, driven from the poll loop (http.h). */
#define _GNU_SOURCE
#include "server/http.h"

#include <errno.h>
#include <microhttpd.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include "proto/token.h"
#include "server/httpscene.h"
#include "server/img.h"
#include "server/listen.h"
#include "server/log.h"
#include "worker/err.h"

#define BOUNDARY "btframe"
#define STREAM_BLOCK 32768

/* One encoded stream part (boundary, headers, JPEG), shared by its viewers. */
typedef struct part {
    size_t refs;
    uint64_t seq;
    size_t len;
    uint8_t data[];
} part;

/* A /stream.mjpg response: where it is in which part. */
typedef struct viewer {
    struct bt_http *h;
    struct MHD_Connection *conn;
    part *cur;
    size_t off;
    int waiting; /* suspended until a newer part */
    struct viewer *prev, *next;
} viewer;

typedef enum { RQ_NEW = 0, RQ_QUEUED, RQ_RENDERING, RQ_READY } rq_state;

/* One request (MHD's con_cls). */
typedef struct hreq {
    struct bt_http *h;
    struct MHD_Connection *conn;
    int snapshot, png;
    rq_state state;
    bt_scene scene;
    uint32_t generation;
    unsigned status;              /* once READY */
    uint8_t *img;
    size_t img_len;
    char msg[BT_ERR_LEN];
    struct hreq *qnext;
    char *body;                   /* PUT: at most BT_HS_MAX_JSON bytes */
    size_t body_len;
} hreq;

struct bt_http {
    bt_http_opts o;
    bt_http_host host;
    struct MHD_Daemon *d;
    int lfd, port;
    char addr[80];
    double mhd_due;               /* MHD's own deadline (ms, bt_now_ms), -1 none */
    int resumed;                  /* MHD_run again in the next turn, whatever poll says: a
                                     connection was resumed (that does not wake the epoll
                                     descriptor here), or one closed */
    hreq *qhead, *qtail;
    int nq;
    int inflight;                 /* 0 none, 1 a snapshot, 2 a stream frame */
    hreq *inflight_req;           /* the snapshot's request (NULL once it left) */
    uint32_t inflight_gen;
    int prev_stream;              /* the door's last frame was a stream frame */
    viewer *viewers;
    part *latest;                 /* the newest part (one reference) */
    uint64_t next_seq;
    uint32_t stream_gen;          /* generation of the last stream frame asked for */
    double next_stream_t;         /* no stream frame before this (--http-max-fps) */
    bt_http_counters c;
};

void bt_http_opts_default(bt_http_opts *o)
{
    memset(o, 0, sizeof *o);
    o->bind = "127.0.0.1";
    o->port = BT_HTTP_DEFAULT_PORT;
    o->max_clients = BT_HTTP_DEFAULT_MAX_CLIENTS;
    o->max_fps = BT_HTTP_DEFAULT_MAX_FPS;
}

const bt_http_counters *bt_http_counts(const bt_http *h) { return &h->c; }
int bt_http_port(const bt_http *h) { return h->port; }
const char *bt_http_addr(const bt_http *h) { return h->addr; }

static void unref(part *p)
{
    if (p && --p->refs == 0)
        free(p);
}

/* ---- replies ------------------------------------------------------------ */

/* Queues status with data (taken: freed by MHD) of type. */
static enum MHD_Result reply(bt_http *h, struct MHD_Connection *conn, unsigned status,
                             const char *type, void *data, size_t len)
{
    struct MHD_Response *rs = MHD_create_response_from_buffer(len, data, MHD_RESPMEM_MUST_FREE);
    if (!rs) {
        free(data);
        return MHD_NO;
    }
    MHD_add_response_header(rs, MHD_HTTP_HEADER_CONTENT_TYPE, type);
    MHD_add_response_header(rs, MHD_HTTP_HEADER_CACHE_CONTROL, "no-store");
    if (status == MHD_HTTP_UNAUTHORIZED)
        MHD_add_response_header(rs, MHD_HTTP_HEADER_WWW_AUTHENTICATE, "Bearer realm=\"btserver\"");
    if (status == MHD_HTTP_METHOD_NOT_ALLOWED)
        MHD_add_response_header(rs, MHD_HTTP_HEADER_ALLOW, "GET, HEAD");
    enum MHD_Result ok = MHD_queue_response(conn, status, rs);
    MHD_destroy_response(rs);
    if (status < 600)
        h->c.by_code[status]++;
    return ok;
}

/* A one-line text/plain reply. */
static enum MHD_Result reply_text(bt_http *h, struct MHD_Connection *conn, unsigned status,
                                  const char *fmt, ...) __attribute__((format(printf, 4, 5)));
static enum MHD_Result reply_text(bt_http *h, struct MHD_Connection *conn, unsigned status,
                                  const char *fmt, ...)
{
    char *msg = NULL;
    va_list ap;
    va_start(ap, fmt);
    int n = vasprintf(&msg, fmt, ap);
    va_end(ap);
    if (n < 0)
        return MHD_NO;
    msg = realloc(msg, (size_t)n + 2);
    if (!msg)
        return MHD_NO;
    msg[n] = '\n';
    return reply(h, conn, status, "text/plain; charset=utf-8", msg, (size_t)n + 1);
}

/* ---- the page ------------------------------------------------------------- */

/* The image starts as a snapshot and turns into the stream once the page
 * has loaded: a stream never ends, so a page holding it never fires its
 * load event (a headless browser's screenshot waits for that). */

static const char index_html[] =
    "<!doctype html>\n<html><head><meta charset=\"utf-8\">\n"
    "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
    "<title>btserver</title>\n<style>\n"
    "body{font:14px sans-serif;margin:0;background:#222;color:#ddd}\n"
    "img{display:block;max-width:100%;height:auto;background:#000}\n"
    "table{border-collapse:collapse;margin:4px}td{padding:1px 6px;vertical-align:top}\n"
    "td:first-child{color:#999}\n</style></head><body>\n"
    "<img id=\"live\" src=\"/frame.jpg\" alt=\"live frame\">\n"
    "<table id=\"counters\"></table><table id=\"scene\"></table>\n<script>\n"
    "function rows(id, o){var t=document.getElementById(id),h='';\n"
    " for(var k in o){var v=o[k];if(typeof v==='object')v=JSON.stringify(v);\n"
    "  h+='<tr><td>'+k+'</td><td>'+String(v).replace(/</g,'&lt;')+'</td></tr>';}\n"
    " t.innerHTML=h;}\n"
    "function tick(){\n"
    " fetch('/scene').then(function(r){return r.json();}).then(function(s){rows('scene',s);})\n"
    "  .catch(function(){});\n"
    " fetch('/metrics').then(function(r){return r.text();}).then(function(t){var o={};\n"
    "  t.split('\\n').forEach(function(l){var m=l.match(/^btserver_(frames_total|"
    "scene_generation|workers_alive|http_stream_parts_total) (\\S+)/);if(m)o[m[1]]=m[2];});\n"
    "  rows('counters',o);}).catch(function(){});}\n"
    "tick();setInterval(tick,2000);\n"
    "window.addEventListener('load',function(){\n"
    " document.getElementById('live').src='/stream.mjpg';});\n"
    "</script></body></html>\n";

/* ---- routes that need no frame -------------------------------------------- */

static enum MHD_Result get_scene(bt_http *h, struct MHD_Connection *conn)
{
    size_t len;
    char *json = bt_hs_scene_json(&h->host.st->scene, &len);
    if (!json)
        return reply_text(h, conn, MHD_HTTP_INTERNAL_SERVER_ERROR, "out of memory");
    return reply(h, conn, MHD_HTTP_OK, "application/json", json, len);
}

/* 0 when the request may change the scene, else the refusal's status
 * with msg: --http-read-only 405, no token 401, a wrong one 403. */
static unsigned may_write(const bt_http *h, struct MHD_Connection *conn, char *msg, size_t cap)
{
    if (h->o.read_only) {
        snprintf(msg, cap, "PUT /scene: this server is read-only over HTTP (--http-read-only)");
        return MHD_HTTP_METHOD_NOT_ALLOWED;
    }
    if (!h->host.token_len)
        return 0;
    const char *a = MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_AUTHORIZATION);
    if (!a || strncasecmp(a, "Bearer ", 7) != 0) {
        snprintf(msg, cap, "PUT /scene: needs the token (Authorization: Bearer TOKEN)");
        return MHD_HTTP_UNAUTHORIZED;
    }
    a += 7;
    uint8_t tok[BT_MAX_TOKEN] = {0};
    size_t n = strlen(a);
    memcpy(tok, a, n < BT_MAX_TOKEN ? n : BT_MAX_TOKEN);
    if (n > BT_MAX_TOKEN || !bt_token_equal(tok, n, h->host.token, h->host.token_len)) {
        snprintf(msg, cap, "PUT /scene: wrong token");
        return MHD_HTTP_FORBIDDEN;
    }
    return 0;
}

/* 1 if a and b have the same fields (their JSON, numbers written to
 * round-trip, compared): a PUT that changes nothing keeps the generation. */
static int same_scene(const bt_scene *a, const bt_scene *b)
{
    size_t na, nb;
    char *ja = bt_hs_scene_json(a, &na), *jb = bt_hs_scene_json(b, &nb);
    int same = ja && jb && na == nb && memcmp(ja, jb, na) == 0;
    free(ja);
    free(jb);
    return same;
}

/* PUT /scene: called with each piece of the body, then once with none. */
static enum MHD_Result put_scene(bt_http *h, hreq *r, const char *data, size_t *size)
{
    if (*size) {
        if (r->body_len + *size > BT_HS_MAX_JSON)
            return reply_text(h, r->conn, MHD_HTTP_CONTENT_TOO_LARGE,
                              "PUT /scene: a body over %u bytes", BT_HS_MAX_JSON);
        if (!r->body && !(r->body = malloc(BT_HS_MAX_JSON)))
            return MHD_NO;
        memcpy(r->body + r->body_len, data, *size);
        r->body_len += *size;
        *size = 0;
        return MHD_YES;
    }
    char err[BT_ERR_LEN];
    bt_scene next;
    bt_state *st = h->host.st;
    if (bt_hs_json(r->body ? r->body : "", r->body_len, &st->scene, &st->lim, &next, err) != 0)
        return reply_text(h, r->conn, MHD_HTTP_BAD_REQUEST, "%s", err);
    if (!same_scene(&next, &st->scene) && bt_state_set_scene(st, &next, err) != 0)
        return reply_text(h, r->conn, MHD_HTTP_BAD_REQUEST, "%s", err);
    uint32_t gen = st->generation;
    char *body = NULL;
    int n = asprintf(&body, "{\"generation\": %u}\n", gen);
    if (n < 0)
        return MHD_NO;
    return reply(h, r->conn, MHD_HTTP_OK, "application/json", body, (size_t)n);
}

static enum MHD_Result get_metrics(bt_http *h, struct MHD_Connection *conn)
{
    size_t len;
    char *page = h->host.metrics(h->host.ctx, &len);
    if (!page)
        return reply_text(h, conn, MHD_HTTP_INTERNAL_SERVER_ERROR, "out of memory");
    return reply(h, conn, MHD_HTTP_OK, "text/plain; version=0.0.4; charset=utf-8", page, len);
}

static enum MHD_Result get_health(bt_http *h, struct MHD_Connection *conn)
{
    char why[160];
    int up = h->host.healthy(h->host.ctx, why, sizeof why);
    return reply_text(h, conn, up ? MHD_HTTP_OK : MHD_HTTP_SERVICE_UNAVAILABLE, "%s", why);
}

/* ---- snapshots ------------------------------------------------------------ */

typedef struct qargs {
    const char *k[BT_HS_MAX_KEYS + 1];
    const char *v[BT_HS_MAX_KEYS + 1];
    size_t n;
} qargs;

static enum MHD_Result take_arg(void *cls, enum MHD_ValueKind kind, const char *key,
                                const char *value)
{
    (void)kind;
    qargs *q = cls;
    if (q->n > BT_HS_MAX_KEYS)
        return MHD_NO; /* one over the cap is enough to refuse */
    q->k[q->n] = key;
    q->v[q->n++] = value;
    return MHD_YES;
}

/* GET /frame.png or /frame.jpg: the scene checked, the request queued for
 * the pool and suspended until its frame is encoded. */
static enum MHD_Result frame_request(bt_http *h, hreq *r, int png)
{
    qargs q;
    q.n = 0;
    MHD_get_connection_values(r->conn, MHD_GET_ARGUMENT_KIND, take_arg, &q);
    char err[BT_ERR_LEN];
    bt_state *st = h->host.st;
    if (bt_hs_query(q.k, q.v, q.n, &st->scene, &st->lim, &r->scene, err) != 0)
        return reply_text(h, r->conn, MHD_HTTP_BAD_REQUEST, "%s", err);
    if (h->nq >= BT_HTTP_MAX_SNAPSHOTS)
        return reply_text(h, r->conn, MHD_HTTP_SERVICE_UNAVAILABLE,
                          "%d snapshots already wait for the renderer; try again", h->nq);
    r->snapshot = 1;
    r->png = png;
    r->generation = q.n ? 0 : st->generation;
    r->state = RQ_QUEUED;
    if (h->qtail)
        h->qtail->qnext = r;
    else
        h->qhead = r;
    h->qtail = r;
    h->nq++;
    MHD_suspend_connection(r->conn);
    return MHD_YES;
}

static void unqueue(bt_http *h, hreq *r)
{
    hreq **pp = &h->qhead, *prev = NULL;
    while (*pp && *pp != r) {
        prev = *pp;
        pp = &(*pp)->qnext;
    }
    if (!*pp)
        return;
    *pp = r->qnext;
    if (h->qtail == r)
        h->qtail = prev;
    r->qnext = NULL;
    h->nq--;
}

/* The frame's image, or its failure, for r (then resumed). */
static void snapshot_done(bt_http *h, hreq *r, const bt_frame *f, uint16_t code, const char *err)
{
    char e[BT_ERR_LEN];
    r->state = RQ_READY;
    if (f) {
        r->img = r->png ? bt_img_png(f->rgb, f->width, f->height, &r->img_len, e)
                        : bt_img_jpeg(f->rgb, f->width, f->height, BT_IMG_JPEG_QUALITY,
                                      &r->img_len, e);
        r->status = r->img ? MHD_HTTP_OK : MHD_HTTP_INTERNAL_SERVER_ERROR;
        if (!r->img)
            snprintf(r->msg, sizeof r->msg, "%s", e);
        h->c.snapshots++;
    } else {
        r->status = code == BT_E_CANNOT_RENDER   ? MHD_HTTP_UNPROCESSABLE_CONTENT
                    : code == BT_E_INVALID_SCENE ? MHD_HTTP_BAD_REQUEST
                    : code == BT_E_TIMEOUT       ? MHD_HTTP_GATEWAY_TIMEOUT
                    : code == BT_E_SHUTDOWN      ? MHD_HTTP_SERVICE_UNAVAILABLE
                                                 : MHD_HTTP_INTERNAL_SERVER_ERROR;
        snprintf(r->msg, sizeof r->msg, "%s: %s", bt_err_name(code), err ? err : "");
    }
    MHD_resume_connection(r->conn);
    h->resumed = 1;
}

static enum MHD_Result snapshot_reply(bt_http *h, hreq *r)
{
    if (r->state != RQ_READY)
        return MHD_YES; /* not resumed by us: nothing to say yet */
    if (r->status != MHD_HTTP_OK)
        return reply_text(h, r->conn, r->status, "%s", r->msg);
    uint8_t *img = r->img;
    r->img = NULL;
    return reply(h, r->conn, MHD_HTTP_OK, r->png ? "image/png" : "image/jpeg", img, r->img_len);
}

/* ---- the stream ------------------------------------------------------------ */

/* MHD wants bytes of v's stream: from its part, or the newest part once
 * it has sent its own; with none newer it is suspended until one comes. */
static ssize_t stream_read(void *cls, uint64_t pos, char *buf, size_t max)
{
    (void)pos;
    viewer *v = cls;
    bt_http *h = v->h;
    if (!v->cur || v->off == v->cur->len) {
        part *p = h->latest;
        if (!p || (v->cur && p->seq <= v->cur->seq)) {
            v->waiting = 1;
            MHD_suspend_connection(v->conn);
            return 0;
        }
        if (v->cur) {
            h->c.stream_skipped += p->seq - v->cur->seq - 1;
            unref(v->cur);
        }
        p->refs++;
        v->cur = p;
        v->off = 0;
    }
    size_t n = v->cur->len - v->off;
    if (n > max)
        n = max;
    memcpy(buf, v->cur->data + v->off, n);
    v->off += n;
    return (ssize_t)n;
}

static void stream_free(void *cls)
{
    viewer *v = cls;
    bt_http *h = v->h;
    if (v->prev)
        v->prev->next = v->next;
    else
        h->viewers = v->next;
    if (v->next)
        v->next->prev = v->prev;
    unref(v->cur);
    h->c.viewers--;
    free(v);
}

static enum MHD_Result stream_request(bt_http *h, hreq *r)
{
    if (h->c.viewers >= h->o.max_clients)
        return reply_text(h, r->conn, MHD_HTTP_SERVICE_UNAVAILABLE, "too many viewers");
    viewer *v = calloc(1, sizeof *v);
    if (!v)
        return MHD_NO;
    v->h = h;
    v->conn = r->conn;
    struct MHD_Response *rs =
        MHD_create_response_from_callback(MHD_SIZE_UNKNOWN, STREAM_BLOCK, stream_read, v, stream_free);
    if (!rs) {
        free(v);
        return MHD_NO;
    }
    v->next = h->viewers;
    if (h->viewers)
        h->viewers->prev = v;
    h->viewers = v;
    h->c.viewers++;
    MHD_add_response_header(rs, MHD_HTTP_HEADER_CONTENT_TYPE,
                            "multipart/x-mixed-replace; boundary=" BOUNDARY);
    MHD_add_response_header(rs, MHD_HTTP_HEADER_CACHE_CONTROL, "no-store");
    enum MHD_Result ok = MHD_queue_response(r->conn, MHD_HTTP_OK, rs);
    MHD_destroy_response(rs);
    h->c.by_code[MHD_HTTP_OK]++;
    return ok;
}

/* A stream frame: one part for every viewer, the waiting ones resumed. */
static void stream_done(bt_http *h, const bt_frame *f, uint32_t gen)
{
    char err[BT_ERR_LEN], head[200];
    size_t jlen;
    double t0 = bt_now_ms();
    uint8_t *jpg = bt_img_jpeg(f->rgb, f->width, f->height, BT_IMG_JPEG_QUALITY, &jlen, err);
    if (!jpg) {
        bt_warn("http: stream frame: %s", err);
        return;
    }
    h->c.jpeg_ms = bt_now_ms() - t0;
    int hl = snprintf(head, sizeof head,
                      "--" BOUNDARY "\r\nContent-Type: image/jpeg\r\nContent-Length: %zu\r\n"
                      "X-Scene-Generation: %u\r\n\r\n",
                      jlen, gen);
    part *p = malloc(sizeof *p + (size_t)hl + jlen + 2);
    if (!p) {
        free(jpg);
        return;
    }
    p->refs = 1;
    p->seq = ++h->next_seq;
    p->len = (size_t)hl + jlen + 2;
    memcpy(p->data, head, (size_t)hl);
    memcpy(p->data + hl, jpg, jlen);
    memcpy(p->data + hl + jlen, "\r\n", 2);
    free(jpg);
    unref(h->latest);
    h->latest = p;
    h->c.stream_parts++;
    for (viewer *v = h->viewers; v; v = v->next)
        if (v->waiting) {
            v->waiting = 0;
            MHD_resume_connection(v->conn);
            h->resumed = 1;
        }
}

/* ---- the access handler ----------------------------------------------------- */

static enum MHD_Result route_get(bt_http *h, hreq *r, const char *url)
{
    if (strcmp(url, "/") == 0) {
        char *page = strdup(index_html);
        if (!page)
            return MHD_NO;
        return reply(h, r->conn, MHD_HTTP_OK, "text/html; charset=utf-8", page, strlen(page));
    }
    if (strcmp(url, "/frame.png") == 0 || strcmp(url, "/frame.jpg") == 0)
        return frame_request(h, r, url[7] == 'p');
    if (strcmp(url, "/stream.mjpg") == 0)
        return stream_request(h, r);
    if (strcmp(url, "/scene") == 0)
        return get_scene(h, r->conn);
    if (strcmp(url, "/metrics") == 0)
        return get_metrics(h, r->conn);
    if (strcmp(url, "/healthz") == 0)
        return get_health(h, r->conn);
    return reply_text(h, r->conn, MHD_HTTP_NOT_FOUND,
                      "no such page (/, /frame.png, /frame.jpg, /stream.mjpg, /scene, /metrics, "
                      "/healthz)");
}

static enum MHD_Result on_request(void *cls, struct MHD_Connection *conn, const char *url,
                                  const char *method, const char *version, const char *data,
                                  size_t *size, void **con_cls)
{
    (void)version;
    bt_http *h = cls;
    hreq *r = *con_cls;
    int put = strcmp(method, MHD_HTTP_METHOD_PUT) == 0;
    if (!r) {
        if (!(r = calloc(1, sizeof *r)))
            return MHD_NO;
        r->h = h;
        r->conn = conn;
        *con_cls = r;
        h->c.requests++;
        if (put && strcmp(url, "/scene") == 0) {
            char msg[160];
            unsigned no = may_write(h, conn, msg, sizeof msg);
            return no ? reply_text(h, conn, no, "%s", msg) : MHD_YES; /* the body comes next */
        }
    }
    if (r->snapshot)
        return snapshot_reply(h, r);
    if (put && strcmp(url, "/scene") == 0)
        return put_scene(h, r, data, size);
    if (strcmp(method, MHD_HTTP_METHOD_GET) != 0 && strcmp(method, MHD_HTTP_METHOD_HEAD) != 0)
        return reply_text(h, conn, MHD_HTTP_METHOD_NOT_ALLOWED, "%s: only GET and HEAD here "
                          "(and PUT /scene)", method);
    return route_get(h, r, url);
}

static void on_completed(void *cls, struct MHD_Connection *conn, void **con_cls,
                         enum MHD_RequestTerminationCode toe)
{
    (void)conn, (void)toe;
    bt_http *h = cls;
    hreq *r = *con_cls;
    if (!r)
        return;
    if (r->state == RQ_QUEUED)
        unqueue(h, r);
    if (h->inflight_req == r)
        h->inflight_req = NULL; /* its frame is still rendered, and dropped */
    free(r->img);
    free(r->body);
    free(r);
    *con_cls = NULL;
}

static void on_connection(void *cls, struct MHD_Connection *conn, void **socket_ctx,
                          enum MHD_ConnectionNotificationCode toe)
{
    (void)conn, (void)socket_ctx;
    bt_http *h = cls;
    h->c.connections += toe == MHD_CONNECTION_NOTIFY_STARTED ? 1 : -1;
    /* a slot freed: at the connection limit libmicrohttpd took its listener
     * out of its epoll set, and puts it back only in its next run */
    if (toe == MHD_CONNECTION_NOTIFY_CLOSED)
        h->resumed = 1;
}

static void on_log(void *cls, const char *fmt, va_list ap)
{
    (void)cls;
    char line[512];
    vsnprintf(line, sizeof line, fmt, ap);
    size_t n = strlen(line);
    while (n && line[n - 1] == '\n')
        line[--n] = '\0';
    bt_debug("http: %s", line);
}

/* ---- the door ---------------------------------------------------------------- */

bt_http *bt_http_new(const bt_http_opts *o, const bt_http_host *host, char err[BT_ERR_LEN])
{
    bt_http *h = calloc(1, sizeof *h);
    if (!h) {
        bt_fail(err, "http: out of memory");
        return NULL;
    }
    h->o = *o;
    h->host = *host;
    h->lfd = -1;
    h->mhd_due = -1;
    return h;
}

int bt_http_listen(bt_http *h, char err[BT_ERR_LEN])
{
    h->lfd = bt_listen(h->o.bind, h->o.port, 64, "http ", &h->port, h->addr, sizeof h->addr, err);
    if (h->lfd < 0)
        return -1;
    h->d = MHD_start_daemon(
        MHD_USE_EPOLL | MHD_ALLOW_SUSPEND_RESUME | MHD_USE_ERROR_LOG, 0, NULL, NULL, on_request, h,
        MHD_OPTION_LISTEN_SOCKET, (MHD_socket)h->lfd,
        MHD_OPTION_CONNECTION_LIMIT, (unsigned)h->o.max_clients,
        MHD_OPTION_CONNECTION_TIMEOUT, (unsigned)BT_HTTP_TIMEOUT_S,
        MHD_OPTION_CONNECTION_MEMORY_LIMIT, (size_t)BT_HTTP_MEMORY,
        MHD_OPTION_NOTIFY_COMPLETED, on_completed, h,
        MHD_OPTION_NOTIFY_CONNECTION, on_connection, h,
        MHD_OPTION_EXTERNAL_LOGGER, on_log, h,
        MHD_OPTION_END);
    if (!h->d) {
        int e = errno;
        bt_fail(err, "http: libmicrohttpd would not start on %s", h->addr);
        close(h->lfd);
        h->lfd = -1;
        errno = e ? e : EINVAL;
        return -1;
    }
    return 0;
}

void bt_http_stop(bt_http *h)
{
    if (h->d) {
        /* a suspended connection left at stop is a libmicrohttpd panic */
        for (viewer *v = h->viewers; v; v = v->next)
            if (v->waiting) {
                v->waiting = 0;
                MHD_resume_connection(v->conn);
            }
        for (hreq *r = h->qhead; r; r = r->qnext)
            MHD_resume_connection(r->conn);
        if (h->inflight_req)
            MHD_resume_connection(h->inflight_req->conn);
        h->inflight_req = NULL;
        MHD_stop_daemon(h->d); /* closes the listener too */
        h->d = NULL;
    } else if (h->lfd >= 0) {
        close(h->lfd);
    }
    h->lfd = -1;
}

void bt_http_free(bt_http *h)
{
    if (!h)
        return;
    bt_http_stop(h);
    unref(h->latest);
    free(h);
}

/* A stream frame is owed: viewers, and a generation they have not seen. */
static int stream_owed(const bt_http *h)
{
    return h->c.viewers > 0 && (!h->latest || h->stream_gen != h->host.st->generation);
}

size_t bt_http_poll_fill(bt_http *h, struct pollfd *pfd, double now, double *deadline)
{
    if (!h->d)
        return 0;
    const union MHD_DaemonInfo *di = MHD_get_daemon_info(h->d, MHD_DAEMON_INFO_EPOLL_FD);
    MHD_UNSIGNED_LONG_LONG ms;
    h->mhd_due = MHD_get_timeout(h->d, &ms) == MHD_YES ? now + (double)ms : -1;
    if (h->resumed)
        h->mhd_due = now;
    if (h->mhd_due >= 0 && (*deadline < 0 || h->mhd_due < *deadline))
        *deadline = h->mhd_due;
    if (!h->inflight && stream_owed(h) && (*deadline < 0 || h->next_stream_t < *deadline))
        *deadline = h->next_stream_t;
    pfd[0] = (struct pollfd){di->epoll_fd, POLLIN, 0};
    return 1;
}

void bt_http_poll_done(bt_http *h, const struct pollfd *pfd, size_t n, double now)
{
    if (!h->d || !n)
        return;
    if ((pfd[0].revents & POLLIN) || h->resumed || (h->mhd_due >= 0 && now >= h->mhd_due)) {
        h->resumed = 0;
        MHD_run(h->d);
    }
}

int bt_http_take_render(bt_http *h, double now, bt_scene *scene, uint32_t *generation)
{
    if (h->inflight || !h->d)
        return 0;
    int stream = stream_owed(h) && now >= h->next_stream_t;
    if (h->qhead && (!stream || h->prev_stream)) {
        hreq *r = h->qhead;
        unqueue(h, r);
        r->state = RQ_RENDERING;
        h->inflight = 1;
        h->inflight_req = r;
        h->prev_stream = 0;
        *scene = r->scene;
        *generation = r->generation;
        return 1;
    }
    if (!stream)
        return 0;
    h->inflight = 2;
    h->prev_stream = 1;
    h->inflight_gen = h->stream_gen = h->host.st->generation;
    h->next_stream_t = now + 1000.0 / h->o.max_fps;
    *scene = h->host.st->scene;
    *generation = h->inflight_gen;
    return 1;
}

void bt_http_render_done(bt_http *h, const bt_frame *f, uint16_t code, const char *err)
{
    int kind = h->inflight;
    h->inflight = 0;
    if (kind == 1 && h->inflight_req) {
        hreq *r = h->inflight_req;
        h->inflight_req = NULL;
        snapshot_done(h, r, f, code, err);
    } else if (kind == 2 && f) {
        stream_done(h, f, h->inflight_gen);
    } else if (kind == 2) {
        bt_warn("http: stream frame of generation %u failed: %s", h->inflight_gen, err ? err : "");
    }
}
