/* test_server_hostile.c - what a misbehaving peer gets from a real
 * btserver: bad magic, bad version, a huge length, truncated messages, wrong
 * payload sizes, unknown types, bad flags, invalid scenes, random bytes, a
 * peer that stalls mid-header or leaves mid-frame.  Each is answered with an
 * ERROR (and a close where the stream cannot be trusted) while a healthy
 * client on the same server keeps being served.
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <math.h>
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

/* Under LeakSanitizer: Criterion's runner leaks a few bytes of its own at
 * exit when it runs tests in parallel (--jobs 2); that is not ours. */
const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

#define IO_MS 60000

static bt_srv srv;
static int healthy = -1;
static uint32_t healthy_rid;

static void setup(void)
{
    char err[BT_SRVUTIL_ERR];
    const char *args[] = {"--workers", "2", NULL};
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);
    healthy = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(healthy, 0);
}

static void teardown(void)
{
    if (healthy >= 0)
        close(healthy);
    bt_srv_stop_checked(&srv); /* a clean stop, so leaks show too */
}

static int conn(void)
{
    int fd = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(fd, 0, "connect: %s", strerror(errno));
    return fd;
}

/* The healthy client is still served, promptly. */
static void still_served(const char *after)
{
    double t = bt_ms();
    cr_assert_eq(w_ping(healthy, ++healthy_rid, IO_MS), 0, "healthy client not served after %s",
                 after);
    cr_expect_lt(bt_ms() - t, 5000.0, "healthy PING took %.0f ms after %s", bt_ms() - t, after);
}

static void still_renders(const char *after)
{
    bt_scene s;
    bt_scene_default(&s);
    s.method = BT_METHOD_ANALYTIC;
    s.cam.width = 200;
    s.cam.height = 120;
    bt_frame ref;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_render_frame(&s, NULL, &ref, err), 0, "%s", err);
    bt_wire_frame f;
    cr_assert_eq(w_render(healthy, ++healthy_rid, &s, BT_OUT_DEPTH, &f, NULL, IO_MS), 0,
                 "healthy client got no frame after %s", after);
    char why[256];
    int same = w_frame_equal(&f, &ref, why, sizeof why);
    bt_wire_frame_free(&f);
    bt_frame_free(&ref);
    cr_assert(same, "after %s: %s", after, why);
}

static void raw_hdr(uint8_t out[BT_HDR_SIZE], uint32_t magic, uint8_t version, uint8_t type,
                    uint16_t flags, uint32_t rid, uint32_t len)
{
    bt_hdr h = {magic, version, type, flags, rid, len};
    bt_hdr_write(out, &h);
}

/* Sends bytes, expects ERROR code; fatal: expects the close flag and the
 * connection closed; else expects it to still answer a PING. */
static void expect_error(const void *bytes, size_t n, int shut_wr, uint16_t want, int fatal,
                         const char *what)
{
    int fd = conn();
    cr_assert_eq(bt_send_all(fd, bytes, n), 0);
    if (shut_wr)
        shutdown(fd, SHUT_WR);
    uint16_t code = 0, flags = 0;
    char msg[256] = "";
    int rc = w_read_error(fd, &code, &flags, msg, sizeof msg, IO_MS);
    cr_assert_eq(rc, 0, "%s: no ERROR reply", what);
    cr_expect_eq(code, want, "%s: ERROR %s (%s), expected %s", what, bt_err_name(code), msg,
                 bt_err_name(want));
    cr_expect(strlen(msg) > 0, "%s: ERROR without a message", what);
    if (fatal) {
        cr_expect(flags & BT_HF_CLOSE, "%s: fatal ERROR without the close flag", what);
        cr_expect_eq(bt_wait_closed(fd, 5000), 1, "%s: connection left open", what);
    } else {
        cr_expect_eq(flags & BT_HF_CLOSE, 0, "%s: close flag on a recoverable error", what);
        cr_expect_eq(w_ping(fd, 99, IO_MS), 0, "%s: connection unusable after the error", what);
    }
    close(fd);
    still_served(what);
}

Test(hostile, bad_magic, .init = setup, .fini = teardown, .timeout = 60)
{
    const char http[] = "GET / HTTP/1.1\r\nHost: x\r\n\r\n";
    expect_error(http, sizeof http - 1, 0, BT_E_BAD_MAGIC, 1, "HTTP request");
    uint8_t h[BT_HDR_SIZE];
    raw_hdr(h, 0x42545251, BT_PROTO_VERSION, BT_MSG_PING, 0, 1, 0);
    expect_error(h, sizeof h, 0, BT_E_BAD_MAGIC, 1, "magic off by one");
    still_renders("bad magic");
}

Test(hostile, bad_version, .init = setup, .fini = teardown, .timeout = 60)
{
    uint8_t h[BT_HDR_SIZE];
    raw_hdr(h, BT_PROTO_MAGIC, BT_PROTO_VERSION + 1, BT_MSG_PING, 0, 1, 0);
    expect_error(h, sizeof h, 0, BT_E_BAD_VERSION, 1, "version + 1");
    raw_hdr(h, BT_PROTO_MAGIC, 0, BT_MSG_PING, 0, 1, 0);
    expect_error(h, sizeof h, 0, BT_E_BAD_VERSION, 1, "version 0");
    still_renders("bad version");
}

Test(hostile, huge_length, .init = setup, .fini = teardown, .timeout = 60)
{
    uint8_t h[BT_HDR_SIZE];
    raw_hdr(h, BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_RENDER, 0, 1, 0xfffffff0u);
    expect_error(h, sizeof h, 0, BT_E_TOO_BIG, 1, "RENDER of 4 GB");
    raw_hdr(h, BT_PROTO_MAGIC, BT_PROTO_VERSION, 0x42, 0, 1, BT_MAX_REQUEST + 1);
    expect_error(h, sizeof h, 0, BT_E_TOO_BIG, 1, "unknown type over the request cap");
    raw_hdr(h, BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_FRAME, 0, 1, 200u << 20);
    expect_error(h, sizeof h, 0, BT_E_TOO_BIG, 1, "a FRAME sent to the server");
    still_renders("huge lengths");
}

Test(hostile, truncated, .init = setup, .fini = teardown, .timeout = 60)
{
    bt_scene s;
    bt_scene_default(&s);
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_render(&b, 1, 0, &s, NULL), 0);
    expect_error(b.data, 50, 1, BT_E_MALFORMED, 1, "RENDER cut after 50 bytes");
    expect_error(b.data, 7, 1, BT_E_MALFORMED, 1, "header cut after 7 bytes");
    /* a whole request followed by half of one: the first is answered */
    int fd = conn();
    uint8_t two[2 * BT_HDR_SIZE];
    bt_buf p;
    w_buf(&p);
    cr_assert_eq(bt_enc_empty(&p, BT_MSG_PING, 5, NULL), 0);
    memcpy(two, p.data, BT_HDR_SIZE);
    memcpy(two + BT_HDR_SIZE, b.data, BT_HDR_SIZE);
    cr_assert_eq(bt_send_all(fd, two, sizeof two), 0);
    shutdown(fd, SHUT_WR);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_expect_eq(m.h.type, BT_MSG_PONG);
    w_free(&m);
    uint16_t code = 0;
    cr_assert_eq(w_read_error(fd, &code, NULL, NULL, 0, IO_MS), 0);
    cr_expect_eq(code, BT_E_MALFORMED);
    cr_expect_eq(bt_wait_closed(fd, 5000), 1);
    close(fd);
    bt_buf_free(&p);
    bt_buf_free(&b);
    still_renders("truncated messages");
}

Test(hostile, wrong_payloads_keep_the_connection, .init = setup, .fini = teardown, .timeout = 60)
{
    uint8_t buf[BT_HDR_SIZE + 256];
    memset(buf, 0xab, sizeof buf);
    raw_hdr(buf, BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_RENDER, 0, 1, 10);
    expect_error(buf, BT_HDR_SIZE + 10, 0, BT_E_MALFORMED, 0, "RENDER of 10 bytes");
    raw_hdr(buf, BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_PING, 0, 1, 3);
    expect_error(buf, BT_HDR_SIZE + 3, 0, BT_E_MALFORMED, 0, "PING with a payload");
    raw_hdr(buf, BT_PROTO_MAGIC, BT_PROTO_VERSION, 0x42, 0, 1, 20);
    expect_error(buf, BT_HDR_SIZE + 20, 0, BT_E_UNKNOWN_TYPE, 0, "unknown type 0x42");
    raw_hdr(buf, BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_PONG, 0, 1, 0);
    expect_error(buf, BT_HDR_SIZE, 0, BT_E_UNKNOWN_TYPE, 0, "a reply sent as a request");
    raw_hdr(buf, BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_PING, 0x8000, 1, 0);
    expect_error(buf, BT_HDR_SIZE, 0, BT_E_BAD_FLAGS, 0, "undefined flag bit");

    bt_scene s;
    bt_scene_default(&s);
    bt_buf b;
    w_buf(&b);
    s.cam.eye.x = NAN;
    cr_assert_eq(bt_enc_render(&b, 1, 0, &s, NULL), 0);
    expect_error(b.data, b.len, 0, BT_E_INVALID_SCENE, 0, "NaN eye");
    b.len = 0;
    bt_scene_default(&s);
    s.cam.width = 0;
    cr_assert_eq(bt_enc_render(&b, 1, 0, &s, NULL), 0);
    expect_error(b.data, b.len, 0, BT_E_INVALID_SCENE, 0, "zero width");
    b.len = 0;
    bt_scene_default(&s);
    s.cam.width = 16384;
    s.cam.height = 16384; /* over the default --max-pixels (8K UHD) */
    cr_assert_eq(bt_enc_render(&b, 1, 0, &s, NULL), 0);
    expect_error(b.data, b.len, 0, BT_E_INVALID_SCENE, 0, "16384x16384");
    b.len = 0;
    bt_scene_default(&s);
    cr_assert_eq(bt_enc_render(&b, 1, 0, &s, NULL), 0);
    b.data[BT_HDR_SIZE + 3] |= 0x80; /* an undefined "want" bit */
    expect_error(b.data, b.len, 0, BT_E_MALFORMED, 0, "undefined want bit");
    bt_buf_free(&b);
    still_renders("wrong payloads");
}

/* A peer that sends part of a header and then nothing holds up nobody. */
Test(hostile, stalled_partial_header, .init = setup, .fini = teardown, .timeout = 60)
{
    int fd = conn();
    uint8_t h[BT_HDR_SIZE];
    raw_hdr(h, BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_RENDER, 0, 1, 188);
    cr_assert_eq(bt_send_all(fd, h, 9), 0);
    int fd2 = conn();
    cr_assert_eq(bt_send_all(fd2, h, BT_HDR_SIZE), 0); /* a header, no payload */
    still_served("a stalled partial header");
    still_renders("a stalled partial header");
    close(fd);
    close(fd2);
    still_served("the stalled peers left");
}

/* A client that leaves while its frame renders: the frame is dropped, the
 * pool moves on. */
Test(hostile, client_leaves_mid_frame, .init = setup, .fini = teardown, .timeout = 120)
{
    bt_scene s;
    bt_scene_default(&s);
    s.method = BT_METHOD_ANALYTIC;
    s.cam.width = 1280;
    s.cam.height = 720;
    for (int i = 0; i < 5; i++) {
        int fd = conn();
        bt_buf b;
        w_buf(&b);
        cr_assert_eq(bt_enc_render(&b, 1, BT_OUT_DEPTH, &s, NULL), 0);
        cr_assert_eq(bt_enc_render(&b, 2, BT_OUT_DEPTH, &s, NULL), 0);
        cr_assert_eq(w_flush(fd, &b), 0);
        bt_buf_free(&b);
        usleep(1000 * (i * 5));
        close(fd);
    }
    still_renders("clients that left mid-frame");
    cr_expect_eq(w_stat(healthy, "workers_alive", IO_MS), 2);
}

/* Random bytes, some behind a valid magic and version. */
Test(hostile, random_bytes, .init = setup, .fini = teardown, .timeout = 180)
{
    srand(12345);
    for (int i = 0; i < 200; i++) {
        uint8_t buf[600];
        size_t n = 1 + (size_t)rand() % sizeof buf;
        for (size_t k = 0; k < n; k++)
            buf[k] = (uint8_t)rand();
        if (i % 2 && n >= 6) { /* get past the fatal checks, into the body parsers */
            uint8_t h[BT_HDR_SIZE];
            raw_hdr(h, BT_PROTO_MAGIC, BT_PROTO_VERSION, (uint8_t)(1 + rand() % 10), 0, 1,
                    (uint32_t)(rand() % 300));
            memcpy(buf, h, n < BT_HDR_SIZE ? n : BT_HDR_SIZE);
        }
        int fd = conn();
        bt_send_all(fd, buf, n);
        if (i % 3 == 0)
            shutdown(fd, SHUT_WR);
        if (i % 5 == 0)
            bt_wait_closed(fd, 50);
        close(fd);
        if (i % 20 == 0)
            still_served("random bytes");
    }
    still_renders("200 connections of random bytes");
    cr_expect_gt(w_stat(healthy, "errors", IO_MS), 0);
    cr_expect_eq(w_stat(healthy, "workers_alive", IO_MS), 2);
}

/* A thousand pipelined PINGs in one write come back in order. */
Test(hostile, pipelined_flood, .init = setup, .fini = teardown, .timeout = 60)
{
    int fd = conn();
    bt_buf b;
    w_buf(&b);
    for (uint32_t i = 1; i <= 1000; i++)
        cr_assert_eq(bt_enc_empty(&b, BT_MSG_PING, i, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    for (uint32_t i = 1; i <= 1000; i++) {
        wmsg m;
        cr_assert_eq(w_read(fd, &m, IO_MS), 0, "PONG %u", i);
        cr_assert_eq(m.h.rid, i);
        cr_assert_eq(m.h.type, BT_MSG_PONG);
        w_free(&m);
    }
    bt_buf_free(&b);
    close(fd);
    still_served("a flood");
}
