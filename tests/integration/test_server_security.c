/* test_server_security.c - who may do what on a real btserver, and what a
 * connection may cost it: the --token-file secret (requests that render or
 * change state refused without it, the rest open; btclient --token-file),
 * --user (server and workers run as that user after binding as root),
 * --idle-timeout, the --max-clients refusal (a clear ERROR even to a
 * client that talks first), and the output bound against a reader that
 * takes nothing.
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <fcntl.h>
#include <pwd.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/srvcheck.h"
#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

#define IO_MS 60000
#define TOKEN "correct horse battery staple"

static bt_srv srv;
static char tmpdir[64];

static void stop(void)
{
    bt_srv_stop_checked(&srv);
    if (tmpdir[0]) {
        char cmd[128];
        snprintf(cmd, sizeof cmd, "rm -rf '%s'", tmpdir);
        cr_expect_eq(system(cmd), 0);
        tmpdir[0] = '\0';
    }
}

static void start(const char *const *args)
{
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);
}

static int conn(void)
{
    int fd = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(fd, 0, "connect to 127.0.0.1:%d: %s", srv.port, strerror(errno));
    return fd;
}

/* Writes n bytes to a new file in this test's temp directory; returns its path. */
static const char *write_file(const char *name, const void *data, size_t n, mode_t mode)
{
    static char path[128];
    if (!tmpdir[0]) {
        snprintf(tmpdir, sizeof tmpdir, "/tmp/bt-sec-XXXXXX");
        cr_assert_not_null(mkdtemp(tmpdir));
    }
    snprintf(path, sizeof path, "%s/%s", tmpdir, name);
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, mode);
    cr_assert_geq(fd, 0);
    cr_assert_eq(write(fd, data, n), (ssize_t)n);
    close(fd);
    return path;
}

static void small_scene(bt_scene *s)
{
    bt_scene_default(s);
    s->method = BT_METHOD_ANALYTIC;
    s->cam.width = 160;
    s->cam.height = 100;
}

/* HELLO with token (NULL: none); returns the HELLO_OK flags, or -1 with
 * *code set when the answer is an ERROR. */
static long hello(int fd, uint32_t rid, const char *token, uint16_t *code, uint16_t *hflags)
{
    bt_hello h;
    memset(&h, 0, sizeof h);
    h.version = BT_PROTO_VERSION;
    if (token) {
        h.token_len = (uint16_t)strlen(token);
        memcpy(h.token, token, h.token_len);
    }
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_hello(&b, rid, &h, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0, "no answer to HELLO");
    long rc = -1;
    if (hflags)
        *hflags = m.h.flags;
    if (m.h.type == BT_MSG_HELLO_OK) {
        bt_hello_ok ok;
        cr_assert_eq(bt_dec_hello_ok(m.p, m.h.len, &ok, NULL), 0);
        rc = ok.flags;
    } else if (m.h.type == BT_MSG_ERROR) {
        bt_error_msg e;
        cr_assert_eq(bt_dec_error(m.p, m.h.len, &e, NULL), 0);
        *code = e.code;
    }
    w_free(&m);
    return rc;
}

/* Sends one request (already encoded in b) and expects ERROR want. */
static void expect_refused(int fd, bt_buf *b, uint16_t want, const char *what)
{
    cr_assert_eq(w_flush(fd, b), 0);
    uint16_t code = 0, flags = 0;
    char msg[256] = "";
    cr_assert_eq(w_read_error(fd, &code, &flags, msg, sizeof msg, IO_MS), 0, "%s: no ERROR",
                 what);
    cr_expect_eq(code, want, "%s: ERROR %s (%s)", what, bt_err_name(code), msg);
    cr_expect(!(flags & BT_HF_CLOSE), "%s: the connection should stay open", what);
}

/* ---- --token-file ------------------------------------------------------------ */

static void start_with_token(void)
{
    const char *path = write_file("token", TOKEN "\n", strlen(TOKEN) + 1, 0600);
    const char *args[] = {"--workers", "1", "--token-file", path, NULL};
    start(args);
}

Test(token, refused_without_it_open_with_it, .fini = stop, .timeout = 120)
{
    start_with_token();
    bt_scene s;
    small_scene(&s);
    bt_buf b;
    w_buf(&b);

    /* no HELLO at all: what reads is open, what renders or writes is refused */
    int fd = conn();
    cr_expect_eq(w_ping(fd, 1, IO_MS), 0, "PING without a token");
    cr_expect_eq(w_simple(fd, BT_MSG_GET_SCENE, 2, BT_MSG_SCENE, IO_MS), 0, "GET_SCENE");
    cr_expect_geq(w_stat(fd, "frames", IO_MS), 0, "STATS");
    cr_assert_eq(bt_enc_render(&b, 3, 0, &s, NULL), 0);
    expect_refused(fd, &b, BT_E_AUTH_REQUIRED, "RENDER without a token");
    cr_assert_eq(bt_enc_want(&b, BT_MSG_RENDER_CURRENT, 4, 0, NULL), 0);
    expect_refused(fd, &b, BT_E_AUTH_REQUIRED, "RENDER_CURRENT without a token");
    cr_assert_eq(bt_enc_set_scene(&b, 5, &s, NULL), 0);
    expect_refused(fd, &b, BT_E_AUTH_REQUIRED, "SET_SCENE without a token");
    cr_expect_eq(w_stat(fd, "scene_generation", IO_MS), 1, "the scene changed");
    cr_expect_eq(w_stat(fd, "frames", IO_MS), 0, "a frame was rendered");

    /* a HELLO without a token is answered, and changes nothing */
    uint16_t code = 0, hf = 0;
    long fl = hello(fd, 6, NULL, &code, &hf);
    cr_expect_eq(fl, BT_SRV_TOKEN_REQUIRED, "HELLO_OK flags %ld", fl);
    cr_assert_eq(bt_enc_render(&b, 7, 0, &s, NULL), 0);
    expect_refused(fd, &b, BT_E_AUTH_REQUIRED, "RENDER after a HELLO without a token");
    close(fd);

    /* wrong tokens: a prefix, one byte off, longer; each is AUTH_FAILED and a close */
    const char *wrong[] = {"correct horse", "correct horse battery staplf",
                           TOKEN " and more", "x"};
    for (size_t i = 0; i < sizeof wrong / sizeof wrong[0]; i++) {
        fd = conn();
        code = 0;
        fl = hello(fd, 1, wrong[i], &code, &hf);
        cr_expect_eq(fl, -1, "wrong token \"%s\" accepted", wrong[i]);
        cr_expect_eq(code, BT_E_AUTH_FAILED, "wrong token \"%s\": ERROR %s", wrong[i],
                     bt_err_name(code));
        cr_expect(hf & BT_HF_CLOSE);
        cr_expect_eq(bt_wait_closed(fd, 5000), 1, "not closed after a wrong token");
        close(fd);
    }

    /* the right one */
    fd = conn();
    fl = hello(fd, 1, TOKEN, &code, &hf);
    cr_expect_eq(fl, BT_SRV_TOKEN_REQUIRED | BT_SRV_AUTHENTICATED, "HELLO_OK flags %ld", fl);
    bt_wire_frame f;
    cr_expect_eq(w_render(fd, 2, &s, 0, &f, &code, IO_MS), 0, "RENDER with the token: %s",
                 bt_err_name(code));
    bt_wire_frame_free(&f);
    s.cam.fov_deg = 40;
    cr_assert_eq(bt_enc_set_scene(&b, 3, &s, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_expect_eq(m.h.type, BT_MSG_SCENE, "SET_SCENE with the token got %s", bt_msg_name(m.h.type));
    w_free(&m);
    cr_expect_eq(w_ping(fd, 4, IO_MS), 0);
    cr_expect_geq(w_stat(fd, "auth_refused", IO_MS), 8);
    close(fd);
    bt_buf_free(&b);
}

Test(token, btclient_token_file, .fini = stop, .timeout = 120)
{
    start_with_token();
    char host[64], out[128], err[2048];
    snprintf(host, sizeof host, "127.0.0.1:%d", srv.port);
    snprintf(out, sizeof out, "%s/frame.png", tmpdir);
    const char *good = write_file("good", TOKEN "\r\n", strlen(TOKEN) + 2, 0600);
    char goodp[128];
    snprintf(goodp, sizeof goodp, "%s", good);
    const char *bad = write_file("bad", "guess\n", 6, 0600);

    const char *none[] = {"--host", host, "--size", "64x48", "-o", out, NULL};
    cr_expect_eq(bt_run_prog("btclient", none, err, sizeof err), 1, "render without a token: %s", err);
    cr_expect(strstr(err, "AUTH_REQUIRED") != NULL, "message: %s", err);
    const char *wrong[] = {"--host", host, "--token-file", bad, "--size", "64x48", "-o", out, NULL};
    cr_expect_eq(bt_run_prog("btclient", wrong, err, sizeof err), 1, "render with a wrong token: %s", err);
    cr_expect(strstr(err, "AUTH_FAILED") != NULL, "message: %s", err);
    const char *right[] = {"--host", host, "--token-file", goodp, "--size", "64x48", "-o", out,
                           NULL};
    cr_expect_eq(bt_run_prog("btclient", right, err, sizeof err), 0, "render with the token: %s", err);
    cr_expect_eq(access(out, F_OK), 0, "no image written");
    const char *set[] = {"--host", host, "--token-file", goodp, "scene", "set", "--fov", "35",
                         NULL};
    cr_expect_eq(bt_run_prog("btclient", set, err, sizeof err), 0, "scene set with the token: %s", err);
    const char *missing[] = {"--host", host, "--token-file", "/nonexistent/token", "ping", NULL};
    /* btclient's rule (docs/btclient.1): a file it cannot read is I/O, 1 */
    cr_expect_eq(bt_run_prog("btclient", missing, err, sizeof err), 1, "a missing token file: %s", err);
    cr_expect(strstr(err, "No such file or directory") != NULL, "message: %s", err);
    const char *ping[] = {"--host", host, "ping", NULL};
    cr_expect_eq(bt_run_prog("btclient", ping, err, sizeof err), 0, "ping needs no token: %s", err);
}

/* A token file that cannot serve is refused at start: exit 2 and a message. */
Test(token, bad_token_files_exit_2, .fini = stop, .timeout = 120)
{
    char big[BT_MAX_TOKEN + 2];
    memset(big, 'k', sizeof big);
    struct {
        const char *name, *data;
        size_t n;
        const char *says;
    } cases[] = {
        {"empty", "", 0, "empty"},
        {"newline", "\n", 1, "empty"},
        {"long", big, BT_MAX_TOKEN + 1, "longer than"},
        {"nul", "ab\0cd", 5, "NUL"},
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        const char *path = write_file(cases[i].name, cases[i].data, cases[i].n, 0600);
        const char *args[] = {"--token-file", path, NULL};
        char err[BT_SRVUTIL_ERR];
        cr_expect_neq(bt_srv_start(&srv, args, 20000, err), 0, "%s token accepted", cases[i].name);
        cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 2, "%s: status 0x%x",
                  cases[i].name, srv.status);
        cr_expect(bt_srv_log_has(&srv, cases[i].says), "%s: no message saying \"%s\"",
                  cases[i].name, cases[i].says);
        bt_srv_cleanup(&srv);
    }
    const char *args[] = {"--token-file", "/nonexistent/token", NULL};
    char err[BT_SRVUTIL_ERR];
    cr_expect_neq(bt_srv_start(&srv, args, 20000, err), 0);
    cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 2);
    cr_expect(bt_srv_log_has(&srv, "No such file"));
    bt_srv_cleanup(&srv);
    /* the longest token that fits is fine */
    const char *path = write_file("max", big, BT_MAX_TOKEN, 0600);
    const char *ok[] = {"--workers", "1", "--token-file", path, NULL};
    start(ok);
}

/* ---- --user ---------------------------------------------------------------------- */

/* Uid: and Gid: of /proc/pid/status, all four fields equal to uid / gid. */
static int runs_as(pid_t pid, uid_t uid, gid_t gid, char *why, size_t cap)
{
    char path[64], line[256];
    snprintf(path, sizeof path, "/proc/%d/status", (int)pid);
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(why, cap, "%s: %s", path, strerror(errno));
        return 0;
    }
    int ok = 0;
    while (fgets(line, sizeof line, f)) {
        unsigned a[4];
        if (sscanf(line, "Uid: %u %u %u %u", &a[0], &a[1], &a[2], &a[3]) == 4 ||
            sscanf(line, "Gid: %u %u %u %u", &a[0], &a[1], &a[2], &a[3]) == 4) {
            unsigned want = line[0] == 'U' ? (unsigned)uid : (unsigned)gid;
            for (int i = 0; i < 4; i++)
                if (a[i] != want) {
                    snprintf(why, cap, "pid %d: %.*s", (int)pid, (int)strcspn(line, "\n"), line);
                    fclose(f);
                    return 0;
                }
            ok++;
        } else if (strncmp(line, "Groups:", 7) == 0) {
            char *p = line + 7;
            char *e;
            for (long g = strtol(p, &e, 10); e != p; p = e, g = strtol(p, &e, 10))
                if (g == 0) {
                    snprintf(why, cap, "pid %d keeps group 0", (int)pid);
                    fclose(f);
                    return 0;
                }
        }
    }
    fclose(f);
    if (ok != 2)
        snprintf(why, cap, "pid %d: no Uid/Gid lines", (int)pid);
    return ok == 2;
}

Test(user, drops_to_nobody_server_and_workers, .fini = stop, .timeout = 120)
{
    if (geteuid() != 0)
        cr_skip_test("not running as root: --user only acts when started as root");
    struct passwd *pw = getpwnam("nobody");
    if (!pw)
        cr_skip_test("no user \"nobody\" on this system");
    uid_t uid = pw->pw_uid;
    gid_t gid = pw->pw_gid;
    const char *args[] = {"--workers", "2", "--user", "nobody", "--modbus-port", "0", NULL};
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start_owned(&srv, args, uid, gid, 20000, err), 0,
                 "cannot start btserver --user nobody: %s", err);
    cr_expect(bt_srv_log_has(&srv, "dropped root: running as nobody"));
    /* the Modbus door was bound before the drop and still accepts */
    FILE *pf = fopen(srv.port_file, "r");
    cr_assert_not_null(pf, "no port file written as nobody");
    char line[64];
    int mport = 0;
    while (fgets(line, sizeof line, pf))
        sscanf(line, "modbus=%d", &mport);
    fclose(pf);
    cr_assert_gt(mport, 0, "no modbus= line in the port file");
    int mfd = bt_tcp_connect(mport, IO_MS);
    cr_expect_geq(mfd, 0, "the Modbus door does not accept");
    if (mfd >= 0)
        close(mfd);
    cr_expect(!bt_srv_log_has(&srv, "RUNNING AS ROOT"));
    char why[256] = "";
    cr_expect(runs_as(srv.pid, uid, gid, why, sizeof why), "server: %s", why);
    pid_t kids[BT_SRVUTIL_MAX_PIDS];
    double end = bt_ms() + 10000;
    int n;
    while ((n = bt_children(srv.pid, kids, BT_SRVUTIL_MAX_PIDS)) < 2 && bt_ms() < end)
        usleep(20000);
    cr_assert_eq(n, 2, "%d workers", n);
    for (int i = 0; i < n; i++)
        cr_expect(runs_as(kids[i], uid, gid, why, sizeof why), "worker: %s", why);

    /* it still works, and a respawned worker is nobody too */
    int fd = conn();
    bt_scene s;
    small_scene(&s);
    bt_wire_frame f;
    uint16_t code = 0;
    cr_expect_eq(w_render(fd, 1, &s, 0, &f, &code, IO_MS), 0, "RENDER as nobody: %s",
                 bt_err_name(code));
    bt_wire_frame_free(&f);
    kill(kids[0], SIGKILL);
    end = bt_ms() + 10000;
    pid_t now[BT_SRVUTIL_MAX_PIDS];
    int fresh = 0;
    while (!fresh && bt_ms() < end) {
        usleep(20000);
        int k = bt_children(srv.pid, now, BT_SRVUTIL_MAX_PIDS);
        for (int i = 0; i < k; i++)
            if (now[i] != kids[0] && now[i] != kids[1])
                fresh = now[i];
    }
    cr_assert_gt(fresh, 0, "the killed worker was not replaced");
    cr_expect(runs_as(fresh, uid, gid, why, sizeof why), "respawned worker: %s", why);
    close(fd);
    /* a clean stop as nobody: exit 0, the port file removed */
    cr_expect_eq(bt_srv_stop(&srv, SIGTERM, 20000), 0);
    cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 0, "status 0x%x", srv.status);
    cr_expect_neq(access(srv.port_file, F_OK), 0, "the port file was left behind");
}

Test(user, unknown_user_and_root_warning, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--user", "no-such-user-bt", NULL};
    char err[BT_SRVUTIL_ERR];
    cr_expect_neq(bt_srv_start(&srv, args, 20000, err), 0);
    cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 2, "status 0x%x", srv.status);
    cr_expect(bt_srv_log_has(&srv, "no such user"));
    bt_srv_cleanup(&srv);
    const char *root[] = {"--user", "root", NULL};
    cr_expect_neq(bt_srv_start(&srv, root, 20000, err), 0, "--user root accepted");
    cr_expect(WIFEXITED(srv.status) && WEXITSTATUS(srv.status) == 2, "status 0x%x", srv.status);
    bt_srv_cleanup(&srv);
    const char *plain[] = {"--workers", "1", NULL};
    start(plain);
    if (geteuid() == 0)
        cr_expect(bt_srv_log_has(&srv, "RUNNING AS ROOT"), "no warning for a root server");
    else
        cr_expect(!bt_srv_log_has(&srv, "RUNNING AS ROOT"));
}

/* ---- --idle-timeout ------------------------------------------------------------- */

Test(idle, silent_connections_closed_busy_ones_kept, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "1", "--idle-timeout", "400", NULL};
    start(args);
    int quiet = conn(), chatty = conn(), waiting = conn();
    cr_assert_eq(w_ping(quiet, 1, IO_MS), 0);
    double t0 = bt_ms();
    /* WAIT_SCENE held for 1.2 s: a request the server owes, so not idle */
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_wait_scene(&b, 1, 1, 1200, NULL), 0);
    cr_assert_eq(w_flush(waiting, &b), 0);
    bt_buf_free(&b);
    for (int i = 0; i < 12; i++) { /* a PING every 100 ms keeps it open */
        cr_assert_eq(w_ping(chatty, (uint32_t)i + 1, IO_MS), 0, "chatty client closed");
        usleep(100000);
    }
    cr_expect_eq(bt_wait_closed(quiet, 3000), 1, "a silent connection was not closed");
    double dt = bt_ms() - t0;
    cr_expect_geq(dt, 350.0, "closed after %.0f ms, before --idle-timeout 400", dt);
    wmsg m;
    cr_assert_eq(w_read(waiting, &m, IO_MS), 0, "the held WAIT_SCENE was not answered");
    cr_expect_eq(m.h.type, BT_MSG_SCENE);
    w_free(&m);
    cr_expect_eq(w_ping(chatty, 99, IO_MS), 0);
    cr_expect_geq(w_stat(chatty, "clients_idle_closed", IO_MS), 1);
    close(quiet);
    close(chatty);
    close(waiting);
}

Test(idle, zero_means_never, .fini = stop, .timeout = 60)
{
    const char *args[] = {"--workers", "1", "--idle-timeout", "0", NULL};
    start(args);
    int fd = conn();
    cr_assert_eq(w_ping(fd, 1, IO_MS), 0);
    cr_expect_eq(bt_wait_closed(fd, 1500), 0, "closed with --idle-timeout 0");
    cr_expect_eq(w_ping(fd, 2, IO_MS), 0);
    close(fd);
}

/* ---- --max-clients ----------------------------------------------------------------- */

/* One over the cap gets ERROR BUSY with CLOSE, even when it sent its HELLO
 * at once (its unread bytes must not turn the close into a reset that
 * destroys the ERROR). */
Test(limits, max_clients_refusal_reaches_a_talking_client, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--workers", "1", "--max-clients", "1", NULL};
    start(args);
    int a = conn();
    cr_assert_eq(w_ping(a, 1, IO_MS), 0);
    for (int i = 0; i < 20; i++) {
        /* a fresh whole request keeps `a` from being the one dropped for a
         * newcomer (that is for connections silent a second or more) */
        cr_assert_eq(w_ping(a, 100 + (uint32_t)i, IO_MS), 0);
        int c = conn();
        bt_hello h = {.version = BT_PROTO_VERSION};
        bt_buf b;
        w_buf(&b);
        cr_assert_eq(bt_enc_hello(&b, 1, &h, NULL), 0);
        cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 2, NULL), 0);
        cr_assert_eq(w_flush(c, &b), 0);
        bt_buf_free(&b);
        uint16_t code = 0, flags = 0;
        char msg[256] = "";
        cr_assert_eq(w_read_error(c, &code, &flags, msg, sizeof msg, IO_MS), 0,
                     "refused client %d got no ERROR", i);
        cr_expect_eq(code, BT_E_BUSY);
        cr_expect(flags & BT_HF_CLOSE);
        cr_expect(strstr(msg, "--max-clients 1") != NULL, "unclear message: %s", msg);
        cr_expect_eq(bt_wait_closed(c, 5000), 1);
        close(c);
    }
    cr_expect_eq(w_stat(a, "clients_rejected", IO_MS), 20);
    cr_expect_eq(w_stat(a, "clients_connected", IO_MS), 1);
    close(a);
}

/* ---- a reader that takes nothing ----------------------------------------------------- */

static long vmrss_kb(pid_t pid)
{
    char path[64], line[256];
    snprintf(path, sizeof path, "/proc/%d/status", (int)pid);
    FILE *f = fopen(path, "r");
    long kb = -1;
    while (f && fgets(line, sizeof line, f))
        if (sscanf(line, "VmRSS: %ld", &kb) == 1)
            break;
    if (f)
        fclose(f);
    return kb;
}

/* 60 GET_LAST_FRAME of a 1280x720 frame with depth (6.4 MB each) sent by a
 * client that reads nothing: the server's memory stays bounded (about one
 * frame more), others are served, and after 30 s without progress the
 * reader is dropped and that is logged. */
Test(slow, reader_that_takes_nothing_is_bounded_and_dropped, .fini = stop, .timeout = 180)
{
    const char *args[] = {"--workers", "1", NULL};
    start(args);
    int fd = conn();
    bt_scene s;
    small_scene(&s);
    s.cam.width = 1280;
    s.cam.height = 720;
    bt_wire_frame f;
    uint16_t code = 0;
    cr_assert_eq(w_render(fd, 1, &s, BT_OUT_DEPTH, &f, &code, IO_MS), 0);
    bt_wire_frame_free(&f);
    long rss0 = vmrss_kb(srv.pid);

    int lazy = conn();
    bt_buf b;
    w_buf(&b);
    for (int i = 0; i < 60; i++)
        cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, (uint32_t)i + 1, BT_OUT_DEPTH, NULL), 0);
    cr_assert_eq(w_flush(lazy, &b), 0);
    bt_buf_free(&b);
    double t0 = bt_ms();
    usleep(500000);
    long rss1 = vmrss_kb(srv.pid);
    cr_expect_lt(rss1 - rss0, 40 * 1024, "server RSS grew %ld kB for a reader that reads nothing",
                 rss1 - rss0);
    cr_expect_eq(w_ping(fd, 2, IO_MS), 0, "others are not served");
    /* wait without reading (reading would be progress) */
    while (!bt_srv_log_has(&srv, "took no output") && bt_ms() - t0 < 45000)
        usleep(100000);
    double dt = bt_ms() - t0;
    cr_expect(bt_srv_log_has(&srv, "took no output"), "the drop was not logged");
    cr_expect(dt > 25000 && dt < 45000, "dropped after %.0f ms (30 s stall bound)", dt);
    cr_expect_eq(bt_wait_closed(lazy, 10000), 1, "the lazy reader is still connected");
    cr_expect_eq(w_stat(fd, "clients_dropped_slow", IO_MS), 1);
    close(lazy);
    close(fd);
}

/* ---- the flags' help and bad values ---------------------------------------------- */

Test(flags, new_flags_in_help_and_checked, .timeout = 60)
{
    char out[8192];
    const char *help[] = {"--help", NULL};
    cr_expect_eq(bt_run_prog("btserver", help, out, sizeof out), 0);
    const char *names[] = {"--frame-timeout", "--idle-timeout", "--token-file", "--user",
                           "BT_FAULT"};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        cr_expect(strstr(out, names[i]) != NULL, "--help does not mention %s", names[i]);
    const char *bad[][3] = {{"--frame-timeout", "x", NULL}, {"--frame-timeout", "-1", NULL},
                            {"--idle-timeout", "", NULL},   {"--idle-timeout", "99999999999", NULL},
                            {"--token-file", NULL, NULL},   {"--user", NULL, NULL}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++)
        cr_expect_eq(bt_run_prog("btserver", bad[i], out, sizeof out), 2, "%s %s: not refused", bad[i][0],
                     bad[i][1] ? bad[i][1] : "");
    const char *chelp[] = {"--help", NULL};
    cr_expect_eq(bt_run_prog("btclient", chelp, out, sizeof out), 0);
    cr_expect(strstr(out, "--token-file") != NULL, "btclient --help lacks --token-file");
    const char *nohost[] = {"--token-file", "/dev/null", NULL};
    cr_expect_eq(bt_run_prog("btclient", nohost, out, sizeof out), 2, "--token-file without --host");
}
