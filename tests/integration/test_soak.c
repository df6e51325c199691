/* test_soak.c - a bounded soak of a real btserver: frames of 256x256 from
 * 8 concurrent clients, malformed requests mixed in.  `make soak` runs the
 * full 10,000 frames (BT_SOAK_FRAMES=10000); `make test` a shorter 2,000,
 * so that it and `make sanitize` stay quick on a 2-core machine.
 *
 * 32 scenes (all four methods, torus shapes, views, colours, lights) are
 * rendered in-process once; every frame the server sends is compared byte
 * for byte (RGB, and depth for every other frame) with its scene's render.
 * Each client, every MAL_EVERY frames, sends one malformed request: bad
 * magic, a 4 GB length or a truncated RENDER (each on a connection of its
 * own, which the server must close after its ERROR), a RENDER cut off by
 * the client's close (no reply to wait for), and on its own connection a
 * payload of the wrong size, an invalid scene and an unknown type (errors
 * the protocol recovers from: the next frame on it must still come).
 *
 * Leaks: the RSS (VmRSS) of the server and of each worker is sampled after
 * a quarter of the frames (1,000 at most) and at the end, and may grow by
 * at most RSS_SLACK_KB (not checked under ASan or valgrind, where the RSS
 * is the tool's: bt_srv_rss_meaningful); the server's open descriptors are
 * counted before the clients connect and after they all left, and must be
 * the same; the workers are the same processes at the end (none died).
 * The figures go to stderr ("test_soak: ...") for the closing note.
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <signal.h>
#include <stdarg.h>
#include <stdatomic.h>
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

/* Under LeakSanitizer: Criterion's runner leaks a few bytes of its own at
 * exit when it runs tests in parallel (--jobs 2); that is not ours. */
const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

#define IO_MS 60000
#define N_CLIENTS 8
#define FULL_FRAMES 10000     /* good frames in all: `make soak` (BT_SOAK_FRAMES) */
#define SHORT_FRAMES 2000     /* the default, in `make test` */
#define N_SCENES 32
#define SIZE 256
#define MAL_EVERY 40          /* one malformed request per this many frames, per client */
#define N_MAL_KINDS 7
#define MAX_WARM 1000         /* the warm-up sample after a quarter of the frames, at most this */
#define RSS_SLACK_KB 1024     /* growth allowed from the warm-up sample to the end */


static bt_srv srv;

static void stop(void) { bt_srv_stop_checked_in(&srv, 30000); }

static bt_scene scenes[N_SCENES];
static bt_frame refs[N_SCENES];

/* Scene k: backtrace most often (the server's reason to exist), then march
 * and analytic, and one scene of the paper's method (the slowest); the eye
 * circles the torus at varying heights; the radii, axis, colour and light
 * change with k. */
static void make_scene(int k, bt_scene *s)
{
    static const bt_method m[8] = {BT_METHOD_BACKTRACE, BT_METHOD_BACKTRACE, BT_METHOD_MARCH,
                                   BT_METHOD_BACKTRACE, BT_METHOD_ANALYTIC, BT_METHOD_BACKTRACE,
                                   BT_METHOD_MARCH, BT_METHOD_BACKTRACE};
    bt_scene_default(s);
    s->method = k == 2 ? BT_METHOD_PAPER : m[k % 8]; /* paper: ~6x the others' time */
    s->policy = (bt_policy)((k / 8) % BT_POLICY_COUNT);
    s->cam.width = SIZE;
    s->cam.height = SIZE;
    double a = 2 * M_PI * k / N_SCENES;
    double d = 7 + (k % 5);
    s->cam.eye = v3(d * cos(a), d * sin(a), 1 + (k % 7));
    s->cam.fov_deg = 40 + (k % 4) * 8;
    s->torus.R = 2.5 + 0.25 * (k % 4);
    s->torus.r = 0.4 + 0.15 * (k % 3);
    s->torus.axis = v3(0.1 * (k % 3), 0.05 * (k % 5), 1);
    s->torus.color[0] = (uint8_t)(60 + 6 * k);
    s->torus.color[1] = (uint8_t)(200 - 5 * k);
    s->torus.color[2] = (uint8_t)(120 + 3 * k);
    s->light = v3(5 * sin(a), -5 * cos(a), 10);
}

/* ---- the clients --------------------------------------------------------- */

typedef struct client {
    int idx;
    int fd;
    int frames;          /* good frames checked */
    int depth_frames;    /* of which with the depth plane */
    int mal[N_MAL_KINDS];
    char err[320];       /* the first failure */
} client;

static client cl[N_CLIENTS];
static atomic_int done;  /* good frames over all clients */
static int n_frames;     /* to do, over all clients */

static void cfail(client *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void cfail(client *c, const char *fmt, ...)
{
    if (c->err[0])
        return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(c->err, sizeof c->err, fmt, ap);
    va_end(ap);
}

static void raw_hdr(uint8_t out[BT_HDR_SIZE], uint32_t magic, uint8_t type, uint32_t rid,
                    uint32_t len)
{
    bt_hdr h = {magic, BT_PROTO_VERSION, type, 0, rid, len};
    bt_hdr_write(out, &h);
}

/* Sends n bytes (then shuts its side if asked) and expects ERROR want.  On
 * a connection of its own (fd < 0): a fatal error, so the close flag and
 * the close must follow.  Else the connection must stay usable. */
static int expect_error(client *c, int fd, const void *p, size_t n, int shut, uint16_t want,
                        const char *what)
{
    int own = fd < 0;
    if (own && (fd = bt_tcp_connect(srv.port, IO_MS)) < 0) {
        cfail(c, "%s: connect: %s", what, strerror(errno));
        return -1;
    }
    int rc = -1;
    uint16_t code = 0, flags = 0;
    char msg[256] = "";
    if (bt_send_all(fd, p, n) != 0) {
        cfail(c, "%s: send failed", what);
    } else {
        if (shut)
            shutdown(fd, SHUT_WR);
        if (w_read_error(fd, &code, &flags, msg, sizeof msg, IO_MS) != 0)
            cfail(c, "%s: no ERROR reply", what);
        else if (code != want)
            cfail(c, "%s: ERROR %s (%s), expected %s", what, bt_err_name(code), msg,
                  bt_err_name(want));
        else if (own && (!(flags & BT_HF_CLOSE) || bt_wait_closed(fd, IO_MS) != 1))
            cfail(c, "%s: a fatal ERROR without the close flag and the close", what);
        else if (!own && (flags & BT_HF_CLOSE))
            cfail(c, "%s: the close flag on an error the protocol recovers from", what);
        else
            rc = 0;
    }
    if (own)
        close(fd);
    return rc;
}

static void malformed(client *c, int kind, uint32_t rid)
{
    uint8_t buf[BT_HDR_SIZE + 64];
    bt_buf b;
    w_buf(&b);
    bt_scene s = scenes[(c->idx + kind) % N_SCENES];
    int rc = -1;
    switch (kind) {
    case 0: /* not our magic */
        raw_hdr(buf, 0x48545450u, BT_MSG_PING, rid, 0);
        rc = expect_error(c, -1, buf, BT_HDR_SIZE, 0, BT_E_BAD_MAGIC, "bad magic");
        break;
    case 1: /* a RENDER of 4 GB */
        raw_hdr(buf, BT_PROTO_MAGIC, BT_MSG_RENDER, rid, 0xfffffff0u);
        rc = expect_error(c, -1, buf, BT_HDR_SIZE, 0, BT_E_TOO_BIG, "4 GB length");
        break;
    case 2: /* a RENDER cut after part of its scene, then the peer's FIN */
        if (bt_enc_render(&b, rid, 0, &s, NULL) == 0)
            rc = expect_error(c, -1, b.data, 20 + rid % 150, 1, BT_E_MALFORMED, "truncated");
        break;
    case 3: { /* a RENDER cut off by the client's close: nothing to answer */
        int fd = bt_tcp_connect(srv.port, IO_MS);
        if (fd >= 0 && bt_enc_render(&b, rid, 0, &s, NULL) == 0 &&
            bt_send_all(fd, b.data, 10 + rid % 180) == 0)
            rc = 0;
        else
            cfail(c, "abandoned RENDER: connect or send failed");
        if (fd >= 0)
            close(fd);
        break;
    }
    case 4: /* a RENDER whose payload is the wrong size */
        memset(buf, 0x5a, sizeof buf);
        raw_hdr(buf, BT_PROTO_MAGIC, BT_MSG_RENDER, rid, 10 + rid % 50);
        rc = expect_error(c, c->fd, buf, BT_HDR_SIZE + 10 + rid % 50, 0, BT_E_MALFORMED,
                          "wrong payload size");
        break;
    case 5: /* scenes bt_scene_validate refuses */
        switch (rid % 4) {
        case 0: s.cam.eye.x = NAN; break;
        case 1: s.cam.width = 0; break;
        case 2: s.cam.fov_deg = 200; break;
        default: s.torus.r = -1; break;
        }
        if (bt_enc_render(&b, rid, 0, &s, NULL) == 0)
            rc = expect_error(c, c->fd, b.data, b.len, 0, BT_E_INVALID_SCENE, "invalid scene");
        break;
    default: /* a type no one defined */
        raw_hdr(buf, BT_PROTO_MAGIC, 0x42, rid, 8);
        rc = expect_error(c, c->fd, buf, BT_HDR_SIZE + 8, 0, BT_E_UNKNOWN_TYPE, "unknown type");
        break;
    }
    bt_buf_free(&b);
    if (rc == 0)
        c->mal[kind]++;
}

static void *client_main(void *arg)
{
    client *c = arg;
    int share = n_frames / N_CLIENTS;
    uint32_t rid = 0;
    for (int j = 0; j < share && !c->err[0]; j++) {
        int k = (c->idx * 5 + j * 3) % N_SCENES;
        uint32_t want = (j % 2) ? BT_OUT_DEPTH : 0;
        bt_wire_frame f;
        uint16_t code = 0;
        int rc = w_render(c->fd, ++rid, &scenes[k], want, &f, &code, IO_MS);
        if (rc != 0) {
            cfail(c, "frame %d (scene %d) failed: rc %d, %s", j, k, rc, bt_err_name(code));
            break;
        }
        char why[256];
        int same = w_frame_equal(&f, &refs[k], why, sizeof why);
        int has_depth = f.depth != NULL;
        bt_wire_frame_free(&f);
        if (!same || has_depth != (want != 0)) {
            cfail(c, "frame %d (scene %d): %s", j, k, same ? "depth plane wrong" : why);
            break;
        }
        c->frames++;
        c->depth_frames += has_depth;
        atomic_fetch_add(&done, 1);
        if (j % MAL_EVERY == MAL_EVERY - 1)
            malformed(c, (j / MAL_EVERY + c->idx) % N_MAL_KINDS, ++rid);
    }
    return NULL;
}

/* ---- the test ------------------------------------------------------------ */

typedef struct sample {
    long server_kb;
    int nworkers;
    pid_t wpid[BT_SRVUTIL_MAX_PIDS];
    long worker_kb[BT_SRVUTIL_MAX_PIDS];
} sample;

static void take_sample(sample *sm)
{
    sm->server_kb = bt_rss_kb(srv.pid);
    sm->nworkers = bt_children(srv.pid, sm->wpid, BT_SRVUTIL_MAX_PIDS);
    for (int i = 0; i < sm->nworkers; i++)
        sm->worker_kb[i] = bt_rss_kb(sm->wpid[i]);
}

static long long stat_of(int fd, const char *name)
{
    long long v = w_stat(fd, name, IO_MS);
    cr_assert_geq(v, 0, "STATS %s failed", name);
    return v;
}

Test(soak, ten_thousand_frames_with_malformed_requests, .fini = stop, .timeout = 900)
{
    const char *env = getenv("BT_SOAK_FRAMES");
    n_frames = env && *env ? atoi(env) : SHORT_FRAMES;
    cr_assert(n_frames >= 1000 && n_frames % N_CLIENTS == 0,
              "BT_SOAK_FRAMES=%s: a multiple of %d, at least 1000", env, N_CLIENTS);
    int warm_frames = n_frames / 4 < MAX_WARM ? n_frames / 4 : MAX_WARM;
    char err[BT_SRVUTIL_ERR];
    const char *args[] = {"--workers", "2", "--no-modbus", NULL};
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);
    double t0 = bt_ms();
    for (int k = 0; k < N_SCENES; k++) {
        make_scene(k, &scenes[k]);
        cr_assert_eq(bt_render_frame(&scenes[k], NULL, &refs[k], err), 0, "scene %d: %s", k, err);
    }
    double t_ref = bt_ms() - t0;

    int ctl = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(ctl, 0);
    cr_assert_eq(w_ping(ctl, 1, IO_MS), 0);
    int fds_before = bt_fd_count(srv.pid);
    long long errors_before = stat_of(ctl, "errors");

    pthread_t th[N_CLIENTS];
    t0 = bt_ms();
    for (int i = 0; i < N_CLIENTS; i++) {
        cl[i].idx = i;
        cl[i].fd = bt_tcp_connect(srv.port, IO_MS);
        cr_assert_geq(cl[i].fd, 0);
        cr_assert_eq(pthread_create(&th[i], NULL, client_main, &cl[i]), 0);
    }
    sample warm, last;
    while (atomic_load(&done) < warm_frames) {
        int alive = 0;
        for (int i = 0; i < N_CLIENTS; i++)
            alive += !cl[i].err[0];
        if (!alive)
            break;
        usleep(5000);
    }
    take_sample(&warm);
    double t_warm = bt_ms() - t0;
    for (int i = 0; i < N_CLIENTS; i++)
        pthread_join(th[i], NULL);
    double t_all = bt_ms() - t0;
    take_sample(&last); /* the clients are still connected, as at the warm-up sample */

    int frames = 0, depth = 0, mal[N_MAL_KINDS] = {0}, nmal = 0;
    for (int i = 0; i < N_CLIENTS; i++) {
        cr_expect(!cl[i].err[0], "client %d: %s", i, cl[i].err);
        frames += cl[i].frames;
        depth += cl[i].depth_frames;
        for (int k = 0; k < N_MAL_KINDS; k++) {
            mal[k] += cl[i].mal[k];
            nmal += cl[i].mal[k];
        }
    }
    cr_assert_eq(frames, n_frames, "%d of %d frames came back right", frames, n_frames);
    long long frames_srv = stat_of(ctl, "frames");
    long long errors = stat_of(ctl, "errors") - errors_before;
    long long deaths = stat_of(ctl, "worker_deaths");

    fprintf(stderr,
            "test_soak: %d frames of %dx%d (%d with depth) over %d scenes from %d clients in "
            "%.1f s (%.0f frames/s; the %d references took %.1f s), every one identical to the "
            "in-process render; %d malformed requests (bad magic %d, 4 GB length %d, truncated "
            "%d, abandoned %d, wrong size %d, invalid scene %d, unknown type %d), %lld ERRORs "
            "sent\n",
            frames, SIZE, SIZE, depth, N_SCENES, N_CLIENTS, t_all / 1000, frames / (t_all / 1000),
            N_SCENES, t_ref / 1000, nmal, mal[0], mal[1], mal[2], mal[3], mal[4], mal[5], mal[6],
            errors);
    fprintf(stderr, "test_soak: RSS after %d frames (%.1f s) -> at the end: server %ld -> %ld KiB",
            warm_frames, t_warm / 1000, warm.server_kb, last.server_kb);
    for (int i = 0; i < last.nworkers; i++)
        fprintf(stderr, ", worker %d %ld -> %ld KiB", i, i < warm.nworkers ? warm.worker_kb[i] : -1,
                last.worker_kb[i]);
    int rss_checked = bt_srv_rss_meaningful(&srv);
    fprintf(stderr, " (slack %d KiB%s)\n", RSS_SLACK_KB,
            rss_checked ? "" : "; not checked: ASan's quarantine or valgrind owns the RSS");

    cr_expect_geq(frames_srv, n_frames, "the server counted %lld frames", frames_srv);
    cr_expect_eq(deaths, 0, "%lld workers died", deaths);
    /* every malformed request but the abandoned ones got its ERROR */
    cr_expect_geq(errors, nmal - mal[3], "%lld ERRORs for %d malformed requests", errors,
                  nmal - mal[3]);
    for (int k = 0; k < N_MAL_KINDS; k++)
        cr_expect_gt(mal[k], 0, "malformed kind %d never ran", k);
    cr_assert_geq(warm.server_kb, 0);
    cr_expect(!rss_checked || last.server_kb <= warm.server_kb + RSS_SLACK_KB,
              "server RSS grew from %ld to %ld KiB", warm.server_kb, last.server_kb);
    cr_assert_eq(last.nworkers, warm.nworkers, "%d workers after warm-up, %d at the end",
                 warm.nworkers, last.nworkers);
    cr_expect_eq(last.nworkers, 2);
    for (int i = 0; i < last.nworkers; i++) {
        cr_expect_eq(last.wpid[i], warm.wpid[i], "worker %d is another process", i);
        cr_expect(!rss_checked || last.worker_kb[i] <= warm.worker_kb[i] + RSS_SLACK_KB,
                  "worker %d RSS grew from %ld to %ld KiB", i, warm.worker_kb[i],
                  last.worker_kb[i]);
    }

    /* every connection closed: the server holds the descriptors it held
     * before (a socket left open per client would show here) */
    for (int i = 0; i < N_CLIENTS; i++)
        close(cl[i].fd);
    double end = bt_ms() + IO_MS;
    while (stat_of(ctl, "clients_connected") > 1 && bt_ms() < end)
        usleep(10000);
    cr_expect_eq(stat_of(ctl, "clients_connected"), 1);
    int fds_after = bt_fd_count(srv.pid);
    fprintf(stderr, "test_soak: server descriptors %d before the clients, %d after they left\n",
            fds_before, fds_after);
    cr_expect_eq(fds_after, fds_before, "server descriptors: %d before, %d after", fds_before,
                 fds_after);
    close(ctl);
    for (int k = 0; k < N_SCENES; k++)
        bt_frame_free(&refs[k]);
}
