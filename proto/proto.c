/* proto.c - the codec: byte order, framing, and every message's layout.
 *
 * Wire order is big-endian.  The put_* / get_* helpers below are the only
 * code that knows it; everything above them works in host values.
 */
#include "proto.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- byte order, at the door ------------------------------------------ */

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v >> 8);
    p[1] = (uint8_t)v;
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)(v >> 16);
    p[2] = (uint8_t)(v >> 8);
    p[3] = (uint8_t)v;
}

static void put_u64(uint8_t *p, uint64_t v)
{
    put_u32(p, (uint32_t)(v >> 32));
    put_u32(p + 4, (uint32_t)v);
}

/* Floats travel as their IEEE-754 bit patterns; memcpy is the portable way
 * to reinterpret them (NaN payloads included, nothing is normalised). */
static void put_f64(uint8_t *p, double d)
{
    uint64_t v;
    memcpy(&v, &d, sizeof v);
    put_u64(p, v);
}

static void put_f32(uint8_t *p, float f)
{
    uint32_t v;
    memcpy(&v, &f, sizeof v);
    put_u32(p, v);
}

static uint16_t get_u16(const uint8_t *p) { return (uint16_t)((p[0] << 8) | p[1]); }

static uint32_t get_u32(const uint8_t *p)
{
    return ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | p[3];
}

static uint64_t get_u64(const uint8_t *p) { return ((uint64_t)get_u32(p) << 32) | get_u32(p + 4); }

static double get_f64(const uint8_t *p)
{
    uint64_t v = get_u64(p);
    double d;
    memcpy(&d, &v, sizeof d);
    return d;
}

static float get_f32(const uint8_t *p)
{
    uint32_t v = get_u32(p);
    float f;
    memcpy(&f, &v, sizeof f);
    return f;
}

static void put_vec(uint8_t *p, bt_vec3 v)
{
    put_f64(p, v.x);
    put_f64(p + 8, v.y);
    put_f64(p + 16, v.z);
}

static bt_vec3 get_vec(const uint8_t *p) { return v3(get_f64(p), get_f64(p + 8), get_f64(p + 16)); }

/* ---- names and caps --------------------------------------------------- */

const char *bt_msg_name(uint8_t type)
{
    switch (type) {
    case BT_MSG_HELLO: return "HELLO";
    case BT_MSG_PING: return "PING";
    case BT_MSG_RENDER: return "RENDER";
    case BT_MSG_RENDER_CURRENT: return "RENDER_CURRENT";
    case BT_MSG_GET_SCENE: return "GET_SCENE";
    case BT_MSG_SET_SCENE: return "SET_SCENE";
    case BT_MSG_WAIT_SCENE: return "WAIT_SCENE";
    case BT_MSG_GET_LAST_FRAME: return "GET_LAST_FRAME";
    case BT_MSG_STATS: return "STATS";
    case BT_MSG_HELLO_OK: return "HELLO_OK";
    case BT_MSG_PONG: return "PONG";
    case BT_MSG_FRAME: return "FRAME";
    case BT_MSG_SCENE: return "SCENE";
    case BT_MSG_STATS_REPLY: return "STATS_REPLY";
    case BT_MSG_ERROR: return "ERROR";
    default: return "UNKNOWN";
    }
}

int bt_msg_known(uint8_t type) { return strcmp(bt_msg_name(type), "UNKNOWN") != 0; }

const char *bt_err_name(uint16_t code)
{
    static const char *const names[BT_E_COUNT] = {
        [BT_E_BAD_MAGIC] = "BAD_MAGIC",         [BT_E_BAD_VERSION] = "BAD_VERSION",
        [BT_E_TOO_BIG] = "TOO_BIG",             [BT_E_UNKNOWN_TYPE] = "UNKNOWN_TYPE",
        [BT_E_BAD_FLAGS] = "BAD_FLAGS",         [BT_E_MALFORMED] = "MALFORMED",
        [BT_E_INVALID_SCENE] = "INVALID_SCENE", [BT_E_AUTH_REQUIRED] = "AUTH_REQUIRED",
        [BT_E_AUTH_FAILED] = "AUTH_FAILED",     [BT_E_BUSY] = "BUSY",
        [BT_E_NO_FRAME] = "NO_FRAME",           [BT_E_INTERNAL] = "INTERNAL",
        [BT_E_SHUTDOWN] = "SHUTDOWN",           [BT_E_TIMEOUT] = "TIMEOUT",
        [BT_E_CANNOT_RENDER] = "CANNOT_RENDER",
    };
    if (code < BT_E_COUNT && names[code])
        return names[code];
    return "UNKNOWN";
}

int bt_err_fatal(uint16_t code)
{
    return code == BT_E_BAD_MAGIC || code == BT_E_BAD_VERSION || code == BT_E_TOO_BIG ||
           code == BT_E_AUTH_FAILED || code == BT_E_BUSY || code == BT_E_SHUTDOWN;
}

#define STATS_REPLY_MAX (4u + BT_MAX_STATS * (1u + BT_MAX_STAT_NAME + 8u))

uint32_t bt_msg_max_payload(uint8_t type)
{
    switch (type) {
    case BT_MSG_HELLO: return BT_HELLO_FIXED_SIZE + BT_MAX_TOKEN;
    case BT_MSG_PING: return 0;
    case BT_MSG_RENDER: return 4 + BT_SCENE_WIRE_MAX;
    case BT_MSG_RENDER_CURRENT: return 4;
    case BT_MSG_GET_SCENE: return 0;
    case BT_MSG_SET_SCENE: return BT_SCENE_WIRE_MAX;
    case BT_MSG_WAIT_SCENE: return 8;
    case BT_MSG_GET_LAST_FRAME: return 4;
    case BT_MSG_STATS: return 0;
    case BT_MSG_HELLO_OK: return BT_HELLO_OK_SIZE;
    case BT_MSG_PONG: return 0;
    case BT_MSG_FRAME: return BT_MAX_PAYLOAD;
    case BT_MSG_SCENE: return 4 + BT_SCENE_WIRE_MAX;
    case BT_MSG_STATS_REPLY: return STATS_REPLY_MAX;
    case BT_MSG_ERROR: return BT_ERROR_FIXED_SIZE + BT_MAX_ERROR_MSG;
    default: return BT_MAX_REQUEST;
    }
}

/* ---- bt_buf ----------------------------------------------------------- */

void bt_buf_init(bt_buf *b, size_t max)
{
    b->data = NULL;
    b->len = b->cap = 0;
    b->max = max;
    b->version = 0;
}

void bt_buf_free(bt_buf *b)
{
    free(b->data);
    b->data = NULL;
    b->len = b->cap = 0;
}

void bt_buf_consume(bt_buf *b, size_t n)
{
    if (n >= b->len) {
        b->len = 0;
        return;
    }
    memmove(b->data, b->data + n, b->len - n);
    b->len -= n;
}

int bt_buf_reserve(bt_buf *b, size_t n, char err[BT_ERR_LEN])
{
    if (n > b->max || b->len > b->max - n)
        return bt_fail(err, "message of %zu bytes would pass the %zu-byte buffer cap", b->len + n,
                    b->max);
    if (b->len + n <= b->cap)
        return 0;
    size_t want = b->cap ? b->cap : 256;
    while (want < b->len + n)
        want = want > b->max / 2 ? b->max : want * 2;
    uint8_t *p = realloc(b->data, want);
    if (!p)
        return bt_fail(err, "realloc %zu bytes: %s", want, strerror(errno));
    b->data = p;
    b->cap = want;
    return 0;
}

int bt_buf_append(bt_buf *b, const void *p, size_t n, char err[BT_ERR_LEN])
{
    if (bt_buf_reserve(b, n, err) < 0)
        return -1;
    if (n)
        memcpy(b->data + b->len, p, n);
    b->len += n;
    return 0;
}

/* ---- header ----------------------------------------------------------- */

void bt_hdr_write(uint8_t out[BT_HDR_SIZE], const bt_hdr *h)
{
    put_u32(out, h->magic);
    out[4] = h->version;
    out[5] = h->type;
    put_u16(out + 6, h->flags);
    put_u32(out + 8, h->rid);
    put_u32(out + 12, h->len);
}

/* A side knows the messages that flow towards it: requests for a server,
 * replies for a client. */
static int known_for(uint8_t type, bt_role role)
{
    if (!bt_msg_known(type))
        return 0;
    int reply = (type & BT_MSG_REPLY_BIT) != 0;
    return role == BT_ROLE_CLIENT ? reply : !reply;
}

bt_parse bt_hdr_parse(const uint8_t *buf, size_t len, bt_role role, bt_hdr *h, uint16_t *code,
                      char err[BT_ERR_LEN])
{
    uint16_t dummy;
    if (!code)
        code = &dummy;
    if (len < BT_HDR_SIZE)
        return BT_PARSE_NEED_MORE;
    h->magic = get_u32(buf);
    h->version = buf[4];
    h->type = buf[5];
    h->flags = get_u16(buf + 6);
    h->rid = get_u32(buf + 8);
    h->len = get_u32(buf + 12);

    /* Fatal first: after these the stream cannot be trusted to find the
     * next header. */
    if (h->magic != BT_PROTO_MAGIC) {
        *code = BT_E_BAD_MAGIC;
        bt_fail(err, "bad magic 0x%08x (want 0x%08x)", h->magic, BT_PROTO_MAGIC);
        return BT_PARSE_FATAL;
    }
    if (h->version < BT_PROTO_MIN_VERSION || h->version > BT_PROTO_VERSION) {
        *code = BT_E_BAD_VERSION;
        bt_fail(err, "protocol version %u not supported (this side speaks %u..%u)", h->version,
             BT_PROTO_MIN_VERSION, BT_PROTO_VERSION);
        return BT_PARSE_FATAL;
    }
    int known = known_for(h->type, role);
    uint32_t cap = known ? bt_msg_max_payload(h->type) : BT_MAX_REQUEST;
    if (h->len > cap && h->len > BT_MAX_REQUEST) {
        *code = BT_E_TOO_BIG;
        bt_fail(err, "%s payload of %u bytes is over the cap of %u", bt_msg_name(h->type), h->len,
             cap > BT_MAX_REQUEST ? cap : BT_MAX_REQUEST);
        return BT_PARSE_FATAL;
    }
    /* From here the frame is delimited and at most BT_MAX_REQUEST long (or
     * a legal size for its type), so the receiver can skip it and go on. */
    if (!known) {
        *code = BT_E_UNKNOWN_TYPE;
        bt_fail(err, "message type 0x%02x (%s) is not a %s", h->type, bt_msg_name(h->type),
             role == BT_ROLE_SERVER ? "request" : "reply");
        return BT_PARSE_SKIP;
    }
    if (h->flags & ~BT_HF_KNOWN) {
        *code = BT_E_BAD_FLAGS;
        bt_fail(err, "undefined header flags 0x%04x", h->flags & ~BT_HF_KNOWN);
        return BT_PARSE_SKIP;
    }
    if (h->len > cap) {
        *code = BT_E_MALFORMED;
        bt_fail(err, "%s payload of %u bytes is over its size of %u", bt_msg_name(h->type), h->len,
             cap);
        return BT_PARSE_SKIP;
    }
    return BT_PARSE_OK;
}

/* Reserves header + payload at once so a failed encode leaves b as it
 * was; returns where the payload goes. */
static uint8_t *begin(bt_buf *b, uint8_t type, uint16_t flags, uint32_t rid, size_t plen,
                      char *err)
{
    if (plen > bt_msg_max_payload(type)) {
        bt_fail(err, "%s payload of %zu bytes is over its cap", bt_msg_name(type), plen);
        return NULL;
    }
    if (bt_buf_reserve(b, BT_HDR_SIZE + plen, err) < 0)
        return NULL;
    bt_hdr h = {BT_PROTO_MAGIC, b->version ? b->version : BT_PROTO_VERSION, type, flags, rid,
                (uint32_t)plen};
    uint8_t *p = b->data + b->len;
    bt_hdr_write(p, &h);
    b->len += BT_HDR_SIZE + plen;
    return p + BT_HDR_SIZE;
}

/* ---- scene ------------------------------------------------------------ */

/* Layout in PROTOCOL.md, "Scene".  float64 throughout so a scene sent from
 * flags renders bit-identically to the in-process path. */
void bt_scene_put(uint8_t out[BT_SCENE_WIRE_SIZE], const bt_scene *s)
{
    put_vec(out + 0, s->cam.eye);
    put_vec(out + 24, s->cam.target);
    put_vec(out + 48, s->cam.up);
    put_f64(out + 72, s->cam.fov_deg);
    put_u32(out + 80, s->cam.width);
    put_u32(out + 84, s->cam.height);
    put_vec(out + 88, s->torus.center);
    put_vec(out + 112, s->torus.axis);
    put_f64(out + 136, s->torus.R);
    put_f64(out + 144, s->torus.r);
    put_vec(out + 152, s->light);
    out[176] = s->torus.color[0];
    out[177] = s->torus.color[1];
    out[178] = s->torus.color[2];
    out[179] = (uint8_t)s->method;
    out[180] = (uint8_t)s->policy;
    out[181] = (uint8_t)(s->aa <= BT_MAX_AA ? s->aa : 0); /* validated scenes: 0..8 */
    out[182] = out[183] = 0;
}

int bt_scene_get(const uint8_t in[BT_SCENE_WIRE_SIZE], bt_scene *s, char err[BT_ERR_LEN])
{
    if (in[179] >= BT_METHOD_COUNT)
        return bt_fail(err, "scene method %u out of range 0..%d", in[179], BT_METHOD_COUNT - 1);
    if (in[180] >= BT_POLICY_COUNT)
        return bt_fail(err, "scene policy %u out of range 0..%d", in[180], BT_POLICY_COUNT - 1);
    if (in[181] > BT_MAX_AA)
        return bt_fail(err, "scene aa %u out of range 0..%u", in[181], BT_MAX_AA);
    if (in[182] || in[183])
        return bt_fail(err, "scene reserved bytes 182..183 are not zero");
    memset(s, 0, sizeof *s);
    s->aa = in[181]; /* 0 counts as 1 (scene.h); kept as sent, so it re-encodes the same */
    s->cam.eye = get_vec(in + 0);
    s->cam.target = get_vec(in + 24);
    s->cam.up = get_vec(in + 48);
    s->cam.fov_deg = get_f64(in + 72);
    s->cam.width = get_u32(in + 80);
    s->cam.height = get_u32(in + 84);
    s->torus.center = get_vec(in + 88);
    s->torus.axis = get_vec(in + 112);
    s->torus.R = get_f64(in + 136);
    s->torus.r = get_f64(in + 144);
    s->light = get_vec(in + 152);
    s->torus.color[0] = in[176];
    s->torus.color[1] = in[177];
    s->torus.color[2] = in[178];
    s->method = (bt_method)in[179];
    s->policy = (bt_policy)in[180];
    return 0;
}

static void put_rgb(uint8_t *p, const uint8_t c[3])
{
    p[0] = c[0];
    p[1] = c[1];
    p[2] = c[2];
    p[3] = 0; /* reserved */
}

static int get_rgb(const uint8_t *p, uint8_t c[3], const char *what, uint32_t k, char *err)
{
    if (p[3])
        return bt_fail(err, "scene %s[%u] reserved byte is not zero", what, k);
    memcpy(c, p, 3);
    return 0;
}

size_t bt_scene_wire_size(const bt_scene *s)
{
    return BT_SCENE_WIRE_SIZE + BT_OBJS_FIXED_SIZE + s->more_tori * BT_TORUS_WIRE_SIZE +
           s->nspheres * BT_SPHERE_WIRE_SIZE + s->nplanes * BT_PLANE_WIRE_SIZE;
}

void bt_scene_put_all(uint8_t *out, const bt_scene *s)
{
    bt_scene_put(out, s);
    uint8_t *p = out + BT_SCENE_WIRE_SIZE;
    p[0] = (uint8_t)s->more_tori;
    p[1] = (uint8_t)s->nspheres;
    p[2] = (uint8_t)s->nplanes;
    p[3] = 0;
    p += BT_OBJS_FIXED_SIZE;
    for (uint32_t k = 1; k <= s->more_tori; k++, p += BT_TORUS_WIRE_SIZE) {
        const bt_torus *t = &s->tori[k];
        put_vec(p, t->center);
        put_vec(p + 24, t->axis);
        put_f64(p + 48, t->R);
        put_f64(p + 56, t->r);
        put_rgb(p + 64, t->color);
    }
    for (uint32_t k = 0; k < s->nspheres; k++, p += BT_SPHERE_WIRE_SIZE) {
        put_vec(p, s->spheres[k].center);
        put_f64(p + 24, s->spheres[k].radius);
        put_rgb(p + 32, s->spheres[k].color);
    }
    for (uint32_t k = 0; k < s->nplanes; k++, p += BT_PLANE_WIRE_SIZE) {
        put_vec(p, s->planes[k].point);
        put_vec(p + 24, s->planes[k].normal);
        put_rgb(p + 48, s->planes[k].color);
    }
}

int bt_scene_get_all(const uint8_t *in, size_t len, bt_scene *s, char err[BT_ERR_LEN])
{
    if (len < BT_SCENE_WIRE_SIZE + BT_OBJS_FIXED_SIZE)
        return bt_fail(err, "scene is %zu bytes, at least %u needed", len,
                    BT_SCENE_WIRE_SIZE + BT_OBJS_FIXED_SIZE);
    const uint8_t *p = in + BT_SCENE_WIRE_SIZE;
    /* the counts first: nothing is read or sized from them until they pass */
    if (bt_scene_check_counts(1u + p[0], p[1], p[2], err) != 0)
        return -1;
    if (p[3])
        return bt_fail(err, "scene object list reserved byte is not zero");
    if (bt_scene_get(in, s, err) != 0)
        return -1;
    s->more_tori = p[0];
    s->nspheres = p[1];
    s->nplanes = p[2];
    size_t want = bt_scene_wire_size(s);
    if (len != want)
        return bt_fail(err, "scene with %u tori, %u spheres and %u planes is %zu bytes, got %zu",
                    bt_scene_ntori(s), s->nspheres, s->nplanes, want, len);
    p += BT_OBJS_FIXED_SIZE;
    for (uint32_t k = 1; k <= s->more_tori; k++, p += BT_TORUS_WIRE_SIZE) {
        bt_torus *t = &s->tori[k];
        t->center = get_vec(p);
        t->axis = get_vec(p + 24);
        t->R = get_f64(p + 48);
        t->r = get_f64(p + 56);
        if (get_rgb(p + 64, t->color, "torus", k, err) != 0)
            return -1;
    }
    for (uint32_t k = 0; k < s->nspheres; k++, p += BT_SPHERE_WIRE_SIZE) {
        s->spheres[k].center = get_vec(p);
        s->spheres[k].radius = get_f64(p + 24);
        if (get_rgb(p + 32, s->spheres[k].color, "sphere", k, err) != 0)
            return -1;
    }
    for (uint32_t k = 0; k < s->nplanes; k++, p += BT_PLANE_WIRE_SIZE) {
        s->planes[k].point = get_vec(p);
        s->planes[k].normal = get_vec(p + 24);
        if (get_rgb(p + 48, s->planes[k].color, "plane", k, err) != 0)
            return -1;
    }
    return 0;
}

/* An encoder writes only counts a decoder accepts. */
static int scene_counts(const bt_scene *s, char *err)
{
    return bt_scene_check_counts(1 + (uint64_t)s->more_tori, s->nspheres, s->nplanes, err);
}

static int want_size(const char *what, size_t len, size_t want, char *err)
{
    if (len != want)
        return bt_fail(err, "%s payload is %zu bytes, must be %zu", what, len, want);
    return 0;
}

/* ---- small messages --------------------------------------------------- */

int bt_enc_empty(bt_buf *b, uint8_t type, uint32_t rid, char err[BT_ERR_LEN])
{
    return begin(b, type, 0, rid, 0, err) ? 0 : -1;
}

int bt_dec_empty(const uint8_t *p, size_t len, char err[BT_ERR_LEN])
{
    (void)p;
    return want_size("empty", len, 0, err);
}

int bt_enc_hello(bt_buf *b, uint32_t rid, const bt_hello *m, char err[BT_ERR_LEN])
{
    if (m->token_len > BT_MAX_TOKEN)
        return bt_fail(err, "token of %u bytes is over the cap of %u", m->token_len, BT_MAX_TOKEN);
    uint8_t *p = begin(b, BT_MSG_HELLO, 0, rid, BT_HELLO_FIXED_SIZE + m->token_len, err);
    if (!p)
        return -1;
    put_u16(p, m->version);
    put_u16(p + 2, m->token_len);
    if (m->token_len)
        memcpy(p + 4, m->token, m->token_len);
    return 0;
}

int bt_dec_hello(const uint8_t *p, size_t len, bt_hello *m, char err[BT_ERR_LEN])
{
    if (len < BT_HELLO_FIXED_SIZE)
        return bt_fail(err, "HELLO payload is %zu bytes, under its fixed %u", len,
                    BT_HELLO_FIXED_SIZE);
    memset(m, 0, sizeof *m);
    m->version = get_u16(p);
    m->token_len = get_u16(p + 2);
    if (m->token_len > BT_MAX_TOKEN)
        return bt_fail(err, "HELLO token of %u bytes is over the cap of %u", m->token_len,
                    BT_MAX_TOKEN);
    if (want_size("HELLO", len, BT_HELLO_FIXED_SIZE + (size_t)m->token_len, err) < 0)
        return -1;
    memcpy(m->token, p + 4, m->token_len);
    return 0;
}

int bt_enc_hello_ok(bt_buf *b, uint32_t rid, const bt_hello_ok *m, char err[BT_ERR_LEN])
{
    uint8_t *p = begin(b, BT_MSG_HELLO_OK, 0, rid, BT_HELLO_OK_SIZE, err);
    if (!p)
        return -1;
    put_u16(p, m->version);
    put_u16(p + 2, m->min_version);
    put_u32(p + 4, m->flags);
    put_u32(p + 8, m->max_width);
    put_u32(p + 12, m->max_height);
    put_u64(p + 16, m->max_pixels);
    put_u32(p + 24, m->max_request);
    return 0;
}

int bt_dec_hello_ok(const uint8_t *p, size_t len, bt_hello_ok *m, char err[BT_ERR_LEN])
{
    if (want_size("HELLO_OK", len, BT_HELLO_OK_SIZE, err) < 0)
        return -1;
    m->version = get_u16(p);
    m->min_version = get_u16(p + 2);
    m->flags = get_u32(p + 4);
    m->max_width = get_u32(p + 8);
    m->max_height = get_u32(p + 12);
    m->max_pixels = get_u64(p + 16);
    m->max_request = get_u32(p + 24);
    if (m->flags & ~BT_SRV_KNOWN)
        return bt_fail(err, "HELLO_OK has undefined server flags 0x%x", m->flags & ~BT_SRV_KNOWN);
    if (m->min_version > m->version)
        return bt_fail(err, "HELLO_OK min_version %u is above version %u", m->min_version,
                    m->version);
    return 0;
}

static int check_want(uint32_t want, char *err)
{
    if (want & ~BT_OUT_KNOWN)
        return bt_fail(err, "undefined output bits 0x%x", want & ~BT_OUT_KNOWN);
    return 0;
}

int bt_enc_render(bt_buf *b, uint32_t rid, uint32_t want, const bt_scene *s, char err[BT_ERR_LEN])
{
    if (check_want(want, err) < 0)
        return -1;
    if (scene_counts(s, err) < 0)
        return -1;
    uint8_t *p = begin(b, BT_MSG_RENDER, 0, rid, 4 + bt_scene_wire_size(s), err);
    if (!p)
        return -1;
    put_u32(p, want);
    bt_scene_put_all(p + 4, s);
    return 0;
}

int bt_dec_render(const uint8_t *p, size_t len, uint32_t *want, bt_scene *s, char err[BT_ERR_LEN])
{
    if (len < 4)
        return bt_fail(err, "RENDER payload is %zu bytes, too short for the want word", len);
    *want = get_u32(p);
    if (check_want(*want, err) < 0)
        return -1;
    return bt_scene_get_all(p + 4, len - 4, s, err);
}

int bt_enc_want(bt_buf *b, uint8_t type, uint32_t rid, uint32_t want, char err[BT_ERR_LEN])
{
    if (type != BT_MSG_RENDER_CURRENT && type != BT_MSG_GET_LAST_FRAME)
        return bt_fail(err, "%s does not carry a want word", bt_msg_name(type));
    if (check_want(want, err) < 0)
        return -1;
    uint8_t *p = begin(b, type, 0, rid, 4, err);
    if (!p)
        return -1;
    put_u32(p, want);
    return 0;
}

int bt_dec_want(const uint8_t *p, size_t len, uint32_t *want, char err[BT_ERR_LEN])
{
    if (want_size("want", len, 4, err) < 0)
        return -1;
    *want = get_u32(p);
    return check_want(*want, err);
}

int bt_enc_set_scene(bt_buf *b, uint32_t rid, const bt_scene *s, char err[BT_ERR_LEN])
{
    if (scene_counts(s, err) < 0)
        return -1;
    uint8_t *p = begin(b, BT_MSG_SET_SCENE, 0, rid, bt_scene_wire_size(s), err);
    if (!p)
        return -1;
    bt_scene_put_all(p, s);
    return 0;
}

int bt_dec_set_scene(const uint8_t *p, size_t len, bt_scene *s, char err[BT_ERR_LEN])
{
    return bt_scene_get_all(p, len, s, err);
}

int bt_enc_wait_scene(bt_buf *b, uint32_t rid, uint32_t known, uint32_t timeout_ms,
                      char err[BT_ERR_LEN])
{
    if (timeout_ms > BT_MAX_WAIT_MS)
        return bt_fail(err, "wait of %u ms is over the cap of %u", timeout_ms, BT_MAX_WAIT_MS);
    uint8_t *p = begin(b, BT_MSG_WAIT_SCENE, 0, rid, 8, err);
    if (!p)
        return -1;
    put_u32(p, known);
    put_u32(p + 4, timeout_ms);
    return 0;
}

int bt_dec_wait_scene(const uint8_t *p, size_t len, uint32_t *known, uint32_t *timeout_ms,
                      char err[BT_ERR_LEN])
{
    if (want_size("WAIT_SCENE", len, 8, err) < 0)
        return -1;
    *known = get_u32(p);
    *timeout_ms = get_u32(p + 4);
    if (*timeout_ms > BT_MAX_WAIT_MS)
        return bt_fail(err, "WAIT_SCENE timeout %u ms is over the cap of %u", *timeout_ms,
                    BT_MAX_WAIT_MS);
    return 0;
}

int bt_enc_scene_reply(bt_buf *b, uint32_t rid, uint32_t generation, const bt_scene *s,
                       char err[BT_ERR_LEN])
{
    if (scene_counts(s, err) < 0)
        return -1;
    uint8_t *p = begin(b, BT_MSG_SCENE, 0, rid, 4 + bt_scene_wire_size(s), err);
    if (!p)
        return -1;
    put_u32(p, generation);
    bt_scene_put_all(p + 4, s);
    return 0;
}

int bt_dec_scene_reply(const uint8_t *p, size_t len, uint32_t *generation, bt_scene *s,
                       char err[BT_ERR_LEN])
{
    if (len < 4)
        return bt_fail(err, "SCENE payload is %zu bytes, too short for the generation", len);
    *generation = get_u32(p);
    return bt_scene_get_all(p + 4, len - 4, s, err);
}

/* ---- FRAME ------------------------------------------------------------ */

/* The payload size a frame of this shape must have, or 0 if the shape is
 * impossible.  runs_len counts only with BT_PLANE_RUNS.  Both sides go
 * through here, so they agree by construction. */
static size_t frame_size(uint32_t w, uint32_t h, uint32_t planes, size_t runs_len, char *err)
{
    if (planes & ~BT_PLANE_KNOWN) {
        bt_fail(err, "FRAME has undefined plane bits 0x%x", planes & ~BT_PLANE_KNOWN);
        return 0;
    }
    if (w == 0 || h == 0 || w > BT_WIRE_MAX_DIM || h > BT_WIRE_MAX_DIM) {
        bt_fail(err, "FRAME size %ux%u is outside 1..%u", w, h, BT_WIRE_MAX_DIM);
        return 0;
    }
    uint64_t px = (uint64_t)w * h;
    if (px > BT_WIRE_MAX_PIXELS) {
        bt_fail(err, "FRAME of %llu pixels is over the cap of %u", (unsigned long long)px,
             BT_WIRE_MAX_PIXELS);
        return 0;
    }
    size_t n = BT_FRAME_FIXED_SIZE;
    if (planes & BT_PLANE_RUNS) {
        /* never larger than the raw plane, so the raw caps bound it */
        if (runs_len < 8 || runs_len >= 3 * (size_t)px) {
            bt_fail(err, "FRAME run-coded plane of %zu bytes is outside 8..%zu", runs_len,
                 3 * (size_t)px - 1);
            return 0;
        }
        n += BT_RUNS_LEN_SIZE + runs_len;
    } else {
        n += 3 * (size_t)px;
    }
    if (planes & BT_PLANE_STATS)
        n += BT_STATS_WIRE_SIZE;
    if (planes & BT_PLANE_DEPTH)
        n += 4 * (size_t)px;
    if (planes & BT_PLANE_LINEAR)
        n += BT_LINEAR_PX * (size_t)px;
    return n;
}

int bt_enc_frame_head(bt_buf *b, uint32_t rid, const bt_frame *f, uint32_t planes,
                      uint32_t generation, const bt_wire_stats *st, size_t runs_len,
                      char err[BT_ERR_LEN])
{
    size_t n = frame_size(f->width, f->height, planes, runs_len, err);
    if (!n)
        return -1;
    if ((planes & BT_PLANE_STATS) && !st)
        return bt_fail(err, "FRAME with statistics needs the statistics");
    if ((planes & BT_PLANE_DEPTH) && !f->depth)
        return bt_fail(err, "FRAME with depth needs a depth plane");
    if (!f->rgb)
        return bt_fail(err, "FRAME needs an RGB plane");
    if (n > bt_msg_max_payload(BT_MSG_FRAME))
        return bt_fail(err, "FRAME payload of %zu bytes is over its cap", n);
    size_t head = BT_FRAME_FIXED_SIZE + ((planes & BT_PLANE_STATS) ? BT_STATS_WIRE_SIZE : 0) +
                  ((planes & BT_PLANE_RUNS) ? BT_RUNS_LEN_SIZE : 0);
    if (bt_buf_reserve(b, BT_HDR_SIZE + head, err) < 0)
        return -1;
    /* the header announces the whole payload; only the head is appended */
    bt_hdr h = {BT_PROTO_MAGIC, b->version ? b->version : BT_PROTO_VERSION, BT_MSG_FRAME, 0, rid,
                (uint32_t)n};
    uint8_t *p = b->data + b->len;
    bt_hdr_write(p, &h);
    p += BT_HDR_SIZE;
    b->len += BT_HDR_SIZE + head;
    put_u32(p, f->width);
    put_u32(p + 4, f->height);
    put_u32(p + 8, planes);
    put_u32(p + 12, generation);
    p += BT_FRAME_FIXED_SIZE;
    if (planes & BT_PLANE_STATS) {
        put_f64(p, st->dispatch_ms);
        put_f64(p + 8, st->render_ms);
        put_f64(p + 16, st->merge_ms);
        put_f64(p + 24, st->shade_ms);
        put_f64(p + 32, st->total_ms);
        put_u64(p + 40, st->samples);
        put_u64(p + 48, st->covered);
        put_u32(p + 56, st->tiles);
        put_u32(p + 60, st->workers);
        p += BT_STATS_WIRE_SIZE;
    }
    if (planes & BT_PLANE_RUNS)
        put_u32(p, (uint32_t)runs_len);
    return 0;
}

int bt_enc_depth_plane(bt_buf *b, const float *depth, size_t px, char err[BT_ERR_LEN])
{
    if (bt_buf_reserve(b, 4 * px, err) < 0)
        return -1;
    uint8_t *p = b->data + b->len;
    for (size_t i = 0; i < px; i++)
        put_f32(p + 4 * i, depth[i]);
    b->len += 4 * px;
    return 0;
}

/* ---- the linear plane ------------------------------------------------- */

void bt_enc_linear(uint8_t *out, const float *lin, const float *alpha, size_t n)
{
    for (size_t i = 0; i < n; i++, out += BT_LINEAR_PX) {
        put_f32(out, lin[3 * i]);
        put_f32(out + 4, lin[3 * i + 1]);
        put_f32(out + 8, lin[3 * i + 2]);
        put_f32(out + 12, alpha[i]);
    }
}

void bt_dec_linear(const uint8_t *in, size_t n, float *lin, float *alpha)
{
    for (size_t i = 0; i < n; i++, in += BT_LINEAR_PX) {
        lin[3 * i] = get_f32(in);
        lin[3 * i + 1] = get_f32(in + 4);
        lin[3 * i + 2] = get_f32(in + 8);
        alpha[i] = get_f32(in + 12);
    }
}

/* ---- run coding of the RGB plane ---------------------------------------- */

static inline int black(const uint8_t *px) { return (px[0] | px[1] | px[2]) == 0; }

static inline uint64_t ld64(const uint8_t *p)
{
    uint64_t v;
    memcpy(&v, p, 8);
    return v;
}

/* Eight pixels (24 bytes) at once: all black, or none with a zero byte
 * (so none black).  Most of a frame is one or the other. */
static inline int black8(const uint8_t *p) { return (ld64(p) | ld64(p + 8) | ld64(p + 16)) == 0; }

static inline int no_zero_byte(uint64_t w)
{
    const uint64_t lo = 0x7f7f7f7f7f7f7f7full;
    return (~(((w & lo) + lo) | w | lo)) == 0;
}

static inline int colour8(const uint8_t *p)
{
    return no_zero_byte(ld64(p)) && no_zero_byte(ld64(p + 8)) && no_zero_byte(ld64(p + 16));
}

/* A pair costs 8 bytes, 2.7 pixels' worth: a literal run swallows black
 * gaps shorter than this rather than splitting around them. */
#define RUNS_MIN_GAP 3

size_t bt_runs_encode(const uint8_t *rgb, uint32_t w, uint32_t h, const uint32_t *box,
                      uint8_t *out, size_t cap)
{
    return bt_runs_encode_rows(rgb, w, 0, h, box, out, cap);
}

size_t bt_runs_encode_rows(const uint8_t *rgb, uint32_t w, uint32_t ya, uint32_t yb,
                           const uint32_t *box, uint8_t *out, size_t cap)
{
    if (ya > yb)
        ya = yb;
    uint32_t x0 = 0, y0 = ya, x1 = w, y1 = yb;
    if (box) {
        x0 = box[0] < w ? box[0] : w;
        y0 = box[1] > ya ? box[1] : ya;
        x1 = box[2] < w ? box[2] : w;
        y1 = box[3] < yb ? box[3] : yb;
        if (x0 >= x1 || y0 >= y1)
            x0 = x1 = y0 = y1 = 0; /* all background */
    }
    size_t o = 0;
    uint64_t skip = 0; /* background pixels not yet written out */
    for (uint32_t y = ya; y < yb; y++) {
        if (y < y0 || y >= y1) {
            skip += w;
            continue;
        }
        const uint8_t *row = rgb + (size_t)y * w * 3;
        skip += x0;
        uint32_t x = x0;
        while (x < x1) {
            while (x + 8 <= x1 && black8(row + 3 * x)) {
                skip += 8;
                x += 8;
            }
            while (x < x1 && black(row + 3 * x)) {
                skip++;
                x++;
            }
            if (x == x1)
                break;
            uint32_t e = x + 1;
            while (e < x1) {
                if (e + 8 <= x1 && colour8(row + 3 * e)) {
                    e += 8;
                    continue;
                }
                if (!black(row + 3 * e)) {
                    e++;
                    continue;
                }
                uint32_t g = e;
                while (g < x1 && g - e < RUNS_MIN_GAP && black(row + 3 * g))
                    g++;
                if (g - e >= RUNS_MIN_GAP || g == x1)
                    break;
                e = g; /* a short gap, then colour again: keep going */
            }
            size_t lit = (size_t)(e - x) * 3;
            if (skip > UINT32_MAX || o + 8 + lit >= cap)
                return 0;
            put_u32(out + o, (uint32_t)skip);
            put_u32(out + o + 4, e - x);
            memcpy(out + o + 8, row + 3 * x, lit);
            o += 8 + lit;
            skip = 0;
            x = e;
        }
        skip += w - x1;
    }
    if (skip > 0 || o == 0) {
        if (skip > UINT32_MAX || o + 8 >= cap)
            return 0;
        put_u32(out + o, (uint32_t)skip);
        put_u32(out + o + 4, 0);
        o += 8;
    }
    return o;
}

/* Zeroes the pixels [a, b) of a w-wide RGB8 plane that lie inside box
 * (x0, y0, x1, y1), row by row; one memset when the box spans whole rows. */
static void zero_in_box(uint8_t *rgb, uint32_t w, uint64_t a, uint64_t b, const uint32_t *box)
{
    if (a >= b || box[0] >= box[2] || box[1] >= box[3])
        return;
    if (box[0] == 0 && box[2] == w) {
        uint64_t lo = (uint64_t)box[1] * w, hi = (uint64_t)box[3] * w;
        lo = lo > a ? lo : a;
        hi = hi < b ? hi : b;
        if (lo < hi)
            memset(rgb + 3 * lo, 0, 3 * (hi - lo));
        return;
    }
    uint64_t ya = a / w, yb = (b - 1) / w;
    ya = ya > box[1] ? ya : box[1];
    yb = yb < box[3] - 1 ? yb : box[3] - 1;
    for (uint64_t y = ya; y <= yb; y++) {
        uint64_t lo = y * w + box[0], hi = y * w + box[2];
        lo = lo > a ? lo : a;
        hi = hi < b ? hi : b;
        if (lo < hi)
            memset(rgb + 3 * lo, 0, 3 * (hi - lo));
    }
}

int bt_runs_decode_over(const uint8_t *in, size_t n, uint32_t w, uint32_t h, uint8_t *rgb,
                        uint32_t lit[4], char err[BT_ERR_LEN])
{
    uint64_t total = (uint64_t)w * h, px = 0;
    uint32_t was[4] = {lit[0], lit[1], lit[2] < w ? lit[2] : w, lit[3] < h ? lit[3] : h};
    uint32_t box[4] = {w, h, 0, 0}; /* what the literal runs cover */
    /* until the runs are whole, the plane is unknown: all of it may be lit */
    lit[0] = lit[1] = 0;
    lit[2] = w;
    lit[3] = h;
    size_t o = 0;
    while (o < n) {
        if (n - o < 8)
            return bt_fail(err, "RGB runs end inside a pair at byte %zu of %zu", o, n);
        uint64_t skip = get_u32(in + o), cnt = get_u32(in + o + 4);
        o += 8;
        if (skip > total - px)
            return bt_fail(err, "RGB runs pass the frame's %llu pixels",
                        (unsigned long long)total);
        zero_in_box(rgb, w, px, px + skip, was);
        px += skip;
        if (cnt > total - px)
            return bt_fail(err, "RGB runs pass the frame's %llu pixels",
                        (unsigned long long)total);
        if (3 * cnt > n - o)
            return bt_fail(err, "RGB run of %llu pixels runs past the plane's %zu bytes",
                        (unsigned long long)cnt, n);
        if (cnt > 0) {
            memcpy(rgb + 3 * px, in + o, 3 * cnt);
            uint32_t ya = (uint32_t)(px / w), yb = (uint32_t)((px + cnt - 1) / w);
            uint32_t xa = ya == yb ? (uint32_t)(px % w) : 0;
            uint32_t xb = ya == yb ? (uint32_t)((px + cnt - 1) % w) + 1 : w;
            box[0] = xa < box[0] ? xa : box[0];
            box[1] = ya < box[1] ? ya : box[1];
            box[2] = xb > box[2] ? xb : box[2];
            box[3] = yb + 1 > box[3] ? yb + 1 : box[3];
        }
        px += cnt;
        o += 3 * cnt;
    }
    if (px != total)
        return bt_fail(err, "RGB runs cover %llu of the frame's %llu pixels", (unsigned long long)px,
                    (unsigned long long)total);
    if (box[0] >= box[2]) /* nothing lit */
        box[0] = box[1] = box[2] = box[3] = 0;
    memcpy(lit, box, sizeof box);
    return 0;
}

int bt_runs_decode(const uint8_t *in, size_t n, uint32_t w, uint32_t h, uint8_t *rgb,
                   char err[BT_ERR_LEN])
{
    uint32_t lit[4] = {0, 0, w, h};
    return bt_runs_decode_over(in, n, w, h, rgb, lit, err);
}

int bt_enc_frame(bt_buf *b, uint32_t rid, const bt_frame *f, uint32_t planes, uint32_t generation,
                 const bt_wire_stats *st, char err[BT_ERR_LEN])
{
    size_t len0 = b->len, px = (size_t)f->width * f->height, runs = 0;
    if ((planes & BT_PLANE_LINEAR) && (!f->lin || !f->alpha))
        return bt_fail(err, "FRAME with the linear plane needs the frame's lin and alpha");
    if ((planes & BT_PLANE_RUNS) && f->rgb && frame_size(f->width, f->height, 0, 0, NULL)) {
        /* code the runs where they will lie, just past the head */
        size_t head = BT_HDR_SIZE + BT_FRAME_FIXED_SIZE + BT_RUNS_LEN_SIZE +
                      ((planes & BT_PLANE_STATS) ? BT_STATS_WIRE_SIZE : 0);
        if (bt_buf_reserve(b, head + 3 * px, err) < 0)
            return -1;
        runs = bt_runs_encode(f->rgb, f->width, f->height, NULL, b->data + len0 + head, 3 * px);
        if (runs == 0)
            planes &= ~BT_PLANE_RUNS; /* no smaller than raw: send it raw */
    }
    if (bt_enc_frame_head(b, rid, f, planes, generation, st, runs, err) != 0)
        goto failed;
    if (planes & BT_PLANE_RUNS)
        b->len += runs; /* already in place */
    else if (bt_buf_append(b, f->rgb, 3 * px, err) != 0)
        goto failed;
    if ((planes & BT_PLANE_DEPTH) && bt_enc_depth_plane(b, f->depth, px, err) != 0)
        goto failed;
    if (planes & BT_PLANE_LINEAR) {
        if (bt_buf_reserve(b, BT_LINEAR_PX * px, err) < 0)
            goto failed;
        bt_enc_linear(b->data + b->len, f->lin, f->alpha, px);
        b->len += BT_LINEAR_PX * px;
    }
    return 0;
failed:
    b->len = len0; /* nothing half-encoded stays */
    return -1;
}

void bt_wire_frame_free(bt_wire_frame *f)
{
    free(f->rgb);
    free(f->depth);
    free(f->lin);
    free(f->alpha);
    f->rgb = NULL;
    f->depth = NULL;
    f->lin = f->alpha = NULL;
}

int bt_dec_frame_head(const uint8_t *p, size_t avail, size_t len, bt_wire_frame *f,
                      size_t *head, char err[BT_ERR_LEN])
{
    memset(f, 0, sizeof *f);
    if (len < BT_FRAME_FIXED_SIZE || avail < BT_FRAME_FIXED_SIZE)
        return bt_fail(err, "FRAME payload is %zu bytes, under its fixed %u", len < avail ? len : avail,
                    BT_FRAME_FIXED_SIZE);
    if (avail > len)
        avail = len;
    f->width = get_u32(p);
    f->height = get_u32(p + 4);
    f->planes = get_u32(p + 8);
    f->generation = get_u32(p + 12);
    size_t at = BT_FRAME_FIXED_SIZE + ((f->planes & BT_PLANE_STATS) ? BT_STATS_WIRE_SIZE : 0);
    if (f->planes & BT_PLANE_RUNS) {
        if (avail < at + BT_RUNS_LEN_SIZE)
            return bt_fail(err, "FRAME head is %zu bytes, its run count needs %zu", avail,
                        at + BT_RUNS_LEN_SIZE);
        f->runs_len = get_u32(p + at);
    }
    size_t n = frame_size(f->width, f->height, f->planes, f->runs_len, err);
    if (!n)
        return -1;
    if (n != len)
        return bt_fail(err, "FRAME %ux%u planes 0x%x needs %zu payload bytes, got %zu", f->width,
                    f->height, f->planes, n, len);
    if (f->planes & BT_PLANE_STATS) {
        if (avail < BT_FRAME_FIXED_SIZE + BT_STATS_WIRE_SIZE)
            return bt_fail(err, "FRAME head is %zu bytes, its statistics need %u", avail,
                        BT_FRAME_FIXED_SIZE + BT_STATS_WIRE_SIZE);
        const uint8_t *q = p + BT_FRAME_FIXED_SIZE;
        f->stats.dispatch_ms = get_f64(q);
        f->stats.render_ms = get_f64(q + 8);
        f->stats.merge_ms = get_f64(q + 16);
        f->stats.shade_ms = get_f64(q + 24);
        f->stats.total_ms = get_f64(q + 32);
        f->stats.samples = get_u64(q + 40);
        f->stats.covered = get_u64(q + 48);
        f->stats.tiles = get_u32(q + 56);
        f->stats.workers = get_u32(q + 60);
    }
    *head = at + ((f->planes & BT_PLANE_RUNS) ? BT_RUNS_LEN_SIZE : 0);
    return 0;
}

void bt_dec_depth_plane(float *depth, size_t px)
{
    /* each float is read whole before its own four bytes are written */
    const uint8_t *b = (const uint8_t *)depth;
    for (size_t i = 0; i < px; i++)
        depth[i] = get_f32(b + 4 * i);
}

int bt_dec_frame(const uint8_t *p, size_t len, bt_wire_frame *f, char err[BT_ERR_LEN])
{
    size_t head;
    if (bt_dec_frame_head(p, len, len, f, &head, err) < 0)
        return -1;
    /* Sizes agree with what is buffered: only now allocate. */
    size_t px = (size_t)f->width * f->height;
    p += head;
    f->rgb = malloc(3 * px);
    if (!f->rgb)
        return bt_fail(err, "malloc %zu bytes for RGB: %s", 3 * px, strerror(errno));
    if (f->planes & BT_PLANE_RUNS) {
        if (bt_runs_decode(p, f->runs_len, f->width, f->height, f->rgb, err) < 0) {
            bt_wire_frame_free(f);
            return -1;
        }
        p += f->runs_len;
    } else {
        memcpy(f->rgb, p, 3 * px);
        p += 3 * px;
    }
    if (f->planes & BT_PLANE_DEPTH) {
        f->depth = malloc(4 * px);
        if (!f->depth) {
            bt_wire_frame_free(f);
            return bt_fail(err, "malloc %zu bytes for depth: %s", 4 * px, strerror(errno));
        }
        memcpy(f->depth, p, 4 * px);
        bt_dec_depth_plane(f->depth, px);
        p += 4 * px;
    }
    if (f->planes & BT_PLANE_LINEAR) {
        f->lin = malloc(3 * px * sizeof(float));
        f->alpha = malloc(px * sizeof(float));
        if (!f->lin || !f->alpha) {
            bt_wire_frame_free(f);
            return bt_fail(err, "malloc %zu bytes for the linear plane: %s", 16 * px,
                           strerror(errno));
        }
        bt_dec_linear(p, px, f->lin, f->alpha);
    }
    return 0;
}

/* ---- STATS_REPLY ------------------------------------------------------ */

static int stat_name_ok(const char *s, size_t n)
{
    if (n < 1 || n > BT_MAX_STAT_NAME)
        return 0;
    for (size_t i = 0; i < n; i++) {
        char c = s[i];
        if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '.'))
            return 0;
    }
    return 1;
}

int bt_enc_stats_reply(bt_buf *b, uint32_t rid, const bt_stat_kv *kv, uint32_t n,
                       char err[BT_ERR_LEN])
{
    if (n > BT_MAX_STATS)
        return bt_fail(err, "%u counters is over the cap of %u", n, BT_MAX_STATS);
    size_t plen = 4;
    for (uint32_t i = 0; i < n; i++) {
        size_t nl = strnlen(kv[i].name, sizeof kv[i].name);
        if (!stat_name_ok(kv[i].name, nl))
            return bt_fail(err, "counter name \"%.*s\" is not 1..%u of [a-z0-9_.]", (int)nl,
                        kv[i].name, BT_MAX_STAT_NAME);
        plen += 1 + nl + 8;
    }
    uint8_t *p = begin(b, BT_MSG_STATS_REPLY, 0, rid, plen, err);
    if (!p)
        return -1;
    put_u32(p, n);
    p += 4;
    for (uint32_t i = 0; i < n; i++) {
        size_t nl = strlen(kv[i].name);
        *p++ = (uint8_t)nl;
        memcpy(p, kv[i].name, nl);
        p += nl;
        put_u64(p, kv[i].value);
        p += 8;
    }
    return 0;
}

int bt_dec_stats_reply(const uint8_t *p, size_t len, bt_stat_kv *kv, uint32_t cap, uint32_t *n,
                       char err[BT_ERR_LEN])
{
    if (len < 4)
        return bt_fail(err, "STATS_REPLY payload is %zu bytes, under its fixed 4", len);
    uint32_t count = get_u32(p);
    if (count > BT_MAX_STATS)
        return bt_fail(err, "STATS_REPLY has %u counters, over the cap of %u", count, BT_MAX_STATS);
    if (count > cap)
        return bt_fail(err, "STATS_REPLY has %u counters, room for %u", count, cap);
    size_t off = 4;
    for (uint32_t i = 0; i < count; i++) {
        if (off >= len)
            return bt_fail(err, "STATS_REPLY counter %u starts past the payload", i);
        size_t nl = p[off++];
        if (nl > len - off || len - off - nl < 8)
            return bt_fail(err, "STATS_REPLY counter %u (%zu name bytes) runs past the payload", i,
                        nl);
        if (!stat_name_ok((const char *)p + off, nl))
            return bt_fail(err, "STATS_REPLY counter %u name is not 1..%u of [a-z0-9_.]", i,
                        BT_MAX_STAT_NAME);
        memcpy(kv[i].name, p + off, nl);
        kv[i].name[nl] = '\0';
        off += nl;
        kv[i].value = get_u64(p + off);
        off += 8;
    }
    if (off != len)
        return bt_fail(err, "STATS_REPLY has %zu bytes after its last counter", len - off);
    *n = count;
    return 0;
}

/* ---- ERROR ------------------------------------------------------------ */

int bt_enc_error(bt_buf *b, uint32_t rid, uint16_t flags, uint16_t code, const char *msg,
                 char err[BT_ERR_LEN])
{
    if (flags & ~BT_HF_KNOWN)
        return bt_fail(err, "undefined header flags 0x%x", flags & ~BT_HF_KNOWN);
    if (!msg)
        msg = "";
    size_t n = strlen(msg);
    if (n > BT_MAX_ERROR_MSG) {
        n = BT_MAX_ERROR_MSG;
        /* Back off continuation bytes so the cut never splits a character. */
        while (n > 0 && ((uint8_t)msg[n] & 0xC0) == 0x80)
            n--;
    }
    uint8_t *p = begin(b, BT_MSG_ERROR, flags, rid, BT_ERROR_FIXED_SIZE + n, err);
    if (!p)
        return -1;
    put_u16(p, code);
    put_u16(p + 2, (uint16_t)n);
    memcpy(p + 4, msg, n);
    return 0;
}

/* Length of the well-formed UTF-8 sequence at s (n bytes left), or 0.
 * Rejects overlongs, surrogates and code points past U+10FFFF. */
static size_t utf8_seq(const uint8_t *s, size_t n)
{
    uint8_t c = s[0];
    size_t k;
    uint32_t cp;
    if (c < 0x80)
        return 1;
    if (c >= 0xC2 && c <= 0xDF) {
        k = 2;
        cp = c & 0x1F;
    } else if (c >= 0xE0 && c <= 0xEF) {
        k = 3;
        cp = c & 0x0F;
    } else if (c >= 0xF0 && c <= 0xF4) {
        k = 4;
        cp = c & 0x07;
    } else {
        return 0;
    }
    if (k > n)
        return 0;
    for (size_t i = 1; i < k; i++) {
        if ((s[i] & 0xC0) != 0x80)
            return 0;
        cp = (cp << 6) | (s[i] & 0x3F);
    }
    if ((k == 3 && cp < 0x800) || (k == 4 && cp < 0x10000) || cp > 0x10FFFF ||
        (cp >= 0xD800 && cp <= 0xDFFF))
        return 0;
    return k;
}

int bt_dec_error(const uint8_t *p, size_t len, bt_error_msg *m, char err[BT_ERR_LEN])
{
    if (len < BT_ERROR_FIXED_SIZE)
        return bt_fail(err, "ERROR payload is %zu bytes, under its fixed %u", len,
                    BT_ERROR_FIXED_SIZE);
    m->code = get_u16(p);
    size_t n = get_u16(p + 2);
    if (n > BT_MAX_ERROR_MSG)
        return bt_fail(err, "ERROR message of %zu bytes is over the cap of %u", n, BT_MAX_ERROR_MSG);
    if (want_size("ERROR", len, BT_ERROR_FIXED_SIZE + n, err) < 0)
        return -1;
    /* The message ends up on a terminal: control bytes and broken UTF-8
     * become '?' rather than escape sequences. */
    const uint8_t *s = p + 4;
    size_t o = 0;
    for (size_t i = 0; i < n;) {
        size_t k = utf8_seq(s + i, n - i);
        if (k == 0 || (k == 1 && (s[i] < 0x20 || s[i] == 0x7F))) {
            m->msg[o++] = '?';
            i++;
            continue;
        }
        memcpy(m->msg + o, s + i, k);
        o += k;
        i += k;
    }
    m->msg[o] = '\0';
    return 0;
}
