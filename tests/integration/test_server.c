/* test_server.c - a real btserver on a free loopback port, spoken to over
 * raw sockets with the codec: frames byte-identical to the in-process
 * render for 1, 2 and 3 workers; many concurrent clients; pipelining; slow
 * senders and readers; fairness; the scene door; worker loss; signals.
 * Hostile input lives beside it in test_server_hostile.c.
 *
 * The binary comes from $BT_BIN (exported by `make test`), else bin/.
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/chain.h"
#include "tests/lib/srvcheck.h"
#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

/* Under LeakSanitizer: Criterion's runner leaks a few bytes of its own at
 * exit when it runs tests in parallel (--jobs 2); that is not ours. */
const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

#define IO_MS 60000 /* bound on one reply; generous: the machine is shared */

static bt_srv srv;

static void start(const char *const *args)
{
    char err[BT_SRVUTIL_ERR];
    int rc = bt_srv_start(&srv, args, 20000, err);
    cr_assert_eq(rc, 0, "cannot start btserver: %s", err);
}

static void stop(void) { bt_srv_stop_checked(&srv); } /* a clean stop, so leaks show too */

static int conn(void)
{
    int fd = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(fd, 0, "connect to 127.0.0.1:%d: %s", srv.port, strerror(errno));
    return fd;
}

/* A few scenes that exercise different paths: the default view, a torus
 * cut by the frame's edges, a self-intersecting torus (r > R) on a tilted
 * axis, an eye inside the tube, an edge-on view, and a chain of three links
 * with a sphere and a plane. */
static void scene(int k, bt_method m, bt_policy pol, bt_scene *s)
{
    bt_scene_default(s);
    s->method = m;
    s->policy = pol;
    switch (k) {
    case 0:
        s->cam.width = 400;
        s->cam.height = 300;
        break;
    case 1:
        s->cam.eye = v3(2, -4, 1.5);
        s->cam.target = v3(1, 0, 0);
        s->cam.fov_deg = 70;
        s->cam.width = 321;
        s->cam.height = 203;
        break;
    case 2:
        s->torus.R = 1.0;
        s->torus.r = 1.3;
        s->torus.axis = v3(0.3, 0.2, 1);
        s->cam.eye = v3(0, -6, 3);
        s->cam.width = 256;
        s->cam.height = 256;
        break;
    case 5: /* three interlocked links, a sphere and a plane (worker/gsdf.c) */
        *s = bt_test_chain(3, 1, 240, 150);
        s->method = m;
        s->policy = pol;
        break;
    case 4: /* edge-on: the near and far arcs overlap on screen, so do workers' tiles */
        s->cam.eye = v3(0.5, -9, 0.4);
        s->cam.width = 300;
        s->cam.height = 120;
        break;
    default:
        s->cam.eye = v3(3, 0, 0.1);
        s->cam.target = v3(0, 3, 0);
        s->cam.fov_deg = 90;
        s->cam.width = 200;
        s->cam.height = 150;
        break;
    }
}

static void reference(const bt_scene *s, bt_frame *ref)
{
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_render_frame(s, NULL, ref, err), 0, "in-process render: %s", err);
}

/* Renders s and compares with ref.  Odd request ids ask for the RGB plane
 * run-coded; returns whether it came so. */
static int expect_frame(int fd, uint32_t rid, const bt_scene *s, const bt_frame *ref,
                        const char *what)
{
    bt_wire_frame f;
    uint16_t code = 0;
    uint32_t want = BT_OUT_DEPTH | BT_OUT_STATS | ((rid & 1) ? BT_OUT_RUNS : 0);
    int rc = w_render(fd, rid, s, want, &f, &code, IO_MS);
    if (rc != 0)
        bt_srv_dump_log(&srv);
    cr_assert_eq(rc, 0, "%s: RENDER got no FRAME (rc %d, error %s)", what, rc, bt_err_name(code));
    char why[256];
    int same = w_frame_equal(&f, ref, why, sizeof why);
    int runs = (f.planes & BT_PLANE_RUNS) != 0;
    cr_expect(f.depth != NULL, "%s: no depth plane", what);
    if (rid & 1) { /* coded when the runs are smaller than the plane */
        /* The server codes the frame in bands, one per shader, and each
         * band's runs may end in a background run of their own: up to 8
         * bytes a band more than coding it whole.  Clearly smaller: must
         * come coded; not smaller at all: must come raw. */
        size_t raw = 3 * (size_t)ref->width * ref->height, slack = 8 * 65; /* 64 workers + the server */
        uint8_t *tmp = malloc(raw);
        size_t n = bt_runs_encode(ref->rgb, ref->width, ref->height, NULL, tmp, raw);
        free(tmp);
        if (n == 0)
            cr_expect(!runs, "%s: run-coded, but the runs are no smaller", what);
        else if (n + slack < raw)
            cr_expect(runs, "%s: raw, but the runs are %zu of %zu bytes", what, n, raw);
    } else {
        cr_expect(!runs, "%s: run-coded unasked", what);
    }
    bt_wire_frame_free(&f);
    cr_assert(same, "%s: server frame differs from the in-process render (%s plane): %s", what,
              runs ? "run-coded" : "raw", why);
    return runs;
}

/* ---- identity with the in-process render ------------------------------ */

/* A server with that many workers, and a connection to it. */
static int start_workers(int workers)
{
    char wn[16];
    snprintf(wn, sizeof wn, "%d", workers);
    const char *args[] = {"--workers", wn, NULL};
    start(args);
    return conn();
}

static void identical_with(int workers)
{
    int fd = start_workers(workers);
    static const struct { bt_method m; bt_policy p; } methods[] = {
        {BT_METHOD_BACKTRACE, BT_POLICY_DEPTH}, {BT_METHOD_PAPER, BT_POLICY_DEPTH},
        {BT_METHOD_PAPER, BT_POLICY_CENTER},    {BT_METHOD_ANALYTIC, BT_POLICY_DEPTH},
        {BT_METHOD_MARCH, BT_POLICY_DEPTH},
    };
    uint32_t rid = 1;
    int coded = 0;
    for (int k = 0; k < 6; k++)
        for (size_t m = 0; m < sizeof methods / sizeof methods[0]; m++) {
            bt_scene s;
            bt_frame ref;
            scene(k, methods[m].m, methods[m].p, &s);
            reference(&s, &ref);
            char what[96];
            snprintf(what, sizeof what, "%d workers, scene %d, %s/%s", workers, k,
                     bt_method_name(s.method), bt_policy_name(s.policy));
            coded += expect_frame(fd, rid++, &s, &ref, what);
            if (workers > 1 && !(s.method == BT_METHOD_PAPER && s.policy != BT_POLICY_DEPTH))
                cr_expect_gt(w_stat(fd, "last_tiles", IO_MS), 1, "%s: not split in tiles", what);
            bt_frame_free(&ref);
        }
    /* 15 of the 30 asked for runs; most scenes code smaller */
    cr_expect_geq(coded, 10, "%d of 15 frames came run-coded", coded);
    /* anti-aliased: the exact pass reads across the workers' buffers and
     * the shaders' bands, and must not depend on either */
    static const struct { bt_method m; uint32_t aa; } aa_cases[] = {
        {BT_METHOD_BACKTRACE, 4}, {BT_METHOD_BACKTRACE, 2}, {BT_METHOD_ANALYTIC, 3},
        {BT_METHOD_PAPER, 4}, {BT_METHOD_MARCH, 2}, {BT_METHOD_BACKTRACE, 8},
    };
    for (int k = 0; k < 6; k++) {
        bt_scene s;
        bt_frame ref;
        scene(k, aa_cases[k].m, BT_POLICY_DEPTH, &s);
        s.aa = aa_cases[k].aa;
        reference(&s, &ref);
        char what[96];
        snprintf(what, sizeof what, "%d workers, scene %d, %s, aa %u", workers, k,
                 bt_method_name(s.method), s.aa);
        expect_frame(fd, rid++, &s, &ref, what);
        bt_frame_free(&ref);
    }
    cr_expect_eq(w_stat(fd, "workers", IO_MS), workers);
    cr_expect_eq(w_stat(fd, "workers_alive", IO_MS), workers);
    close(fd);
}

Test(identical, one_worker, .fini = stop, .timeout = 300) { identical_with(1); }
Test(identical, two_workers, .fini = stop, .timeout = 300) { identical_with(2); }
Test(identical, three_workers, .fini = stop, .timeout = 300) { identical_with(3); }

/* The same frames again in the same server: buffers must be clean between
 * frames of different sizes (nothing left over from a bigger one). */
Test(identical, sizes_shrink_and_grow, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    int fd = conn();
    int order[] = {0, 3, 5, 2, 1, 0, 5, 2, 3};
    for (size_t i = 0; i < sizeof order / sizeof order[0]; i++) {
        bt_scene s;
        bt_frame ref;
        scene(order[i], i % 2 ? BT_METHOD_ANALYTIC : BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &s);
        reference(&s, &ref);
        char what[64];
        snprintf(what, sizeof what, "frame %zu (scene %d)", i, order[i]);
        expect_frame(fd, (uint32_t)i + 1, &s, &ref, what);
        bt_frame_free(&ref);
    }
    close(fd);
}

/* ---- the linear plane (BT_OUT_LINEAR) ----------------------------------- */

/* A request with a want word alone (RENDER_CURRENT, GET_LAST_FRAME). */
static int want_frame(int fd, uint8_t type, uint32_t rid, uint32_t want, bt_wire_frame *f)
{
    bt_buf b;
    w_buf(&b);
    int ok = bt_enc_want(&b, type, rid, want, NULL) == 0 && w_flush(fd, &b) == 0;
    bt_buf_free(&b);
    wmsg m;
    if (!ok || w_read(fd, &m, IO_MS) != 0)
        return -1;
    int rc = m.h.type == BT_MSG_FRAME && m.h.rid == rid && bt_dec_frame(m.p, m.h.len, f, NULL) == 0
                 ? 0
                 : -1;
    w_free(&m);
    return rc;
}

/* The shading's floats reach a client bit for bit, as in process: frames
 * of one size whose torus moves, anti-aliased or not, some asking for the
 * plane and some not, so that a plane set's linear plane holds an older
 * frame than its RGB when a frame asks again; then the chain at aa 4.
 * GET_LAST_FRAME gives the plane only when the last frame had it. */
static void linear_with(int workers)
{
    int fd = start_workers(workers);
    for (int i = 0; i < 11; i++) {
        bt_scene s;
        scene(i == 10 ? 5 : 0, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &s);
        if (i < 10)
            s.torus.center = v3(0.5 * (i % 4) - 0.75, 0.3 * (i % 3), 0.2 * i - 1.0);
        s.aa = i % 2 ? 1 : 4;
        int lin = i % 3 == 0 || i == 10;
        bt_renderer rd;
        bt_renderer_init(&rd);
        rd.planes = BT_FRAME_LINEAR;
        char err[BT_ERR_LEN], what[96], why[256];
        const bt_frame *ref = bt_renderer_frame(&rd, &s, NULL, err);
        cr_assert(ref, "in-process render: %s", err);
        snprintf(what, sizeof what, "%d workers, frame %d (aa %u, %s)", workers, i, s.aa,
                 lin ? "linear" : "no linear");
        bt_wire_frame f;
        uint32_t want = BT_OUT_RUNS | (lin ? BT_OUT_LINEAR : 0);
        cr_assert_eq(w_render(fd, (uint32_t)i + 1, &s, want, &f, NULL, IO_MS), 0, "%s: no FRAME",
                     what);
        cr_expect_eq((f.planes & BT_PLANE_LINEAR) != 0, lin, "%s: planes 0x%x", what, f.planes);
        int same = w_frame_equal(&f, ref, why, sizeof why);
        bt_wire_frame_free(&f);
        cr_expect(same, "%s: %s", what, why);
        /* the last frame again: with the plane only if it was shaded with it */
        cr_assert_eq(want_frame(fd, BT_MSG_GET_LAST_FRAME, 100 + (uint32_t)i, BT_OUT_LINEAR, &f), 0,
                     "%s: GET_LAST_FRAME got no FRAME", what);
        cr_expect_eq((f.planes & BT_PLANE_LINEAR) != 0, lin, "%s: GET_LAST_FRAME planes 0x%x",
                     what, f.planes);
        same = w_frame_equal(&f, ref, why, sizeof why);
        bt_wire_frame_free(&f);
        cr_expect(same, "%s: GET_LAST_FRAME: %s", what, why);
        bt_renderer_free(&rd);
    }
    close(fd);
}

/* A version 3 client (before the linear plane) is served as before, in
 * headers of its version; the linear bit is refused to it as MALFORMED,
 * recoverably; the same request at version 4 gets the plane. */
Test(linear, version_3_client, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    int fd = conn();
    bt_buf b;
    w_buf(&b);
    b.version = 3;
    bt_hello hello = {.version = 3};
    cr_assert_eq(bt_enc_hello(&b, 1, &hello, NULL), 0);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_RENDER_CURRENT, 2, BT_OUT_RUNS, NULL), 0);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_RENDER_CURRENT, 3, BT_OUT_LINEAR, NULL), 0);
    b.version = 4;
    cr_assert_eq(bt_enc_want(&b, BT_MSG_RENDER_CURRENT, 4, BT_OUT_LINEAR, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    bt_hello_ok ok;
    cr_expect_eq(m.h.type, BT_MSG_HELLO_OK);
    cr_expect_eq(m.h.version, 3, "HELLO_OK framed as version %u", m.h.version);
    cr_assert_eq(bt_dec_hello_ok(m.p, m.h.len, &ok, NULL), 0);
    cr_expect_eq(ok.version, BT_PROTO_VERSION);
    cr_expect_eq(ok.min_version, 3);
    w_free(&m);
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_expect_eq(m.h.type, BT_MSG_FRAME);
    cr_expect_eq(m.h.version, 3, "FRAME framed as version %u", m.h.version);
    w_free(&m);
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    bt_error_msg e;
    cr_assert_eq(m.h.type, BT_MSG_ERROR);
    cr_assert_eq(bt_dec_error(m.p, m.h.len, &e, NULL), 0);
    cr_expect_eq(e.code, BT_E_MALFORMED, "linear at version 3: %s %s", bt_err_name(e.code), e.msg);
    cr_expect_not_null(strstr(e.msg, "version 4"), "%s", e.msg);
    cr_expect_eq(m.h.flags & BT_HF_CLOSE, 0, "a recoverable refusal closes");
    w_free(&m);
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    bt_wire_frame f;
    cr_assert_eq(m.h.type, BT_MSG_FRAME);
    cr_expect_eq(m.h.version, 4);
    cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
    cr_expect(f.planes & BT_PLANE_LINEAR, "planes 0x%x", f.planes);
    bt_wire_frame_free(&f);
    w_free(&m);
    close(fd);
}

Test(linear, one_worker, .fini = stop, .timeout = 300) { linear_with(1); }
Test(linear, three_workers, .fini = stop, .timeout = 300) { linear_with(3); }

/* ---- many clients ------------------------------------------------------ */

#define NCLIENTS 20

Test(clients, twenty_concurrent, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    bt_scene sc[4];
    bt_frame ref[4];
    bt_method ms[4] = {BT_METHOD_ANALYTIC, BT_METHOD_BACKTRACE, BT_METHOD_MARCH, BT_METHOD_PAPER};
    for (int k = 0; k < 4; k++) {
        scene(k, ms[k], BT_POLICY_DEPTH, &sc[k]);
        sc[k].cam.width = 160 + 16 * k;
        sc[k].cam.height = 120;
        reference(&sc[k], &ref[k]);
    }
    int gate[2];
    cr_assert_eq(pipe(gate), 0);
    pid_t kids[NCLIENTS];
    for (int i = 0; i < NCLIENTS; i++) {
        kids[i] = fork();
        cr_assert_geq(kids[i], 0, "fork: %s", strerror(errno));
        if (kids[i] == 0) {
            close(gate[1]);
            int fd = bt_tcp_connect(srv.port, IO_MS);
            if (fd < 0)
                _exit(10);
            char c;
            if (read(gate[0], &c, 1) != 0) /* wait until every client is connected */
                _exit(11);
            for (int r = 0; r < 3; r++) {
                int k = (i + r) % 4;
                bt_wire_frame f;
                if (w_render(fd, (uint32_t)(r + 1), &sc[k], BT_OUT_DEPTH, &f, NULL, IO_MS) != 0)
                    _exit(12);
                char why[256];
                int same = w_frame_equal(&f, &ref[k], why, sizeof why);
                bt_wire_frame_free(&f);
                if (!same) {
                    fprintf(stderr, "client %d frame %d: %s\n", i, r, why);
                    _exit(13);
                }
            }
            close(fd);
            _exit(0);
        }
    }
    close(gate[0]);
    /* every client is in before any asks */
    int fd = conn();
    double end = bt_ms() + 20000;
    while (w_stat(fd, "clients_connected", IO_MS) < NCLIENTS + 1 && bt_ms() < end)
        usleep(10000);
    cr_expect_geq(w_stat(fd, "clients_connected", IO_MS), NCLIENTS + 1);
    close(gate[1]);
    int failed = 0;
    for (int i = 0; i < NCLIENTS; i++) {
        int st;
        waitpid(kids[i], &st, 0);
        if (!WIFEXITED(st) || WEXITSTATUS(st) != 0) {
            failed++;
            cr_log_error("client %d: status 0x%x", i, st);
        }
    }
    cr_expect_eq(w_stat(fd, "frames", IO_MS), 3 * NCLIENTS);
    close(fd);
    for (int k = 0; k < 4; k++)
        bt_frame_free(&ref[k]);
    if (failed)
        bt_srv_dump_log(&srv);
    cr_assert_eq(failed, 0, "%d of %d clients failed", failed, NCLIENTS);
}

/* A client pipelining many frames does not starve one that asks once. */
Test(clients, fair_round_robin, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    bt_scene s;
    scene(0, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    /* frames long enough (tens of ms) that B, woken on a loaded machine, has
     * sent its request before A's second frame is done */
    s.cam.width = 960;
    s.cam.height = 720;
    enum { N = 8 };
    int ready[2], go[2], tp[2];
    cr_assert_eq(pipe(ready), 0);
    cr_assert_eq(pipe(go), 0);
    cr_assert_eq(pipe(tp), 0);
    pid_t kid = fork();
    if (kid == 0) { /* B: connected first, asks once when told */
        int fd = bt_tcp_connect(srv.port, IO_MS);
        char c = 1;
        if (fd < 0 || write(ready[1], &c, 1) != 1 || read(go[0], &c, 1) != 1)
            _exit(3);
        bt_wire_frame f;
        int rc = w_render(fd, 1, &s, 0, &f, NULL, IO_MS);
        double t = bt_ms();
        if (write(tp[1], &t, sizeof t) != sizeof t)
            _exit(2);
        _exit(rc == 0 ? 0 : 1);
    }
    char c;
    cr_assert_eq(read(ready[0], &c, 1), 1);
    int a = conn();
    bt_buf b;
    w_buf(&b);
    for (int i = 0; i < N; i++)
        cr_assert_eq(bt_enc_render(&b, (uint32_t)i + 1, 0, &s, NULL), 0);
    cr_assert_eq(w_flush(a, &b), 0);
    wmsg m;
    cr_assert_eq(w_read(a, &m, IO_MS), 0);
    w_free(&m);
    /* A's second frame is in the pool now, its third waits in its buffer */
    cr_assert_eq(write(go[1], &c, 1), 1);
    double when[N];
    when[0] = 0;
    for (int i = 1; i < N; i++) {
        cr_assert_eq(w_read(a, &m, IO_MS), 0);
        cr_expect_eq(m.h.rid, (uint32_t)i + 1, "replies in request order");
        w_free(&m);
        when[i] = bt_ms();
    }
    double tb;
    cr_assert_eq(read(tp[0], &tb, sizeof tb), (ssize_t)sizeof tb);
    int st;
    waitpid(kid, &st, 0);
    cr_assert(WIFEXITED(st) && WEXITSTATUS(st) == 0, "the single client got no frame");
    int before = 0;
    for (int i = 1; i < N; i++)
        before += when[i] < tb;
    /* B's frame runs after A's frame in flight and at most one more queued one */
    cr_expect_leq(before, 3, "the pipelining client got %d frames before the other got one",
                  before);
    bt_buf_free(&b);
    close(a);
}

/* ---- pipelining -------------------------------------------------------- */

/* GET_LAST_FRAME with RUNS sends the runs the shade stage coded band by
 * band (bt_planes_join_runs), for one worker (its band and the server's) and
 * for two: run-coded, and the in-process image. */
Test(pipeline, last_frame_run_coded_from_the_bands, .fini = stop, .timeout = 300)
{
    for (int workers = 1; workers <= 2; workers++) {
        char wn[16];
        snprintf(wn, sizeof wn, "%d", workers);
        const char *args[] = {"--workers", wn, NULL};
        start(args);
        bt_scene x;
        scene(1, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &x);
        x.cam.width = 1280; /* enough rows to paint that the bands are shared out */
        x.cam.height = 720;
        bt_frame ref;
        reference(&x, &ref);
        int fd = conn();
        cr_assert(expect_frame(fd, 1, &x, &ref, "the frame"), "%d workers: frame not run-coded",
                  workers);
        bt_buf b;
        w_buf(&b);
        cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 2, BT_OUT_RUNS, NULL), 0);
        cr_assert_eq(w_flush(fd, &b), 0);
        bt_buf_free(&b);
        wmsg m;
        cr_assert_eq(w_read(fd, &m, IO_MS), 0);
        cr_assert_eq(m.h.type, BT_MSG_FRAME, "GET_LAST_FRAME answered %s", bt_msg_name(m.h.type));
        bt_wire_frame f;
        char err[BT_ERR_LEN] = "", why[256];
        cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, err), 0, "%s", err);
        cr_expect(f.planes & BT_PLANE_RUNS, "%d workers: last frame sent raw", workers);
        int same = w_frame_equal(&f, &ref, why, sizeof why);
        bt_wire_frame_free(&f);
        w_free(&m);
        cr_expect(same, "%d workers: last frame: %s", workers, why);
        bt_frame_free(&ref);
        close(fd);
        bt_srv_stop_checked(&srv);
    }
}

Test(pipeline, answered_in_order, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    bt_scene cur, a, bsc;
    scene(2, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &cur);
    scene(1, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &a);
    scene(3, BT_METHOD_MARCH, BT_POLICY_DEPTH, &bsc);
    bt_frame rcur, ra, rb;
    reference(&cur, &rcur);
    reference(&a, &ra);
    reference(&bsc, &rb);

    int fd = conn();
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_set_scene(&b, 1, &cur, NULL), 0);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 2, NULL), 0);
    cr_assert_eq(bt_enc_render(&b, 3, BT_OUT_DEPTH, &a, NULL), 0);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_GET_SCENE, 4, NULL), 0);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_RENDER_CURRENT, 5, BT_OUT_DEPTH, NULL), 0);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 6, NULL), 0);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_STATS, 7, NULL), 0);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 8, BT_OUT_DEPTH, NULL), 0);
    cr_assert_eq(bt_enc_wait_scene(&b, 9, 1, 5000, NULL), 0); /* generation 1 is old: at once */
    cr_assert_eq(bt_enc_render(&b, 10, BT_OUT_DEPTH, &bsc, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0, "one write with ten requests");
    bt_buf_free(&b);

    static const uint8_t types[10] = {BT_MSG_SCENE, BT_MSG_PONG,  BT_MSG_FRAME,
                                      BT_MSG_SCENE, BT_MSG_FRAME, BT_MSG_PONG,
                                      BT_MSG_STATS_REPLY, BT_MSG_FRAME, BT_MSG_SCENE,
                                      BT_MSG_FRAME};
    const bt_frame *refs[11] = {0};
    refs[3] = &ra;
    refs[5] = &rcur;
    refs[8] = &rcur;
    refs[10] = &rb;
    for (uint32_t rid = 1; rid <= 10; rid++) {
        wmsg m;
        cr_assert_eq(w_read(fd, &m, IO_MS), 0, "reply %u", rid);
        cr_assert_eq(m.h.rid, rid, "reply %u came as rid %u", rid, m.h.rid);
        cr_assert_eq(m.h.type, types[rid - 1], "reply %u is %s, expected %s", rid,
                     bt_msg_name(m.h.type), bt_msg_name(types[rid - 1]));
        if (m.h.type == BT_MSG_FRAME) {
            bt_wire_frame f;
            cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
            char why[256];
            int same = w_frame_equal(&f, refs[rid], why, sizeof why);
            if (rid == 5 || rid == 8)
                cr_expect_eq(f.generation, 2u, "frame of the current scene carries its generation");
            bt_wire_frame_free(&f);
            cr_expect(same, "reply %u: %s", rid, why);
        }
        if (m.h.type == BT_MSG_SCENE) {
            uint32_t gen;
            bt_scene got;
            cr_assert_eq(bt_dec_scene_reply(m.p, m.h.len, &gen, &got, NULL), 0);
            cr_expect_eq(gen, 2u, "reply %u: generation", rid);
            cr_expect_eq(got.cam.width, cur.cam.width);
        }
        w_free(&m);
    }
    close(fd);
    bt_frame_free(&rcur);
    bt_frame_free(&ra);
    bt_frame_free(&rb);
}

/* ---- slow peers ---------------------------------------------------------- */

/* One client sends its RENDER a byte per millisecond; the others are served
 * meanwhile with no stall, and the slow one gets the right frame. */
Test(slow, sender_byte_per_ms, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    bt_scene s;
    scene(1, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    bt_frame ref;
    reference(&s, &ref);

    pid_t kid = fork();
    if (kid == 0) {
        int fd = bt_tcp_connect(srv.port, IO_MS);
        if (fd < 0)
            _exit(10);
        bt_buf b;
        w_buf(&b);
        if (bt_enc_render(&b, 42, BT_OUT_DEPTH, &s, NULL) != 0)
            _exit(11);
        for (size_t i = 0; i < b.len; i++) {
            if (bt_send_all(fd, b.data + i, 1) != 0)
                _exit(12);
            usleep(1000);
        }
        wmsg m;
        if (w_read(fd, &m, IO_MS) != 0 || m.h.type != BT_MSG_FRAME || m.h.rid != 42)
            _exit(13);
        bt_wire_frame f;
        if (bt_dec_frame(m.p, m.h.len, &f, NULL) != 0)
            _exit(14);
        char why[256];
        int same = w_frame_equal(&f, &ref, why, sizeof why);
        if (!same)
            fprintf(stderr, "slow client: %s\n", why);
        _exit(same ? 0 : 15);
    }
    int fd = conn();
    double worst = 0, end = bt_ms() + 150; /* while the slow one trickles */
    int pings = 0;
    while (bt_ms() < end) {
        double t = bt_ms();
        cr_assert_eq(w_ping(fd, (uint32_t)++pings, IO_MS), 0);
        if (bt_ms() - t > worst)
            worst = bt_ms() - t;
    }
    bt_scene q;
    scene(0, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &q);
    bt_frame rq;
    reference(&q, &rq);
    expect_frame(fd, 1000, &q, &rq, "frame while a client trickles");
    bt_frame_free(&rq);
    int st;
    waitpid(kid, &st, 0);
    cr_expect(WIFEXITED(st) && WEXITSTATUS(st) == 0, "slow client: status 0x%x", st);
    cr_expect_lt(worst, 1000.0, "a PING took %.1f ms while another client trickled", worst);
    cr_log_info("%d pings while trickling, worst %.2f ms", pings, worst);
    bt_frame_free(&ref);
    close(fd);
}

/* A client that asks for a big frame and does not read it does not hold
 * the others up; when it reads at last, its frame is whole. */
Test(slow, reader_does_not_stall_others, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    bt_scene big;
    scene(0, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &big);
    big.cam.width = 1280;
    big.cam.height = 720;
    bt_frame rbig;
    reference(&big, &rbig);

    int lazy = conn(); /* three 6.4 MB frames: more than the socket buffers hold */
    bt_buf b;
    w_buf(&b);
    for (int i = 0; i < 3; i++)
        cr_assert_eq(bt_enc_render(&b, (uint32_t)i + 1, BT_OUT_DEPTH, &big, NULL), 0);
    cr_assert_eq(w_flush(lazy, &b), 0);
    bt_buf_free(&b);

    int fd = conn();
    bt_scene s;
    scene(2, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    bt_frame ref;
    reference(&s, &ref);
    for (int i = 0; i < 3; i++)
        expect_frame(fd, (uint32_t)i + 1, &s, &ref, "frame while another client does not read");
    usleep(300000);
    /* the lazy client now reads all three */
    for (int i = 0; i < 3; i++) {
        wmsg m;
        cr_assert_eq(w_read(lazy, &m, IO_MS), 0);
        cr_assert_eq(m.h.type, BT_MSG_FRAME);
        bt_wire_frame f;
        cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
        char why[256];
        int same = w_frame_equal(&f, &rbig, why, sizeof why);
        bt_wire_frame_free(&f);
        w_free(&m);
        cr_expect(same, "lazy client's frame %d: %s", i, why);
    }
    bt_frame_free(&ref);
    bt_frame_free(&rbig);
    close(fd);
    close(lazy);
}

/* A connection that reads nothing until told: a 64 KiB receive buffer, so
 * most of a big FRAME stays in the server. */
static int lazy_reader(void)
{
    int lazy = socket(AF_INET, SOCK_STREAM, 0);
    int small = 65536;
    cr_assert_eq(setsockopt(lazy, SOL_SOCKET, SO_RCVBUF, &small, sizeof small), 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)srv.port)};
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    cr_assert_eq(connect(lazy, (struct sockaddr *)&a, sizeof a), 0, "connect: %s", strerror(errno));
    return lazy;
}

/* Until the server has finished a frame, and a little more for its send. */
static void wait_first_frame(int fd)
{
    double end = bt_ms() + IO_MS;
    while (w_stat(fd, "frames", IO_MS) < 1 && bt_ms() < end)
        usleep(10000);
    usleep(100000);
}

/* The server sends a FRAME's RGB plane from its last frame, not from a copy
 * (server/conn.c).  A client that has not taken its frame when the next
 * frame overwrites that one must still get its own, whole: the server copies
 * it first.  The reader's small receive buffer keeps most of the 6 MB plane
 * in the server, which the FIONREAD check confirms. */
Test(slow, unread_frame_survives_the_next_frames, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    bt_scene x, y;
    scene(0, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &x);
    scene(3, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &y);
    x.cam.width = y.cam.width = 1920; /* one size: the overwrite is in place */
    x.cam.height = y.cam.height = 1080;
    bt_frame rx, ry;
    reference(&x, &rx);
    reference(&y, &ry);
    cr_assert(memcmp(rx.rgb, ry.rgb, 3 * (size_t)1920 * 1080) != 0, "the two scenes look alike");

    int lazy = lazy_reader();
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_render(&b, 1, 0, &x, NULL), 0);
    cr_assert_eq(bt_enc_render(&b, 2, BT_OUT_DEPTH, &x, NULL), 0);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 3, NULL), 0);
    cr_assert_eq(w_flush(lazy, &b), 0);
    bt_buf_free(&b);

    int fd = conn();
    wait_first_frame(fd);
    int queued = 0;
    cr_assert_eq(ioctl(lazy, FIONREAD, &queued), 0);
    cr_expect_lt(queued, 3 * 1920 * 1080, "%d bytes already with the reader", queued);
    for (int i = 0; i < 2; i++) /* overwrite the last frame, twice */
        expect_frame(fd, (uint32_t)i + 10, &y, &ry, "the other client's frame");

    for (uint32_t rid = 1; rid <= 2; rid++) {
        wmsg m;
        cr_assert_eq(w_read(lazy, &m, IO_MS), 0);
        cr_assert_eq(m.h.type, BT_MSG_FRAME, "reply %u: %s", rid, bt_msg_name(m.h.type));
        cr_expect_eq(m.h.rid, rid);
        bt_wire_frame f;
        cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
        cr_expect_eq(f.depth != NULL, rid == 2, "frame %u: depth plane %s", rid,
                     f.depth ? "present" : "missing");
        char why[256];
        int same = w_frame_equal(&f, &rx, why, sizeof why);
        bt_wire_frame_free(&f);
        w_free(&m);
        cr_expect(same, "the reader's frame %u: %s", rid, why);
    }
    wmsg m;
    cr_assert_eq(w_read(lazy, &m, IO_MS), 0);
    cr_expect_eq(m.h.type, BT_MSG_PONG, "then %s", bt_msg_name(m.h.type));
    cr_expect_eq(m.h.rid, 3);
    w_free(&m);
    bt_frame_free(&rx);
    bt_frame_free(&ry);
    close(fd);
    close(lazy);
}

/* The same for a run-coded plane, which the server sends from the runs it
 * made of its last frame: at 7680 x 4320 they are about 10 MB, more than the
 * kernel's buffers hold, so they are still being sent when the other client's
 * frames (asking for runs too) recode over them. */
Test(slow, unread_run_coded_frame_survives_the_next_frames, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    bt_scene x, y;
    scene(0, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &x);
    scene(3, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &y);
    x.cam.width = y.cam.width = 7680;
    x.cam.height = y.cam.height = 4320;
    bt_frame rx, ry;
    reference(&x, &rx);
    reference(&y, &ry);
    size_t raw = 3 * (size_t)7680 * 4320;
    uint8_t *tmp = malloc(raw);
    size_t nx = bt_runs_encode(rx.rgb, 7680, 4320, NULL, tmp, raw);
    free(tmp);
    cr_assert_gt(nx, (size_t)8 << 20, "runs of %zu bytes would fit the kernel's buffers", nx);

    int lazy = lazy_reader();
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_render(&b, 1, BT_OUT_RUNS, &x, NULL), 0);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 2, NULL), 0);
    cr_assert_eq(w_flush(lazy, &b), 0);
    bt_buf_free(&b);

    int fd = conn();
    wait_first_frame(fd);
    for (uint32_t rid = 11; rid <= 13; rid += 2) /* odd: run-coded, over the same runs */
        expect_frame(fd, rid, &y, &ry, "the other client's frame");

    wmsg m;
    cr_assert_eq(w_read(lazy, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_FRAME, "reply: %s", bt_msg_name(m.h.type));
    bt_wire_frame f;
    char err[BT_ERR_LEN] = "";
    int rc = bt_dec_frame(m.p, m.h.len, &f, err);
    cr_assert_eq(rc, 0, "the reader's frame does not decode: %s", err);
    cr_expect(f.planes & BT_PLANE_RUNS, "planes 0x%x", f.planes);
    char why[256];
    int same = w_frame_equal(&f, &rx, why, sizeof why);
    bt_wire_frame_free(&f);
    w_free(&m);
    cr_expect(same, "the reader's frame: %s", why);
    cr_assert_eq(w_read(lazy, &m, IO_MS), 0);
    cr_expect_eq(m.h.type, BT_MSG_PONG, "then %s", bt_msg_name(m.h.type));
    w_free(&m);
    bt_frame_free(&rx);
    bt_frame_free(&ry);
    close(fd);
    close(lazy);
}

/* ---- the scene door ----------------------------------------------------- */

Test(scene, wait_scene_wakes_on_set, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "1", NULL};
    start(args);
    int w = conn(), c = conn();
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_wait_scene(&b, 5, 1, 30000, NULL), 0);
    cr_assert_eq(w_flush(w, &b), 0);
    usleep(100000);
    cr_assert_eq(w_ping(c, 1, IO_MS), 0, "others are served while one waits");
    bt_scene s;
    scene(3, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    double t0 = bt_ms();
    cr_assert_eq(bt_enc_set_scene(&b, 2, &s, NULL), 0);
    cr_assert_eq(w_flush(c, &b), 0);
    wmsg m;
    cr_assert_eq(w_read(c, &m, IO_MS), 0);
    cr_expect_eq(m.h.type, BT_MSG_SCENE);
    w_free(&m);
    cr_assert_eq(w_read(w, &m, IO_MS), 0);
    double dt = bt_ms() - t0;
    cr_assert_eq(m.h.type, BT_MSG_SCENE);
    cr_expect_eq(m.h.rid, 5u);
    uint32_t gen;
    bt_scene got;
    cr_assert_eq(bt_dec_scene_reply(m.p, m.h.len, &gen, &got, NULL), 0);
    cr_expect_eq(gen, 2u);
    cr_expect_eq(got.cam.width, s.cam.width);
    cr_expect_lt(dt, 2000.0, "the waiter woke %.0f ms after the change", dt);
    w_free(&m);

    /* a wait that times out answers with the unchanged generation */
    t0 = bt_ms();
    cr_assert_eq(bt_enc_wait_scene(&b, 6, 2, 200, NULL), 0);
    cr_assert_eq(w_flush(w, &b), 0);
    cr_assert_eq(w_read(w, &m, IO_MS), 0);
    dt = bt_ms() - t0;
    cr_assert_eq(bt_dec_scene_reply(m.p, m.h.len, &gen, &got, NULL), 0);
    cr_expect_eq(gen, 2u);
    cr_expect_geq(dt, 150.0, "timed-out wait answered after %.0f ms", dt);
    w_free(&m);

    /* an invalid scene is refused and changes nothing */
    s.cam.fov_deg = 200;
    cr_assert_eq(bt_enc_set_scene(&b, 7, &s, NULL), 0);
    cr_assert_eq(w_flush(c, &b), 0);
    uint16_t code;
    cr_assert_eq(w_read_error(c, &code, NULL, NULL, 0, IO_MS), 0);
    cr_expect_eq(code, BT_E_INVALID_SCENE);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_GET_SCENE, 8, NULL), 0);
    cr_assert_eq(w_flush(c, &b), 0);
    cr_assert_eq(w_read(c, &m, IO_MS), 0);
    cr_assert_eq(bt_dec_scene_reply(m.p, m.h.len, &gen, &got, NULL), 0);
    cr_expect_eq(gen, 2u);
    w_free(&m);

    /* GET_LAST_FRAME before and after a frame */
    cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 9, 0, NULL), 0);
    cr_assert_eq(w_flush(c, &b), 0);
    cr_assert_eq(w_read_error(c, &code, NULL, NULL, 0, IO_MS), 0);
    cr_expect_eq(code, BT_E_NO_FRAME);
    bt_buf_free(&b);
    close(w);
    close(c);
}

/* ---- limits --------------------------------------------------------------- */

Test(limits, max_clients_and_max_pixels, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "1", "--max-clients", "2", "--max-pixels", "100000", NULL};
    start(args);
    int a = conn(), b = conn();
    cr_assert_eq(w_ping(a, 1, IO_MS), 0);
    cr_assert_eq(w_ping(b, 1, IO_MS), 0);
    int c = conn();
    uint16_t code = 0, flags = 0;
    cr_assert_eq(w_read_error(c, &code, &flags, NULL, 0, IO_MS), 0, "third client: no ERROR");
    cr_expect_eq(code, BT_E_BUSY);
    cr_expect(flags & BT_HF_CLOSE);
    cr_expect_eq(bt_wait_closed(c, 5000), 1);
    close(c);

    bt_scene s;
    scene(0, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    s.cam.width = 400;
    s.cam.height = 300; /* 120000 > 100000 */
    bt_wire_frame f;
    cr_assert_eq(w_render(a, 2, &s, 0, &f, &code, IO_MS), 1, "a frame over --max-pixels");
    cr_expect_eq(code, BT_E_INVALID_SCENE);
    s.cam.height = 250; /* 100000: at the limit */
    bt_frame ref;
    reference(&s, &ref);
    expect_frame(a, 3, &s, &ref, "a frame at --max-pixels");
    bt_frame_free(&ref);
    close(a);
    close(b);
    /* a slot frees when a client leaves */
    usleep(100000);
    c = conn();
    cr_expect_eq(w_ping(c, 1, IO_MS), 0);
    close(c);
}

/* Object counts over the caps are refused on the wire, by the counts alone
 * (the message is far too short for 17 tori), and the connection stays. */
Test(limits, object_counts_on_the_wire, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "1", NULL};
    start(args);
    int fd = conn();
    bt_scene s;
    scene(0, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    static const uint8_t counts[][3] = {{16, 0, 0}, {255, 0, 0}, {0, 9, 8}, {0, 17, 0}};
    static const char *const want[] = {"tori: a scene holds 1..16 tori, got 17", "tori:",
                                       "at most 16 spheres and planes", "at most 16 spheres"};
    for (int k = 0; k < 4; k++) {
        bt_buf b;
        w_buf(&b);
        cr_assert_eq(bt_enc_set_scene(&b, 5, &s, NULL), 0);
        memcpy(b.data + BT_HDR_SIZE + BT_SCENE_WIRE_SIZE, counts[k], 3);
        cr_assert_eq(w_flush(fd, &b), 0);
        bt_buf_free(&b);
        uint16_t code = 0, flags = 0;
        char msg[256] = "";
        cr_assert_eq(w_read_error(fd, &code, &flags, msg, sizeof msg, IO_MS), 0, "no ERROR");
        cr_expect_eq(code, BT_E_MALFORMED, "case %d: %s", k, bt_err_name(code));
        cr_expect(strstr(msg, want[k]), "case %d: \"%s\" lacks \"%s\"", k, msg, want[k]);
        cr_expect_eq(flags & BT_HF_CLOSE, 0, "not fatal");
    }
    cr_expect_eq(w_ping(fd, 6, IO_MS), 0, "the connection is still served");
    close(fd);
}

/* ---- workers ------------------------------------------------------------- */

Test(workers, killed_worker_is_replaced_and_frames_stay_right, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    pid_t kids[BT_SRVUTIL_MAX_PIDS];
    usleep(100000);
    int n = bt_children(srv.pid, kids, BT_SRVUTIL_MAX_PIDS);
    cr_assert_eq(n, 2, "btserver has %d children, expected 2 workers", n);

    bt_scene s;
    scene(0, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    s.cam.width = 1920; /* long enough to be killed in the middle */
    s.cam.height = 1080;
    bt_frame ref;
    reference(&s, &ref);
    int fd = conn();
    expect_frame(fd, 100, &s, &ref, "warm-up frame"); /* the slots' pages are in, now */
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_render(&b, 1, BT_OUT_DEPTH, &s, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    usleep(25000);
    kill(kids[0], SIGKILL); /* mid-frame, holding a tile, most likely */
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_FRAME, "got %s", bt_msg_name(m.h.type));
    bt_wire_frame f;
    cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
    char why[256];
    int same = w_frame_equal(&f, &ref, why, sizeof why);
    bt_wire_frame_free(&f);
    w_free(&m);
    cr_expect(same, "frame with a worker killed: %s", why);

    double end = bt_ms() + 10000;
    while (w_stat(fd, "workers_alive", IO_MS) < 2 && bt_ms() < end)
        usleep(50000);
    cr_expect_eq(w_stat(fd, "workers_alive", IO_MS), 2, "the dead worker was not replaced");
    cr_expect_geq(w_stat(fd, "worker_deaths", IO_MS), 1);
    cr_expect(bt_pid_gone(kids[0]));
    expect_frame(fd, 2, &s, &ref, "frame after the respawn");
    bt_frame_free(&ref);
    bt_buf_free(&b);
    close(fd);
}

/* ---- signals --------------------------------------------------------------- */

static void stops_cleanly(int sig, int with_frame)
{
    bt_shm_snap before;
    bt_shm_snapshot(&before);
    const char *args[] = {"--workers", "2", NULL};
    start(args);
    usleep(100000);
    pid_t kids[BT_SRVUTIL_MAX_PIDS];
    int n = bt_children(srv.pid, kids, BT_SRVUTIL_MAX_PIDS);
    cr_assert_eq(n, 2, "btserver has %d children, expected 2 workers", n);

    int fd = conn();
    int idle = conn();
    cr_assert_eq(w_ping(idle, 1, IO_MS), 0);
    bt_scene s;
    scene(0, BT_METHOD_ANALYTIC, BT_POLICY_DEPTH, &s);
    s.cam.width = 1280;
    s.cam.height = 720;
    if (with_frame) {
        bt_buf b;
        w_buf(&b);
        cr_assert_eq(bt_enc_render(&b, 1, 0, &s, NULL), 0);
        cr_assert_eq(bt_enc_render(&b, 2, 0, &s, NULL), 0); /* queued behind it */
        cr_assert_eq(w_flush(fd, &b), 0);
        bt_buf_free(&b);
        usleep(30000);
    }
    double t0 = bt_ms();
    kill(srv.pid, sig);
    if (with_frame) {
        /* the frame in flight is finished (or refused), the queued one refused */
        wmsg m;
        cr_assert_eq(w_read(fd, &m, IO_MS), 0, "no reply to the frame in flight");
        cr_expect(m.h.type == BT_MSG_FRAME || m.h.type == BT_MSG_ERROR, "got %s",
                  bt_msg_name(m.h.type));
        w_free(&m);
        uint16_t code = 0;
        int rc = w_read_error(fd, &code, NULL, NULL, 0, IO_MS);
        cr_expect(rc == 0 && code == BT_E_SHUTDOWN, "queued frame: rc %d code %s", rc,
                  bt_err_name(code));
    }
    int self = bt_srv_stop(&srv, 0, 15000); /* signal 0: just wait */
    double dt = bt_ms() - t0;
    cr_assert_eq(self, 0, "btserver did not exit within 15 s of signal %d", sig);
    cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 0,
              "exit status 0x%x after signal %d", srv.status, sig);
    cr_expect_lt(dt, 12000.0, "took %.0f ms to stop", dt);
    for (int i = 0; i < n; i++)
        cr_expect(bt_pid_gone(kids[i]), "worker %d is still there", (int)kids[i]);
    char fresh[1024];
    int k = bt_shm_new_entries(&before, fresh, sizeof fresh);
    cr_expect_eq(k, 0, "new /dev/shm entries: %s", fresh);
    cr_expect_eq(bt_wait_closed(idle, 5000), 1, "an idle client was not disconnected");
    cr_expect_neq(access(srv.port_file, F_OK), 0, "port file left behind");
    close(fd);
    close(idle);
}

Test(signals, sigterm_idle, .fini = stop, .timeout = 120) { stops_cleanly(SIGTERM, 0); }
Test(signals, sigterm_frame_in_flight, .fini = stop, .timeout = 120) { stops_cleanly(SIGTERM, 1); }
Test(signals, sigint_frame_in_flight, .fini = stop, .timeout = 120) { stops_cleanly(SIGINT, 1); }

/* ---- worker placement ------------------------------------------------------ */

/* Wherever the workers are: one frame identical to the in-process render,
 * then the server stops cleanly. */
static void frame_then_stop(const char *what)
{
    int fd = conn();
    bt_scene s;
    bt_frame ref;
    scene(0, BT_METHOD_BACKTRACE, BT_POLICY_DEPTH, &s);
    reference(&s, &ref);
    expect_frame(fd, 1, &s, &ref, what);
    bt_frame_free(&ref);
    close(fd);
    bt_srv_stop_checked(&srv);
}

/* auto (the default): each worker on one CPU of the server's set, in turn;
 * none: the workers keep the server's set. */
Test(workers, cpu_affinity_auto_pins_and_none_does_not, .fini = stop, .timeout = 120)
{
    uint64_t mine = bt_cpus_allowed(getpid());
    int ncpu = __builtin_popcountll(mine);
    for (int mode = 0; mode < 2; mode++) {
        const char *args[] = {"--workers", "3", "--cpu-affinity", mode ? "none" : "auto", NULL};
        start(args);
        pid_t w[8];
        int n = bt_children(srv.pid, w, 8);
        cr_assert_eq(n, 3, "%d workers, expected 3", n);
        uint64_t seen = 0;
        for (int i = 0; i < n; i++) {
            uint64_t m = bt_cpus_allowed(w[i]);
            if (mode == 1 || ncpu < 2) {
                cr_expect_eq(m, mine, "worker %d: CPUs %#llx, the server's are %#llx", i,
                             (unsigned long long)m, (unsigned long long)mine);
            } else {
                cr_expect_eq(__builtin_popcountll(m), 1, "worker %d: CPUs %#llx, not one", i,
                             (unsigned long long)m);
                cr_expect_eq(m & ~mine, 0, "worker %d: CPU outside the server's set", i);
                seen |= m;
            }
        }
        if (mode == 0 && ncpu >= 2) /* 3 workers over the set: at least 2 CPUs used */
            cr_expect_geq(__builtin_popcountll(seen), 2, "workers all on CPUs %#llx",
                          (unsigned long long)seen);
        frame_then_stop(mode ? "unpinned" : "pinned");
    }
}

/* auto with fewer workers than CPUs: every worker has a CPU of its own and
 * the server keeps the others, so the band it shades next to the workers
 * never queues behind one of them; none leaves the server where it was. */
Test(workers, fewer_workers_than_cpus_keep_the_server_off_theirs, .fini = stop, .timeout = 120)
{
    uint64_t mine = bt_cpus_allowed(getpid());
    int ncpu = __builtin_popcountll(mine);
    if (ncpu < 2)
        cr_skip_test("one CPU: nothing to keep apart");
    char nw[16];
    snprintf(nw, sizeof nw, "%d", ncpu - 1);
    for (int mode = 0; mode < 2; mode++) {
        const char *args[] = {"--workers", nw, "--cpu-affinity", mode ? "none" : "auto", NULL};
        start(args);
        pid_t w[64];
        int n = bt_children(srv.pid, w, 64);
        cr_assert_eq(n, ncpu - 1, "%d workers, expected %d", n, ncpu - 1);
        uint64_t server = bt_cpus_allowed(srv.pid), workers = 0;
        if (mode == 1) {
            cr_expect_eq(server, mine, "unpinned server on CPUs %#llx", (unsigned long long)server);
        } else {
            for (int i = 0; i < n; i++) {
                uint64_t m = bt_cpus_allowed(w[i]);
                cr_expect_eq(__builtin_popcountll(m), 1, "worker %d: CPUs %#llx, not one", i,
                             (unsigned long long)m);
                cr_expect_eq(m & workers, 0, "worker %d shares CPU %#llx", i, (unsigned long long)m);
                workers |= m;
            }
            cr_expect_eq(server & workers, 0, "server on CPUs %#llx, workers on %#llx",
                         (unsigned long long)server, (unsigned long long)workers);
            cr_expect_eq(server | workers, mine, "server %#llx + workers %#llx, set %#llx",
                         (unsigned long long)server, (unsigned long long)workers,
                         (unsigned long long)mine);
        }
        frame_then_stop(mode ? "unpinned" : "pinned");
    }
}

/* ---- flags ------------------------------------------------------------------ */

static int run_server(const char *const *args, char *out, size_t cap)
{
    return bt_run_prog("btserver", args, out, cap);
}

Test(flags, help_and_bad_values, .timeout = 60)
{
    char out[8192];
    const char *help[] = {"--help", NULL};
    cr_expect_eq(run_server(help, out, sizeof out), 0);
    const char *names[] = {"--bind",        "--port",      "--port-file", "--workers",
                           "--cpu-affinity", "--max-pixels", "--max-clients", "--log-level",
                           "--help"};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        cr_expect(strstr(out, names[i]) != NULL, "--help does not mention %s", names[i]);
    const char *bad[][3] = {{"--workers", "0", NULL},    {"--workers", "x", NULL},
                            {"--port", "70000", NULL},   {"--max-pixels", "0", NULL},
                            {"--log-level", "loud", NULL}, {"--bogus", NULL, NULL},
                            {"--cpu-affinity", "all", NULL}, {"--cpu-affinity", "", NULL}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++)
        cr_expect_eq(run_server(bad[i], out, sizeof out), 2, "%s %s: not refused", bad[i][0],
                     bad[i][1] ? bad[i][1] : "");
}

Test(flags, port_file_and_log_format, .fini = stop, .timeout = 60)
{
    const char *args[] = {"--workers", "1", "--log-level", "debug", NULL};
    start(args);
    FILE *f = fopen(srv.port_file, "r");
    cr_assert_not_null(f);
    char line[128];
    cr_assert_not_null(fgets(line, sizeof line, f));
    fclose(f);
    char want[64];
    snprintf(want, sizeof want, "proto=%d\n", srv.port);
    cr_expect_str_eq(line, want);
    int fd = conn();
    cr_assert_eq(w_ping(fd, 1, IO_MS), 0);
    close(fd);
    bt_srv_stop(&srv, SIGTERM, 10000);
    f = fopen(srv.log, "r");
    cr_assert_not_null(f);
    int lines = 0, listening = 0;
    char l[1024];
    while (fgets(l, sizeof l, f)) {
        int y, mo, d, h, mi, s, ms;
        char lvl[8];
        cr_expect_eq(sscanf(l, "%4d-%2d-%2dT%2d:%2d:%2d.%3dZ %7s", &y, &mo, &d, &h, &mi, &s, &ms, lvl),
                     8, "log line not in the format: %s", l);
        listening += strstr(l, "INFO  listening proto=127.0.0.1:") != NULL;
        lines++;
    }
    fclose(f);
    cr_expect_gt(lines, 2);
    cr_expect_eq(listening, 1);
}
