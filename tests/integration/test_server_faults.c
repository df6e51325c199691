/* test_server_faults.c - a real btserver whose workers die or hang:
 * kill -9 of a worker in the middle of a 3840x2160 frame (the frame comes
 * back bit-identical to the undisturbed one and the worker is replaced), a
 * tile that crashes every worker that takes it (its frame alone fails,
 * after the bounded tries), a hung worker and --frame-timeout, and the
 * server itself killed or stopped under load.  Faults are switched on with
 * BT_FAULT (server/SERVER.md) in the server's environment.
 */
#include <criterion/criterion.h>

#include <errno.h>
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

/* Starts the server with BT_FAULT=fault (NULL: none) in its environment. */
static void start_with(const char *fault, const char *const *args)
{
    bt_srv_start_faulty(&srv, fault, args);
}

static void stop(void) { bt_srv_stop_checked(&srv); }

static int conn(void) { return bt_srv_conn_checked(&srv, IO_MS); }

static void scene_of(bt_scene *s, bt_method m, uint32_t w, uint32_t h)
{
    bt_scene_default(s);
    s->method = m;
    s->cam.width = w;
    s->cam.height = h;
}

/* Waits up to ms for a log line holding needle; returns the number after
 * "(pid " in it, 0 if the line has none, -1 if no such line came. */
static int wait_log_pid(const char *needle, int ms)
{
    double end = bt_ms() + ms;
    do {
        FILE *f = fopen(srv.log, "r");
        char line[1024];
        while (f && fgets(line, sizeof line, f)) {
            if (!strstr(line, needle))
                continue;
            const char *p = strstr(line, "(pid ");
            int pid = 0;
            if (p)
                sscanf(p, "(pid %d", &pid);
            fclose(f);
            return pid;
        }
        if (f)
            fclose(f);
        usleep(5000);
    } while (bt_ms() < end);
    return -1;
}

/* Waits until the server has n worker children, none of them in gone[]. */
static int wait_workers(int n, const pid_t *gone, int ngone, int ms)
{
    double end = bt_ms() + ms;
    do {
        pid_t kids[BT_SRVUTIL_MAX_PIDS];
        int k = bt_children(srv.pid, kids, BT_SRVUTIL_MAX_PIDS), stale = 0;
        for (int i = 0; i < k; i++)
            for (int j = 0; j < ngone; j++)
                stale += kids[i] == gone[j];
        if (k == n && !stale)
            return 1;
        usleep(20000);
    } while (bt_ms() < end);
    return 0;
}

static int frames_same(const bt_wire_frame *a, const bt_wire_frame *b, char *why, size_t cap)
{
    size_t px = (size_t)a->width * a->height;
    if (a->width != b->width || a->height != b->height) {
        snprintf(why, cap, "%ux%u vs %ux%u", a->width, a->height, b->width, b->height);
        return 0;
    }
    if (memcmp(a->rgb, b->rgb, 3 * px) != 0) {
        snprintf(why, cap, "RGB differs");
        return 0;
    }
    if (!a->depth || !b->depth || memcmp(a->depth, b->depth, 4 * px) != 0) {
        snprintf(why, cap, "depth differs (or is missing)");
        return 0;
    }
    return 1;
}

/* Reads the reply to rid; asserts it is a FRAME. */
static void read_frame(int fd, uint32_t rid, bt_wire_frame *f, const char *what)
{
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0, "%s: no reply", what);
    bt_error_msg e = {0};
    if (m.h.type == BT_MSG_ERROR)
        bt_dec_error(m.p, m.h.len, &e, NULL);
    if (m.h.type != BT_MSG_FRAME)
        bt_srv_dump_log(&srv);
    cr_assert_eq(m.h.type, BT_MSG_FRAME, "%s: got %s (%s %s)", what, bt_msg_name(m.h.type),
                 bt_err_name(e.code), e.msg);
    cr_assert_eq(m.h.rid, rid);
    cr_assert_eq(bt_dec_frame(m.p, m.h.len, f, NULL), 0);
    w_free(&m);
}

static void send_render(int fd, uint32_t rid, const bt_scene *s)
{
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_render(&b, rid, BT_OUT_DEPTH, s, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
}

/* RENDER of s on fd; asserts a FRAME comes back. */
static void render_ok(int fd, uint32_t rid, const bt_scene *s, bt_wire_frame *f, const char *what)
{
    send_render(fd, rid, s);
    read_frame(fd, rid, f, what);
}

/* RENDER of s on fd; asserts a FRAME identical to the in-process render. */
static void render_right(int fd, uint32_t rid, const bt_scene *s, const char *what)
{
    bt_wire_frame f;
    render_ok(fd, rid, s, &f, what);
    bt_frame ref;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_render_frame(s, NULL, &ref, err), 0, "%s", err);
    char why[256];
    int same = w_frame_equal(&f, &ref, why, sizeof why);
    bt_frame_free(&ref);
    bt_wire_frame_free(&f);
    cr_expect(same, "%s: %s", what, why);
}

/* ---- kill -9 of a worker mid-frame ------------------------------------------ */

/* Frame 2 (the second one) stalls its worker on tile 4 for a while: that
 * worker is then known to be inside the frame, holding a tile, with the
 * tiles before it rendered into its slot.  It is killed with SIGKILL
 * there; the frame must still come back, identical to frame 1. */
Test(kill9, worker_mid_4k_frame, .fini = stop, .timeout = 300)
{
    const char *args[] = {"--workers", "2", "--log-level", "debug", NULL};
    start_with("stall:tile=4,frame=2,ms=1500", args);
    cr_assert(wait_workers(2, NULL, 0, 10000), "btserver does not have 2 workers");
    pid_t before[BT_SRVUTIL_MAX_PIDS];
    cr_assert_eq(bt_children(srv.pid, before, BT_SRVUTIL_MAX_PIDS), 2);

    bt_scene s;
    scene_of(&s, BT_METHOD_BACKTRACE, 3840, 2160);
    int fd = conn();
    bt_wire_frame calm, hit;
    render_ok(fd, 1, &s, &calm, "undisturbed 4K frame");

    send_render(fd, 2, &s);
    int victim = wait_log_pid("BT_FAULT: stalling on tile 4 of frame 2", 20000);
    cr_assert_gt(victim, 0, "no worker reached tile 4 of frame 2");
    cr_assert(victim == before[0] || victim == before[1], "pid %d is not a worker", victim);
    cr_assert_eq(kill(victim, SIGKILL), 0);
    read_frame(fd, 2, &hit, "4K frame with a worker killed in it");
    char why[128];
    int same = frames_same(&calm, &hit, why, sizeof why);
    cr_expect(same, "frame with a worker killed differs from the undisturbed one: %s", why);
    bt_wire_frame_free(&hit);

    /* the lost tiles went around again, and the worker was replaced */
    cr_expect(bt_srv_log_has(&srv, "killed by signal 9"), "the death was not noticed");
    cr_expect(bt_srv_log_has(&srv, "round 2"), "no second round for the lost tiles");
    pid_t gone[1] = {victim};
    cr_expect(wait_workers(2, gone, 1, 10000), "the killed worker was not replaced");
    cr_expect(bt_pid_gone(victim));
    cr_expect_eq(w_stat(fd, "workers_alive", IO_MS), 2);
    cr_expect_eq(w_stat(fd, "worker_deaths", IO_MS), 1);
    render_ok(fd, 3, &s, &hit, "4K frame after the respawn");
    cr_expect(frames_same(&calm, &hit, why, sizeof why), "after the respawn: %s", why);
    bt_wire_frame_free(&hit);
    bt_wire_frame_free(&calm);
    close(fd);
}

/* ---- a tile that kills every worker that takes it ---------------------------- */

/* Frames 641 pixels wide crash on tile 3 (abort or SIGSEGV): after
 * BT_TILE_MAX_TRIES (3) workers the frame fails with a clear ERROR, and
 * only that one: the next frame on the same connection and on another
 * one comes back right. */
static void crash_on_tile(const char *fault)
{
    const char *args[] = {"--workers", "2", NULL};
    start_with(fault, args);
    bt_scene bad, good;
    scene_of(&bad, BT_METHOD_BACKTRACE, 641, 360);
    scene_of(&good, BT_METHOD_BACKTRACE, 640, 360);
    int fd = conn(), other = conn();
    send_render(fd, 1, &bad);
    uint16_t code = 0, flags = 0;
    char msg[256] = "";
    cr_assert_eq(w_read_error(fd, &code, &flags, msg, sizeof msg, IO_MS), 0,
                 "no ERROR for the frame whose tile kills workers");
    cr_expect_eq(code, BT_E_INTERNAL, "ERROR %s (%s)", bt_err_name(code), msg);
    cr_expect(!(flags & BT_HF_CLOSE), "the connection should stay open");
    cr_expect(strstr(msg, "killed 3 workers") != NULL, "unclear message: %s", msg);
    cr_expect_geq(w_stat(other, "worker_deaths", IO_MS), 3);

    render_right(fd, 2, &good, "next frame on the same connection");
    render_right(other, 1, &good, "a frame on another connection");
    cr_expect(wait_workers(2, NULL, 0, 10000), "the workers were not all replaced");
    cr_expect_eq(w_stat(other, "workers_alive", IO_MS), 2);
    close(fd);
    close(other);
}

Test(crash, segv_on_a_tile_fails_only_its_frame, .fini = stop, .timeout = 120)
{
    crash_on_tile("crash:tile=3,width=641");
}

Test(crash, abort_on_a_tile_fails_only_its_frame, .fini = stop, .timeout = 120)
{
    crash_on_tile("abort:tile=3,width=641");
}

/* ---- a worker that dies shading its rows ------------------------------------- */

/* Workers shade rows of the frame next to the parent (the shade stage).  In
 * frame 2 every worker crashes on its rows: their buffers go (the reap
 * clears them), so the frame's tiles are rendered again by the respawned
 * workers and the parent shades it alone.  The frame comes back right, and
 * so do the frames after it, shaded by the workers again. */
Test(crash, segv_while_shading_renders_and_shades_again, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "2", NULL};
    start_with("crash:shade=1,frame=2", args);
    cr_assert(wait_workers(2, NULL, 0, 10000));
    pid_t before[BT_SRVUTIL_MAX_PIDS];
    int nb = bt_children(srv.pid, before, BT_SRVUTIL_MAX_PIDS);
    bt_scene s;
    scene_of(&s, BT_METHOD_BACKTRACE, 1920, 1080);
    int fd = conn();
    render_right(fd, 1, &s, "frame 1");
    s.cam.eye.x += 0.5; /* another view, so a stale plane would show */
    render_right(fd, 2, &s, "frame 2, its shaders killed");
    cr_expect_gt(wait_log_pid("BT_FAULT: crashing on its rows of frame 2", 1000), -1,
                 "no worker crashed shading");
    cr_expect_gt(wait_log_pid("a worker died while shading", 1000), -1, "no reshade logged");
    cr_expect(wait_workers(2, before, nb, 10000), "the workers were not replaced");
    for (uint32_t rid = 3; rid <= 5; rid++) {
        s.cam.eye.y += 0.25;
        render_right(fd, rid, &s, "a frame after");
    }
    cr_expect_eq(w_stat(fd, "workers_alive", IO_MS), 2);
    close(fd);
}

/* ---- a hung worker and --frame-timeout ------------------------------------------ */

Test(hang, frame_timeout_kills_and_respawns, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "2", "--frame-timeout", "1500", NULL};
    start_with("hang:tile=2,width=641", args);
    cr_assert(wait_workers(2, NULL, 0, 10000));
    bt_scene bad, good;
    scene_of(&bad, BT_METHOD_BACKTRACE, 641, 360);
    scene_of(&good, BT_METHOD_ANALYTIC, 320, 200);
    int fd = conn(), other = conn();
    double t0 = bt_ms();
    send_render(fd, 1, &bad);
    int hung = wait_log_pid("BT_FAULT: hanging on tile 2", 20000);
    cr_assert_gt(hung, 0, "no worker hung");
    /* the loop is not held up by it: others are answered at once */
    for (int i = 0; i < 5; i++) {
        double t = bt_ms();
        cr_assert_eq(w_ping(other, (uint32_t)i + 1, IO_MS), 0);
        cr_expect_lt(bt_ms() - t, 500.0, "PING took %.0f ms while a worker hangs", bt_ms() - t);
    }
    uint16_t code = 0, flags = 0;
    char msg[256] = "";
    cr_assert_eq(w_read_error(fd, &code, &flags, msg, sizeof msg, IO_MS), 0,
                 "no ERROR for the hung frame");
    double dt = bt_ms() - t0;
    cr_expect_eq(code, BT_E_TIMEOUT, "ERROR %s (%s)", bt_err_name(code), msg);
    cr_expect(strstr(msg, "--frame-timeout") != NULL, "unclear message: %s", msg);
    cr_expect(!(flags & BT_HF_CLOSE));
    cr_expect(dt >= 1400 && dt < 10000, "ERROR after %.0f ms, --frame-timeout 1500", dt);
    pid_t gone[1] = {hung};
    cr_expect(wait_workers(2, gone, 1, 10000), "the hung worker was not replaced");
    cr_expect(bt_pid_gone(hung), "the hung worker still exists");
    cr_expect_eq(w_stat(other, "frame_timeouts", IO_MS), 1);

    render_right(fd, 2, &good, "the frame after the timeout");
    render_right(other, 10, &good, "a frame on another connection");
    close(fd);
    close(other);
}

/* A bad BT_FAULT is refused at start, not ignored. */
Test(hang, bad_fault_spec_refused, .timeout = 60)
{
    char err[BT_SRVUTIL_ERR];
    setenv("BT_FAULT", "explode:tile=x", 1);
    int rc = bt_srv_start(&srv, NULL, 20000, err);
    unsetenv("BT_FAULT");
    cr_expect_neq(rc, 0, "btserver started with BT_FAULT=explode:tile=x");
    cr_expect(bt_srv_log_has(&srv, "BT_FAULT"), "no message about BT_FAULT");
    bt_srv_stop(&srv, SIGKILL, 5000);
    bt_srv_cleanup(&srv);
}

/* ---- the server itself killed or stopped ------------------------------------------ */

/* SIGKILL to the server: its workers see the parent die (PR_SET_PDEATHSIG)
 * and are gone within a second, mid-frame as well. */
Test(server, sigkill_takes_the_workers_along, .fini = stop, .timeout = 60)
{
    const char *args[] = {"--workers", "2", NULL};
    start_with("stall:tile=0,ms=30000", args);
    cr_assert(wait_workers(2, NULL, 0, 10000));
    pid_t kids[BT_SRVUTIL_MAX_PIDS];
    int n = bt_children(srv.pid, kids, BT_SRVUTIL_MAX_PIDS);
    bt_scene s;
    scene_of(&s, BT_METHOD_BACKTRACE, 640, 360);
    int fd = conn();
    send_render(fd, 1, &s); /* a worker sits in it for 30 s */
    cr_assert_gt(wait_log_pid("BT_FAULT: stalling", 20000), 0);
    double t0 = bt_ms();
    bt_srv_stop(&srv, SIGKILL, 5000);
    int left = n;
    while (left > 0 && bt_ms() - t0 < 1000) {
        left = 0;
        for (int i = 0; i < n; i++)
            left += !bt_pid_gone(kids[i]);
        usleep(5000);
    }
    cr_expect_eq(left, 0, "%d workers still there %.0f ms after the server's SIGKILL", left,
                 bt_ms() - t0);
    close(fd);
}

/* SIGTERM with frames in flight and queued from several clients: exit 0
 * within the shutdown bound, every client answered (FRAME or SHUTDOWN) and
 * closed, no worker left, /dev/shm as before. */
Test(server, sigterm_under_load, .fini = stop, .timeout = 120)
{
    bt_shm_snap shm;
    bt_shm_snapshot(&shm);
    const char *args[] = {"--workers", "2", NULL};
    start_with(NULL, args);
    cr_assert(wait_workers(2, NULL, 0, 10000));
    pid_t kids[BT_SRVUTIL_MAX_PIDS];
    int n = bt_children(srv.pid, kids, BT_SRVUTIL_MAX_PIDS);
    bt_scene s;
    scene_of(&s, BT_METHOD_BACKTRACE, 3840, 2160);
    enum { NC = 6 };
    int fd[NC];
    for (int i = 0; i < NC; i++) {
        fd[i] = conn();
        send_render(fd[i], 1, &s);
        send_render(fd[i], 2, &s); /* pipelined behind it */
    }
    usleep(50000);
    pid_t spid = srv.pid;
    double t0 = bt_ms();
    kill(spid, SIGTERM);
    for (int i = 0; i < NC; i++) {
        int replies = 0;
        for (;;) {
            wmsg m;
            int r = w_read(fd[i], &m, IO_MS);
            if (r != 0)
                break; /* closed */
            cr_expect(m.h.type == BT_MSG_FRAME || m.h.type == BT_MSG_ERROR, "client %d got %s",
                      i, bt_msg_name(m.h.type));
            if (m.h.type == BT_MSG_ERROR) {
                bt_error_msg e;
                cr_expect_eq(bt_dec_error(m.p, m.h.len, &e, NULL), 0);
                cr_expect_eq(e.code, BT_E_SHUTDOWN, "client %d: ERROR %s", i,
                             bt_err_name(e.code));
            }
            replies++;
            w_free(&m);
        }
        cr_expect_geq(replies, 1, "client %d got no reply before the close", i);
        close(fd[i]);
    }
    int self = bt_srv_stop(&srv, 0, 15000);
    cr_expect_eq(self, 0, "btserver did not exit after SIGTERM");
    cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 0, "exit status 0x%x",
              srv.status);
    cr_expect_lt(bt_ms() - t0, 12000.0);
    for (int i = 0; i < n; i++)
        cr_expect(bt_pid_gone(kids[i]), "worker %d outlived the server", (int)kids[i]);
    char fresh[1024];
    cr_expect_eq(bt_shm_new_entries(&shm, fresh, sizeof fresh), 0, "new /dev/shm entries: %s",
                 fresh);
}
