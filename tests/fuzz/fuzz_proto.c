/* fuzz_proto.c - libFuzzer target: arbitrary bytes through the wire codec,
 * read the way each side reads them.
 *
 * Server side (server/conn.c, bt_client_process): the bytes arrive in a
 * fixed BT_HDR_SIZE + BT_MAX_REQUEST input buffer; bt_hdr_parse judges the
 * header, the length is checked against the buffer and what is buffered,
 * and a whole request is decoded by its type (a scene is then validated).
 * Client side (client/net.c, roundtrip): a header, then h.len payload bytes,
 * decoded by reply type; a BAD_VERSION header of type ERROR is still read.
 *
 * Invariants checked (abort, so libFuzzer reports them):
 *   - a parsed length never exceeds its type's cap, a server-side one never
 *     BT_MAX_REQUEST (so one whole request always fits the input buffer);
 *   - a verdict's error code is fatal exactly for FATAL;
 *   - anything that decodes re-encodes to the very payload bytes it came
 *     from (ERROR: to the sanitised text), and those decode to the same value;
 *   - a failed FRAME decode leaves nothing allocated.
 *
 * The entry point is bt_fuzz_proto_one; tests/unit/test_fuzz_regress.c
 * includes this file with BT_FUZZ_NO_MAIN to replay inputs through it.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "proto/proto.h"

#include "tests/fuzz/fuzz.h"

#define FP_BUF_MAX ((size_t)BT_HDR_SIZE + BT_MAX_PAYLOAD)

/* Parses the one message an encoder just wrote into b and returns its
 * payload; the header must be OK for role and of type. */
static const uint8_t *fp_reparse(const bt_buf *b, bt_role role, uint8_t type, uint32_t *plen)
{
    bt_hdr h;
    uint16_t code = 0;
    char err[BT_ERR_LEN];
    CHECK(b->len >= BT_HDR_SIZE);
    CHECK(bt_hdr_parse(b->data, b->len, role, &h, &code, err) == BT_PARSE_OK);
    CHECK(h.type == type);
    CHECK(h.magic == BT_PROTO_MAGIC && h.version == BT_PROTO_VERSION);
    CHECK(b->len == BT_HDR_SIZE + (size_t)h.len);
    *plen = h.len;
    return b->data + BT_HDR_SIZE;
}

/* The re-encoded payload must be the original one, byte for byte. */
static void fp_same_payload(const bt_buf *b, bt_role role, uint8_t type, const uint8_t *p,
                            size_t len)
{
    uint32_t n;
    const uint8_t *q = fp_reparse(b, role, type, &n);
    CHECK(n == len);
    CHECK(len == 0 || memcmp(p, q, len) == 0);
}

static void fp_same_scene(const bt_scene *a, const bt_scene *b)
{
    uint8_t x[BT_SCENE_WIRE_SIZE], y[BT_SCENE_WIRE_SIZE];
    bt_scene_put(x, a);
    bt_scene_put(y, b);
    CHECK(memcmp(x, y, sizeof x) == 0); /* bit patterns: NaN equals itself here */
}

/* ---- requests, as server/conn.c serve() decodes them ----------------------- */

static void fp_serve(uint8_t type, const uint8_t *p, size_t len)
{
    char err[BT_ERR_LEN];
    bt_buf b;
    bt_buf_init(&b, FP_BUF_MAX);
    uint32_t n;
    const uint8_t *q;
    switch (type) {
    case BT_MSG_HELLO: {
        bt_hello m, m2;
        if (bt_dec_hello(p, len, &m, err) != 0)
            break;
        CHECK(m.token_len <= BT_MAX_TOKEN);
        CHECK(bt_enc_hello(&b, 1, &m, err) == 0);
        fp_same_payload(&b, BT_ROLE_SERVER, type, p, len);
        q = fp_reparse(&b, BT_ROLE_SERVER, type, &n);
        CHECK(bt_dec_hello(q, n, &m2, err) == 0);
        CHECK(m2.version == m.version && m2.token_len == m.token_len);
        CHECK(memcmp(m2.token, m.token, m.token_len) == 0);
        break;
    }
    case BT_MSG_PING:
    case BT_MSG_GET_SCENE:
    case BT_MSG_STATS:
        if (bt_dec_empty(p, len, err) != 0)
            break;
        CHECK(len == 0);
        CHECK(bt_enc_empty(&b, type, 1, err) == 0);
        fp_same_payload(&b, BT_ROLE_SERVER, type, p, len);
        break;
    case BT_MSG_RENDER: {
        uint32_t want, want2;
        bt_scene s, s2;
        if (bt_dec_render(p, len, &want, &s, err) != 0)
            break;
        CHECK((want & ~BT_OUT_KNOWN) == 0);
        CHECK((unsigned)s.method < BT_METHOD_COUNT && (unsigned)s.policy < BT_POLICY_COUNT);
        if (bt_scene_validate(&s, NULL, err) != 0) /* the server's next step */
            CHECK(memchr(err, '\0', BT_ERR_LEN) != NULL);
        CHECK(bt_enc_render(&b, 1, want, &s, err) == 0);
        fp_same_payload(&b, BT_ROLE_SERVER, type, p, len);
        q = fp_reparse(&b, BT_ROLE_SERVER, type, &n);
        CHECK(bt_dec_render(q, n, &want2, &s2, err) == 0);
        CHECK(want2 == want);
        fp_same_scene(&s, &s2);
        break;
    }
    case BT_MSG_RENDER_CURRENT:
    case BT_MSG_GET_LAST_FRAME: {
        uint32_t want, want2;
        if (bt_dec_want(p, len, &want, err) != 0)
            break;
        CHECK((want & ~BT_OUT_KNOWN) == 0);
        CHECK(bt_enc_want(&b, type, 1, want, err) == 0);
        fp_same_payload(&b, BT_ROLE_SERVER, type, p, len);
        q = fp_reparse(&b, BT_ROLE_SERVER, type, &n);
        CHECK(bt_dec_want(q, n, &want2, err) == 0 && want2 == want);
        break;
    }
    case BT_MSG_SET_SCENE: {
        bt_scene s, s2;
        if (bt_dec_set_scene(p, len, &s, err) != 0)
            break;
        if (bt_scene_validate(&s, NULL, err) != 0)
            CHECK(memchr(err, '\0', BT_ERR_LEN) != NULL);
        CHECK(bt_enc_set_scene(&b, 1, &s, err) == 0);
        fp_same_payload(&b, BT_ROLE_SERVER, type, p, len);
        q = fp_reparse(&b, BT_ROLE_SERVER, type, &n);
        CHECK(bt_dec_set_scene(q, n, &s2, err) == 0);
        fp_same_scene(&s, &s2);
        break;
    }
    case BT_MSG_WAIT_SCENE: {
        uint32_t known, ms, known2, ms2;
        if (bt_dec_wait_scene(p, len, &known, &ms, err) != 0)
            break;
        CHECK(ms <= BT_MAX_WAIT_MS);
        CHECK(bt_enc_wait_scene(&b, 1, known, ms, err) == 0);
        fp_same_payload(&b, BT_ROLE_SERVER, type, p, len);
        q = fp_reparse(&b, BT_ROLE_SERVER, type, &n);
        CHECK(bt_dec_wait_scene(q, n, &known2, &ms2, err) == 0);
        CHECK(known2 == known && ms2 == ms);
        break;
    }
    default:
        CHECK(0 && "bt_hdr_parse said OK to a type the server does not serve");
    }
    bt_buf_free(&b);
}

/* ---- replies, as client/net.c decodes them ---------------------------------- */

static void fp_same_frame(const bt_wire_frame *a, const bt_wire_frame *b)
{
    CHECK(a->width == b->width && a->height == b->height);
    /* how the RGB plane travelled may differ: runs are the sender's choice */
    CHECK((a->planes & ~BT_PLANE_RUNS) == (b->planes & ~BT_PLANE_RUNS));
    CHECK(a->generation == b->generation);
    CHECK(memcmp(&a->stats, &b->stats, sizeof a->stats) == 0);
    size_t px = (size_t)a->width * a->height;
    CHECK(a->rgb && b->rgb && memcmp(a->rgb, b->rgb, 3 * px) == 0);
    CHECK(!a->depth == !b->depth);
    CHECK(!!a->depth == !!(a->planes & BT_PLANE_DEPTH));
    if (a->depth)
        CHECK(memcmp(a->depth, b->depth, 4 * px) == 0); /* bits, NaN payloads included */
    CHECK(!a->lin == !b->lin && !a->alpha == !b->alpha && !a->lin == !a->alpha);
    CHECK(!!a->lin == !!(a->planes & BT_PLANE_LINEAR));
    if (a->lin) {
        CHECK(memcmp(a->lin, b->lin, 3 * px * sizeof(float)) == 0);
        CHECK(memcmp(a->alpha, b->alpha, px * sizeof(float)) == 0);
    }
}

static void fp_error(const uint8_t *p, size_t len)
{
    char err[BT_ERR_LEN];
    bt_error_msg m, m2;
    if (bt_dec_error(p, len, &m, err) != 0)
        return;
    size_t n = strlen(m.msg);
    CHECK(n <= BT_MAX_ERROR_MSG && n == len - BT_ERROR_FIXED_SIZE);
    for (size_t i = 0; i < n; i++) /* safe to print: no control byte left */
        CHECK((uint8_t)m.msg[i] >= 0x20 && (uint8_t)m.msg[i] != 0x7F);
    bt_buf b;
    bt_buf_init(&b, FP_BUF_MAX);
    CHECK(bt_enc_error(&b, 1, 0, m.code, m.msg, err) == 0);
    uint32_t plen;
    const uint8_t *q = fp_reparse(&b, BT_ROLE_CLIENT, BT_MSG_ERROR, &plen);
    CHECK(plen == BT_ERROR_FIXED_SIZE + n);
    CHECK(bt_dec_error(q, plen, &m2, err) == 0);
    CHECK(m2.code == m.code && strcmp(m2.msg, m.msg) == 0); /* sanitising is idempotent */
    bt_buf_free(&b);
}

static void fp_reply(uint8_t type, const uint8_t *p, size_t len)
{
    char err[BT_ERR_LEN];
    bt_buf b;
    bt_buf_init(&b, FP_BUF_MAX);
    uint32_t n;
    const uint8_t *q;
    switch (type) {
    case BT_MSG_HELLO_OK: {
        bt_hello_ok m, m2;
        if (bt_dec_hello_ok(p, len, &m, err) != 0)
            break;
        CHECK((m.flags & ~BT_SRV_KNOWN) == 0 && m.min_version <= m.version);
        CHECK(bt_enc_hello_ok(&b, 1, &m, err) == 0);
        fp_same_payload(&b, BT_ROLE_CLIENT, type, p, len);
        q = fp_reparse(&b, BT_ROLE_CLIENT, type, &n);
        CHECK(bt_dec_hello_ok(q, n, &m2, err) == 0);
        CHECK(m2.version == m.version && m2.min_version == m.min_version &&
              m2.flags == m.flags && m2.max_width == m.max_width &&
              m2.max_height == m.max_height && m2.max_pixels == m.max_pixels &&
              m2.max_request == m.max_request);
        break;
    }
    case BT_MSG_PONG:
        if (bt_dec_empty(p, len, err) != 0)
            break;
        CHECK(bt_enc_empty(&b, type, 1, err) == 0);
        fp_same_payload(&b, BT_ROLE_CLIENT, type, p, len);
        break;
    case BT_MSG_FRAME: {
        bt_wire_frame f, f2;
        if (bt_dec_frame(p, len, &f, err) != 0) {
            CHECK(f.rgb == NULL && f.depth == NULL); /* nothing left allocated */
            break;
        }
        CHECK(f.width >= 1 && f.width <= BT_WIRE_MAX_DIM);
        CHECK(f.height >= 1 && f.height <= BT_WIRE_MAX_DIM);
        CHECK((uint64_t)f.width * f.height <= BT_WIRE_MAX_PIXELS);
        bt_frame fr;
        memset(&fr, 0, sizeof fr);
        fr.width = f.width;
        fr.height = f.height;
        fr.rgb = f.rgb;
        fr.depth = f.depth;
        fr.lin = f.lin;
        fr.alpha = f.alpha;
        CHECK(bt_enc_frame(&b, 1, &fr, f.planes, f.generation,
                           (f.planes & BT_PLANE_STATS) ? &f.stats : NULL, err) == 0);
        if (!(f.planes & BT_PLANE_RUNS)) /* runs re-code in the encoder's own way */
            fp_same_payload(&b, BT_ROLE_CLIENT, type, p, len);
        q = fp_reparse(&b, BT_ROLE_CLIENT, type, &n);
        CHECK(bt_dec_frame(q, n, &f2, err) == 0);
        fp_same_frame(&f, &f2);
        bt_wire_frame_free(&f2);
        bt_wire_frame_free(&f);
        break;
    }
    case BT_MSG_SCENE: {
        uint32_t g, g2;
        bt_scene s, s2;
        if (bt_dec_scene_reply(p, len, &g, &s, err) != 0)
            break;
        CHECK(bt_enc_scene_reply(&b, 1, g, &s, err) == 0);
        fp_same_payload(&b, BT_ROLE_CLIENT, type, p, len);
        q = fp_reparse(&b, BT_ROLE_CLIENT, type, &n);
        CHECK(bt_dec_scene_reply(q, n, &g2, &s2, err) == 0 && g2 == g);
        fp_same_scene(&s, &s2);
        break;
    }
    case BT_MSG_STATS_REPLY: {
        static bt_stat_kv kv[BT_MAX_STATS], kv2[BT_MAX_STATS];
        uint32_t cnt = 0, cnt2 = 0;
        /* a receiver with less room must refuse, not overrun */
        bt_stat_kv few[2];
        uint32_t nf = 0;
        if (bt_dec_stats_reply(p, len, few, 2, &nf, err) == 0)
            CHECK(nf <= 2);
        if (bt_dec_stats_reply(p, len, kv, BT_MAX_STATS, &cnt, err) != 0)
            break;
        CHECK(cnt <= BT_MAX_STATS);
        CHECK(bt_enc_stats_reply(&b, 1, kv, cnt, err) == 0);
        fp_same_payload(&b, BT_ROLE_CLIENT, type, p, len);
        q = fp_reparse(&b, BT_ROLE_CLIENT, type, &n);
        CHECK(bt_dec_stats_reply(q, n, kv2, BT_MAX_STATS, &cnt2, err) == 0 && cnt2 == cnt);
        for (uint32_t i = 0; i < cnt; i++)
            CHECK(strcmp(kv[i].name, kv2[i].name) == 0 && kv[i].value == kv2[i].value);
        break;
    }
    case BT_MSG_ERROR:
        fp_error(p, len);
        break;
    default:
        CHECK(0 && "bt_hdr_parse said OK to a type the client does not read");
    }
    bt_buf_free(&b);
}

/* ---- the two readers ------------------------------------------------------ */

/* A verdict and its code agree, and the length is bounded as promised. */
static void fp_check_verdict(bt_parse r, const bt_hdr *h, uint16_t code, bt_role role)
{
    if (r == BT_PARSE_FATAL)
        CHECK(bt_err_fatal(code));
    if (r == BT_PARSE_SKIP) {
        CHECK(!bt_err_fatal(code));
        /* skippable means bounded: by BT_MAX_REQUEST, or by the cap of a
         * known type (a FRAME with a bad flag is skipped, up to 768 MiB) */
        CHECK(h->len <= BT_MAX_REQUEST ||
              (bt_msg_known(h->type) && h->len <= bt_msg_max_payload(h->type)));
        if (role == BT_ROLE_SERVER)
            CHECK(h->len <= BT_MAX_REQUEST);
    }
    if (r == BT_PARSE_OK) {
        CHECK(h->len <= bt_msg_max_payload(h->type));
        CHECK((h->flags & ~BT_HF_KNOWN) == 0);
        CHECK(((h->type & BT_MSG_REPLY_BIT) != 0) == (role == BT_ROLE_CLIENT));
        if (role == BT_ROLE_SERVER)
            CHECK(h->len <= BT_MAX_REQUEST);
    }
}

/* server/conn.c bt_client_process over a connection that sends `data`
 * and then shuts down its side. */
static void fp_server_stream(const uint8_t *data, size_t size)
{
    uint8_t in[BT_HDR_SIZE + BT_MAX_REQUEST];
    size_t in_len = 0, off = 0;
    for (;;) {
        size_t k = sizeof in - in_len;
        if (k > size - off)
            k = size - off;
        memcpy(in + in_len, data + off, k);
        in_len += k;
        off += k;

        bt_hdr h;
        uint16_t code = BT_E_MALFORMED;
        char err[BT_ERR_LEN];
        bt_parse r = bt_hdr_parse(in, in_len, BT_ROLE_SERVER, &h, &code, err);
        if (r == BT_PARSE_NEED_MORE) {
            CHECK(in_len < BT_HDR_SIZE);
            break;
        }
        fp_check_verdict(r, &h, code, BT_ROLE_SERVER);
        if (r == BT_PARSE_FATAL)
            return; /* ERROR with CLOSE */
        size_t total = (size_t)BT_HDR_SIZE + h.len;
        CHECK(total <= sizeof in); /* conn.c relies on the caps for this */
        if (in_len < total)
            break; /* the peer closed mid-message */
        if (r == BT_PARSE_OK)
            fp_serve(h.type, in + BT_HDR_SIZE, h.len);
        memmove(in, in + total, in_len - total);
        in_len -= total;
        if (r == BT_PARSE_OK && (h.flags & BT_HF_CLOSE))
            return;
    }
    if (in_len > 0) { /* the "truncated message" ERROR re-parses without code or err */
        bt_hdr h;
        if (bt_hdr_parse(in, in_len, BT_ROLE_SERVER, &h, NULL, NULL) == BT_PARSE_OK)
            CHECK(in_len < BT_HDR_SIZE + (size_t)h.len);
    }
}

/* client/net.c roundtrip: each reply header, then its payload. */
static void fp_client_stream(const uint8_t *data, size_t size)
{
    size_t pos = 0;
    while (size - pos >= BT_HDR_SIZE) {
        bt_hdr h;
        uint16_t code = 0;
        char err[BT_ERR_LEN];
        bt_parse r = bt_hdr_parse(data + pos, size - pos, BT_ROLE_CLIENT, &h, &code, err);
        CHECK(r != BT_PARSE_NEED_MORE);
        fp_check_verdict(r, &h, code, BT_ROLE_CLIENT);
        size_t avail = size - pos - BT_HDR_SIZE;
        const uint8_t *p = data + pos + BT_HDR_SIZE;
        if (r == BT_PARSE_FATAL) {
            /* a server of another version: its ERROR is still read */
            if (code == BT_E_BAD_VERSION && h.type == BT_MSG_ERROR &&
                h.len <= bt_msg_max_payload(BT_MSG_ERROR) && h.len <= avail)
                fp_error(p, h.len);
            return;
        }
        if (h.len > avail)
            return; /* the connection ends mid-reply */
        if (r == BT_PARSE_OK)
            fp_reply(h.type, p, h.len);
        pos += BT_HDR_SIZE + (size_t)h.len;
    }
}

int bt_fuzz_proto_one(const uint8_t *data, size_t size);
int bt_fuzz_proto_one(const uint8_t *data, size_t size)
{
    fp_server_stream(data, size);
    fp_client_stream(data, size);
    /* a header checked on every prefix: nothing is read past len */
    if (size < BT_HDR_SIZE) {
        bt_hdr h;
        CHECK(bt_hdr_parse(data, size, BT_ROLE_SERVER, &h, NULL, NULL) == BT_PARSE_NEED_MORE);
    }
    return 0;
}

BT_FUZZ_ENTRY(bt_fuzz_proto_one)
