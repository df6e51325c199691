/* net.c - the client side of the protocol over one TCP connection.
 *
 * The socket is non-blocking and every wait goes through poll() against a
 * deadline, so no call can outlive its timeout however the server trickles
 * or stalls.  Each call is one request and one reply; if anything goes
 * wrong mid-reply the byte stream can no longer be trusted, so the
 * connection is marked dead and later calls fail at once.
 */
#include "client/net.h"

#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "proto/proto.h"

struct bt_conn {
    int fd;
    int timeout_ms;      /* 0: no bound */
    uint32_t next_rid;
    uint32_t rid;        /* id of the request in out */
    int dead;            /* stream out of sync or closed: refuse further calls */
    bt_hello_ok server;  /* what the handshake learnt */
    bt_buf out;          /* one encoded request */
    bt_buf in;           /* one reply payload */
    bt_wire_frame *sink; /* set: a FRAME reply is decoded straight into it */
    bt_frame *over;      /* set (BT_WANT_OVER): the caller's last frame, decoded over */
    const uint8_t *last_rgb; /* the RGB plane of the last FRAME decoded, and the box */
    uint32_t last_lit[4];    /* outside which it is black (bt_runs_decode_over) */
};

/* ---- deadlines -------------------------------------------------------- */

/* Absolute deadline on the monotonic clock; negative means none. */
static double deadline_after(int timeout_ms)
{
    return timeout_ms > 0 ? bt_now_ms() + timeout_ms : -1.0;
}

/* bt_net_set_cancel's flag: a wait interrupted by a signal gives up once
 * it is raised. */
static const volatile sig_atomic_t *cancel_flag;

void bt_net_set_cancel(const volatile sig_atomic_t *flag)
{
    cancel_flag = flag;
}

static int cancelled(void)
{
    return cancel_flag && *cancel_flag;
}

/* Waits for ev on fd until the deadline.  0 when ready, -1 on timeout,
 * poll failure or cancellation. */
static int wait_fd(int fd, short ev, double deadline, const char *what, char *err)
{
    for (;;) {
        if (cancelled())
            return bt_fail(err, "interrupted %s", what);
        int ms = -1;
        if (deadline >= 0) {
            double left = deadline - bt_now_ms();
            if (left <= 0)
                return bt_fail(err, "timed out %s", what);
            ms = (int)left + 1;
        }
        struct pollfd pfd = {.fd = fd, .events = ev};
        int n = poll(&pfd, 1, ms);
        if (n < 0) {
            if (errno == EINTR)
                continue;
            return bt_fail(err, "poll: %s", strerror(errno));
        }
        if (n > 0)
            return 0; /* readiness or an error condition: the next call reports which */
    }
}

/* ---- address parsing -------------------------------------------------- */

/* Splits "HOST", "HOST:PORT", "[V6]:PORT", "[V6]" or a bare IPv6 literal
 * (two or more colons, so no port can be meant) into host and port. */
static int split_host_port(const char *hp, char *host, size_t hcap, char *port, size_t pcap,
                           char *err)
{
    const char *h = hp, *p = NULL;
    size_t hl;
    if (!hp || !*hp)
        return bt_fail(err, "empty server address");
    if (hp[0] == '[') {
        const char *close = strchr(hp, ']');
        if (!close)
            return bt_fail(err, "address \"%s\": '[' without ']'", hp);
        h = hp + 1;
        hl = (size_t)(close - h);
        if (close[1] == ':')
            p = close + 2;
        else if (close[1] != '\0')
            return bt_fail(err, "address \"%s\": junk after ']'", hp);
    } else {
        const char *c = strchr(hp, ':');
        if (c && !strchr(c + 1, ':')) {
            hl = (size_t)(c - hp);
            p = c + 1;
        } else {
            hl = strlen(hp);
        }
    }
    if (hl == 0)
        return bt_fail(err, "address \"%s\" has no host", hp);
    if (hl >= hcap)
        return bt_fail(err, "address \"%s\": host name too long", hp);
    memcpy(host, h, hl);
    host[hl] = '\0';
    if (!p) {
        snprintf(port, pcap, "%d", BT_DEFAULT_PORT);
        return 0;
    }
    char *end;
    errno = 0;
    long v = strtol(p, &end, 10);
    if (!*p || *end || errno || v < 1 || v > 65535)
        return bt_fail(err, "address \"%s\": port must be 1..65535", hp);
    snprintf(port, pcap, "%ld", v);
    return 0;
}

int bt_addr_check(const char *host_port, char err[BT_ERR_LEN])
{
    char host[256], port[8];
    return split_host_port(host_port, host, sizeof host, port, sizeof port, err);
}

/* Non-blocking connect bounded by the deadline.  Returns the fd or -1. */
static int connect_one(const struct addrinfo *ai, double deadline, char *err)
{
    int fd = socket(ai->ai_family, ai->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC,
                    ai->ai_protocol);
    if (fd < 0)
        return bt_fail(err, "socket: %s", strerror(errno));
    if (connect(fd, ai->ai_addr, ai->ai_addrlen) < 0) {
        if (errno != EINPROGRESS) {
            bt_fail(err, "connect: %s", strerror(errno));
            close(fd);
            return -1;
        }
        if (wait_fd(fd, POLLOUT, deadline, "connecting", err) < 0) {
            close(fd);
            return -1;
        }
        int soerr = 0;
        socklen_t sl = sizeof soerr;
        if (getsockopt(fd, SOL_SOCKET, SO_ERROR, &soerr, &sl) < 0)
            soerr = errno;
        if (soerr) {
            bt_fail(err, "connect: %s", strerror(soerr));
            close(fd);
            return -1;
        }
    }
    /* Requests are small and each waits for its reply: do not let Nagle
     * hold them back. */
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    return fd;
}

/* ---- byte I/O --------------------------------------------------------- */

static int send_all(bt_conn *c, const uint8_t *p, size_t n, double deadline, char *err)
{
    while (n > 0) {
        /* MSG_NOSIGNAL: a server that hung up must give an error, not SIGPIPE. */
        ssize_t k = send(c->fd, p, n, MSG_NOSIGNAL);
        if (k < 0) {
            if (errno == EINTR)
                continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                if (wait_fd(c->fd, POLLOUT, deadline, "sending the request", err) < 0)
                    return -1;
                continue;
            }
            return bt_fail(err, "send: %s", strerror(errno));
        }
        p += k;
        n -= (size_t)k;
    }
    return 0;
}

static int recv_some(bt_conn *c, uint8_t *p, size_t n, double deadline, const char *what,
                     char *err)
{
    for (;;) {
        ssize_t k = recv(c->fd, p, n, 0);
        if (k > 0)
            return (int)k;
        if (k == 0)
            return bt_fail(err, "server closed the connection %s", what);
        if (errno == EINTR)
            continue;
        if (errno != EAGAIN && errno != EWOULDBLOCK)
            return bt_fail(err, "recv: %s", strerror(errno));
        if (wait_fd(c->fd, POLLIN, deadline, what, err) < 0)
            return -1;
    }
}

static int recv_exact(bt_conn *c, uint8_t *p, size_t n, double deadline, const char *what,
                      char *err)
{
    while (n > 0) {
        int k = recv_some(c, p, n > INT32_MAX ? INT32_MAX : n, deadline, what, err);
        if (k < 0)
            return -1;
        p += k;
        n -= (size_t)k;
    }
    return 0;
}

/* Reads a payload of len bytes into c->in.  The buffer grows with what has
 * actually arrived (at most doubling), so a server that announces a huge
 * FRAME and sends nothing costs no memory. */
static int recv_payload(bt_conn *c, uint32_t len, double deadline, char *err)
{
    c->in.len = 0;
    c->in.max = len;
    while (c->in.len < len) {
        size_t chunk = len - c->in.len;
        size_t step = c->in.len > 65536 ? c->in.len : 65536;
        if (chunk > step)
            chunk = step;
        if (bt_buf_reserve(&c->in, chunk, err) < 0)
            return -1;
        int k = recv_some(c, c->in.data + c->in.len, chunk, deadline, "reading a reply", err);
        if (k < 0)
            return -1;
        c->in.len += (size_t)k;
    }
    return 0;
}

/* Frees what recv_frame allocated for wf, but not the caller's plane. */
static void drop_frame(bt_wire_frame *wf, uint8_t *reuse)
{
    if (wf->rgb == reuse)
        wf->rgb = NULL;
    bt_wire_frame_free(wf);
}

/* Reads a FRAME payload of len bytes into *wf without staging it: the head
 * is decoded from the first bytes, then each plane is received straight
 * into its own buffer (the bytes that came with the head first).  The
 * planes are allocated once the head agrees with len, which the header
 * parse has already held to the FRAME cap; pages no byte reached stay
 * untouched.  With BT_WANT_OVER the caller's plane of the same size is
 * decoded over instead (c->over), and c->last_rgb / last_lit say what it
 * then holds. */

static int recv_frame(bt_conn *c, uint32_t len, double deadline, bt_wire_frame *wf, char *err)
{
    char derr[BT_ERR_LEN];
    size_t pre = len < BT_FRAME_HEAD_MAX ? len : BT_FRAME_HEAD_MAX;
    size_t head;
    c->in.len = 0;
    c->in.max = pre;
    if (bt_buf_reserve(&c->in, pre, err) < 0 ||
        recv_exact(c, c->in.data, pre, deadline, "reading a frame", err) < 0)
        return -1;
    c->in.len = pre;
    if (bt_dec_frame_head(c->in.data, pre, len, wf, &head, derr) < 0)
        return bt_fail(err, "bad FRAME reply from server: %s", derr);
    size_t px = (size_t)wf->width * wf->height;
    int runs = (wf->planes & BT_PLANE_RUNS) != 0;
    /* the caller's last frame, when it is the size of this one */
    uint8_t *reuse = c->over && c->over->rgb && c->over->width == wf->width &&
                             c->over->height == wf->height
                         ? c->over->rgb
                         : NULL;
    uint32_t lit[4] = {0, 0, wf->width, wf->height};
    if (reuse && reuse == c->last_rgb)
        memcpy(lit, c->last_lit, sizeof lit);
    c->last_rgb = NULL; /* until this frame is whole */
    wf->rgb = reuse ? reuse : malloc(3 * px);
    wf->depth = (wf->planes & BT_PLANE_DEPTH) ? malloc(4 * px) : NULL;
    /* runs arrive into a buffer of their own (smaller than the plane, by
       the head's check), then expand into rgb; the linear plane too, then
       turns into floats */
    int lin = (wf->planes & BT_PLANE_LINEAR) != 0;
    uint8_t *coded = runs ? malloc(wf->runs_len) : NULL;
    uint8_t *wire = lin ? malloc(BT_LINEAR_PX * px) : NULL;
    if (lin) {
        wf->lin = malloc(3 * px * sizeof(float));
        wf->alpha = malloc(px * sizeof(float));
    }
    if (!wf->rgb || ((wf->planes & BT_PLANE_DEPTH) && !wf->depth) || (runs && !coded) ||
        (lin && (!wire || !wf->lin || !wf->alpha))) {
        drop_frame(wf, reuse);
        free(coded);
        free(wire);
        return bt_fail(err, "malloc for a %ux%u frame: %s", wf->width, wf->height, strerror(errno));
    }
    uint8_t *dst[3] = {runs ? coded : wf->rgb, (uint8_t *)wf->depth, wire};
    size_t dn[3] = {runs ? wf->runs_len : 3 * px, wf->depth ? 4 * px : 0,
                    lin ? BT_LINEAR_PX * px : 0},
           have = pre - head;
    const uint8_t *src = c->in.data + head;
    for (int k = 0; k < 3; k++) {
        if (dn[k] == 0)
            continue;
        size_t take = have < dn[k] ? have : dn[k];
        memcpy(dst[k], src, take);
        src += take;
        have -= take;
        if (recv_exact(c, dst[k] + take, dn[k] - take, deadline, "reading a frame", err) < 0) {
            drop_frame(wf, reuse);
            free(coded);
            free(wire);
            return -1;
        }
    }
    if (lin) {
        bt_dec_linear(wire, px, wf->lin, wf->alpha);
        free(wire);
    }
    if (runs) {
        int rc = bt_runs_decode_over(coded, wf->runs_len, wf->width, wf->height, wf->rgb, lit,
                                     derr);
        free(coded);
        if (rc < 0) {
            drop_frame(wf, reuse);
            return bt_fail(err, "bad FRAME reply from server: %s", derr);
        }
    } else {
        lit[0] = lit[1] = 0; /* raw: anything anywhere */
        lit[2] = wf->width;
        lit[3] = wf->height;
    }
    c->last_rgb = wf->rgb;
    memcpy(c->last_lit, lit, sizeof lit);
    if (wf->depth)
        bt_dec_depth_plane(wf->depth, px);
    return 0;
}

/* Reads an ERROR payload already framed by h and renders it as the
 * "server error <code> (<NAME>): <message>" line of net.h. */
static int server_error(bt_conn *c, const bt_hdr *h, double deadline, char *err)
{
    char derr[BT_ERR_LEN];
    bt_error_msg m;
    if (recv_payload(c, h->len, deadline, derr) < 0 ||
        bt_dec_error(c->in.data, c->in.len, &m, derr) < 0) {
        c->dead = 1;
        return bt_fail(err, "bad ERROR reply from server: %s", derr);
    }
    if ((h->flags & BT_HF_CLOSE) || bt_err_fatal(m.code))
        c->dead = 1;
    /* the code's number and name whatever they are (a newer server's codes
     * too: UNKNOWN here), and the server's own words */
    return bt_fail(err, "server error %u (%s): %s", m.code, bt_err_name(m.code),
                m.msg[0] ? m.msg : "(no message)");
}

/* Sends the request in c->out and reads its reply: on success returns 0
 * with the payload in c->in.  want is the reply type expected; an ERROR
 * reply becomes -1 with the server's message.  extra_ms stretches the
 * deadline for requests the server holds on purpose (WAIT_SCENE). */
static int roundtrip(bt_conn *c, uint8_t want, int extra_ms, char *err)
{
    if (c->dead)
        return bt_fail(err, "connection is no longer usable after an earlier error");
    uint32_t rid = c->rid;
    double deadline = c->timeout_ms > 0 ? bt_now_ms() + c->timeout_ms + extra_ms : -1.0;
    /* Every failure below leaves the stream in an unknown state. */
    c->dead = 1;
    if (send_all(c, c->out.data, c->out.len, deadline, err) < 0)
        return -1;
    c->out.len = 0;
    for (;;) {
        uint8_t hb[BT_HDR_SIZE];
        bt_hdr h;
        uint16_t code;
        char perr[BT_ERR_LEN];
        if (recv_exact(c, hb, sizeof hb, deadline, "waiting for a reply", err) < 0)
            return -1;
        bt_parse v = bt_hdr_parse(hb, sizeof hb, BT_ROLE_CLIENT, &h, &code, perr);
        /* A server of another version still frames its ERROR the v1 way
         * (the header and ERROR never change), so read what it says. */
        if (v == BT_PARSE_FATAL && code == BT_E_BAD_VERSION && h.type == BT_MSG_ERROR &&
            h.len <= bt_msg_max_payload(BT_MSG_ERROR)) {
            server_error(c, &h, deadline, err);
            c->dead = 1;
            return -1;
        }
        if (v == BT_PARSE_FATAL)
            return bt_fail(err, "bad reply from server: %s", perr);
        if (v == BT_PARSE_SKIP) {
            /* A message this version does not know: step over it (it is
             * bounded by BT_MAX_REQUEST) and keep waiting for ours. */
            if (recv_payload(c, h.len, deadline, err) < 0)
                return -1;
            continue;
        }
        if (h.type == BT_MSG_ERROR) {
            c->dead = 0;
            return server_error(c, &h, deadline, err);
        }
        if (h.rid != rid)
            return bt_fail(err, "reply %s has request id %u, expected %u", bt_msg_name(h.type),
                        h.rid, rid);
        if (h.type != want)
            return bt_fail(err, "server answered %s with %s", bt_msg_name(want),
                        bt_msg_name(h.type));
        if (c->sink && h.type == BT_MSG_FRAME) {
            if (recv_frame(c, h.len, deadline, c->sink, err) < 0)
                return -1;
        } else if (recv_payload(c, h.len, deadline, err) < 0) {
            return -1;
        }
        c->dead = (h.flags & BT_HF_CLOSE) != 0;
        return 0;
    }
}

/* Request ids count up from 1 so a stray reply is easy to spot. */
static uint32_t next_request(bt_conn *c)
{
    c->out.len = 0;
    c->rid = c->next_rid++;
    return c->rid;
}

/* A reply that arrived intact but does not decode means the two sides
 * disagree about the protocol: nothing later can be trusted either. */
static int bad_reply(bt_conn *c, const char *what, const char *derr, char *err)
{
    c->dead = 1;
    return bt_fail(err, "bad %s reply from server: %s", what, derr);
}

/* ---- the API ---------------------------------------------------------- */

bt_conn *bt_conn_open(const char *host_port, int timeout_ms, char err[BT_ERR_LEN])
{
    return bt_conn_open_token(host_port, timeout_ms, NULL, 0, err);
}

bt_conn *bt_conn_open_token(const char *host_port, int timeout_ms, const uint8_t *token,
                            size_t token_len, char err[BT_ERR_LEN])
{
    if (token_len > BT_MAX_TOKEN) {
        bt_fail(err, "the token is longer than %u bytes", BT_MAX_TOKEN);
        return NULL;
    }
    char host[256], port[8];
    if (split_host_port(host_port, host, sizeof host, port, sizeof port, err) < 0)
        return NULL;
    double deadline = deadline_after(timeout_ms);

    struct addrinfo hints = {.ai_family = AF_UNSPEC, .ai_socktype = SOCK_STREAM};
    struct addrinfo *res;
    int gai = getaddrinfo(host, port, &hints, &res);
    if (gai != 0) {
        bt_fail(err, "resolve %s: %s", host, gai_strerror(gai));
        return NULL;
    }
    int fd = -1;
    char cerr[BT_ERR_LEN] = "no address";
    for (const struct addrinfo *ai = res; ai && fd < 0; ai = ai->ai_next)
        fd = connect_one(ai, deadline, cerr);
    freeaddrinfo(res);
    if (fd < 0) {
        bt_fail(err, "%s port %s: %s", host, port, cerr);
        return NULL;
    }

    bt_conn *c = calloc(1, sizeof *c);
    if (!c) {
        bt_fail(err, "calloc: %s", strerror(errno));
        close(fd);
        return NULL;
    }
    c->fd = fd;
    c->timeout_ms = timeout_ms > 0 ? timeout_ms : 0;
    c->next_rid = 1;
    bt_buf_init(&c->out, BT_HDR_SIZE + BT_MAX_REQUEST);
    bt_buf_init(&c->in, 0);

    /* Handshake: our version and, for a protected server, the token. */
    bt_hello hello = {.version = BT_PROTO_VERSION};
    if (token_len > 0)
        memcpy(hello.token, token, token_len);
    hello.token_len = (uint16_t)token_len;
    char derr[BT_ERR_LEN];
    int sent = bt_enc_hello(&c->out, next_request(c), &hello, err);
    explicit_bzero(hello.token, sizeof hello.token);
    if (sent < 0 || roundtrip(c, BT_MSG_HELLO_OK, 0, err) < 0) {
        bt_conn_close(c);
        return NULL;
    }
    if (bt_dec_hello_ok(c->in.data, c->in.len, &c->server, derr) < 0) {
        bt_fail(err, "bad HELLO_OK from server: %s", derr);
        bt_conn_close(c);
        return NULL;
    }
    if (c->server.min_version > BT_PROTO_VERSION) {
        bt_fail(err, "server speaks protocol %u..%u, this client %u", c->server.min_version,
             c->server.version, BT_PROTO_VERSION);
        bt_conn_close(c);
        return NULL;
    }
    return c;
}

int bt_conn_alive(const bt_conn *c)
{
    return c && !c->dead;
}

void bt_conn_close(bt_conn *c)
{
    if (!c)
        return;
    if (c->fd >= 0)
        close(c->fd);
    bt_buf_free(&c->out);
    bt_buf_free(&c->in);
    free(c);
}

int bt_conn_ping(bt_conn *c, char err[BT_ERR_LEN])
{
    char derr[BT_ERR_LEN];
    if (bt_enc_empty(&c->out, BT_MSG_PING, next_request(c), err) < 0 ||
        roundtrip(c, BT_MSG_PONG, 0, err) < 0)
        return -1;
    if (bt_dec_empty(c->in.data, c->in.len, derr) < 0)
        return bad_reply(c, "PONG", derr, err);
    return 0;
}

/* Reads the FRAME in c->in into the caller's bt_frame, checking that it
 * carries what was asked for (and, when known, the scene's size). */
static int take_frame(bt_conn *c, unsigned want, const bt_scene *s, bt_frame *out,
                      bt_remote_stats *rs, char *err)
{
    bt_wire_frame wf = *c->sink;
    uint8_t *mine = (want & BT_WANT_OVER) ? out->rgb : NULL; /* the caller's, kept on failure */
    if (!(want & BT_WANT_OVER))
        c->last_rgb = NULL; /* the plane is the caller's to free: do not know it again */
    if (((want & BT_WANT_DEPTH) && !(wf.planes & BT_PLANE_DEPTH)) ||
        ((want & BT_WANT_STATS) && !(wf.planes & BT_PLANE_STATS)) ||
        ((want & BT_WANT_LINEAR) && !(wf.planes & BT_PLANE_LINEAR))) {
        drop_frame(&wf, mine);
        c->last_rgb = NULL;
        return bt_fail(err, "server's FRAME lacks asked-for planes (asked 0x%x, got 0x%x)", want,
                    wf.planes);
    }
    if (s && (wf.width != s->cam.width || wf.height != s->cam.height)) {
        drop_frame(&wf, mine);
        c->last_rgb = NULL;
        return bt_fail(err, "server's FRAME is %ux%u, the scene %ux%u", wf.width, wf.height,
                    s->cam.width, s->cam.height);
    }
    if (want & BT_WANT_OVER) { /* out held the last frame: let go of what is not reused */
        if (out->rgb != wf.rgb)
            free(out->rgb);
        free(out->depth);
        free(out->lin);
        free(out->alpha);
    }
    memset(out, 0, sizeof *out);
    out->width = wf.width;
    out->height = wf.height;
    out->rgb = wf.rgb;
    if (want & BT_WANT_DEPTH) {
        out->depth = wf.depth;
    } else {
        free(wf.depth);
    }
    out->lin = wf.lin; /* NULL unless asked for (checked above) */
    out->alpha = wf.alpha;
    bt_stats_init(&out->stats);
    out->stats.samples = wf.stats.samples;
    out->stats.covered = wf.stats.covered;
    out->stats.sample_ms = wf.stats.render_ms;
    out->stats.shade_ms = wf.stats.shade_ms;
    if (rs) {
        memset(rs, 0, sizeof *rs);
        rs->dispatch_ms = wf.stats.dispatch_ms;
        rs->render_ms = wf.stats.render_ms;
        rs->merge_ms = wf.stats.merge_ms;
        rs->shade_ms = wf.stats.shade_ms;
        rs->total_ms = wf.stats.total_ms;
        rs->samples = wf.stats.samples;
        rs->covered = wf.stats.covered;
        rs->tiles = wf.stats.tiles;
        rs->workers = wf.stats.workers;
        rs->generation = wf.generation;
    }
    return 0;
}

static unsigned want_bits(unsigned want)
{
    return ((want & BT_WANT_DEPTH) ? BT_OUT_DEPTH : 0) | ((want & BT_WANT_STATS) ? BT_OUT_STATS : 0) |
           ((want & BT_WANT_RAW) ? 0 : BT_OUT_RUNS) | ((want & BT_WANT_LINEAR) ? BT_OUT_LINEAR : 0);
}

int bt_conn_render(bt_conn *c, const bt_scene *s, unsigned want, bt_frame *out,
                   bt_remote_stats *rs, char err[BT_ERR_LEN])
{
    bt_wire_frame wf;
    c->sink = &wf;
    c->over = (want & BT_WANT_OVER) ? out : NULL;
    int rc = bt_enc_render(&c->out, next_request(c), want_bits(want), s, err) < 0 ||
                     roundtrip(c, BT_MSG_FRAME, 0, err) < 0
                 ? -1
                 : take_frame(c, want, s, out, rs, err);
    c->sink = NULL;
    c->over = NULL;
    return rc;
}

int bt_conn_render_current(bt_conn *c, unsigned want, bt_frame *out, bt_remote_stats *rs,
                           char err[BT_ERR_LEN])
{
    bt_wire_frame wf;
    c->sink = &wf;
    c->over = (want & BT_WANT_OVER) ? out : NULL;
    int rc = bt_enc_want(&c->out, BT_MSG_RENDER_CURRENT, next_request(c), want_bits(want), err) < 0 ||
                     roundtrip(c, BT_MSG_FRAME, 0, err) < 0
                 ? -1
                 : take_frame(c, want, NULL, out, rs, err);
    c->sink = NULL;
    c->over = NULL;
    return rc;
}

static int take_scene(bt_conn *c, bt_scene *s, uint32_t *generation, char *err)
{
    char derr[BT_ERR_LEN];
    bt_scene tmp;
    uint32_t g;
    if (bt_dec_scene_reply(c->in.data, c->in.len, &g, &tmp, derr) < 0)
        return bad_reply(c, "SCENE", derr, err);
    if (s)
        *s = tmp;
    if (generation)
        *generation = g;
    return 0;
}

int bt_conn_get_scene(bt_conn *c, bt_scene *s, uint32_t *generation, char err[BT_ERR_LEN])
{
    if (bt_enc_empty(&c->out, BT_MSG_GET_SCENE, next_request(c), err) < 0 ||
        roundtrip(c, BT_MSG_SCENE, 0, err) < 0)
        return -1;
    return take_scene(c, s, generation, err);
}

int bt_conn_set_scene(bt_conn *c, const bt_scene *s, uint32_t *generation, char err[BT_ERR_LEN])
{
    if (bt_enc_set_scene(&c->out, next_request(c), s, err) < 0 ||
        roundtrip(c, BT_MSG_SCENE, 0, err) < 0)
        return -1;
    return take_scene(c, NULL, generation, err);
}

int bt_conn_wait_scene(bt_conn *c, uint32_t known, int timeout_ms, uint32_t *generation,
                       char err[BT_ERR_LEN])
{
    uint32_t ms = timeout_ms <= 0 ? 0 : (uint32_t)timeout_ms;
    if (ms > BT_MAX_WAIT_MS)
        ms = BT_MAX_WAIT_MS;
    uint32_t g;
    if (bt_enc_wait_scene(&c->out, next_request(c), known, ms, err) < 0 ||
        roundtrip(c, BT_MSG_SCENE, (int)ms, err) < 0 || take_scene(c, NULL, &g, err) < 0)
        return -1;
    if (generation)
        *generation = g;
    return g != known;
}

int bt_conn_stats(bt_conn *c, char *text, size_t cap, char err[BT_ERR_LEN])
{
    char derr[BT_ERR_LEN];
    uint32_t n;
    if (!text || cap == 0)
        return bt_fail(err, "stats: no room for the text");
    if (bt_enc_empty(&c->out, BT_MSG_STATS, next_request(c), err) < 0 ||
        roundtrip(c, BT_MSG_STATS_REPLY, 0, err) < 0)
        return -1;
    /* 18 KiB at most: on the heap, not on a caller's thread stack. */
    bt_stat_kv *kv = malloc(BT_MAX_STATS * sizeof *kv);
    if (!kv)
        return bt_fail(err, "malloc: %s", strerror(errno));
    if (bt_dec_stats_reply(c->in.data, c->in.len, kv, BT_MAX_STATS, &n, derr) < 0) {
        free(kv);
        return bad_reply(c, "STATS_REPLY", derr, err);
    }
    size_t off = 0;
    text[0] = '\0';
    int k = snprintf(text, cap, "protocol_version %u\n", c->server.version);
    off = k < 0 ? 0 : (size_t)k;
    for (uint32_t i = 0; i < n && off < cap; i++) {
        if (strcmp(kv[i].name, "protocol_version") == 0)
            continue; /* already the first line */
        k = snprintf(text + off, cap - off, "%s %llu\n", kv[i].name,
                     (unsigned long long)kv[i].value);
        if (k < 0)
            break;
        off += (size_t)k;
    }
    free(kv);
    return 0;
}
