/* test_server_bounds.c - the server's bounds against hostile and unlucky
 * clients (issue 19), each on a real btserver on loopback:
 *   - connections that trickle a request a byte at a time do not hold the
 *     slots: a whole request has a deadline (--request-timeout), and with
 *     every slot taken the connection that has sent the least for the
 *     longest makes room for a new one;
 *   - frames nobody reads stay within one memory budget (--max-output-bytes),
 *     measured as the server's RSS, and a frame many readers share is kept
 *     once;
 *   - a scene whose method would pass its work budget is refused at once
 *     (in process and through the server), with CANNOT_RENDER;
 *   - a frame's TIMEOUT comes within its --frame-timeout plus 50 ms, a frame
 *     asked while the workers are replaced waits for them, and a frame cut
 *     off by SIGTERM gets ERROR SHUTDOWN.
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/srvcheck.h"
#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

#define IO_MS 60000

static bt_srv srv;

static void start_with(const char *fault, const char *const *args)
{
    bt_srv_start_faulty(&srv, fault, args);
}

static void stop(void) { bt_srv_stop_checked(&srv); }

/* BT_BOUNDS_BEFORE=1 leaves out the flags this issue added, so that the
 * same test measures a server from before them (BT_BIN) for comparison. */
static const char *new_flag(const char *f)
{
    return getenv("BT_BOUNDS_BEFORE") ? "--log-level" : f;
}
static const char *new_value(const char *v) { return getenv("BT_BOUNDS_BEFORE") ? "info" : v; }

static int conn(void) { return bt_srv_conn_checked(&srv, IO_MS); }

static void scene_of(bt_scene *s, bt_method m, uint32_t w, uint32_t h)
{
    bt_scene_default(s);
    s->method = m;
    s->cam.width = w;
    s->cam.height = h;
}

static void send_render(int fd, uint32_t rid, const bt_scene *s, uint32_t want)
{
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_render(&b, rid, want, s, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
}

/* Reads one reply: BT_MSG_FRAME (0 returned) or an ERROR (its code). */
static int read_reply(int fd, uint32_t rid, int timeout_ms, char *msg, size_t cap)
{
    wmsg m;
    int r = w_read(fd, &m, timeout_ms);
    cr_assert_eq(r, 0, "no reply to rid %u (%d)", rid, r);
    int code = -1;
    if (m.h.type == BT_MSG_FRAME) {
        code = 0;
    } else if (m.h.type == BT_MSG_ERROR) {
        bt_error_msg e;
        cr_assert_eq(bt_dec_error(m.p, m.h.len, &e, NULL), 0);
        code = e.code;
        if (msg)
            snprintf(msg, cap, "%s", e.msg);
    }
    cr_assert_eq(m.h.rid, rid);
    w_free(&m);
    return code;
}

/* Waits up to ms for a log line holding needle: 1 if it came. */
static int wait_log(const char *needle, int ms)
{
    double end = bt_ms() + ms;
    do {
        if (bt_srv_log_has(&srv, needle))
            return 1;
        usleep(5000);
    } while (bt_ms() < end);
    return 0;
}

static int wait_workers(int n, int ms)
{
    double end = bt_ms() + ms;
    do {
        pid_t kids[BT_SRVUTIL_MAX_PIDS];
        if (bt_children(srv.pid, kids, BT_SRVUTIL_MAX_PIDS) == n)
            return 1;
        usleep(20000);
    } while (bt_ms() < end);
    return 0;
}

/* ---- trickling connections ---------------------------------------------------- */

enum { NTRICKLE = 40, NNORMAL = 8 };

typedef struct trickle {
    int fd[NTRICKLE];
    uint8_t req[512];
    size_t len;
    volatile int stop;
    int open_at_end;
} trickle;

/* One byte of the RENDER on every still open connection every 500 ms
 * (the server's idle timeout restarts on each byte); a connection the
 * server closed is not reopened. */
static void *trickler(void *arg)
{
    trickle *t = arg;
    for (size_t k = 0; !t->stop; k++) {
        for (int i = 0; i < NTRICKLE; i++) {
            if (t->fd[i] < 0)
                continue;
            struct pollfd p = {t->fd[i], POLLIN, 0};
            if ((poll(&p, 1, 0) > 0 && (p.revents & (POLLIN | POLLHUP | POLLERR))) ||
                send(t->fd[i], t->req + (k % t->len), 1, MSG_NOSIGNAL) != 1) {
                close(t->fd[i]);
                t->fd[i] = -1;
            }
        }
        for (int ms = 0; ms < 500 && !t->stop; ms += 10)
            usleep(10000);
    }
    for (int i = 0; i < NTRICKLE; i++)
        if (t->fd[i] >= 0) {
            t->open_at_end++;
            close(t->fd[i]);
        }
    return NULL;
}

Test(slowloris, trickling_connections_do_not_hold_the_slots, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers",      "2",
                          "--max-clients",  "40",
                          "--idle-timeout", "4000",
                          new_flag("--request-timeout"), new_value("3000"),
                          "--no-modbus",    NULL};
    start_with(NULL, args);
    static trickle t;
    memset(&t, 0, sizeof t);
    bt_scene s;
    scene_of(&s, BT_METHOD_BACKTRACE, 64, 48);
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_render(&b, 1, BT_OUT_DEPTH, &s, NULL), 0);
    memcpy(t.req, b.data, b.len);
    t.len = b.len;
    bt_buf_free(&b);
    for (int i = 0; i < NTRICKLE; i++)
        t.fd[i] = conn();
    pthread_t th;
    cr_assert_eq(pthread_create(&th, NULL, trickler, &t), 0);
    sleep(2); /* every slot is held, each connection has sent a few bytes */

    /* normal clients, each keeping its connection: every one needs a slot
     * a trickler held */
    int served = 0, busy = 0, nfd[NNORMAL];
    double t0 = bt_ms();
    for (int i = 0; i < NNORMAL; i++) {
        nfd[i] = conn();
        send_render(nfd[i], 7, &s, BT_OUT_DEPTH);
        wmsg m;
        int r = w_read(nfd[i], &m, 10000);
        if (r == 0 && m.h.type == BT_MSG_FRAME)
            served++;
        else if (r == 0 && m.h.type == BT_MSG_ERROR)
            busy++;
        if (r == 0)
            w_free(&m);
    }
    double dt = bt_ms() - t0;
    cr_expect_eq(served, NNORMAL, "%d of %d normal clients served, %d refused", served, NNORMAL,
                 busy);
    cr_expect_lt(dt, 2000.0, "the normal clients took %.0f ms", dt);
    for (int i = 0; i < NNORMAL; i++)
        cr_expect_eq(w_ping(nfd[i], 8, IO_MS), 0, "normal client %d lost its connection", i);
    /* the rest of the tricklers: past --request-timeout, none is left */
    sleep(3);
    t.stop = 1;
    pthread_join(th, NULL);
    cr_expect_eq(t.open_at_end, 0, "%d trickling connections still open after 5 s "
                 "(--request-timeout 3000)", t.open_at_end);
    int fd = nfd[0];
    long long slow = w_stat(fd, "clients_slow_request", IO_MS);
    long long evicted = w_stat(fd, "clients_evicted", IO_MS);
    cr_expect_geq(evicted, NNORMAL, "clients_evicted %lld", evicted);
    cr_expect_geq(slow + evicted, NTRICKLE, "slow %lld + evicted %lld", slow, evicted);
    cr_expect(bt_srv_log_has(&srv, "--request-timeout"), "no log line for a slow request");
    for (int i = 0; i < NNORMAL; i++)
        close(nfd[i]);
    fprintf(stderr, "test_bounds: slowloris %d/%d normal clients served in %.0f ms, %lld "
                    "evicted, %lld dropped at --request-timeout\n",
            served, NNORMAL, dt, evicted, slow);
}

/* ---- unread frames and the output budget ------------------------------------------ */

/* A connection whose receive buffer is 4 KiB: it takes next to nothing. */
static int tiny_reader(void)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    cr_assert_geq(fd, 0);
    int rb = 4096;
    setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rb, sizeof rb);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)srv.port)};
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    cr_assert_eq(connect(fd, (struct sockaddr *)&a, sizeof a), 0, "connect: %s", strerror(errno));
    return fd;
}

#define BUDGET_MB 320
#define RSS_SLACK_MB 64 /* the constant SERVER.md states over --max-output-bytes */

Test(output, unread_4k_frames_stay_in_the_budget, .fini = stop, .timeout = 300)
{
    char budget[32];
    snprintf(budget, sizeof budget, "%d", BUDGET_MB << 20);
    const char *args[] = {"--workers", "2", new_flag("--max-output-bytes"), new_value(budget),
                          "--no-modbus", NULL};
    start_with(NULL, args);
    int meaningful = bt_srv_rss_meaningful(&srv);
    bt_scene s;
    scene_of(&s, BT_METHOD_BACKTRACE, 3840, 2160);
    int ctl = conn();
    /* the baseline: one 4K frame with its depth, read whole (planes, scratch
     * and buffers touched) */
    send_render(ctl, 1, &s, BT_OUT_DEPTH);
    cr_assert_eq(read_reply(ctl, 1, IO_MS, NULL, 0), 0);
    long rss0 = bt_rss_kb(srv.pid);

    /* 32 readers of distinct frames that read nothing */
    enum { N = 32 };
    int fd[N];
    for (int i = 0; i < N; i++) {
        fd[i] = tiny_reader();
        bt_scene si = s;
        si.cam.eye.x += 0.01 * (i + 1);
        send_render(fd[i], 1, &si, BT_OUT_DEPTH);
    }
    long peak = rss0;
    double end = bt_ms() + 120000;
    long long frames = 0;
    while (bt_ms() < end) {
        long r = bt_rss_kb(srv.pid);
        peak = r > peak ? r : peak;
        frames = w_stat(ctl, "frames", IO_MS);
        if (frames >= N + 1)
            break;
        usleep(20000);
    }
    for (int k = 0; k < 10; k++, usleep(20000)) {
        long r = bt_rss_kb(srv.pid);
        peak = r > peak ? r : peak;
    }
    cr_expect_geq(frames, N + 1, "only %lld frames rendered", frames);
    long long dropped = w_stat(ctl, "clients_dropped_output", IO_MS);
    long long out = w_stat(ctl, "output_bytes", IO_MS);
    cr_expect_gt(dropped, 0, "no reader was dropped: %d x ~58 MB unsent in a budget of %d MB", N,
                 BUDGET_MB);
    cr_expect_leq(out, (long long)BUDGET_MB << 20, "output_bytes %lld over the budget", out);
    cr_expect(bt_srv_log_has(&srv, "--max-output-bytes"), "no log line for a dropped reader");
    fprintf(stderr, "test_bounds: 32 unread 4K frames: RSS %ld MB -> peak %ld MB (+%ld MB, "
                    "budget %d MB), %lld dropped, %lld bytes unsent\n",
            rss0 >> 10, peak >> 10, (peak - rss0) >> 10, BUDGET_MB, dropped, out);
    if (meaningful)
        cr_expect_leq(peak - rss0, (long)(BUDGET_MB + RSS_SLACK_MB) << 10,
                      "RSS grew %ld MB, budget %d MB + %d MB", (peak - rss0) >> 10, BUDGET_MB,
                      RSS_SLACK_MB);

    /* a frame read by many who take nothing is kept once: 24 readers of
     * the last frame, depth included, cost one copy */
    for (int i = 0; i < N; i++)
        close(fd[i]);
    usleep(200000);
    send_render(ctl, 2, &s, BT_OUT_DEPTH);
    cr_assert_eq(read_reply(ctl, 2, IO_MS, NULL, 0), 0);
    long long drop0 = w_stat(ctl, "clients_dropped_output", IO_MS);
    long rss1 = bt_rss_kb(srv.pid);
    enum { NS = 24 };
    int sh[NS];
    bt_buf b;
    w_buf(&b);
    for (int i = 0; i < NS; i++) {
        sh[i] = tiny_reader();
        cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 5, BT_OUT_DEPTH, NULL), 0);
        cr_assert_eq(w_flush(sh[i], &b), 0);
    }
    bt_buf_free(&b);
    usleep(300000);
    /* the next frame paints over the plane set they are reading */
    bt_scene s2 = s;
    s2.cam.eye.y += 0.5;
    send_render(ctl, 3, &s2, BT_OUT_DEPTH);
    cr_assert_eq(read_reply(ctl, 3, IO_MS, NULL, 0), 0);
    long rss2 = bt_rss_kb(srv.pid);
    long long drop1 = w_stat(ctl, "clients_dropped_output", IO_MS);
    cr_expect_eq(drop1, drop0, "readers of one shared frame were dropped");
    fprintf(stderr, "test_bounds: 24 unread readers of one 4K frame: RSS %ld MB -> %ld MB\n",
            rss1 >> 10, rss2 >> 10);
    if (meaningful) /* one copy of a 4K frame with depth is 58 MB; 24 would be 1.4 GB */
        cr_expect_lt(rss2 - rss1, 150L << 10, "RSS grew %ld MB for one shared frame",
                     (rss2 - rss1) >> 10);
    for (int i = 0; i < NS; i++)
        close(sh[i]);
    close(ctl);
}

/* ---- bounded work ----------------------------------------------------------------- */

Test(work, huge_paper_torus_refused_at_once, .fini = stop, .timeout = 120)
{
    bt_scene s;
    scene_of(&s, BT_METHOD_PAPER, 640, 360);
    s.torus.R = 1e6;
    s.torus.r = 1e6;
    char err[BT_ERR_LEN] = "";
    bt_frame f;
    double t0 = bt_ms();
    int rc = bt_render_frame(&s, NULL, &f, err);
    double dt = bt_ms() - t0;
    if (rc == 0)
        bt_frame_free(&f);
    cr_expect_neq(rc, 0, "paper with R = r = 1e6 rendered in process (%.0f ms)", dt);
    cr_expect_lt(dt, 100.0, "in process: refused after %.0f ms", dt);
    cr_expect(strstr(err, "eye") != NULL, "the message does not say what is expensive: %s", err);
    fprintf(stderr, "test_bounds: paper R = r = 1e6 in process: %s after %.1f ms\n",
            rc ? "refused" : "rendered", dt);

    const char *args[] = {"--workers", "2", "--no-modbus", NULL};
    start_with(NULL, args);
    int fd = conn(), other = conn();
    bt_scene ok;
    scene_of(&ok, BT_METHOD_BACKTRACE, 640, 360);
    send_render(other, 1, &ok, BT_OUT_DEPTH); /* warm the pool */
    cr_assert_eq(read_reply(other, 1, IO_MS, NULL, 0), 0);
    const bt_method ms[] = {BT_METHOD_PAPER};
    for (size_t k = 0; k < sizeof ms / sizeof ms[0]; k++) {
        s.method = ms[k];
        char msg[256] = "";
        t0 = bt_ms();
        send_render(fd, 10 + (uint32_t)k, &s, BT_OUT_DEPTH);
        int code = read_reply(fd, 10 + (uint32_t)k, IO_MS, msg, sizeof msg);
        dt = bt_ms() - t0;
        cr_expect_eq(code, BT_E_CANNOT_RENDER, "%s: reply %d (%s)", bt_method_name(ms[k]), code,
                     msg);
        cr_expect_lt(dt, 100.0, "%s: answered after %.0f ms", bt_method_name(ms[k]), dt);
        cr_expect(strstr(msg, "eye") != NULL, "unclear message: %s", msg);
        fprintf(stderr, "test_bounds: %s R = r = 1e6 on the server: code %d after %.1f ms: %s\n",
                bt_method_name(ms[k]), code, dt, msg);
    }
    /* a method's precondition: constgrid's view condition */
    bt_scene cg;
    scene_of(&cg, BT_METHOD_CONSTGRID, 320, 200);
    cg.cam.target = (bt_vec3){0, 0, 0};
    char msg[256] = "";
    send_render(fd, 20, &cg, BT_OUT_DEPTH);
    int code = read_reply(fd, 20, IO_MS, msg, sizeof msg);
    cr_expect_eq(code, BT_E_CANNOT_RENDER, "constgrid off its condition: reply %d (%s)", code, msg);
    cr_expect(strstr(msg, "condition") != NULL, "unclear message: %s", msg);
    /* and the pool is free for the next frame */
    t0 = bt_ms();
    send_render(other, 2, &ok, BT_OUT_DEPTH);
    cr_expect_eq(read_reply(other, 2, IO_MS, NULL, 0), 0);
    cr_expect_lt(bt_ms() - t0, 2000.0);
    close(fd);
    close(other);
}

/* ---- timeouts on time --------------------------------------------------------------- */

/* The hung worker has filled its buffer for a 7680x4320 frame first: the
 * server must not spend the reply's time tidying up after it. */
Test(timeout, error_within_the_timeout_plus_50ms, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "2", "--frame-timeout", "200", "--no-modbus", NULL};
    start_with("hang:tile=0,width=7680", args);
    cr_assert(wait_workers(2, 10000));
    bt_scene hang;
    scene_of(&hang, BT_METHOD_BACKTRACE, 7680, 4320);
    int fd = conn();
    double worst = 0;
    for (uint32_t k = 1; k <= 4; k++) {
        cr_assert(wait_workers(2, 10000));
        usleep(100000);
        double t0 = bt_ms();
        send_render(fd, k, &hang, BT_OUT_DEPTH);
        char msg[256] = "";
        int code = read_reply(fd, k, IO_MS, msg, sizeof msg);
        double dt = bt_ms() - t0;
        worst = dt > worst ? dt : worst;
        cr_expect_eq(code, BT_E_TIMEOUT, "frame %u: reply %d (%s)", k, code, msg);
        cr_expect(dt >= 195 && dt <= 250, "frame %u: TIMEOUT after %.1f ms, --frame-timeout 200",
                  k, dt);
    }
    fprintf(stderr, "test_bounds: --frame-timeout 200: TIMEOUT at most %.1f ms after the request\n",
            worst);
    close(fd);
}

/* Right after a timeout killed the workers, a small frame is served by
 * their replacements instead of timing out while they are forked. */
Test(timeout, frame_during_a_respawn_waits_for_the_workers, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "2", "--frame-timeout", "300", "--no-modbus", NULL};
    start_with("hang:tile=0,width=641", args);
    cr_assert(wait_workers(2, 10000));
    bt_scene hang, small;
    scene_of(&hang, BT_METHOD_BACKTRACE, 641, 360);
    scene_of(&small, BT_METHOD_BACKTRACE, 64, 48);
    int fd = conn();
    for (uint32_t k = 0; k < 3; k++) { /* the workers die young, one frame after another */
        send_render(fd, 100 + k, &hang, BT_OUT_DEPTH);
        send_render(fd, 200 + k, &small, BT_OUT_DEPTH); /* pipelined: asked during the respawn */
        char msg[256] = "";
        int code = read_reply(fd, 100 + k, IO_MS, msg, sizeof msg);
        cr_expect_eq(code, BT_E_TIMEOUT, "hung frame: reply %d (%s)", code, msg);
        double t0 = bt_ms();
        code = read_reply(fd, 200 + k, IO_MS, msg, sizeof msg);
        cr_expect_eq(code, 0, "round %u: the frame asked during the respawn got %d (%s) after "
                     "%.0f ms", k, code, msg, bt_ms() - t0);
    }
    close(fd);
}

/* SIGTERM while a frame runs longer than the shutdown bound: its client
 * gets ERROR SHUTDOWN, not a bare EOF, and the server exits 0. */
Test(shutdown, sigterm_during_a_long_frame_sends_shutdown, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "2", "--no-modbus", NULL};
    start_with("stall:tile=0,width=641,ms=30000", args);
    cr_assert(wait_workers(2, 10000));
    bt_scene s;
    scene_of(&s, BT_METHOD_BACKTRACE, 641, 360);
    int fd = conn();
    send_render(fd, 9, &s, BT_OUT_DEPTH);
    cr_assert(wait_log("BT_FAULT: stalling", 20000), "no worker stalled");
    double t0 = bt_ms();
    kill(srv.pid, SIGTERM);
    wmsg m;
    int r = w_read(fd, &m, 20000);
    double dt = bt_ms() - t0;
    cr_assert_eq(r, 0, "no reply to the frame cut off by SIGTERM (%d after %.0f ms)", r, dt);
    cr_expect_eq(m.h.type, BT_MSG_ERROR, "got %s", bt_msg_name(m.h.type));
    bt_error_msg e = {0};
    if (m.h.type == BT_MSG_ERROR)
        bt_dec_error(m.p, m.h.len, &e, NULL);
    cr_expect_eq(e.code, BT_E_SHUTDOWN, "ERROR %s (%s)", bt_err_name(e.code), e.msg);
    cr_expect(m.h.flags & BT_HF_CLOSE);
    w_free(&m);
    cr_expect_eq(bt_wait_closed(fd, 5000), 1, "not closed after the SHUTDOWN");
    int self = bt_srv_stop(&srv, 0, 15000);
    cr_expect_eq(self, 0, "btserver did not exit after SIGTERM");
    cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 0, "status 0x%x", srv.status);
    fprintf(stderr, "test_bounds: SIGTERM during a 30 s frame: ERROR %s after %.0f ms\n",
            bt_err_name(e.code), dt);
    close(fd);
}
