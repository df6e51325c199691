/* srvwire.h - the test side of the wire: encode requests with the codec,
 * send them raw, read one reply at a time, compare frames byte for byte.
 *
 * Header-only (static functions) so tests/lib/srvutil.c stays free of the
 * codec: only test binaries, which link libbtproto, include this.
 */
#ifndef BT_TESTS_SRVWIRE_H
#define BT_TESTS_SRVWIRE_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "proto/proto.h"
#include "tests/lib/srvutil.h"

/* One reply: its header and payload (malloc'd). */
typedef struct wmsg {
    bt_hdr h;
    uint8_t *p;
} wmsg;

static inline void w_free(wmsg *m)
{
    free(m->p);
    m->p = NULL;
}

static inline void w_buf(bt_buf *b) { bt_buf_init(b, BT_HDR_SIZE + BT_MAX_PAYLOAD); }

/* Sends b's bytes and empties it. */
static inline int w_flush(int fd, bt_buf *b)
{
    int r = bt_send_all(fd, b->data, b->len);
    b->len = 0;
    return r;
}

/* Reads one whole message.  0: ok; 1: EOF before a header; -1: error,
 * timeout or a header the client side refuses. */
static inline int w_read(int fd, wmsg *m, int timeout_ms)
{
    uint8_t hb[BT_HDR_SIZE];
    memset(m, 0, sizeof *m);
    int r = bt_recv_all(fd, hb, sizeof hb, timeout_ms);
    if (r != 0)
        return r;
    if (bt_hdr_parse(hb, sizeof hb, BT_ROLE_CLIENT, &m->h, NULL, NULL) != BT_PARSE_OK)
        return -1;
    m->p = malloc(m->h.len ? m->h.len : 1);
    if (!m->p)
        return -1;
    if (m->h.len && bt_recv_all(fd, m->p, m->h.len, timeout_ms) != 0) {
        w_free(m);
        return -1;
    }
    return 0;
}

/* Reads one reply and expects an ERROR; *code gets its code, msg its text. */
static inline int w_read_error(int fd, uint16_t *code, uint16_t *flags, char *msg, size_t cap,
                               int timeout_ms)
{
    wmsg m;
    if (w_read(fd, &m, timeout_ms) != 0)
        return -1;
    int rc = -1;
    bt_error_msg e;
    if (m.h.type == BT_MSG_ERROR && bt_dec_error(m.p, m.h.len, &e, NULL) == 0) {
        *code = e.code;
        if (flags)
            *flags = m.h.flags;
        if (msg)
            snprintf(msg, cap, "%s", e.msg);
        rc = 0;
    }
    w_free(&m);
    return rc;
}

/* Sends RENDER and reads the reply: 0 with *f filled (caller frees), 1 with
 * *code set (the server answered ERROR), -1 on any other outcome. */
static inline int w_render(int fd, uint32_t rid, const bt_scene *s, uint32_t want,
                           bt_wire_frame *f, uint16_t *code, int timeout_ms)
{
    bt_buf b;
    w_buf(&b);
    int rc = -1;
    if (bt_enc_render(&b, rid, want, s, NULL) != 0 || w_flush(fd, &b) != 0) {
        bt_buf_free(&b);
        return -1;
    }
    bt_buf_free(&b);
    wmsg m;
    if (w_read(fd, &m, timeout_ms) != 0)
        return -1;
    if (m.h.rid == rid && m.h.type == BT_MSG_FRAME && bt_dec_frame(m.p, m.h.len, f, NULL) == 0) {
        rc = 0;
    } else if (m.h.type == BT_MSG_ERROR) {
        bt_error_msg e;
        if (bt_dec_error(m.p, m.h.len, &e, NULL) == 0) {
            if (code)
                *code = e.code;
            rc = 1;
        }
    }
    w_free(&m);
    return rc;
}

/* One request with an empty payload; expects reply type `want`. */
static inline int w_simple(int fd, uint8_t type, uint32_t rid, uint8_t want_type, int timeout_ms)
{
    bt_buf b;
    w_buf(&b);
    int ok = bt_enc_empty(&b, type, rid, NULL) == 0 && w_flush(fd, &b) == 0;
    bt_buf_free(&b);
    if (!ok)
        return -1;
    wmsg m;
    if (w_read(fd, &m, timeout_ms) != 0)
        return -1;
    int rc = m.h.type == want_type && m.h.rid == rid ? 0 : -1;
    w_free(&m);
    return rc;
}

static inline int w_ping(int fd, uint32_t rid, int timeout_ms)
{
    return w_simple(fd, BT_MSG_PING, rid, BT_MSG_PONG, timeout_ms);
}

/* Value of counter `name` from a STATS request, or -1. */
static inline long long w_stat(int fd, const char *name, int timeout_ms)
{
    bt_buf b;
    w_buf(&b);
    int ok = bt_enc_empty(&b, BT_MSG_STATS, 77, NULL) == 0 && w_flush(fd, &b) == 0;
    bt_buf_free(&b);
    if (!ok)
        return -1;
    wmsg m;
    if (w_read(fd, &m, timeout_ms) != 0)
        return -1;
    long long v = -1;
    static bt_stat_kv kv[BT_MAX_STATS];
    uint32_t n = 0;
    if (m.h.type == BT_MSG_STATS_REPLY &&
        bt_dec_stats_reply(m.p, m.h.len, kv, BT_MAX_STATS, &n, NULL) == 0)
        for (uint32_t i = 0; i < n; i++)
            if (strcmp(kv[i].name, name) == 0)
                v = (long long)kv[i].value;
    w_free(&m);
    return v;
}

/* 1 if the wire frame is byte-identical to the in-process one (RGB, and
 * depth when the wire frame has it); else 0 with the first difference in why. */
static inline int w_frame_equal(const bt_wire_frame *f, const bt_frame *ref, char *why, size_t cap)
{
    if (f->width != ref->width || f->height != ref->height) {
        snprintf(why, cap, "size %ux%u, in-process %ux%u", f->width, f->height, ref->width,
                 ref->height);
        return 0;
    }
    size_t px = (size_t)f->width * f->height;
    for (size_t i = 0; i < 3 * px; i++)
        if (f->rgb[i] != ref->rgb[i]) {
            size_t p = i / 3;
            snprintf(why, cap, "rgb differs first at pixel (%zu, %zu) channel %zu: %u vs %u",
                     p % f->width, p / f->width, i % 3, f->rgb[i], ref->rgb[i]);
            return 0;
        }
    if (f->depth && memcmp(f->depth, ref->depth, px * sizeof(float)) != 0) {
        for (size_t i = 0; i < px; i++)
            if (memcmp(&f->depth[i], &ref->depth[i], sizeof(float)) != 0) {
                snprintf(why, cap, "depth differs first at pixel (%zu, %zu): %.9g vs %.9g",
                         i % f->width, i / f->width, f->depth[i], ref->depth[i]);
                break;
            }
        return 0;
    }
    if (f->lin) { /* the shading's floats, bit for bit */
        if (!ref->lin || !ref->alpha) {
            snprintf(why, cap, "a linear plane came, the in-process frame has none");
            return 0;
        }
        for (size_t i = 0; i < px; i++)
            if (memcmp(&f->lin[3 * i], &ref->lin[3 * i], 3 * sizeof(float)) != 0 ||
                memcmp(&f->alpha[i], &ref->alpha[i], sizeof(float)) != 0) {
                snprintf(why, cap,
                         "linear plane differs first at pixel (%zu, %zu): %.9g %.9g %.9g %.9g vs "
                         "%.9g %.9g %.9g %.9g",
                         i % f->width, i / f->width, f->lin[3 * i], f->lin[3 * i + 1],
                         f->lin[3 * i + 2], f->alpha[i], ref->lin[3 * i], ref->lin[3 * i + 1],
                         ref->lin[3 * i + 2], ref->alpha[i]);
                return 0;
            }
    }
    return 1;
}

#endif
