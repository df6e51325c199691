/* test_protocol_doc.c - the points where a client written from PROTOCOL.md
 * alone once disagreed with btserver (issue 18), each held to what the
 * document now says, on a real server:
 *   1. BUSY is fatal: it comes unasked, with CLOSE, and the server closes
 *      (section 7);
 *   2. a request with CLOSE is served, its reply carries CLOSE and the
 *      server closes after it (section 3), for a reply made at once (PONG)
 *      and for one made later (FRAME);
 *   3. an ERROR about a request cut off by EOF echoes its id once its
 *      header was whole, and 0 before (6.9);
 *   4. a HELLO naming a version the server does not speak, newer or older,
 *      is refused BAD_VERSION and closed (6.2);
 *   5. GET_LAST_FRAME's planes follow its own want as RENDER's do (6.5); a
 *      method's view condition is CANNOT_RENDER, never INTERNAL (7); the
 *      run-coded plane of the default 1080p frame is the one-band coding
 *      plus at most one 8-byte run per band boundary (6.6).
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "tests/lib/srvcheck.h"
#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

#define IO_MS 60000

static bt_srv srv;

static void start(const char *const *args)
{
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);
}

static void start2(void)
{
    const char *args[] = {"--workers", "2", "--no-modbus", NULL};
    start(args);
}

static void stop(void) { bt_srv_stop_checked(&srv); }

static int conn(void)
{
    int fd = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(fd, 0, "connect: %s", strerror(errno));
    return fd;
}

/* Sends b's message with CLOSE set in its header. */
static void send_closing(int fd, bt_buf *b)
{
    cr_assert_geq(b->len, (size_t)BT_HDR_SIZE);
    b->data[7] |= BT_HF_CLOSE; /* flags, big-endian u16 at offset 6 */
    cr_assert_eq(w_flush(fd, b), 0);
}

static void small_scene(bt_scene *s, bt_method m, uint32_t w, uint32_t h)
{
    bt_scene_default(s);
    s->method = m;
    s->cam.width = w;
    s->cam.height = h;
}

/* ---- 1. BUSY ---------------------------------------------------------------------- */

Test(protocol_doc, busy_is_fatal_and_closes, .fini = stop, .timeout = 60)
{
    const char *args[] = {"--workers", "1", "--no-modbus", "--max-clients", "1", NULL};
    start(args);
    cr_expect(bt_err_fatal(BT_E_BUSY), "the codec says BUSY is not fatal");
    int a = conn();
    cr_assert_eq(w_ping(a, 1, IO_MS), 0); /* the one slot is taken */
    int b = conn();
    wmsg m;
    cr_assert_eq(w_read(b, &m, IO_MS), 0, "no reply to the connection over the cap");
    bt_error_msg e;
    cr_assert_eq(m.h.type, BT_MSG_ERROR);
    cr_assert_eq(bt_dec_error(m.p, m.h.len, &e, NULL), 0);
    cr_expect_eq(e.code, BT_E_BUSY, "ERROR %s (%s)", bt_err_name(e.code), e.msg);
    cr_expect(m.h.flags & BT_HF_CLOSE, "BUSY without CLOSE");
    cr_expect_eq(m.h.rid, 0u, "unasked, so no request id");
    w_free(&m);
    cr_expect_eq(bt_wait_closed(b, 5000), 1, "left open after BUSY");
    close(b);
    cr_expect_eq(w_ping(a, 2, IO_MS), 0);
    close(a);
}

/* ---- 2. CLOSE on a request -------------------------------------------------------- */

/* Sends b's message with CLOSE on a new connection; expects a reply of
 * type with rid, carrying CLOSE, then the connection closed. */
static void closing_request(bt_buf *b, uint8_t type, uint32_t rid, const char *what)
{
    int fd = conn();
    send_closing(fd, b);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0, "%s: no reply", what);
    cr_expect_eq(m.h.type, type, "%s: type 0x%02x", what, m.h.type);
    cr_expect_eq(m.h.rid, rid);
    cr_expect(m.h.flags & BT_HF_CLOSE, "%s: the reply lacks CLOSE", what);
    w_free(&m);
    cr_expect_eq(bt_wait_closed(fd, 5000), 1, "%s: left open after the reply", what);
    close(fd);
}

Test(protocol_doc, close_on_request_is_echoed, .init = start2, .fini = stop, .timeout = 60)
{
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 5, NULL), 0);
    closing_request(&b, BT_MSG_PONG, 5, "PING (answered at once)");
    bt_scene s;
    small_scene(&s, BT_METHOD_ANALYTIC, 96, 64);
    cr_assert_eq(bt_enc_render(&b, 6, BT_OUT_DEPTH, &s, NULL), 0);
    closing_request(&b, BT_MSG_FRAME, 6, "RENDER (answered when the frame is done)");

    wmsg m;
    /* and a request without it leaves a reply without it */
    int fd = conn();
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, 7, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_expect_eq(m.h.flags & BT_HF_CLOSE, 0);
    w_free(&m);
    cr_expect_eq(w_ping(fd, 8, IO_MS), 0);
    close(fd);
    bt_buf_free(&b);
}

/* ---- 3. the id of a request cut off ----------------------------------------------- */

static void cut_off(const uint8_t *bytes, size_t n, uint32_t want_rid, const char *what)
{
    int fd = conn();
    cr_assert_eq(bt_send_all(fd, bytes, n), 0);
    shutdown(fd, SHUT_WR);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0, "%s: no reply", what);
    bt_error_msg e;
    cr_assert_eq(m.h.type, BT_MSG_ERROR, "%s", what);
    cr_assert_eq(bt_dec_error(m.p, m.h.len, &e, NULL), 0);
    cr_expect_eq(e.code, BT_E_MALFORMED, "%s: ERROR %s", what, bt_err_name(e.code));
    cr_expect(m.h.flags & BT_HF_CLOSE, "%s", what);
    cr_expect_eq(m.h.rid, want_rid, "%s: rid %u, expected %u", what, m.h.rid, want_rid);
    w_free(&m);
    close(fd);
}

Test(protocol_doc, truncated_request_echoes_its_id, .init = start2, .fini = stop, .timeout = 60)
{
    bt_buf b;
    w_buf(&b);
    bt_scene s;
    small_scene(&s, BT_METHOD_ANALYTIC, 64, 64);
    cr_assert_eq(bt_enc_render(&b, 8, 0, &s, NULL), 0);
    cut_off(b.data, BT_HDR_SIZE + 10, 8, "whole header, payload cut off");
    cut_off(b.data, 10, 0, "header cut off");
    bt_buf_free(&b);
}

/* ---- 4. HELLO's version ----------------------------------------------------------- */

/* A new connection that sent HELLO (no token) with version. */
static int hello_conn(uint32_t rid, uint16_t version)
{
    int fd = conn();
    bt_buf b;
    w_buf(&b);
    bt_hello h;
    memset(&h, 0, sizeof h);
    h.version = version;
    cr_assert_eq(bt_enc_hello(&b, rid, &h, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
    return fd;
}

static void hello_refused(uint16_t version)
{
    int fd = hello_conn(3, version);
    uint16_t code = 0, flags = 0;
    char msg[256] = "";
    cr_assert_eq(w_read_error(fd, &code, &flags, msg, sizeof msg, IO_MS), 0,
                 "HELLO version %u: no ERROR", version);
    cr_expect_eq(code, BT_E_BAD_VERSION, "HELLO version %u: %s (%s)", version, bt_err_name(code),
                 msg);
    cr_expect(flags & BT_HF_CLOSE);
    char speaks[64];
    snprintf(speaks, sizeof speaks, "speaks %u..%u", BT_PROTO_MIN_VERSION, BT_PROTO_VERSION);
    cr_expect(strstr(msg, speaks) != NULL, "the refusal does not name the versions: %s", msg);
    cr_expect_eq(bt_wait_closed(fd, 5000), 1);
    close(fd);
}

Test(protocol_doc, hello_version_not_served, .init = start2, .fini = stop, .timeout = 60)
{
    hello_refused(BT_PROTO_VERSION + 1);
    hello_refused(BT_PROTO_MIN_VERSION - 1);
    /* its own version is served */
    int fd = hello_conn(4, BT_PROTO_VERSION);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    bt_hello_ok ok;
    cr_assert_eq(m.h.type, BT_MSG_HELLO_OK);
    cr_assert_eq(bt_dec_hello_ok(m.p, m.h.len, &ok, NULL), 0);
    cr_expect_eq(ok.version, BT_PROTO_VERSION);
    w_free(&m);
    close(fd);
}

/* ---- 5. the rest ------------------------------------------------------------------ */

/* GET_LAST_FRAME with want; returns the reply's planes (the frame freed). */
static uint32_t last_planes(int fd, uint32_t rid, uint32_t want)
{
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, rid, want, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_FRAME, "GET_LAST_FRAME want 0x%x: type 0x%02x", want, m.h.type);
    bt_wire_frame f;
    cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
    w_free(&m);
    uint32_t planes = f.planes;
    bt_wire_frame_free(&f);
    return planes;
}

Test(protocol_doc, get_last_frame_follows_its_want, .init = start2, .fini = stop, .timeout = 60)
{
    int fd = conn();
    bt_scene s;
    small_scene(&s, BT_METHOD_BACKTRACE, 320, 200);
    bt_wire_frame f;
    cr_assert_eq(w_render(fd, 1, &s, 0, &f, NULL, IO_MS), 0); /* RGB only */
    bt_wire_frame_free(&f);
    cr_expect_eq(last_planes(fd, 2, BT_OUT_DEPTH), BT_OUT_DEPTH);
    cr_expect_eq(last_planes(fd, 3, BT_OUT_STATS), BT_OUT_STATS);
    cr_expect_eq(last_planes(fd, 4, 0), 0u);
    /* a torus on black: its runs are smaller, so RUNS stays */
    cr_expect_eq(last_planes(fd, 5, BT_OUT_RUNS | BT_OUT_DEPTH), BT_OUT_RUNS | BT_OUT_DEPTH);
    close(fd);
}

Test(protocol_doc, view_condition_is_cannot_render, .init = start2, .fini = stop, .timeout = 60)
{
    int fd = conn();
    const bt_method ms[] = {BT_METHOD_CONSTGRID, BT_METHOD_ITERATIVE};
    for (size_t k = 0; k < sizeof ms / sizeof ms[0]; k++) {
        bt_scene s;
        small_scene(&s, ms[k], 160, 100); /* the default view: not at a tube's centre */
        bt_wire_frame f;
        uint16_t code = 0;
        cr_assert_eq(w_render(fd, 10 + (uint32_t)k, &s, 0, &f, &code, IO_MS), 1,
                     "%s rendered off its condition", bt_method_name(ms[k]));
        cr_expect_eq(code, BT_E_CANNOT_RENDER, "%s: ERROR %s", bt_method_name(ms[k]),
                     bt_err_name(code));
    }
    cr_expect_eq(w_ping(fd, 20, IO_MS), 0);
    close(fd);
}

Test(protocol_doc, runs_size_of_the_default_frame, .init = start2, .fini = stop, .timeout = 60)
{
    int fd = conn();
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = 1920;
    s.cam.height = 1080;
    bt_wire_frame raw, run;
    cr_assert_eq(w_render(fd, 1, &s, 0, &raw, NULL, IO_MS), 0);
    cr_assert_eq(w_render(fd, 2, &s, BT_OUT_RUNS, &run, NULL, IO_MS), 0);
    cr_assert(run.planes & BT_OUT_RUNS);
    size_t n3 = 3 * (size_t)raw.width * raw.height;
    cr_assert_eq(memcmp(raw.rgb, run.rgb, n3), 0, "the runs decode to another picture");
    uint8_t *one = malloc(n3);
    cr_assert(one);
    size_t whole = bt_runs_encode(raw.rgb, raw.width, raw.height, NULL, one, n3);
    free(one);
    cr_assert_gt(whole, 0);
    /* 2 workers, and the parent: at most 3 bands, 2 boundaries */
    cr_expect(run.runs_len >= whole && run.runs_len <= whole + 2 * 8 &&
                  (run.runs_len - whole) % 8 == 0,
              "runs of %u bytes; coded as one band %zu", run.runs_len, whole);
    fprintf(stderr, "protocol_doc: default 1080p frame: runs %u bytes, as one band %zu\n",
            run.runs_len, whole);
    bt_wire_frame_free(&raw);
    bt_wire_frame_free(&run);
    close(fd);
}
