/* test_proto.c - the codec against proto/PROTOCOL.md, and hostile input.
 *
 * The hex vectors in PROTOCOL.md are parsed at test time and compared with
 * what the encoders produce from the inputs in `vectors` below, so the
 * document and the code cannot drift apart.  To regenerate the blocks after
 * a deliberate change:  BT_PROTO_VECTORS=/tmp/v.md build/.../test_proto
 *
 * The last part runs client/net.c against tiny fake servers on loopback
 * threads: replies in 1-byte pieces, ERRORs, a server that closes mid-FRAME
 * or stalls.  The client must fail cleanly and within its timeout.
 */
#include <criterion/criterion.h>

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "proto/proto.h"
#include "tests/lib/chain.h"
#include "client/net.h"

/* ---- vector inputs ----------------------------------------------------- */

static bt_scene vec_scene(void)
{
    bt_scene s;
    bt_scene_default(&s);
    return s;
}

static const bt_wire_stats vec_stats = {
    .dispatch_ms = 0.25, .render_ms = 12.5, .merge_ms = 0.5, .shade_ms = 1.0,
    .total_ms = 14.25,   .samples = 123456, .covered = 1, .tiles = 8, .workers = 2,
};

static void v_hello(bt_buf *b)
{
    bt_hello m = {.version = BT_PROTO_VERSION};
    cr_assert_eq(bt_enc_hello(b, 1, &m, NULL), 0);
}

static void v_hello_token(bt_buf *b)
{
    bt_hello m = {.version = BT_PROTO_VERSION, .token_len = 6};
    memcpy(m.token, "s3cret", 6);
    cr_assert_eq(bt_enc_hello(b, 1, &m, NULL), 0);
}

static void v_hello_ok(bt_buf *b)
{
    bt_hello_ok m = {.version = BT_PROTO_VERSION, .min_version = BT_PROTO_MIN_VERSION,
                     .flags = BT_SRV_TOKEN_REQUIRED | BT_SRV_AUTHENTICATED,
                     .max_width = 16384, .max_height = 16384, .max_pixels = 7680u * 4320u,
                     .max_request = BT_MAX_REQUEST};
    cr_assert_eq(bt_enc_hello_ok(b, 1, &m, NULL), 0);
}

static void v_ping(bt_buf *b) { cr_assert_eq(bt_enc_empty(b, BT_MSG_PING, 2, NULL), 0); }
static void v_pong(bt_buf *b) { cr_assert_eq(bt_enc_empty(b, BT_MSG_PONG, 2, NULL), 0); }

static void v_render(bt_buf *b)
{
    bt_scene s = vec_scene();
    cr_assert_eq(bt_enc_render(b, 3, BT_OUT_DEPTH | BT_OUT_STATS, &s, NULL), 0);
}

static void v_render_current(bt_buf *b)
{
    cr_assert_eq(bt_enc_want(b, BT_MSG_RENDER_CURRENT, 4, BT_OUT_STATS, NULL), 0);
}

static void v_get_last_frame(bt_buf *b)
{
    cr_assert_eq(bt_enc_want(b, BT_MSG_GET_LAST_FRAME, 5, 0, NULL), 0);
}

static void v_get_scene(bt_buf *b) { cr_assert_eq(bt_enc_empty(b, BT_MSG_GET_SCENE, 6, NULL), 0); }

static void v_set_scene(bt_buf *b)
{
    bt_scene s = vec_scene();
    s.cam.width = 640;
    s.cam.height = 360;
    s.method = BT_METHOD_PAPER;
    s.policy = BT_POLICY_CENTER;
    cr_assert_eq(bt_enc_set_scene(b, 7, &s, NULL), 0);
}

static void v_set_scene_aa(bt_buf *b)
{
    bt_scene s = vec_scene();
    s.cam.width = 640;
    s.cam.height = 360;
    s.aa = 4;
    cr_assert_eq(bt_enc_set_scene(b, 8, &s, NULL), 0);
}

/* Two links, a sphere and a plane: every kind of record in the object list. */
static bt_scene vec_objects(void) { return bt_test_chain(2, 1, 320, 200); }

static void v_set_scene_objects(bt_buf *b)
{
    bt_scene s = vec_objects();
    cr_assert_eq(bt_enc_set_scene(b, 10, &s, NULL), 0);
}

static void v_wait_scene(bt_buf *b) { cr_assert_eq(bt_enc_wait_scene(b, 8, 41, 30000, NULL), 0); }

static void v_scene(bt_buf *b)
{
    bt_scene s = vec_scene();
    cr_assert_eq(bt_enc_scene_reply(b, 6, 42, &s, NULL), 0);
}

static void v_frame(bt_buf *b)
{
    uint8_t rgb[6] = {246, 217, 150, 0, 0, 0};
    float depth[2] = {7.5f, INFINITY};
    bt_frame f = {.width = 2, .height = 1, .rgb = rgb, .depth = depth};
    cr_assert_eq(bt_enc_frame(b, 3, &f, BT_PLANE_DEPTH | BT_PLANE_STATS, 42, &vec_stats, NULL), 0);
}

static void v_frame_rgb(bt_buf *b)
{
    uint8_t rgb[3] = {255, 128, 1};
    bt_frame f = {.width = 1, .height = 1, .rgb = rgb};
    cr_assert_eq(bt_enc_frame(b, 4, &f, 0, 42, NULL, NULL), 0);
}

/* 8 x 2, black but for pixel (3, 1): 11 background pixels, 1 literal, 4
 * background: 19 bytes of runs against 48 raw. */
static void v_frame_runs(bt_buf *b)
{
    uint8_t rgb[48] = {0};
    memcpy(rgb + 3 * 11, "\xff\x80\x01", 3);
    bt_frame f = {.width = 8, .height = 2, .rgb = rgb};
    cr_assert_eq(bt_enc_frame(b, 5, &f, BT_PLANE_RUNS, 42, NULL, NULL), 0);
}

/* 1 x 1 with the linear plane: the value 0.5, 0.25, 0.125 at coverage
 * 0.75, and its RGB8 (value * 255, rounded). */
static const float vec_lin[3] = {0.5f, 0.25f, 0.125f}, vec_alpha[1] = {0.75f};

static void v_frame_linear(bt_buf *b)
{
    uint8_t rgb[3] = {128, 64, 32};
    bt_frame f = {.width = 1, .height = 1, .rgb = rgb, .lin = (float *)vec_lin,
                  .alpha = (float *)vec_alpha};
    cr_assert_eq(bt_enc_frame(b, 6, &f, BT_PLANE_LINEAR, 42, NULL, NULL), 0);
}

static void v_stats(bt_buf *b) { cr_assert_eq(bt_enc_empty(b, BT_MSG_STATS, 9, NULL), 0); }

static void v_stats_reply(bt_buf *b)
{
    bt_stat_kv kv[2] = {{"connections", 3}, {"frames", 17}};
    cr_assert_eq(bt_enc_stats_reply(b, 9, kv, 2, NULL), 0);
}

static void v_error(bt_buf *b)
{
    cr_assert_eq(bt_enc_error(b, 3, 0, BT_E_INVALID_SCENE, "cam.fov_deg must be in (0, 180)",
                              NULL),
                 0);
}

static void v_error_fatal(bt_buf *b)
{
    cr_assert_eq(bt_enc_error(b, 0, BT_HF_CLOSE, BT_E_BAD_MAGIC, "bad magic", NULL), 0);
}

typedef struct vector {
    const char *name;
    void (*enc)(bt_buf *b);
} vector;

static const vector vectors[] = {
    {"HELLO", v_hello},
    {"HELLO with token", v_hello_token},
    {"HELLO_OK", v_hello_ok},
    {"PING", v_ping},
    {"PONG", v_pong},
    {"RENDER", v_render},
    {"RENDER_CURRENT", v_render_current},
    {"GET_LAST_FRAME", v_get_last_frame},
    {"GET_SCENE", v_get_scene},
    {"SET_SCENE", v_set_scene},
    {"WAIT_SCENE", v_wait_scene},
    {"SCENE", v_scene},
    {"FRAME", v_frame},
    {"FRAME rgb only", v_frame_rgb},
    {"STATS", v_stats},
    {"STATS_REPLY", v_stats_reply},
    {"ERROR", v_error},
    {"ERROR fatal", v_error_fatal},
    {"SET_SCENE with objects", v_set_scene_objects},
    {"FRAME run-coded", v_frame_runs},
    {"SET_SCENE with aa 4", v_set_scene_aa},
    {"FRAME linear", v_frame_linear},
};
#define NVEC (sizeof vectors / sizeof vectors[0])

static bt_buf encode(const vector *v)
{
    bt_buf b;
    bt_buf_init(&b, BT_HDR_SIZE + BT_MAX_PAYLOAD);
    v->enc(&b);
    return b;
}

/* ---- PROTOCOL.md ------------------------------------------------------ */

static char *slurp_doc(void)
{
    const char *env = getenv("BT_PROTOCOL_MD");
    const char *tries[] = {env, "proto/PROTOCOL.md", "../proto/PROTOCOL.md",
                           "../../proto/PROTOCOL.md", "../../../proto/PROTOCOL.md"};
    for (size_t i = 0; i < sizeof tries / sizeof tries[0]; i++) {
        if (!tries[i])
            continue;
        FILE *f = fopen(tries[i], "rb");
        if (!f)
            continue;
        fseek(f, 0, SEEK_END);
        long n = ftell(f);
        fseek(f, 0, SEEK_SET);
        char *s = malloc((size_t)n + 1);
        cr_assert(s);
        cr_assert_eq(fread(s, 1, (size_t)n, f), (size_t)n);
        s[n] = '\0';
        fclose(f);
        return s;
    }
    cr_assert_fail("proto/PROTOCOL.md not found (run from the repository root or set BT_PROTOCOL_MD)");
    return NULL;
}

#define VEC_MARK "#### Vector `"

/* Finds the vector called name and parses its hex block: lines of an
 * offset followed by two-digit hex bytes.  Returns the byte count, or -1
 * if the doc has no such vector. */
static long doc_vector(const char *doc, const char *name, uint8_t *out, size_t cap)
{
    const char *p = doc;
    size_t nl = strlen(name);
    while ((p = strstr(p, VEC_MARK))) {
        p += strlen(VEC_MARK);
        if (strncmp(p, name, nl) == 0 && p[nl] == '`')
            break;
    }
    if (!p)
        return -1;
    p = strstr(p, "\n```");
    cr_assert(p, "vector %s has no code block", name);
    p = strchr(p + 1, '\n');
    cr_assert(p);
    p++;
    size_t n = 0;
    while (strncmp(p, "```", 3) != 0) {
        const char *eol = strchr(p, '\n');
        cr_assert(eol, "vector %s: unterminated block", name);
        const char *q = p;
        while (q < eol && *q != ' ')
            q++; /* the offset column */
        while (q < eol) {
            while (q < eol && *q == ' ')
                q++;
            if (q >= eol)
                break;
            unsigned v;
            cr_assert(sscanf(q, "%2x", &v) == 1, "vector %s: bad hex near \"%.10s\"", name, q);
            cr_assert(n < cap);
            out[n++] = (uint8_t)v;
            q += 2;
        }
        p = eol + 1;
    }
    return (long)n;
}

static void hex_block(FILE *f, const uint8_t *p, size_t n)
{
    fprintf(f, "```\n");
    for (size_t i = 0; i < n; i += 16) {
        fprintf(f, "%04zx ", i);
        for (size_t j = i; j < i + 16 && j < n; j++)
            fprintf(f, "%s%02x", j == i + 8 ? "  " : " ", p[j]);
        fprintf(f, "\n");
    }
    fprintf(f, "```\n");
}

static size_t count_marks(const char *doc)
{
    size_t n = 0;
    for (const char *p = doc; (p = strstr(p, VEC_MARK)); p++)
        n++;
    return n;
}

Test(vectors, match_protocol_md)
{
    const char *out = getenv("BT_PROTO_VECTORS");
    if (out) {
        FILE *f = fopen(out, "w");
        cr_assert(f);
        for (size_t i = 0; i < NVEC; i++) {
            bt_buf b = encode(&vectors[i]);
            fprintf(f, VEC_MARK "%s` (%zu bytes)\n", vectors[i].name, b.len);
            hex_block(f, b.data, b.len);
            fprintf(f, "\n");
            bt_buf_free(&b);
        }
        fclose(f);
    }
    char *doc = slurp_doc();
    static uint8_t got[4096];
    for (size_t i = 0; i < NVEC; i++) {
        bt_buf b = encode(&vectors[i]);
        long n = doc_vector(doc, vectors[i].name, got, sizeof got);
        if (n != (long)b.len || memcmp(got, b.data, b.len) != 0) {
            fprintf(stderr, "PROTOCOL.md vector `%s` differs from the codec; it should read:\n",
                    vectors[i].name);
            hex_block(stderr, b.data, b.len);
        }
        cr_expect_eq(n, (long)b.len, "vector %s: doc has %ld bytes, codec %zu", vectors[i].name, n,
                     b.len);
        cr_expect(n == (long)b.len && memcmp(got, b.data, b.len) == 0, "vector %s bytes differ",
                  vectors[i].name);
        bt_buf_free(&b);
    }
    cr_expect_eq(count_marks(doc), NVEC, "PROTOCOL.md has %zu vectors, the test %zu",
                 count_marks(doc), NVEC);
    free(doc);
}

/* Every message type of this version has at least one vector. */
Test(vectors, cover_every_type)
{
    int seen[256] = {0};
    for (size_t i = 0; i < NVEC; i++) {
        bt_buf b = encode(&vectors[i]);
        seen[b.data[5]] = 1;
        bt_buf_free(&b);
    }
    for (int t = 0; t < 256; t++)
        if (bt_msg_known((uint8_t)t))
            cr_expect(seen[t], "no vector for %s", bt_msg_name((uint8_t)t));
}

/* ---- decode-then-encode, for any message ------------------------------ */

static bt_role role_of(uint8_t type)
{
    return (type & BT_MSG_REPLY_BIT) ? BT_ROLE_CLIENT : BT_ROLE_SERVER;
}

/* Decodes payload p (len bytes) as type and encodes the result again into
 * out.  -1 if the payload does not decode. */
static int reencode(uint8_t type, uint16_t flags, uint32_t rid, const uint8_t *p, size_t len,
                    bt_buf *out, char *err)
{
    bt_scene s;
    uint32_t a, c;
    switch (type) {
    case BT_MSG_PING:
    case BT_MSG_PONG:
    case BT_MSG_GET_SCENE:
    case BT_MSG_STATS:
        return bt_dec_empty(p, len, err) < 0 ? -1 : bt_enc_empty(out, type, rid, err);
    case BT_MSG_HELLO: {
        bt_hello m;
        return bt_dec_hello(p, len, &m, err) < 0 ? -1 : bt_enc_hello(out, rid, &m, err);
    }
    case BT_MSG_HELLO_OK: {
        bt_hello_ok m;
        return bt_dec_hello_ok(p, len, &m, err) < 0 ? -1 : bt_enc_hello_ok(out, rid, &m, err);
    }
    case BT_MSG_RENDER:
        return bt_dec_render(p, len, &a, &s, err) < 0 ? -1 : bt_enc_render(out, rid, a, &s, err);
    case BT_MSG_RENDER_CURRENT:
    case BT_MSG_GET_LAST_FRAME:
        return bt_dec_want(p, len, &a, err) < 0 ? -1 : bt_enc_want(out, type, rid, a, err);
    case BT_MSG_SET_SCENE:
        return bt_dec_set_scene(p, len, &s, err) < 0 ? -1 : bt_enc_set_scene(out, rid, &s, err);
    case BT_MSG_WAIT_SCENE:
        return bt_dec_wait_scene(p, len, &a, &c, err) < 0 ? -1
                                                          : bt_enc_wait_scene(out, rid, a, c, err);
    case BT_MSG_SCENE:
        return bt_dec_scene_reply(p, len, &a, &s, err) < 0
                   ? -1
                   : bt_enc_scene_reply(out, rid, a, &s, err);
    case BT_MSG_FRAME: {
        bt_wire_frame wf;
        if (bt_dec_frame(p, len, &wf, err) < 0)
            return -1;
        bt_frame f = {.width = wf.width, .height = wf.height, .rgb = wf.rgb, .depth = wf.depth,
                      .lin = wf.lin, .alpha = wf.alpha};
        int r = bt_enc_frame(out, rid, &f, wf.planes, wf.generation, &wf.stats, err);
        bt_wire_frame_free(&wf);
        return r;
    }
    case BT_MSG_STATS_REPLY: {
        static bt_stat_kv kv[BT_MAX_STATS];
        uint32_t n;
        return bt_dec_stats_reply(p, len, kv, BT_MAX_STATS, &n, err) < 0
                   ? -1
                   : bt_enc_stats_reply(out, rid, kv, n, err);
    }
    case BT_MSG_ERROR: {
        bt_error_msg m;
        return bt_dec_error(p, len, &m, err) < 0 ? -1
                                                 : bt_enc_error(out, rid, flags, m.code, m.msg, err);
    }
    default:
        snprintf(err, BT_ERR_LEN, "no decoder for 0x%02x", type);
        return -1;
    }
}

/* A heap copy of exactly n bytes, so ASan flags any read past them. */
static uint8_t *exact_copy(const uint8_t *p, size_t n)
{
    uint8_t *q = malloc(n ? n : 1);
    cr_assert(q);
    if (n)
        memcpy(q, p, n);
    return q;
}

Test(vectors, decode_and_reencode_identically)
{
    for (size_t i = 0; i < NVEC; i++) {
        bt_buf b = encode(&vectors[i]);
        bt_hdr h;
        char err[BT_ERR_LEN] = "";
        cr_assert_eq(bt_hdr_parse(b.data, b.len, role_of(b.data[5]), &h, NULL, err), BT_PARSE_OK,
                     "%s: %s", vectors[i].name, err);
        cr_assert_eq(BT_HDR_SIZE + h.len, b.len, "%s: length field", vectors[i].name);
        cr_assert_eq(h.magic, BT_PROTO_MAGIC);
        cr_assert_eq(h.version, BT_PROTO_VERSION);
        bt_buf r;
        bt_buf_init(&r, BT_HDR_SIZE + BT_MAX_PAYLOAD);
        uint8_t *p = exact_copy(b.data + BT_HDR_SIZE, h.len);
        cr_assert_eq(reencode(h.type, h.flags, h.rid, p, h.len, &r, err), 0, "%s: %s",
                     vectors[i].name, err);
        cr_assert_eq(r.len, b.len, "%s", vectors[i].name);
        cr_assert(memcmp(r.data, b.data, b.len) == 0, "%s re-encodes differently",
                  vectors[i].name);
        free(p);
        bt_buf_free(&r);
        bt_buf_free(&b);
    }
}

/* Short of 16 bytes the header waits; short of its payload every decoder
 * refuses, at every offset, without reading past what it was given. */
Test(hostile, truncated_at_every_offset)
{
    for (size_t i = 0; i < NVEC; i++) {
        bt_buf b = encode(&vectors[i]);
        bt_hdr h;
        for (size_t k = 0; k < BT_HDR_SIZE; k++) {
            uint8_t *p = exact_copy(b.data, k);
            cr_assert_eq(bt_hdr_parse(p, k, role_of(b.data[5]), &h, NULL, NULL),
                         BT_PARSE_NEED_MORE, "%s cut at %zu", vectors[i].name, k);
            free(p);
        }
        cr_assert_eq(bt_hdr_parse(b.data, BT_HDR_SIZE, role_of(b.data[5]), &h, NULL, NULL),
                     BT_PARSE_OK);
        for (size_t k = 0; k < h.len; k++) {
            bt_buf r;
            bt_buf_init(&r, BT_HDR_SIZE + BT_MAX_PAYLOAD);
            uint8_t *p = exact_copy(b.data + BT_HDR_SIZE, k);
            char err[BT_ERR_LEN] = "";
            cr_assert_eq(reencode(h.type, h.flags, h.rid, p, k, &r, err), -1,
                         "%s payload cut at %zu decoded", vectors[i].name, k);
            cr_assert(err[0], "%s cut at %zu: no message", vectors[i].name, k);
            free(p);
            bt_buf_free(&r);
        }
        bt_buf_free(&b);
    }
}

/* One byte too many is as wrong as one too few. */
Test(hostile, trailing_byte)
{
    for (size_t i = 0; i < NVEC; i++) {
        bt_buf b = encode(&vectors[i]);
        size_t n = b.len - BT_HDR_SIZE;
        uint8_t *p = calloc(1, n + 1);
        memcpy(p, b.data + BT_HDR_SIZE, n);
        bt_buf r;
        bt_buf_init(&r, BT_HDR_SIZE + BT_MAX_PAYLOAD);
        cr_expect_eq(reencode(b.data[5], 0, 0, p, n + 1, &r, NULL), -1, "%s + 1 byte decoded",
                     vectors[i].name);
        bt_buf_free(&r);
        free(p);
        bt_buf_free(&b);
    }
}

/* ---- header verdicts --------------------------------------------------- */

static void mkhdr(uint8_t out[BT_HDR_SIZE], uint8_t type, uint16_t flags, uint32_t len)
{
    bt_hdr h = {BT_PROTO_MAGIC, BT_PROTO_VERSION, type, flags, 77, len};
    bt_hdr_write(out, &h);
}

Test(header, layout_is_big_endian)
{
    uint8_t b[BT_HDR_SIZE];
    bt_hdr h = {BT_PROTO_MAGIC, 1, 0x03, 0x0001, 0x01020304, 0x000000BC};
    bt_hdr_write(b, &h);
    const uint8_t want[BT_HDR_SIZE] = {'B', 'T', 'R', 'P', 1, 3, 0, 1, 1, 2, 3, 4, 0, 0, 0, 0xBC};
    cr_assert(memcmp(b, want, sizeof want) == 0);
}

Test(header, bad_magic_is_fatal)
{
    uint8_t b[BT_HDR_SIZE];
    mkhdr(b, BT_MSG_PING, 0, 0);
    b[0] = 'G'; /* an HTTP client, say */
    bt_hdr h;
    uint16_t code = 0;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, err), BT_PARSE_FATAL);
    cr_assert_eq(code, BT_E_BAD_MAGIC);
    cr_assert(bt_err_fatal(code));
}

Test(header, bad_version_is_fatal_but_readable)
{
    const uint8_t versions[] = {0, BT_PROTO_MIN_VERSION - 1, BT_PROTO_VERSION + 1, 255};
    for (size_t i = 0; i < sizeof versions; i++) {
        uint8_t b[BT_HDR_SIZE];
        mkhdr(b, BT_MSG_ERROR, BT_HF_CLOSE, 20);
        b[4] = versions[i];
        bt_hdr h;
        uint16_t code = 0;
        cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_CLIENT, &h, &code, NULL), BT_PARSE_FATAL);
        cr_assert_eq(code, BT_E_BAD_VERSION);
        /* filled anyway, so a client can read the other version's ERROR */
        cr_assert_eq(h.version, versions[i]);
        cr_assert_eq(h.type, BT_MSG_ERROR);
        cr_assert_eq(h.len, 20);
    }
}

Test(header, length_over_cap)
{
    uint8_t b[BT_HDR_SIZE];
    bt_hdr h;
    uint16_t code;
    /* Over the request cap: cannot be skipped affordably. */
    const uint32_t lens[] = {BT_MAX_REQUEST + 1, 1u << 20, 0xFFFFFFFFu};
    for (size_t i = 0; i < 3; i++) {
        mkhdr(b, BT_MSG_RENDER, 0, lens[i]);
        code = 0;
        cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_FATAL);
        cr_assert_eq(code, BT_E_TOO_BIG);
        mkhdr(b, 0x42, 0, lens[i]);
        cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_FATAL);
        cr_assert_eq(code, BT_E_TOO_BIG);
    }
    /* Over its type's size but skippable: refused, connection kept. */
    mkhdr(b, BT_MSG_RENDER, 0, 4 + BT_SCENE_WIRE_MAX + 1);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_SKIP);
    cr_assert_eq(code, BT_E_MALFORMED);
    mkhdr(b, BT_MSG_PING, 0, 5);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_SKIP);
    cr_assert_eq(code, BT_E_MALFORMED);
    /* A FRAME may be large, but not past the payload cap. */
    mkhdr(b, BT_MSG_FRAME, 0, BT_MAX_PAYLOAD);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_CLIENT, &h, &code, NULL), BT_PARSE_OK);
    mkhdr(b, BT_MSG_FRAME, 0, BT_MAX_PAYLOAD + 1);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_CLIENT, &h, &code, NULL), BT_PARSE_FATAL);
    cr_assert_eq(code, BT_E_TOO_BIG);
    /* A big FRAME sent to a server is no request at all. */
    mkhdr(b, BT_MSG_FRAME, 0, 1u << 20);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_FATAL);
    cr_assert_eq(code, BT_E_TOO_BIG);
}

Test(header, unknown_type_is_skippable)
{
    uint8_t b[BT_HDR_SIZE];
    bt_hdr h;
    uint16_t code;
    const uint8_t unknown[] = {0x00, 0x0A, 0x42, 0x7F, 0x80, 0x83, 0xFE};
    for (size_t i = 0; i < sizeof unknown; i++) {
        mkhdr(b, unknown[i], 0, 10);
        code = 0;
        cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_SKIP,
                     "type 0x%02x", unknown[i]);
        cr_assert_eq(code, BT_E_UNKNOWN_TYPE);
        cr_assert_eq(h.len, 10);
        cr_assert(!bt_err_fatal(code));
    }
    /* Each side refuses the other side's messages. */
    mkhdr(b, BT_MSG_PONG, 0, 0);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_SKIP);
    mkhdr(b, BT_MSG_PING, 0, 0);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_CLIENT, &h, &code, NULL), BT_PARSE_SKIP);
    cr_assert_eq(code, BT_E_UNKNOWN_TYPE);
}

Test(header, undefined_flags_are_skippable)
{
    uint8_t b[BT_HDR_SIZE];
    bt_hdr h;
    uint16_t code = 0;
    mkhdr(b, BT_MSG_PING, 0x0100, 0);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_SKIP);
    cr_assert_eq(code, BT_E_BAD_FLAGS);
    mkhdr(b, BT_MSG_PING, BT_HF_CLOSE, 0);
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, NULL), BT_PARSE_OK);
}

/* A stream of several messages fed one byte at a time frames exactly. */
Test(header, framing_a_trickled_stream)
{
    bt_buf s;
    bt_buf_init(&s, 1 << 20);
    for (size_t i = 0; i < NVEC; i++) {
        bt_buf b = encode(&vectors[i]);
        if (!(b.data[5] & BT_MSG_REPLY_BIT))
            cr_assert_eq(bt_buf_append(&s, b.data, b.len, NULL), 0);
        bt_buf_free(&b);
    }
    uint8_t in[4096];
    size_t have = 0, got = 0;
    for (size_t k = 0; k < s.len; k++) {
        in[have++] = s.data[k];
        bt_hdr h;
        bt_parse v = bt_hdr_parse(in, have, BT_ROLE_SERVER, &h, NULL, NULL);
        cr_assert(v == BT_PARSE_OK || v == BT_PARSE_NEED_MORE);
        if (v == BT_PARSE_OK && have == BT_HDR_SIZE + h.len) {
            got++;
            have = 0;
        }
    }
    cr_assert_eq(have, 0);
    size_t want = 0;
    for (size_t i = 0; i < NVEC; i++) {
        bt_buf b = encode(&vectors[i]);
        want += !(b.data[5] & BT_MSG_REPLY_BIT);
        bt_buf_free(&b);
    }
    cr_assert_eq(got, want);
    bt_buf_free(&s);
}

Test(header, names)
{
    cr_assert_str_eq(bt_msg_name(BT_MSG_RENDER), "RENDER");
    cr_assert_str_eq(bt_msg_name(0x42), "UNKNOWN");
    cr_assert_str_eq(bt_err_name(BT_E_INVALID_SCENE), "INVALID_SCENE");
    cr_assert_str_eq(bt_err_name(0), "UNKNOWN");
    cr_assert_str_eq(bt_err_name(999), "UNKNOWN");
    for (uint16_t c = 1; c < BT_E_COUNT; c++)
        cr_assert_str_neq(bt_err_name(c), "UNKNOWN", "code %u has no name", c);
}

/* ---- payload hostility ------------------------------------------------- */

/* A scene of one torus on the wire: the fixed part and an empty object list. */
#define SCENE1 (BT_SCENE_WIRE_SIZE + BT_OBJS_FIXED_SIZE)

static void scene_payload(uint8_t out[4 + SCENE1])
{
    bt_buf b = encode(&vectors[5]); /* RENDER */
    cr_assert_eq(b.data[5], BT_MSG_RENDER);
    memcpy(out, b.data + BT_HDR_SIZE, 4 + SCENE1);
    bt_buf_free(&b);
}

Test(hostile, enums_out_of_range)
{
    uint8_t p[4 + SCENE1];
    uint32_t want;
    bt_scene s;
    char err[BT_ERR_LEN];
    scene_payload(p);
    cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), 0);
    p[4 + 179] = BT_METHOD_COUNT;
    cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), -1);
    cr_assert(strstr(err, "method"), "%s", err);
    scene_payload(p);
    p[4 + 180] = BT_POLICY_COUNT;
    cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), -1);
    cr_assert(strstr(err, "policy"), "%s", err);
    for (int r = 182; r < 184; r++) {
        scene_payload(p);
        p[4 + r] = 1;
        cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), -1, "reserved byte %d", r);
    }
    /* byte 181 is the anti-aliasing level: 0 (as 1) to BT_MAX_AA */
    scene_payload(p);
    p[4 + 181] = 0;
    cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), 0, "%s", err);
    cr_assert_eq(bt_scene_aa(&s), 1);
    p[4 + 181] = BT_MAX_AA;
    cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), 0, "%s", err);
    cr_assert_eq(s.aa, BT_MAX_AA);
    p[4 + 181] = BT_MAX_AA + 1;
    cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), -1);
    cr_assert(strstr(err, "aa"), "%s", err);
    scene_payload(p);
    p[3] |= 0x10; /* an output bit nobody defined */
    cr_assert_eq(bt_dec_render(p, sizeof p, &want, &s, err), -1);
    uint8_t w[4] = {0, 0, 0x01, 0};
    cr_assert_eq(bt_dec_want(w, 4, &want, err), -1);
    cr_assert_eq(bt_enc_want(&(bt_buf){0}, BT_MSG_PING, 1, 0, err), -1);
}

/* The codec carries NaN bit for bit; refusing it is bt_scene_validate's job. */
Test(hostile, nan_passes_codec_validation_rejects)
{
    bt_scene s = vec_scene(), d;
    s.cam.fov_deg = NAN;
    s.torus.R = -INFINITY;
    uint8_t w[BT_SCENE_WIRE_SIZE];
    bt_scene_put(w, &s);
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_scene_get(w, &d, err), 0, "%s", err);
    cr_assert(isnan(d.cam.fov_deg));
    cr_assert(isinf(d.torus.R) && d.torus.R < 0);
    uint64_t a, b;
    memcpy(&a, &s.cam.fov_deg, 8);
    memcpy(&b, &d.cam.fov_deg, 8);
    cr_assert_eq(a, b, "NaN payload changed");
    cr_assert_eq(bt_scene_validate(&d, NULL, err), -1);
}

Test(hostile, scene_round_trip_exact)
{
    bt_scene s = vec_scene(), d;
    s.cam.eye = v3(0.1, -1e-300, 1e300);
    s.cam.fov_deg = nextafter(50.0, 51.0);
    s.torus.color[0] = 1;
    s.method = BT_METHOD_MARCH;
    s.policy = BT_POLICY_FIRST;
    uint8_t w[BT_SCENE_WIRE_SIZE];
    bt_scene_put(w, &s);
    cr_assert_eq(bt_scene_get(w, &d, NULL), 0);
    cr_assert(memcmp(&s.cam, &d.cam, sizeof s.cam) == 0);
    cr_assert(memcmp(&s.torus, &d.torus, sizeof s.torus) == 0);
    cr_assert(memcmp(&s.light, &d.light, sizeof s.light) == 0);
    cr_assert_eq(d.method, s.method);
    cr_assert_eq(d.policy, s.policy);
}

Test(hostile, string_lengths_past_payload)
{
    bt_hello hm;
    bt_error_msg em;
    char err[BT_ERR_LEN];
    /* HELLO claims 10 token bytes, carries 2. */
    uint8_t h1[] = {0, 1, 0, 10, 'a', 'b'};
    cr_assert_eq(bt_dec_hello(h1, sizeof h1, &hm, err), -1);
    /* HELLO token over the cap, even if the bytes were there. */
    uint8_t h2[4 + 300] = {0, 1, 0x01, 0x2C};
    cr_assert_eq(bt_dec_hello(h2, sizeof h2, &hm, err), -1);
    /* ERROR message length past the payload, and over the cap. */
    uint8_t e1[] = {0, 7, 0, 9, 'x'};
    cr_assert_eq(bt_dec_error(e1, sizeof e1, &em, err), -1);
    uint8_t e2[4 + 300] = {0, 7, 0x01, 0x2C};
    cr_assert_eq(bt_dec_error(e2, sizeof e2, &em, err), -1);
    /* STATS_REPLY: name runs past the end, name with a bad byte, zero
     * length name, more counters than announced room, trailing bytes. */
    bt_stat_kv kv[4];
    uint32_t n;
    uint8_t s1[] = {0, 0, 0, 1, 20, 'a', 'b'};
    cr_assert_eq(bt_dec_stats_reply(s1, sizeof s1, kv, 4, &n, err), -1);
    uint8_t s2[] = {0, 0, 0, 1, 2, 'a', '\n', 0, 0, 0, 0, 0, 0, 0, 1};
    cr_assert_eq(bt_dec_stats_reply(s2, sizeof s2, kv, 4, &n, err), -1);
    uint8_t s3[] = {0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 1};
    cr_assert_eq(bt_dec_stats_reply(s3, sizeof s3, kv, 4, &n, err), -1);
    uint8_t s4[] = {0, 0, 0, 5};
    cr_assert_eq(bt_dec_stats_reply(s4, sizeof s4, kv, 4, &n, err), -1);
    uint8_t s5[] = {0, 0, 1, 1};
    cr_assert_eq(bt_dec_stats_reply(s5, sizeof s5, kv, 4, &n, err), -1);
    uint8_t s6[] = {0, 0, 0, 1, 1, 'a', 0, 0, 0, 0, 0, 0, 0, 9};
    cr_assert_eq(bt_dec_stats_reply(s6, sizeof s6, kv, 4, &n, err), 0, "%s", err);
    cr_assert_eq(n, 1);
    cr_assert_str_eq(kv[0].name, "a");
    cr_assert_eq(kv[0].value, 9);
    /* Encoders refuse what decoders would. */
    bt_buf b;
    bt_buf_init(&b, 1 << 16);
    bt_stat_kv bad = {"Upper", 1};
    cr_assert_eq(bt_enc_stats_reply(&b, 1, &bad, 1, err), -1);
    bt_hello big = {.version = 1, .token_len = BT_MAX_TOKEN + 1};
    cr_assert_eq(bt_enc_hello(&b, 1, &big, err), -1);
    cr_assert_eq(bt_enc_wait_scene(&b, 1, 0, BT_MAX_WAIT_MS + 1, err), -1);
    cr_assert_eq(b.len, 0, "a failed encode left bytes behind");
    bt_buf_free(&b);
    uint8_t w[] = {0, 0, 0, 1, 0xFF, 0xFF, 0xFF, 0xFF};
    uint32_t known, ms;
    cr_assert_eq(bt_dec_wait_scene(w, sizeof w, &known, &ms, err), -1);
    /* HELLO_OK with min_version above version, or an unknown flag. */
    bt_buf hb = encode(&vectors[2]);
    bt_hello_ok ok;
    uint8_t *p = hb.data + BT_HDR_SIZE;
    cr_assert_eq(bt_dec_hello_ok(p, BT_HELLO_OK_SIZE, &ok, err), 0);
    p[3] = BT_PROTO_VERSION + 1;
    cr_assert_eq(bt_dec_hello_ok(p, BT_HELLO_OK_SIZE, &ok, err), -1);
    p[3] = BT_PROTO_MIN_VERSION;
    p[7] |= 0x80;
    cr_assert_eq(bt_dec_hello_ok(p, BT_HELLO_OK_SIZE, &ok, err), -1);
    bt_buf_free(&hb);
}

Test(hostile, error_text_is_sanitised)
{
    /* a control byte, a lone continuation byte, an overlong '/', a
     * surrogate, then a good 'é' */
    uint8_t p[] = {0, 12, 0, 12, 'o', 0x1B, 'k', 0x80, 0xC0, 0xAF, 0xED, 0xA0, 0x80, 0xC3, 0xA9,
                   '!'};
    bt_error_msg m;
    cr_assert_eq(bt_dec_error(p, sizeof p, &m, NULL), 0);
    cr_assert_eq(m.code, 12);
    cr_assert_str_eq(m.msg, "o?k??????\xC3\xA9!");
}

Test(hostile, error_truncates_at_char_boundary)
{
    char msg[400];
    memset(msg, 'a', sizeof msg);
    /* 'é' (2 bytes) straddling the 255-byte cut */
    msg[254] = (char)0xC3;
    msg[255] = (char)0xA9;
    msg[sizeof msg - 1] = '\0';
    bt_buf b;
    bt_buf_init(&b, 4096);
    cr_assert_eq(bt_enc_error(&b, 1, 0, BT_E_INTERNAL, msg, NULL), 0);
    bt_error_msg m;
    cr_assert_eq(bt_dec_error(b.data + BT_HDR_SIZE, b.len - BT_HDR_SIZE, &m, NULL), 0);
    cr_assert_eq(strlen(m.msg), 254);
    bt_buf_free(&b);
}

static uint8_t *frame_payload(uint32_t w, uint32_t h, uint32_t planes, size_t len)
{
    uint8_t *p = calloc(1, len > 16 ? len : 16);
    cr_assert(p);
    uint8_t hd[16] = {w >> 24, w >> 16, w >> 8, w, h >> 24, h >> 16, h >> 8, h,
                      planes >> 24, planes >> 16, planes >> 8, planes, 0, 0, 0, 1};
    memcpy(p, hd, 16);
    return p;
}

Test(hostile, frame_planes_disagree_with_size)
{
    bt_wire_frame f;
    char err[BT_ERR_LEN];
    struct {
        uint32_t w, h, planes;
        size_t len;
        int ok;
    } cases[] = {
        {2, 1, 0, 16 + 6, 1},
        {2, 1, 0, 16 + 5, 0},
        {2, 1, 0, 16 + 7, 0},
        {2, 1, BT_PLANE_DEPTH, 16 + 6, 0},          /* depth announced, missing */
        {2, 1, BT_PLANE_DEPTH, 16 + 6 + 8, 1},
        {2, 1, BT_PLANE_STATS, 16 + 6, 0},          /* stats announced, missing */
        {2, 1, BT_PLANE_STATS, 16 + 64 + 6, 1},
        {2, 1, BT_PLANE_LINEAR, 16 + 6, 0},         /* linear announced, missing */
        {2, 1, BT_PLANE_LINEAR, 16 + 6 + 31, 0},
        {2, 1, BT_PLANE_LINEAR, 16 + 6 + 32, 1},
        {2, 1, BT_PLANE_DEPTH | BT_PLANE_LINEAR, 16 + 6 + 8 + 32, 1},
        {2, 1, 0x10, 16 + 6, 0},                    /* undefined plane */
        {0, 1, 0, 16, 0},
        {1, 0, 0, 16, 0},
        {BT_WIRE_MAX_DIM + 1, 1, 0, 16 + 3 * (BT_WIRE_MAX_DIM + 1), 0},
        {16384, 16384, 0, 16, 0},                   /* over the pixel cap */
        {0x40000000, 4, 0, 16 + 12, 0},             /* 3*w*h wraps in 32 bits */
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        size_t alloc = cases[i].len;
        uint8_t *p = frame_payload(cases[i].w, cases[i].h, cases[i].planes, alloc);
        int r = bt_dec_frame(p, cases[i].len, &f, err);
        cr_expect_eq(r, cases[i].ok ? 0 : -1, "case %zu: %s", i, r ? err : "decoded");
        if (r == 0) {
            cr_expect_eq(f.width, cases[i].w);
            cr_expect_eq(f.generation, 1);
            bt_wire_frame_free(&f);
        } else {
            cr_expect(f.rgb == NULL && f.depth == NULL && f.lin == NULL && f.alpha == NULL,
                      "case %zu left memory", i);
        }
        free(p);
    }
}

Test(hostile, frame_encoder_checks)
{
    uint8_t rgb[6] = {0};
    bt_frame f = {.width = 2, .height = 1, .rgb = rgb};
    bt_buf b;
    bt_buf_init(&b, 4096);
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_enc_frame(&b, 1, &f, BT_PLANE_DEPTH, 0, NULL, err), -1); /* no depth */
    cr_assert_eq(bt_enc_frame(&b, 1, &f, BT_PLANE_STATS, 0, NULL, err), -1); /* no stats */
    f.width = 0;
    cr_assert_eq(bt_enc_frame(&b, 1, &f, 0, 0, NULL, err), -1);
    cr_assert_eq(b.len, 0);
    /* The buffer cap holds: a frame bigger than it fails and leaves b as is. */
    bt_buf small;
    bt_buf_init(&small, 30);
    f.width = 2;
    cr_assert_eq(bt_enc_empty(&small, BT_MSG_PONG, 1, NULL), 0);
    cr_assert_eq(bt_enc_frame(&small, 1, &f, 0, 0, NULL, err), -1);
    cr_assert(strstr(err, "cap"), "%s", err);
    cr_assert_eq(small.len, BT_HDR_SIZE);
    bt_buf_free(&small);
    bt_buf_free(&b);
}

Test(hostile, frame_values_round_trip)
{
    bt_buf b = encode(&vectors[12]); /* FRAME */
    bt_wire_frame f;
    cr_assert_eq(bt_dec_frame(b.data + BT_HDR_SIZE, b.len - BT_HDR_SIZE, &f, NULL), 0);
    cr_assert_eq(f.width, 2);
    cr_assert_eq(f.height, 1);
    cr_assert_eq(f.generation, 42);
    cr_assert_eq(f.rgb[0], 246);
    cr_assert(f.depth[0] == 7.5f);
    cr_assert(isinf(f.depth[1]));
    cr_assert(f.stats.total_ms == 14.25);
    cr_assert_eq(f.stats.samples, 123456);
    cr_assert_eq(f.stats.workers, 2);
    bt_wire_frame_free(&f);
    bt_buf_free(&b);
}

/* The linear plane carries the floats bit for bit, in the plane order of
 * PROTOCOL.md (after the depth plane), whatever they are; an encoder asked
 * for it without the floats refuses. */
Test(hostile, frame_linear_round_trip)
{
    uint8_t rgb[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
    float depth[3] = {1.5f, INFINITY, 2.0f};
    float lin[9] = {0.0f, -0.0f, 1.0f, 1e-40f, 0.1234567f, 0.999999f, 3.0f, NAN, 0.5f};
    float alpha[3] = {1.0f, 0.0f, 0.3333333f};
    bt_frame f = {.width = 3, .height = 1, .rgb = rgb, .depth = depth, .lin = lin, .alpha = alpha};
    bt_buf b;
    bt_buf_init(&b, 4096);
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_enc_frame(&b, 1, &f, BT_PLANE_DEPTH | BT_PLANE_LINEAR | BT_PLANE_RUNS, 7, NULL,
                              err),
                 0, "%s", err);
    bt_wire_frame w;
    cr_assert_eq(bt_dec_frame(b.data + BT_HDR_SIZE, b.len - BT_HDR_SIZE, &w, err), 0, "%s", err);
    cr_assert(w.planes & BT_PLANE_LINEAR);
    cr_assert_eq(memcmp(w.rgb, rgb, sizeof rgb), 0);
    cr_assert_eq(memcmp(w.depth, depth, sizeof depth), 0);
    cr_assert_eq(memcmp(w.lin, lin, sizeof lin), 0, "lin changed on the way");
    cr_assert_eq(memcmp(w.alpha, alpha, sizeof alpha), 0, "alpha changed on the way");
    /* the plane is the payload's last 16 bytes a pixel: R, G, B, A */
    const uint8_t *tail = b.data + b.len - 16 * 3;
    cr_assert_eq(memcmp(tail + 8, "\x3f\x80\x00\x00", 4), 0, "pixel 0 B is not 1.0");
    bt_wire_frame_free(&w);
    b.len = 0;
    f.alpha = NULL;
    cr_assert_eq(bt_enc_frame(&b, 1, &f, BT_PLANE_LINEAR, 7, NULL, err), -1);
    cr_assert_eq(b.len, 0);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 1, BT_OUT_LINEAR, err), 0, "%s", err);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 1, 0x10, err), -1, "bit 0x10 accepted");
    bt_buf_free(&b);
}

Test(buf, consume_and_cap)
{
    bt_buf b;
    bt_buf_init(&b, 10);
    cr_assert_eq(bt_buf_append(&b, "abcdefgh", 8, NULL), 0);
    cr_assert_eq(bt_buf_append(&b, "xyz", 3, NULL), -1);
    cr_assert_eq(b.len, 8);
    bt_buf_consume(&b, 3);
    cr_assert_eq(b.len, 5);
    cr_assert(memcmp(b.data, "defgh", 5) == 0);
    cr_assert_eq(bt_buf_append(&b, "xyz", 3, NULL), 0);
    bt_buf_consume(&b, 100);
    cr_assert_eq(b.len, 0);
    cr_assert_eq(bt_buf_reserve(&b, SIZE_MAX, NULL), -1);
    bt_buf_free(&b);
}

/* ---- client/net.c against fake servers --------------------------------- */

typedef enum fake_mode {
    FAKE_NORMAL,      /* answers everything sensibly, FRAMEs in 1-byte pieces */
    FAKE_ERROR,       /* RENDER gets ERROR INVALID_SCENE */
    FAKE_CLOSE_MID,   /* RENDER gets half a FRAME, then the socket closes */
    FAKE_STALL,       /* RENDER gets nothing */
    FAKE_TRICKLE,     /* RENDER gets a FRAME at one byte per 20 ms */
    FAKE_HUGE,        /* RENDER gets a header announcing 200 MB, then nothing */
    FAKE_BAD_RID,     /* PING gets a PONG with the wrong request id */
    FAKE_VERSION,     /* HELLO gets a version-2 ERROR BAD_VERSION, then close */
    FAKE_GARBAGE,     /* PING gets bytes that are not the protocol */
    FAKE_UNKNOWN,     /* PING gets an unknown message first, then the PONG */
} fake_mode;

typedef struct fake {
    fake_mode mode;
    int lfd;
    int port;
    pthread_t th;
    uint32_t generation;
} fake;

static int read_full(int fd, uint8_t *p, size_t n)
{
    while (n) {
        ssize_t k = read(fd, p, n);
        if (k <= 0)
            return -1;
        p += k;
        n -= (size_t)k;
    }
    return 0;
}

static void send_pieces(int fd, const uint8_t *p, size_t n, size_t piece, int pause_ms)
{
    for (size_t o = 0; o < n; o += piece) {
        size_t k = n - o < piece ? n - o : piece;
        if (send(fd, p + o, k, MSG_NOSIGNAL) < 0)
            return;
        if (pause_ms) {
            struct timespec ts = {0, pause_ms * 1000000L};
            nanosleep(&ts, NULL);
        }
    }
}

static void fake_frame(bt_buf *out, uint32_t rid, uint32_t w, uint32_t h, uint32_t want,
                       uint32_t gen)
{
    size_t px = (size_t)w * h;
    uint8_t *rgb = malloc(3 * px);
    float *depth = malloc(4 * px);
    for (size_t i = 0; i < px; i++) {
        rgb[3 * i] = (uint8_t)i;
        rgb[3 * i + 1] = (uint8_t)(i >> 8);
        rgb[3 * i + 2] = 7;
        depth[i] = (float)i + 0.5f;
    }
    bt_frame f = {.width = w, .height = h, .rgb = rgb, .depth = depth};
    bt_wire_stats st = vec_stats;
    st.covered = px;
    if (bt_enc_frame(out, rid, &f, want, gen, &st, NULL) < 0)
        out->len = 0; /* no Criterion asserts off the test's own thread */
    free(rgb);
    free(depth);
}

/* One connection, request by request, until the client hangs up. */
static void *fake_main(void *arg)
{
    fake *fk = arg;
    int fd = accept(fk->lfd, NULL, NULL);
    if (fd < 0)
        return NULL;
    bt_buf out;
    bt_buf_init(&out, BT_HDR_SIZE + BT_MAX_PAYLOAD);
    static uint8_t payload[BT_MAX_REQUEST];
    for (;;) {
        uint8_t hb[BT_HDR_SIZE];
        bt_hdr h;
        if (read_full(fd, hb, sizeof hb) < 0)
            break;
        if (bt_hdr_parse(hb, sizeof hb, BT_ROLE_SERVER, &h, NULL, NULL) != BT_PARSE_OK)
            break;
        if (read_full(fd, payload, h.len) < 0)
            break;
        out.len = 0;
        bt_scene s;
        uint32_t want = 0, known, ms;
        size_t piece = 1 << 20;
        int pause = 0, close_after = 0;
        switch (h.type) {
        case BT_MSG_HELLO: {
            if (fk->mode == FAKE_VERSION) {
                bt_enc_error(&out, h.rid, BT_HF_CLOSE, BT_E_BAD_VERSION,
                             "this server speaks protocol 2..2", NULL);
                out.data[4] = 2; /* as a later server would frame it */
                close_after = 1;
                break;
            }
            bt_hello_ok ok = {.version = 1, .min_version = 1, .max_width = 64, .max_height = 64,
                              .max_pixels = 4096, .max_request = BT_MAX_REQUEST};
            bt_enc_hello_ok(&out, h.rid, &ok, NULL);
            break;
        }
        case BT_MSG_PING:
            if (fk->mode == FAKE_BAD_RID) {
                bt_enc_empty(&out, BT_MSG_PONG, h.rid + 100, NULL);
            } else if (fk->mode == FAKE_GARBAGE) {
                bt_buf_append(&out, "HTTP/1.1 400 Bad Request\r\n\r\n", 28, NULL);
            } else {
                if (fk->mode == FAKE_UNKNOWN) {
                    bt_hdr u = {BT_PROTO_MAGIC, BT_PROTO_VERSION, 0xC0, 0, h.rid, 3};
                    uint8_t ub[BT_HDR_SIZE + 3] = {0};
                    bt_hdr_write(ub, &u);
                    bt_buf_append(&out, ub, sizeof ub, NULL);
                }
                bt_enc_empty(&out, BT_MSG_PONG, h.rid, NULL);
            }
            break;
        case BT_MSG_GET_SCENE:
            bt_scene_default(&s);
            bt_enc_scene_reply(&out, h.rid, fk->generation, &s, NULL);
            break;
        case BT_MSG_SET_SCENE:
            if (bt_dec_set_scene(payload, h.len, &s, NULL) < 0)
                goto done;
            bt_enc_scene_reply(&out, h.rid, ++fk->generation, &s, NULL);
            break;
        case BT_MSG_WAIT_SCENE:
            if (bt_dec_wait_scene(payload, h.len, &known, &ms, NULL) < 0)
                goto done;
            bt_scene_default(&s);
            if (known == fk->generation) {
                struct timespec ts = {0, (long)ms * 1000000L};
                nanosleep(&ts, NULL); /* nothing changes here: hold, then say so */
            }
            bt_enc_scene_reply(&out, h.rid, fk->generation, &s, NULL);
            break;
        case BT_MSG_STATS: {
            bt_stat_kv kv[2] = {{"connections", 1}, {"frames", 5}};
            bt_enc_stats_reply(&out, h.rid, kv, 2, NULL);
            break;
        }
        case BT_MSG_RENDER:
        case BT_MSG_RENDER_CURRENT:
            if (h.type == BT_MSG_RENDER) {
                if (bt_dec_render(payload, h.len, &want, &s, NULL) < 0)
                    goto done;
            } else {
                if (bt_dec_want(payload, h.len, &want, NULL) < 0)
                    goto done;
                bt_scene_default(&s);
                s.cam.width = 5;
                s.cam.height = 2;
            }
            switch (fk->mode) {
            case FAKE_ERROR:
                bt_enc_error(&out, h.rid, 0, BT_E_INVALID_SCENE, "cam.fov_deg must be in (0, 180)",
                             NULL);
                break;
            case FAKE_STALL:
                break;
            case FAKE_HUGE: {
                bt_hdr big = {BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_FRAME, 0, h.rid, 200u << 20};
                bt_buf_reserve(&out, BT_HDR_SIZE, NULL);
                bt_hdr_write(out.data, &big);
                out.len = BT_HDR_SIZE;
                break;
            }
            default:
                fake_frame(&out, h.rid, s.cam.width, s.cam.height, want, fk->generation);
                if (fk->mode == FAKE_CLOSE_MID) {
                    out.len /= 2;
                    close_after = 1;
                }
                piece = 1;
                if (fk->mode == FAKE_TRICKLE)
                    pause = 20;
                break;
            }
            break;
        default:
            bt_enc_error(&out, h.rid, 0, BT_E_UNKNOWN_TYPE, "not here", NULL);
        }
        send_pieces(fd, out.data, out.len, piece, pause);
        if (close_after)
            break;
    }
done:
    /* Wait for the client to hang up before closing, so a stalled reply
     * stays stalled (rather than turning into EOF). */
    if (fk->mode == FAKE_STALL || fk->mode == FAKE_HUGE || fk->mode == FAKE_TRICKLE) {
        uint8_t sink[256];
        while (read(fd, sink, sizeof sink) > 0)
            ;
    }
    close(fd);
    bt_buf_free(&out);
    return NULL;
}

static void fake_start(fake *fk, fake_mode mode)
{
    memset(fk, 0, sizeof *fk);
    fk->mode = mode;
    fk->generation = 5;
    fk->lfd = socket(AF_INET, SOCK_STREAM, 0);
    cr_assert(fk->lfd >= 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    cr_assert_eq(bind(fk->lfd, (struct sockaddr *)&a, sizeof a), 0, "bind: %s", strerror(errno));
    cr_assert_eq(listen(fk->lfd, 1), 0);
    socklen_t al = sizeof a;
    getsockname(fk->lfd, (struct sockaddr *)&a, &al);
    fk->port = ntohs(a.sin_port);
    cr_assert_eq(pthread_create(&fk->th, NULL, fake_main, fk), 0);
}

static void fake_stop(fake *fk)
{
    pthread_join(fk->th, NULL);
    close(fk->lfd);
}

static bt_conn *fake_connect(fake *fk, int timeout_ms, char *err)
{
    char hp[64];
    snprintf(hp, sizeof hp, "127.0.0.1:%d", fk->port);
    return bt_conn_open(hp, timeout_ms, err);
}

static bt_scene small_scene(void)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = 7;
    s.cam.height = 3;
    return s;
}

Test(net, all_calls_with_trickled_frames, .timeout = 20)
{
    fake fk;
    fake_start(&fk, FAKE_NORMAL);
    char err[BT_ERR_LEN] = "";
    bt_conn *c = fake_connect(&fk, 5000, err);
    cr_assert(c, "%s", err);
    cr_assert_eq(bt_conn_ping(c, err), 0, "%s", err);

    bt_scene s = small_scene();
    bt_frame f;
    bt_remote_stats rs;
    cr_assert_eq(bt_conn_render(c, &s, BT_WANT_DEPTH | BT_WANT_STATS, &f, &rs, err), 0, "%s", err);
    cr_assert_eq(f.width, 7);
    cr_assert_eq(f.height, 3);
    cr_assert_eq(f.rgb[3 * 4], 4);
    cr_assert_eq(f.rgb[3 * 4 + 2], 7);
    cr_assert(f.depth && f.depth[20] == 20.5f);
    cr_assert_eq(rs.covered, 21);
    cr_assert_eq(rs.workers, 2);
    cr_assert_eq(rs.generation, 5);
    cr_assert(rs.total_ms == 14.25);
    bt_frame_free(&f);

    cr_assert_eq(bt_conn_render_current(c, 0, &f, NULL, err), 0, "%s", err);
    cr_assert_eq(f.width, 5);
    cr_assert(f.depth == NULL);
    bt_frame_free(&f);

    uint32_t g = 0;
    bt_scene got;
    cr_assert_eq(bt_conn_get_scene(c, &got, &g, err), 0, "%s", err);
    cr_assert_eq(g, 5);
    cr_assert_eq(got.cam.width, 1280);
    cr_assert_eq(bt_conn_set_scene(c, &s, &g, err), 0, "%s", err);
    cr_assert_eq(g, 6);
    cr_assert_eq(bt_conn_wait_scene(c, 5, 1000, &g, err), 1, "%s", err);
    cr_assert_eq(g, 6);
    double t0 = bt_now_ms();
    cr_assert_eq(bt_conn_wait_scene(c, 6, 200, &g, err), 0, "%s", err);
    cr_assert_geq(bt_now_ms() - t0, 150);

    char text[256];
    cr_assert_eq(bt_conn_stats(c, text, sizeof text, err), 0, "%s", err);
    cr_assert_str_eq(text, "protocol_version 1\nconnections 1\nframes 5\n");
    bt_conn_close(c);
    fake_stop(&fk);
}

Test(net, server_error_keeps_connection, .timeout = 10)
{
    fake fk;
    fake_start(&fk, FAKE_ERROR);
    char err[BT_ERR_LEN] = "";
    bt_conn *c = fake_connect(&fk, 2000, err);
    cr_assert(c, "%s", err);
    bt_scene s = small_scene();
    bt_frame f;
    cr_assert_eq(bt_conn_render(c, &s, 0, &f, NULL, err), -1);
    cr_assert_str_eq(err, "server error 7 (INVALID_SCENE): cam.fov_deg must be in (0, 180)");
    cr_assert_eq(bt_conn_ping(c, err), 0, "after a recoverable ERROR: %s", err);
    bt_conn_close(c);
    fake_stop(&fk);
}

static void expect_fails_in_time(fake_mode mode, int timeout_ms, const char *needle)
{
    fake fk;
    fake_start(&fk, mode);
    char err[BT_ERR_LEN] = "";
    bt_conn *c = fake_connect(&fk, timeout_ms, err);
    cr_assert(c, "%s", err);
    bt_scene s = small_scene();
    s.cam.width = 64;
    s.cam.height = 64; /* 28 KiB of FRAME: trickled, far longer than the timeout */
    bt_frame f;
    double t0 = bt_now_ms();
    cr_assert_eq(bt_conn_render(c, &s, BT_WANT_DEPTH, &f, NULL, err), -1);
    double dt = bt_now_ms() - t0;
    cr_assert_lt(dt, timeout_ms + 500.0, "took %.0f ms", dt);
    cr_assert(strstr(err, needle), "error \"%s\" lacks \"%s\"", err, needle);
    /* The stream is out of step now: later calls refuse at once. */
    cr_assert_eq(bt_conn_ping(c, err), -1);
    bt_conn_close(c);
    fake_stop(&fk);
}

Test(net, close_mid_frame, .timeout = 10) { expect_fails_in_time(FAKE_CLOSE_MID, 3000, "closed"); }
Test(net, stalled_reply_times_out, .timeout = 10) { expect_fails_in_time(FAKE_STALL, 300, "timed out"); }
Test(net, trickle_cannot_outlast_timeout, .timeout = 10)
{
    expect_fails_in_time(FAKE_TRICKLE, 300, "timed out");
}
Test(net, huge_announced_frame_times_out, .timeout = 10)
{
    expect_fails_in_time(FAKE_HUGE, 300, "timed out");
}

Test(net, wrong_request_id, .timeout = 10)
{
    fake fk;
    fake_start(&fk, FAKE_BAD_RID);
    char err[BT_ERR_LEN] = "";
    bt_conn *c = fake_connect(&fk, 2000, err);
    cr_assert(c, "%s", err);
    cr_assert_eq(bt_conn_ping(c, err), -1);
    cr_assert(strstr(err, "request id"), "%s", err);
    bt_conn_close(c);
    fake_stop(&fk);
}

Test(net, garbage_reply, .timeout = 10)
{
    fake fk;
    fake_start(&fk, FAKE_GARBAGE);
    char err[BT_ERR_LEN] = "";
    bt_conn *c = fake_connect(&fk, 2000, err);
    cr_assert(c, "%s", err);
    cr_assert_eq(bt_conn_ping(c, err), -1);
    cr_assert(strstr(err, "magic"), "%s", err);
    bt_conn_close(c);
    fake_stop(&fk);
}

Test(net, unknown_reply_is_skipped, .timeout = 10)
{
    fake fk;
    fake_start(&fk, FAKE_UNKNOWN);
    char err[BT_ERR_LEN] = "";
    bt_conn *c = fake_connect(&fk, 2000, err);
    cr_assert(c, "%s", err);
    cr_assert_eq(bt_conn_ping(c, err), 0, "%s", err);
    bt_conn_close(c);
    fake_stop(&fk);
}

Test(net, newer_server_refuses_cleanly, .timeout = 10)
{
    fake fk;
    fake_start(&fk, FAKE_VERSION);
    char err[BT_ERR_LEN] = "";
    bt_conn *c = fake_connect(&fk, 2000, err);
    cr_assert_null(c);
    cr_assert_str_eq(err, "server error 2 (BAD_VERSION): this server speaks protocol 2..2");
    fake_stop(&fk);
}

Test(net, bad_addresses)
{
    const char *bad[] = {"", "host:0", "host:65536", "host:12x", "[::1", "[::1]x", ":80", "[]:80"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        char err[BT_ERR_LEN] = "";
        cr_expect_null(bt_conn_open(bad[i], 100, err), "\"%s\" accepted", bad[i]);
        cr_expect(err[0], "\"%s\": no message", bad[i]);
    }
}

Test(net, refused_connection, .timeout = 10)
{
    /* A port that was just free: nothing listens there. */
    fake fk;
    int s = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    bind(s, (struct sockaddr *)&a, sizeof a);
    socklen_t al = sizeof a;
    getsockname(s, (struct sockaddr *)&a, &al);
    fk.port = ntohs(a.sin_port);
    close(s);
    char err[BT_ERR_LEN] = "";
    cr_assert_null(fake_connect(&fk, 1000, err));
    cr_assert(strstr(err, "refused"), "%s", err);
}

Test(net, ipv6_bracket_form, .timeout = 10)
{
    int s = socket(AF_INET6, SOCK_STREAM, 0);
    struct sockaddr_in6 a = {.sin6_family = AF_INET6, .sin6_addr = IN6ADDR_LOOPBACK_INIT};
    if (s < 0 || bind(s, (struct sockaddr *)&a, sizeof a) < 0 || listen(s, 1) < 0) {
        if (s >= 0)
            close(s);
        cr_skip_test("no IPv6 loopback here");
    }
    socklen_t al = sizeof a;
    getsockname(s, (struct sockaddr *)&a, &al);
    char hp[64];
    snprintf(hp, sizeof hp, "[::1]:%d", ntohs(a.sin6_port));
    /* Nobody answers the HELLO: reaching "timed out" proves the connect
     * to the bracketed address worked. */
    char err[BT_ERR_LEN] = "";
    cr_assert_null(bt_conn_open(hp, 200, err));
    cr_assert(strstr(err, "timed out"), "%s", err);
    close(s);
}

/* ---- the object list (version 2) ------------------------------------- */

Test(objects, round_trip)
{
    bt_scene s = vec_objects(), back;
    size_t n = bt_scene_wire_size(&s);
    cr_assert_eq(n, BT_SCENE_WIRE_SIZE + BT_OBJS_FIXED_SIZE + BT_TORUS_WIRE_SIZE +
                        BT_SPHERE_WIRE_SIZE + BT_PLANE_WIRE_SIZE);
    uint8_t w[BT_SCENE_WIRE_MAX];
    bt_scene_put_all(w, &s);
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_scene_get_all(w, n, &back, err), 0, "%s", err);
    cr_expect_eq(memcmp(&s, &back, sizeof s), 0, "the scene reads back as it was");
    /* the largest scene fits the header caps */
    cr_expect_leq(4 + BT_SCENE_WIRE_MAX, BT_MAX_REQUEST);
    cr_expect_eq(bt_msg_max_payload(BT_MSG_SET_SCENE), BT_SCENE_WIRE_MAX);
    s.more_tori = BT_MAX_TORI - 1;
    s.nspheres = 0;
    s.nplanes = BT_MAX_PRIMS;
    cr_expect_eq(bt_scene_wire_size(&s), BT_SCENE_WIRE_MAX);
}

Test(objects, counts_checked_before_length)
{
    bt_scene s = vec_objects(), out;
    uint8_t w[BT_SCENE_WIRE_MAX];
    bt_scene_put_all(w, &s);
    size_t n = bt_scene_wire_size(&s);
    char err[BT_ERR_LEN];
    /* 17 tori, announced in a message far too short for them */
    w[BT_SCENE_WIRE_SIZE] = 16;
    cr_assert_eq(bt_scene_get_all(w, n, &out, err), -1);
    cr_expect_str_eq(err, "tori: a scene holds 1..16 tori, got 17");
    w[BT_SCENE_WIRE_SIZE] = 255;
    cr_assert_eq(bt_scene_get_all(w, n, &out, err), -1);
    cr_expect(strncmp(err, "tori:", 5) == 0, "%s", err);
    w[BT_SCENE_WIRE_SIZE] = 1;
    w[BT_SCENE_WIRE_SIZE + 1] = 9;
    w[BT_SCENE_WIRE_SIZE + 2] = 8;
    cr_assert_eq(bt_scene_get_all(w, n, &out, err), -1);
    cr_expect(strstr(err, "at most 16 spheres and planes"), "%s", err);
    /* valid counts, wrong length */
    w[BT_SCENE_WIRE_SIZE + 1] = 1;
    w[BT_SCENE_WIRE_SIZE + 2] = 1;
    cr_assert_eq(bt_scene_get_all(w, n, &out, err), 0, "%s", err);
    cr_assert_eq(bt_scene_get_all(w, n - 1, &out, err), -1);
    cr_expect(strstr(err, "is 344 bytes, got 343"), "%s", err);
    cr_assert_eq(bt_scene_get_all(w, BT_SCENE_WIRE_SIZE + 3, &out, err), -1);
    /* reserved bytes */
    w[BT_SCENE_WIRE_SIZE + 3] = 1;
    cr_assert_eq(bt_scene_get_all(w, n, &out, err), -1);
    w[BT_SCENE_WIRE_SIZE + 3] = 0;
    w[n - 1] = 1; /* the plane's reserved colour byte */
    cr_assert_eq(bt_scene_get_all(w, n, &out, err), -1);
    cr_expect(strstr(err, "plane[0]"), "%s", err);
}

Test(objects, encoders_refuse_bad_counts)
{
    bt_scene s = vec_objects();
    s.more_tori = BT_MAX_TORI;
    bt_buf b;
    bt_buf_init(&b, BT_HDR_SIZE + BT_MAX_REQUEST);
    char err[BT_ERR_LEN];
    cr_expect_eq(bt_enc_set_scene(&b, 1, &s, err), -1);
    cr_expect_eq(bt_enc_render(&b, 1, 0, &s, err), -1);
    cr_expect_eq(bt_enc_scene_reply(&b, 1, 1, &s, err), -1);
    cr_expect_eq(b.len, 0);
    bt_buf_free(&b);
}

/* A version 1 peer is refused, readably. */
Test(objects, version_1_is_refused)
{
    uint8_t b[BT_HDR_SIZE];
    bt_hdr h = {BT_PROTO_MAGIC, 1, BT_MSG_RENDER, 0, 1, 188};
    bt_hdr_write(b, &h);
    uint16_t code = 0;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_hdr_parse(b, sizeof b, BT_ROLE_SERVER, &h, &code, err), BT_PARSE_FATAL);
    cr_expect_eq(code, BT_E_BAD_VERSION);
    cr_expect(strstr(err, "protocol version 1 not supported"), "%s", err);
}

/* ---- run-coded RGB plane ------------------------------------------------ */

/* Images from all black to all colour, with black gaps of every length
 * (the encoder's gap rule), at sizes from 1 x 1 up: the runs decode back to
 * the same pixels, are smaller than raw or refused (0), and with a box they
 * read nothing outside it. */
Test(runs, round_trip_any_image)
{
    uint32_t seed = 12345;
    static const uint32_t sizes[][2] = {{1, 1}, {2, 1}, {1, 7}, {8, 2}, {17, 5}, {64, 64}, {301, 13}};
    static const int lit_pct[] = {0, 1, 10, 50, 90, 100};
    char err[BT_ERR_LEN];
    int coded = 0, refused = 0;
    for (size_t z = 0; z < sizeof sizes / sizeof sizes[0]; z++)
        for (size_t d = 0; d < sizeof lit_pct / sizeof lit_pct[0]; d++)
            for (int boxed = 0; boxed < 2; boxed++) {
                uint32_t w = sizes[z][0], h = sizes[z][1];
                size_t px = (size_t)w * h, raw = 3 * px;
                uint32_t box[4] = {w / 4, h / 4, w - w / 4, h - h / 4};
                uint8_t *rgb = calloc(raw, 1), *out = malloc(raw), *back = malloc(raw);
                for (uint32_t y = 0; y < h; y++)
                    for (uint32_t x = 0; x < w; x++) {
                        seed = seed * 1103515245u + 12345u;
                        int inside = x >= box[0] && x < box[2] && y >= box[1] && y < box[3];
                        if ((int)((seed >> 16) % 100) < lit_pct[d] && (!boxed || inside)) {
                            uint8_t *p = rgb + 3 * ((size_t)y * w + x);
                            p[0] = (uint8_t)(seed >> 8);
                            p[1] = (uint8_t)(seed >> 3);
                            p[2] = 1; /* never black */
                        }
                    }
                size_t n = bt_runs_encode(rgb, w, h, boxed ? box : NULL, out, raw);
                if (n == 0) {
                    refused++;
                } else {
                    coded++;
                    cr_assert_lt(n, raw);
                    memset(back, 0xaa, raw);
                    cr_assert_eq(bt_runs_decode(out, n, w, h, back, err), 0,
                                 "%ux%u %d%%: %s", w, h, lit_pct[d], err);
                    cr_assert_eq(memcmp(back, rgb, raw), 0, "%ux%u %d%% boxed %d differs", w, h,
                                 lit_pct[d], boxed);
                }
                free(rgb);
                free(out);
                free(back);
            }
    cr_expect_gt(coded, 30, "coded %d", coded);
    cr_expect_gt(refused, 5, "refused %d (dense colour must fall back to raw)", refused);
}

/* Frame after frame decoded over the last (bt_runs_decode_over), as a
 * client receiving a stream does: each must come out exactly as encoded,
 * whatever the last one lit, and lit must bound every non-black pixel.
 * Frames are a few coloured rectangles, some wrapping past a row's end
 * (runs that span rows), and some frames all black. */
Test(runs, decode_over_the_last_frame)
{
    static const uint32_t sizes[][2] = {{1, 1}, {9, 4}, {37, 23}, {64, 64}, {301, 13}};
    uint32_t seed = 777;
    char err[BT_ERR_LEN];
    int partial = 0;
    for (size_t z = 0; z < sizeof sizes / sizeof sizes[0]; z++) {
        uint32_t w = sizes[z][0], h = sizes[z][1];
        size_t raw = 3 * (size_t)w * h;
        uint8_t *rgb = malloc(raw), *out = malloc(raw + 64), *back = malloc(raw);
        memset(back, 0, raw);
        uint32_t lit[4] = {0, 0, w, h};
        for (int f = 0; f < 60; f++) {
            memset(rgb, 0, raw);
            seed = seed * 1103515245u + 12345u;
            int nrect = f % 7 == 3 ? 0 : 1 + (int)((seed >> 16) % 3);
            for (int k = 0; k < nrect; k++) {
                seed = seed * 1103515245u + 12345u;
                uint32_t x0 = (seed >> 8) % w, y0 = (seed >> 16) % h;
                seed = seed * 1103515245u + 12345u;
                uint32_t rw = 1 + (seed >> 8) % w, rh = 1 + (seed >> 16) % (h < 4 ? h : h / 2);
                for (uint32_t y = y0; y < y0 + rh && y < h; y++)
                    for (uint32_t x = x0; x < x0 + rw && x < w; x++) {
                        uint8_t *p = rgb + 3 * ((size_t)y * w + x);
                        p[0] = (uint8_t)(x + f);
                        p[1] = (uint8_t)y;
                        p[2] = 1;
                    }
            }
            size_t n = bt_runs_encode(rgb, w, h, NULL, out, raw + 64);
            if (n == 0) /* no smaller than raw: what a sender would send raw */
                continue;
            if (lit[2] - lit[0] < w || lit[3] - lit[1] < h)
                partial++;
            cr_assert_eq(bt_runs_decode_over(out, n, w, h, back, lit, err), 0, "%ux%u frame %d: %s",
                         w, h, f, err);
            cr_assert_eq(memcmp(back, rgb, raw), 0, "%ux%u frame %d differs", w, h, f);
            for (uint32_t y = 0; y < h; y++)
                for (uint32_t x = 0; x < w; x++) {
                    const uint8_t *p = rgb + 3 * ((size_t)y * w + x);
                    if ((p[0] | p[1] | p[2]) && !(x >= lit[0] && x < lit[2] && y >= lit[1] &&
                                                  y < lit[3]))
                        cr_assert_fail("%ux%u frame %d: pixel %u,%u lit outside %u,%u-%u,%u", w,
                                       h, f, x, y, lit[0], lit[1], lit[2], lit[3]);
                }
        }
        /* runs that fail leave the whole frame unknown */
        uint8_t bad[8] = {0, 0, 0, 1, 0, 0, 0, 0};
        lit[0] = lit[1] = lit[2] = lit[3] = 0;
        cr_expect_eq(bt_runs_decode_over(bad, sizeof bad, w, h, back, lit, err), w * h == 1 ? 0 : -1);
        if (w * h > 1)
            cr_expect(lit[0] == 0 && lit[1] == 0 && lit[2] == w && lit[3] == h,
                      "after a failure lit is %u,%u-%u,%u", lit[0], lit[1], lit[2], lit[3]);
        free(rgb);
        free(out);
        free(back);
    }
    cr_expect_gt(partial, 100, "decodes over a partly lit plane: %d", partial);
}

/* bt_enc_frame sends raw what runs would not make smaller, and says so. */
Test(runs, frame_falls_back_to_raw)
{
    uint8_t rgb[12] = {1, 2, 3, 0, 0, 0, 4, 5, 6, 7, 8, 9};
    bt_frame f = {.width = 4, .height = 1, .rgb = rgb};
    bt_buf b;
    bt_buf_init(&b, 4096);
    cr_assert_eq(bt_enc_frame(&b, 1, &f, BT_PLANE_RUNS, 0, NULL, NULL), 0);
    bt_wire_frame wf;
    cr_assert_eq(bt_dec_frame(b.data + BT_HDR_SIZE, b.len - BT_HDR_SIZE, &wf, NULL), 0);
    cr_expect_eq(wf.planes, 0u);
    cr_expect_eq(b.len, BT_HDR_SIZE + BT_FRAME_FIXED_SIZE + 12);
    cr_expect_eq(memcmp(wf.rgb, rgb, 12), 0);
    bt_wire_frame_free(&wf);
    bt_buf_free(&b);
}

static size_t put_run(uint8_t *p, uint32_t skip, uint32_t count)
{
    uint32_t s = htonl(skip), c = htonl(count);
    memcpy(p, &s, 4);
    memcpy(p + 4, &c, 4);
    memset(p + 8, 0x11, 3 * (size_t)count);
    return 8 + 3 * (size_t)count;
}

/* Runs that do not describe the frame exactly are MALFORMED, and a FRAME
 * whose run count is out of range is refused before anything is allocated. */
Test(hostile, runs_that_do_not_fit)
{
    char err[BT_ERR_LEN];
    uint8_t in[256], rgb[3 * 16];
    size_t n;
    /* 16 pixels (8 x 2) */
    n = put_run(in, 10, 2);
    cr_expect_eq(bt_runs_decode(in, n, 8, 2, rgb, err), -1, "short by 4");
    cr_expect(strstr(err, "cover 12"), "%s", err);
    n = put_run(in, 15, 2);
    cr_expect_eq(bt_runs_decode(in, n, 8, 2, rgb, err), -1, "one pixel over");
    n = put_run(in, 17, 0);
    cr_expect_eq(bt_runs_decode(in, n, 8, 2, rgb, err), -1, "skip over");
    memset(in, 0xff, 8); /* skip and count 2^32 - 1 */
    cr_expect_eq(bt_runs_decode(in, 8, 8, 2, rgb, err), -1, "huge counts");
    n = put_run(in, 16, 0);
    in[4] = 0xff; /* count 2^32 - 1 after a full skip */
    cr_expect_eq(bt_runs_decode(in, n, 8, 2, rgb, err), -1, "huge count");
    n = put_run(in, 12, 4);
    cr_expect_eq(bt_runs_decode(in, n - 1, 8, 2, rgb, err), -1, "literal cut short");
    cr_expect_eq(bt_runs_decode(in, n, 8, 2, rgb, err), 0, "%s", err);
    n += put_run(in + n, 0, 0);
    cr_expect_eq(bt_runs_decode(in, n, 8, 2, rgb, err), 0, "empty runs are allowed: %s", err);
    cr_expect_eq(bt_runs_decode(in, n - 3, 8, 2, rgb, err), -1, "a pair cut short");
    cr_expect(strstr(err, "inside a pair"), "%s", err);
    cr_expect_eq(bt_runs_decode(in, 0, 8, 2, rgb, err), -1, "nothing");

    /* whole payloads: 8 x 2, RUNS, n bytes of runs */
    static const struct { uint32_t n; size_t extra; int ok; } cases[] = {
        {19, 0, 1},  /* the vector's shape */
        {7, 0, 0},   /* under one pair */
        {48, 0, 0},  /* as big as raw */
        {0xfffffff0u, 0, 0},
        {19, 1, 0},  /* a byte more than it says */
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        uint8_t p[128] = {0};
        uint32_t v[5] = {htonl(8), htonl(2), htonl(BT_PLANE_RUNS), htonl(1), htonl(cases[i].n)};
        memcpy(p, v, sizeof v);
        size_t len = 20;
        if (cases[i].n == 19) {
            len += put_run(p + 20, 11, 1);
            len += put_run(p + len, 4, 0);
        } else if (cases[i].n < 100) {
            len += cases[i].n;
        }
        len += cases[i].extra;
        bt_wire_frame f;
        int r = bt_dec_frame(p, len, &f, err);
        cr_expect_eq(r, cases[i].ok ? 0 : -1, "case %zu: %s", i, r ? err : "decoded");
        if (r == 0)
            bt_wire_frame_free(&f);
        else
            cr_expect(f.rgb == NULL && f.depth == NULL && f.lin == NULL && f.alpha == NULL,
                      "case %zu left memory", i);
    }
}
