/* test_load.c - a real btserver under idle and slow load.
 *
 * One server (2 workers).  A normal client times 20 frames of 640x480
 * (backtrace) on the idle server, then again while the server also holds
 *   - 1,000 idle connections (each answered one PING first, so each is a
 *     real client of the server, not a half-open socket in its backlog),
 *   - 25 slow writers that send each RENDER 3 bytes every 40 ms and read
 *     their (small) frames normally,
 *   - 25 slow readers with a small receive buffer that pipeline 2 RENDERs of
 *     1280xH with depth each (H: more than the kernel buffers, see
 *     reader_height): 13 read 512 bytes every 100 ms, 12 read
 *     nothing at all,
 * all of that being exactly --max-clients.
 * Asserted: every normal frame arrives and is the in-process render's
 * bytes; the loaded median is at most LOAD_FACTOR x the idle median +
 * LOAD_SLACK_MS (a stall - a blocking write, head-of-line blocking behind a
 * slow peer, a loop spinning on 1,000 sockets - costs far more); the
 * server's RSS stays within one frame plus BT_SRV_OUT_LOW per slow reader
 * (output is bounded per client: no request is parsed while a quarter MB is
 * unsent, so pipelined requests do not pile up frames; not checked under
 * ASan or valgrind, see bt_srv_rss_meaningful); one connection over
 * --max-clients gets in, and the idle connection with the oldest whole
 * request is dropped for it with ERROR BUSY; the readers that read nothing are dropped
 * once BT_SRV_SEND_STALL_MS passes without progress, and only they; the
 * trickling readers, read at full speed at last, get whole, correct frames;
 * the server stops cleanly with all of it connected.
 *
 * A second test starts the server with a soft open-file limit of 600 and
 * serves 700 clients: btserver lifts its own soft limit to the hard one.
 *
 * The numbers go to stderr ("test_load: ...") for the closing note.
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>

#include "server/server.h" /* BT_SRV_SEND_STALL_MS, BT_SRV_OUT_LOW */
#include "tests/lib/srvcheck.h"
#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

/* Under LeakSanitizer: Criterion's runner leaks a few bytes of its own at
 * exit when it runs tests in parallel (--jobs 2); that is not ours. */
const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

#define IO_MS 60000
#define N_IDLE 1000
#define N_WRITERS 25
#define N_READERS 25
#define N_STUCK 12            /* readers 0..11 read nothing; the rest trickle */
#define N_SLOW (N_WRITERS + N_READERS)
#define N_FRAMES 20           /* timed frames per phase */
#define PACE_MS 100.0         /* one every this often: the phase spans the slow clients' work */
#define READER_REQS 2         /* RENDERs each slow reader pipelines */
#define READER_W 1280         /* its frames' width; the height: reader_height() */
#define DRIBBLE_BYTES 3
#define DRIBBLE_MS 40.0
#define TRICKLE_BYTES 512
#define TRICKLE_MS 100.0
#define READER_RCVBUF 16384
#define LOAD_FACTOR 3.0
#define LOAD_SLACK_MS 20.0
#define MAX_FRAME_MS 5000.0   /* any one loaded frame; a stall of the loop costs more */
/* everyone, the normal client and the STATS one included: --max-clients */
#define MAX_CLIENTS (N_IDLE + N_SLOW + 2)
#define READER_FRAME_BYTES(h) ((size_t)BT_HDR_SIZE + BT_FRAME_FIXED_SIZE + 7u * READER_W * (h))

static bt_srv srv;

static void stop(void) { bt_srv_stop_checked_in(&srv, 30000); }

/* This process holds every client socket: lift its soft open-file limit
 * (and the hard one too when allowed, i.e. as root) to at least need. */
static void lift_nofile(rlim_t need)
{
    struct rlimit rl;
    cr_assert_eq(getrlimit(RLIMIT_NOFILE, &rl), 0);
    if (rl.rlim_max != RLIM_INFINITY && rl.rlim_max < need)
        rl.rlim_max = need;
    if (rl.rlim_cur == RLIM_INFINITY || rl.rlim_cur < need)
        rl.rlim_cur = rl.rlim_max;
    cr_assert_eq(setrlimit(RLIMIT_NOFILE, &rl), 0,
                 "cannot raise RLIMIT_NOFILE to %llu (%s): this test needs that many sockets",
                 (unsigned long long)need, strerror(errno));
}

static int conn(void)
{
    int fd = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(fd, 0, "connect to 127.0.0.1:%d: %s", srv.port, strerror(errno));
    return fd;
}

/* A connection whose receive buffer is set before the handshake, so the
 * window it offers stays small. */
static int conn_small_rcvbuf(void)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    cr_assert_geq(fd, 0);
    int rb = READER_RCVBUF, one = 1;
    setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rb, sizeof rb);
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)srv.port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    cr_assert_eq(connect(fd, (struct sockaddr *)&a, sizeof a), 0, "connect: %s", strerror(errno));
    return fd;
}

/* A slow reader's frame (RGB + depth, 7 bytes a pixel) must be more than
 * the kernel buffers for one socket (tcp_wmem's max, plus the small receive
 * window), so that more than BT_SRV_OUT_LOW of it stays in the server and
 * the server parses none of its other requests: exactly one frame each. */
static uint32_t reader_height(void)
{
    long long lo, def, max = 4 << 20;
    FILE *f = fopen("/proc/sys/net/ipv4/tcp_wmem", "r");
    if (f) {
        if (fscanf(f, "%lld %lld %lld", &lo, &def, &max) != 3)
            max = 4 << 20;
        fclose(f);
    }
    long long h = (max + (2 << 20)) / (7 * READER_W) + 1;
    return h > 4320 ? 4320 : (uint32_t)h;
}

static void scene_of(bt_scene *s, uint32_t w, uint32_t h, double eye_x)
{
    bt_scene_default(s);
    s->method = BT_METHOD_BACKTRACE;
    s->cam.width = w;
    s->cam.height = h;
    s->cam.eye.x = eye_x;
}

static void reference(const bt_scene *s, bt_frame *ref)
{
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_render_frame(s, NULL, ref, err), 0, "in-process render: %s", err);
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

/* N_FRAMES timed frames on fd, PACE_MS apart; each must be ref's bytes.
 * *med, *max in ms. */
static void timed_frames(int fd, uint32_t *rid, const bt_scene *s, const bt_frame *ref,
                         const char *phase, double *med, double *max)
{
    double t[N_FRAMES];
    for (int i = 0; i < N_FRAMES; i++) {
        bt_wire_frame f;
        uint16_t code = 0;
        double t0 = bt_ms();
        int rc = w_render(fd, ++*rid, s, 0, &f, &code, IO_MS);
        t[i] = bt_ms() - t0;
        if (rc != 0)
            bt_srv_dump_log(&srv);
        cr_assert_eq(rc, 0, "%s: frame %d failed (rc %d, %s)", phase, i, rc, bt_err_name(code));
        char why[256];
        int same = w_frame_equal(&f, ref, why, sizeof why);
        bt_wire_frame_free(&f);
        cr_assert(same, "%s: frame %d differs from the in-process render: %s", phase, i, why);
        double left = t0 + PACE_MS - bt_ms();
        if (left > 0)
            usleep((useconds_t)(left * 1000));
    }
    qsort(t, N_FRAMES, sizeof t[0], cmp_double);
    *med = (t[N_FRAMES / 2 - 1] + t[N_FRAMES / 2]) / 2;
    *max = t[N_FRAMES - 1];
}

/* ---- the slow clients, driven by one thread ----------------------------- */

enum { K_WRITER, K_TRICKLE, K_STUCK };

typedef struct slow {
    int fd, kind;
    double next;         /* time of its next action */
    /* writer: the request being dribbled */
    uint8_t req[BT_HDR_SIZE + BT_MAX_REQUEST];
    size_t req_len, req_off;
    uint32_t rid;
    /* what it has read */
    uint8_t *in;
    size_t in_len, in_cap;
    int replies;         /* writer: whole, correct FRAMEs read */
} slow;

static struct {
    slow c[N_SLOW];
    bt_scene wscene;     /* the writers' scene */
    bt_frame wref;
    atomic_int stop;
    char err[256];       /* the thread's first failure */
} L;

static void fail(const char *what, int i, const char *how)
{
    if (!L.err[0])
        snprintf(L.err, sizeof L.err, "%s %d: %s", what, i, how);
}

static int take(slow *c, size_t max)
{
    if (c->in_cap - c->in_len < max) {
        size_t cap = c->in_cap ? 2 * c->in_cap : 65536;
        while (cap - c->in_len < max)
            cap *= 2;
        uint8_t *p = realloc(c->in, cap);
        if (!p)
            return -1;
        c->in = p;
        c->in_cap = cap;
    }
    ssize_t n = recv(c->fd, c->in + c->in_len, max, MSG_DONTWAIT);
    if (n > 0)
        c->in_len += (size_t)n;
    if (n == 0 || (n < 0 && errno != EAGAIN && errno != EINTR))
        return -1;
    return 0;
}

static void writer_new_request(slow *c)
{
    bt_buf b;
    w_buf(&b);
    c->rid++;
    if (bt_enc_render(&b, c->rid, 0, &L.wscene, NULL) != 0 || b.len > sizeof c->req) {
        fail("writer", (int)(c - L.c), "cannot encode its RENDER");
        c->req_len = 0;
    } else {
        memcpy(c->req, b.data, b.len);
        c->req_len = b.len;
    }
    c->req_off = 0;
    bt_buf_free(&b);
}

/* Whole replies at the front of a writer's input: each must be its FRAME. */
static void writer_replies(slow *c, int i)
{
    for (;;) {
        bt_hdr h;
        if (c->in_len < BT_HDR_SIZE)
            return;
        if (bt_hdr_parse(c->in, c->in_len, BT_ROLE_CLIENT, &h, NULL, NULL) != BT_PARSE_OK) {
            fail("writer", i, "a reply header the client refuses");
            return;
        }
        size_t total = BT_HDR_SIZE + (size_t)h.len;
        if (c->in_len < total)
            return;
        bt_wire_frame f;
        char why[256] = "not a FRAME";
        int ok = h.type == BT_MSG_FRAME && h.rid == c->rid &&
                 bt_dec_frame(c->in + BT_HDR_SIZE, h.len, &f, why) == 0;
        if (ok) {
            ok = w_frame_equal(&f, &L.wref, why, sizeof why);
            bt_wire_frame_free(&f);
        }
        if (!ok)
            fail("writer", i, "its reply is not its frame");
        c->replies += ok;
        memmove(c->in, c->in + total, c->in_len - total);
        c->in_len -= total;
        writer_new_request(c);
    }
}

static void *slow_thread(void *arg)
{
    (void)arg;
    while (!atomic_load(&L.stop)) {
        double now = bt_ms();
        for (int i = 0; i < N_SLOW; i++) {
            slow *c = &L.c[i];
            if (c->kind == K_STUCK || now < c->next)
                continue;
            if (c->kind == K_TRICKLE) {
                if (take(c, TRICKLE_BYTES) != 0)
                    fail("trickling reader", i, "connection lost");
                c->next = now + TRICKLE_MS;
                continue;
            }
            /* writer: read what came, then the next few bytes of the request */
            if (take(c, 1 << 16) != 0)
                fail("writer", i, "connection lost");
            writer_replies(c, i);
            if (c->req_off < c->req_len) {
                size_t n = c->req_len - c->req_off;
                if (n > DRIBBLE_BYTES)
                    n = DRIBBLE_BYTES;
                ssize_t w = send(c->fd, c->req + c->req_off, n, MSG_NOSIGNAL | MSG_DONTWAIT);
                if (w > 0)
                    c->req_off += (size_t)w;
                else if (w < 0 && errno != EAGAIN && errno != EINTR)
                    fail("writer", i, "send failed");
                c->next = now + DRIBBLE_MS;
            } else {
                c->next = now + 5; /* waiting for its frame */
            }
        }
        usleep(2000);
    }
    return NULL;
}

/* Reads from the socket until c holds n bytes.  0, or -1. */
static int fill(slow *c, size_t n)
{
    if (n > c->in_cap) {
        uint8_t *p = realloc(c->in, n);
        if (!p)
            return -1;
        c->in = p;
        c->in_cap = n;
    }
    if (c->in_len >= n)
        return 0;
    if (bt_recv_all(c->fd, c->in + c->in_len, n - c->in_len, IO_MS) != 0)
        return -1;
    c->in_len = n;
    return 0;
}

/* The rest of a trickling reader's READER_REQS FRAMEs, read now at full
 * speed after the bytes it trickled; each must be ref's. */
static int reader_frames_ok(slow *c, const bt_frame *ref, char *why, size_t cap)
{
    for (int k = 0; k < READER_REQS; k++) {
        bt_hdr h;
        if (fill(c, BT_HDR_SIZE) != 0 ||
            bt_hdr_parse(c->in, c->in_len, BT_ROLE_CLIENT, &h, NULL, NULL) != BT_PARSE_OK ||
            h.type != BT_MSG_FRAME || h.rid != (uint32_t)k + 1 ||
            fill(c, BT_HDR_SIZE + (size_t)h.len) != 0) {
            snprintf(why, cap, "reply %d is not a whole FRAME", k);
            return 0;
        }
        bt_wire_frame f;
        if (bt_dec_frame(c->in + BT_HDR_SIZE, h.len, &f, why) != 0)
            return 0;
        int same = w_frame_equal(&f, ref, why, cap) && f.depth != NULL;
        bt_wire_frame_free(&f);
        if (!same)
            return 0;
        size_t total = BT_HDR_SIZE + (size_t)h.len;
        memmove(c->in, c->in + total, c->in_len - total);
        c->in_len -= total;
    }
    return 1;
}

Test(load, idle_and_slow_clients_leave_frame_latency_alone, .fini = stop, .timeout = 600)
{
    lift_nofile(MAX_CLIENTS + 200);
    char err[BT_SRVUTIL_ERR], mc[16];
    snprintf(mc, sizeof mc, "%d", MAX_CLIENTS);
    const char *args[] = {"--workers", "2", "--max-clients", mc, "--no-modbus", NULL};
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);

    bt_scene s;
    scene_of(&s, 640, 480, 0);
    bt_frame ref;
    reference(&s, &ref);
    int fd = conn(), ctl = conn();
    uint32_t rid = 0;

    /* the idle server: five untimed frames, then the baseline */
    for (int i = 0; i < 5; i++) {
        bt_wire_frame f;
        cr_assert_eq(w_render(fd, ++rid, &s, 0, &f, NULL, IO_MS), 0);
        bt_wire_frame_free(&f);
    }
    double base_med, base_max;
    timed_frames(fd, &rid, &s, &ref, "idle server", &base_med, &base_max);
    long rss_idle = bt_rss_kb(srv.pid);

    /* 1,000 idle connections, each answered once */
    static int idle[N_IDLE];
    double t_conn = bt_ms();
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 1, NULL), 0);
    for (int i = 0; i < N_IDLE; i++) {
        idle[i] = conn();
        cr_assert_eq(bt_send_all(idle[i], b.data, b.len), 0, "idle %d: send", i);
    }
    b.len = 0;
    for (int i = 0; i < N_IDLE; i++) {
        wmsg m;
        cr_assert_eq(w_read(idle[i], &m, IO_MS), 0, "idle connection %d: no PONG", i);
        cr_assert_eq(m.h.type, BT_MSG_PONG, "idle connection %d", i);
        w_free(&m);
    }
    double t_pinged = bt_ms();
    t_conn = t_pinged - t_conn;

    /* the slow clients */
    memset(&L, 0, sizeof L);
    scene_of(&L.wscene, 160, 120, 0.5);
    reference(&L.wscene, &L.wref);
    bt_scene rs;
    uint32_t rh = reader_height();
    scene_of(&rs, READER_W, rh, -0.5);
    bt_frame rref;
    reference(&rs, &rref);
    for (int i = 0; i < READER_REQS; i++)
        cr_assert_eq(bt_enc_render(&b, (uint32_t)i + 1, BT_OUT_DEPTH, &rs, NULL), 0);
    double now = bt_ms();
    for (int i = 0; i < N_SLOW; i++) {
        slow *c = &L.c[i];
        if (i < N_WRITERS) {
            c->kind = K_WRITER;
            c->fd = conn();
            writer_new_request(c);
            /* each starts at its own point of a request, so their frames
             * come evenly from now on, not in one burst per dribble time */
            c->req_off = c->req_len * (size_t)i / N_WRITERS;
            cr_assert_eq(bt_send_all(c->fd, c->req, c->req_off), 0);
            c->next = now;
        } else {
            c->kind = i - N_WRITERS < N_STUCK ? K_STUCK : K_TRICKLE;
            c->fd = conn_small_rcvbuf();
            cr_assert_eq(bt_send_all(c->fd, b.data, b.len), 0);
            c->next = now;
        }
    }
    bt_buf_free(&b);
    pthread_t th;
    cr_assert_eq(pthread_create(&th, NULL, slow_thread, NULL), 0);

    /* steady state: every reader has its first frame coming (a stuck one's
     * bytes wait in its socket); with more than BT_SRV_OUT_LOW of it unsent
     * the server parses none of its other requests */
    double t_park = bt_ms(), end = t_park + IO_MS;
    for (;;) {
        int started = 0;
        for (int i = N_WRITERS; i < N_SLOW; i++) {
            int q = 0;
            if (L.c[i].kind == K_STUCK)
                started += ioctl(L.c[i].fd, FIONREAD, &q) == 0 && q > 0;
            else
                started += L.c[i].in_len > 0;
        }
        if (started == N_READERS)
            break;
        cr_assert_lt(bt_ms(), end, "only %d of %d slow readers got a frame", started, N_READERS);
        usleep(20000);
    }
    double t_parked = bt_ms();
    t_park = t_parked - t_park;
    long long connected = w_stat(ctl, "clients_connected", IO_MS);
    cr_expect_eq(connected, MAX_CLIENTS, "clients_connected %lld", connected);
    /* --max-clients: the next one gets in, and the connection owed nothing
     * whose last whole request is the oldest (one of the idle ones) is
     * dropped for it, and told why */
    while (bt_ms() - t_pinged < BT_SRV_EVICT_MIN_MS + 100) /* idle long enough to be dropped */
        usleep(20000);
    cr_assert_eq(w_ping(fd, ++rid, IO_MS), 0); /* the normal client has a fresh request */
    int over = conn();
    cr_expect_eq(w_ping(over, 1, IO_MS), 0, "the connection past --max-clients was not served");
    int gone = -1, readable = 0;
    for (int i = 0; i < N_IDLE; i++) {
        struct pollfd p = {idle[i], POLLIN, 0};
        if (poll(&p, 1, 0) == 1) {
            readable++;
            gone = i;
        }
    }
    cr_assert_eq(readable, 1, "%d idle connections heard from the server", readable);
    uint16_t code = 0;
    char evmsg[256] = "";
    cr_assert_eq(w_read_error(idle[gone], &code, NULL, evmsg, sizeof evmsg, IO_MS), 0,
                 "the dropped idle connection got no ERROR");
    cr_expect_eq(code, BT_E_BUSY, "dropped with %s", bt_err_name(code));
    cr_expect(strstr(evmsg, "new connection") != NULL, "unclear: %s", evmsg);
    cr_expect_eq(bt_wait_closed(idle[gone], 5000), 1);
    close(idle[gone]);
    idle[gone] = -1;
    cr_expect_eq(w_stat(ctl, "clients_evicted", IO_MS), 1);
    cr_expect_eq(w_stat(ctl, "clients_connected", IO_MS), MAX_CLIENTS);
    close(over);

    long long served_before = w_stat(ctl, "frames", IO_MS);

    double load_med, load_max;
    timed_frames(fd, &rid, &s, &ref, "loaded server", &load_med, &load_max);
    long rss_load = bt_rss_kb(srv.pid);
    long long served_during = w_stat(ctl, "frames", IO_MS) - served_before - N_FRAMES;

    fprintf(stderr,
            "test_load: 640x480 backtrace, %d frames each, 2 workers: idle server median %.2f ms "
            "max %.2f ms; with %d idle + %d slow writers + %d slow readers (%d not reading): "
            "median %.2f ms max %.2f ms (%.2fx); %lld other frames served meanwhile\n",
            N_FRAMES, base_med, base_max, N_IDLE, N_WRITERS, N_READERS, N_STUCK, load_med,
            load_max, load_med / base_med, served_during);
    fprintf(stderr,
            "test_load: %d idle connections opened and pinged in %.0f ms; readers parked in "
            "%.0f ms; server RSS %ld KiB idle, %ld KiB loaded\n",
            N_IDLE, t_conn, t_park, rss_idle, rss_load);
    /* Under memcheck the server is ~30x slower and the writers' frames alone
     * saturate it: every normal frame waits its round-robin turn behind 25 of
     * theirs.  There the figures are printed, not held to the bounds. */
    int timed = !bt_srv_under_valgrind(&srv);
    cr_expect(!timed || load_med <= LOAD_FACTOR * base_med + LOAD_SLACK_MS,
              "loaded median %.2f ms over %.1f x idle median %.2f ms + %.0f ms", load_med,
              LOAD_FACTOR, base_med, LOAD_SLACK_MS);
    cr_expect(!timed || load_max < MAX_FRAME_MS, "a loaded frame took %.0f ms", load_max);
    /* output is bounded per client: at most one frame plus OUT_LOW per slow
     * reader (not READER_REQS frames), a few KiB per connection, 16 MiB else */
    long frame_kb = (long)(READER_FRAME_BYTES(rh) / 1024);
    long bound = rss_idle + N_READERS * (frame_kb + BT_SRV_OUT_LOW / 1024) + MAX_CLIENTS * 16 +
                 16384;
    cr_expect(rss_load <= bound || !bt_srv_rss_meaningful(&srv),
              "server RSS %ld KiB under load, bound %ld KiB", rss_load, bound);

    /* the readers that read nothing are dropped once the stall time passes
     * without progress; the trickling ones make progress and stay */
    end = bt_ms() + BT_SRV_SEND_STALL_MS + IO_MS;
    long long dropped = 0;
    while ((dropped = w_stat(ctl, "clients_dropped_slow", IO_MS)) < N_STUCK && bt_ms() < end)
        usleep(200000);
    double t_drop = bt_ms() - t_parked;
    cr_expect_eq(dropped, N_STUCK, "%lld slow readers dropped, expected the %d that read nothing",
                 dropped, N_STUCK);
    for (int i = N_WRITERS; i < N_WRITERS + N_STUCK; i++)
        cr_expect_eq(bt_wait_closed(L.c[i].fd, 10000), 1, "stuck reader %d still connected", i);
    cr_expect_eq(w_ping(fd, ++rid, IO_MS), 0, "normal client after the drops");

    atomic_store(&L.stop, 1);
    pthread_join(th, NULL);
    cr_expect(!L.err[0], "slow clients: %s", L.err);
    int wreplies = 0, wmin = 1 << 30;
    for (int i = 0; i < N_WRITERS; i++) {
        wreplies += L.c[i].replies;
        if (L.c[i].replies < wmin)
            wmin = L.c[i].replies;
    }
    cr_expect_geq(wmin, 1, "a slow writer got no frame");

    /* the trickling readers, read at full speed now, get whole frames */
    size_t trickled = 0;
    for (int i = N_WRITERS + N_STUCK; i < N_SLOW; i++) {
        slow *c = &L.c[i];
        trickled += c->in_len;
        char why[256];
        cr_expect(reader_frames_ok(c, &rref, why, sizeof why), "trickling reader %d: %s", i, why);
    }
    fprintf(stderr,
            "test_load: %d writer frames (each writer >= %d), %zu bytes trickled by %d readers; "
            "the %d non-readers dropped %.1f s after they were parked (stall limit %.0f s)\n",
            wreplies, wmin, trickled, N_READERS - N_STUCK, N_STUCK, t_drop / 1000,
            BT_SRV_SEND_STALL_MS / 1000);

    for (int i = 0; i < N_SLOW; i++) {
        close(L.c[i].fd);
        free(L.c[i].in);
    }
    for (int i = 0; i < N_IDLE; i++)
        if (idle[i] >= 0)
            close(idle[i]);
    close(fd);
    close(ctl);
    bt_frame_free(&ref);
    bt_frame_free(&rref);
    bt_frame_free(&L.wref);
}

/* Soft open-file limit of pid, from /proc/pid/limits; -1 if unknown. */
static long long soft_nofile(pid_t pid, long long *hard)
{
    char path[64], line[256];
    snprintf(path, sizeof path, "/proc/%d/limits", (int)pid);
    FILE *f = fopen(path, "r");
    if (!f)
        return -1;
    long long soft = -1;
    while (fgets(line, sizeof line, f))
        if (strncmp(line, "Max open files", 14) == 0 &&
            sscanf(line + 14, " %lld %lld", &soft, hard) != 2)
            soft = -1;
    fclose(f);
    return soft;
}

/* Started with a soft limit of 600, btserver takes the hard limit itself
 * and serves 700 clients at once. */
Test(load, server_lifts_its_open_file_limit, .fini = stop, .timeout = 120)
{
    enum { N = 700 };
    lift_nofile(N + 200);
    struct rlimit mine, low;
    cr_assert_eq(getrlimit(RLIMIT_NOFILE, &mine), 0);
    low = mine;
    low.rlim_cur = 600;
    cr_assert_eq(setrlimit(RLIMIT_NOFILE, &low), 0);
    char err[BT_SRVUTIL_ERR];
    const char *args[] = {"--workers", "1", "--max-clients", "1000", "--no-modbus", NULL};
    int rc = bt_srv_start(&srv, args, 20000, err);
    cr_assert_eq(setrlimit(RLIMIT_NOFILE, &mine), 0);
    cr_assert_eq(rc, 0, "cannot start btserver: %s", err);
    if (bt_srv_under_valgrind(&srv))
        cr_skip_test("btserver runs under valgrind, which fakes RLIMIT_NOFILE");
    long long hard = -1, soft = soft_nofile(srv.pid, &hard);
    cr_expect(soft > 600 && soft == hard, "server's open-file limit: soft %lld, hard %lld", soft,
              hard);
    static int fds[N];
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 3, NULL), 0);
    for (int i = 0; i < N; i++) {
        fds[i] = conn();
        cr_assert_eq(bt_send_all(fds[i], b.data, b.len), 0);
    }
    bt_buf_free(&b);
    for (int i = 0; i < N; i++) {
        wmsg m;
        cr_assert_eq(w_read(fds[i], &m, IO_MS), 0, "client %d of %d: no reply", i + 1, N);
        cr_expect_eq(m.h.type, BT_MSG_PONG, "client %d of %d", i + 1, N);
        w_free(&m);
    }
    cr_expect_eq(w_stat(fds[0], "clients_connected", IO_MS), N);
    for (int i = 0; i < N; i++)
        close(fds[i]);
}
