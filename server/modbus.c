/* modbus.c - the Modbus TCP door (contract: modbus.h, map: proto/MODBUS.md).
 *
 * libmodbus builds the replies and nothing else: it never sees a client
 * socket.  Its context's socket is one end of a private socketpair; every
 * reply it "sends" is read back from the other end at once and appended to
 * the connection's output buffer, which the poll loop writes.
 */
#define _GNU_SOURCE
#include "server/modbus.h"
#include "server/sock.h"

#include <arpa/inet.h>
#include <errno.h>
#include <float.h>
#include <math.h>
#include <modbus.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "server/listen.h"
#include "server/log.h"
#include "worker/render.h"

_Static_assert(BT_MB_MAX_ADU == MODBUS_TCP_MAX_ADU_LENGTH, "MBAP ADU cap is libmodbus's");
_Static_assert(BT_MB_IN_CAP >= BT_MB_MAX_ADU, "one whole ADU always fits the input buffer");
_Static_assert(BT_MB_HR_COUNT <= MODBUS_MAX_READ_REGISTERS, "the whole map reads in one FC03");

/* Function codes served; everything else is exception 01. */
#define FC_READ_COILS 0x01
#define FC_READ_DISCRETE 0x02
#define FC_READ_HOLDING 0x03
#define FC_READ_INPUT 0x04
#define FC_WRITE_COIL 0x05
#define FC_WRITE_REGISTER 0x06
#define FC_WRITE_COILS 0x0F
#define FC_WRITE_REGISTERS 0x10

#define N_FLOATS (BT_MB_HR_FLOAT_END / 2)

/* The scene field behind each float pair k (holding registers 2k, 2k+1). */
static const size_t float_off[N_FLOATS] = {
    offsetof(bt_scene, cam.eye.x),       offsetof(bt_scene, cam.eye.y),
    offsetof(bt_scene, cam.eye.z),       offsetof(bt_scene, cam.target.x),
    offsetof(bt_scene, cam.target.y),    offsetof(bt_scene, cam.target.z),
    offsetof(bt_scene, cam.up.x),        offsetof(bt_scene, cam.up.y),
    offsetof(bt_scene, cam.up.z),        offsetof(bt_scene, cam.fov_deg),
    offsetof(bt_scene, torus.R),         offsetof(bt_scene, torus.r),
    offsetof(bt_scene, torus.center.x),  offsetof(bt_scene, torus.center.y),
    offsetof(bt_scene, torus.center.z),  offsetof(bt_scene, torus.axis.x),
    offsetof(bt_scene, torus.axis.y),    offsetof(bt_scene, torus.axis.z),
    offsetof(bt_scene, light.x),         offsetof(bt_scene, light.y),
    offsetof(bt_scene, light.z),
};
_Static_assert(sizeof float_off / sizeof float_off[0] == 21, "21 floats below register 42");

static const char *const float_name[N_FLOATS] = {
    "eye.x",    "eye.y",    "eye.z",    "target.x", "target.y", "target.z", "up.x",
    "up.y",     "up.z",     "fov",      "R",        "r",        "center.x", "center.y",
    "center.z", "axis.x",   "axis.y",   "axis.z",   "light.x",  "light.y",  "light.z",
};

static double *float_field(bt_scene *s, int k) { return (double *)((char *)s + float_off[k]); }

typedef struct mb_conn {
    struct mb_conn *next;
    int fd;
    uint64_t id;
    char peer[64];
    uint8_t in[BT_MB_IN_CAP];
    size_t in_len;
    bt_buf out;
    size_t out_off;
    double last_activity; /* a byte in or out */
    int read_eof;
    int closing; /* write what is pending, then close */
    int dead;
} mb_conn;

struct bt_mb {
    bt_mb_opts o;
    bt_state *st;
    bt_mb_status_fn status_fn;
    void *status_ctx;
    bt_mb_cidr allow[BT_MB_MAX_ALLOW];
    int nallow;

    int lfd;
    int port;
    char addr[80];
    double accept_paused_until;

    modbus_t *ctx;         /* reply builder; its socket is sp[0] */
    modbus_mapping_t *map; /* refreshed from the state before each reply */
    int sp[2];

    mb_conn *conns;
    int nconns;
    uint64_t next_id;
    mb_conn **polled; /* what bt_mb_poll_fill put where (NULL: the listener) */
    size_t polled_cap, npolled;

    int want;     /* a render asked for, not yet taken */
    int inflight; /* a taken render not yet done */
    bt_mb_counters c;
};

/* ---- floats ------------------------------------------------------------ */

void bt_mb_put_f32(uint16_t r[2], float f)
{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    r[0] = (uint16_t)(u >> 16);
    r[1] = (uint16_t)(u & 0xFFFFu);
}

float bt_mb_get_f32(const uint16_t r[2])
{
    uint32_t u = ((uint32_t)r[0] << 16) | r[1];
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

/* A double shown as float32; out of float range becomes +-inf (a plain cast
 * would be undefined). */
static void put_double(uint16_t r[2], double d)
{
    float f = d > FLT_MAX ? INFINITY : d < -FLT_MAX ? -INFINITY : (float)d;
    bt_mb_put_f32(r, f);
}

/* ---- framing ----------------------------------------------------------- */

static unsigned be16(const uint8_t *p) { return ((unsigned)p[0] << 8) | p[1]; }

bt_mb_verdict bt_mb_frame(const uint8_t *in, size_t len, size_t *adu_len)
{
    if (len < BT_MB_MBAP_SIZE)
        return BT_MB_NEED_MORE;
    unsigned proto = be16(in + 2), length = be16(in + 4);
    if (proto != 0 || length < BT_MB_MIN_LENGTH || length > BT_MB_MAX_LENGTH)
        return BT_MB_FRAME_BAD;
    size_t total = 6u + length;
    if (len < total)
        return BT_MB_NEED_MORE;
    *adu_len = total;
    return BT_MB_FRAME_OK;
}

/* ---- allowlist --------------------------------------------------------- */

int bt_mb_allow_parse(const char *spec, bt_mb_cidr *out, int cap, int *n, char err[BT_ERR_LEN])
{
    *n = 0;
    if (!spec || !*spec) {
        if (err)
            bt_fail(err, "--modbus-allow: empty list");
        return -1;
    }
    const char *p = spec;
    while (*p) {
        const char *end = strchr(p, ',');
        size_t len = end ? (size_t)(end - p) : strlen(p);
        char item[INET6_ADDRSTRLEN + 8];
        if (len == 0 || len >= sizeof item) {
            if (err)
                bt_fail(err, "--modbus-allow: bad entry \"%.*s\"", (int)len, p);
            return -1;
        }
        if (*n >= cap) {
            if (err)
                bt_fail(err, "--modbus-allow: more than %d entries", cap);
            return -1;
        }
        memcpy(item, p, len);
        item[len] = 0;
        char *slash = strchr(item, '/');
        long bits = -1;
        if (slash) {
            *slash = 0;
            char *e;
            errno = 0;
            bits = strtol(slash + 1, &e, 10);
            if (!slash[1] || *e || errno || bits < 0) {
                if (err)
                    bt_fail(err, "--modbus-allow: bad prefix in \"%.*s\"", (int)len, p);
                return -1;
            }
        }
        bt_mb_cidr *c = &out[*n];
        memset(c, 0, sizeof *c);
        if (inet_pton(AF_INET, item, c->addr) == 1) {
            c->family = AF_INET;
            c->prefix = bits < 0 ? 32 : (int)bits;
            if (bits > 32)
                c->prefix = -1;
        } else if (inet_pton(AF_INET6, item, c->addr) == 1) {
            c->family = AF_INET6;
            c->prefix = bits < 0 ? 128 : (int)bits;
            if (bits > 128)
                c->prefix = -1;
        } else {
            if (err)
                bt_fail(err, "--modbus-allow: \"%s\" is not an IPv4 or IPv6 address",
                         item);
            return -1;
        }
        if (c->prefix < 0) {
            if (err)
                bt_fail(err, "--modbus-allow: prefix too long in \"%.*s\"", (int)len,
                         p);
            return -1;
        }
        (*n)++;
        p += len;
        if (*p == ',')
            p++;
        if (end && !*p) { /* trailing comma */
            if (err)
                bt_fail(err, "--modbus-allow: empty entry at the end");
            return -1;
        }
    }
    return 0;
}

static int prefix_match(const uint8_t *a, const uint8_t *net, int bits)
{
    int full = bits / 8, rest = bits % 8;
    if (memcmp(a, net, (size_t)full) != 0)
        return 0;
    if (rest == 0)
        return 1;
    uint8_t mask = (uint8_t)(0xFFu << (8 - rest));
    return (a[full] & mask) == (net[full] & mask);
}

int bt_mb_allowed(const bt_mb_cidr *list, int n, const struct sockaddr *sa)
{
    if (n == 0)
        return 1;
    uint8_t a[16];
    int fam;
    if (sa->sa_family == AF_INET) {
        memcpy(a, &((const struct sockaddr_in *)(const void *)sa)->sin_addr, 4);
        fam = AF_INET;
    } else if (sa->sa_family == AF_INET6) {
        const struct in6_addr *v6 = &((const struct sockaddr_in6 *)(const void *)sa)->sin6_addr;
        if (IN6_IS_ADDR_V4MAPPED(v6)) {
            memcpy(a, v6->s6_addr + 12, 4);
            fam = AF_INET;
        } else {
            memcpy(a, v6->s6_addr, 16);
            fam = AF_INET6;
        }
    } else {
        return 0;
    }
    for (int i = 0; i < n; i++)
        if (list[i].family == fam && prefix_match(a, list[i].addr, list[i].prefix))
            return 1;
    return 0;
}

/* ---- lifecycle --------------------------------------------------------- */

void bt_mb_opts_default(bt_mb_opts *o)
{
    memset(o, 0, sizeof *o);
    o->bind = "127.0.0.1";
    o->port = BT_MB_DEFAULT_PORT;
    o->max_clients = BT_MB_DEFAULT_MAX_CLIENTS;
    o->idle_ms = BT_MB_DEFAULT_IDLE_MS;
}

bt_mb *bt_mb_new(const bt_mb_opts *o, bt_state *st, bt_mb_status_fn status, void *ctx,
                 char err[BT_ERR_LEN])
{
    bt_mb *m = calloc(1, sizeof *m);
    if (!m) {
        if (err)
            bt_fail(err, "out of memory for the Modbus door");
        return NULL;
    }
    m->o = *o;
    if (m->o.max_clients < 1)
        m->o.max_clients = 1;
    m->st = st;
    m->status_fn = status;
    m->status_ctx = ctx;
    m->lfd = -1;
    m->sp[0] = m->sp[1] = -1;
    if (o->allow && bt_mb_allow_parse(o->allow, m->allow, BT_MB_MAX_ALLOW, &m->nallow, err) != 0)
        goto fail;
    m->polled_cap = (size_t)m->o.max_clients + 1;
    m->polled = calloc(m->polled_cap, sizeof *m->polled);
    if (!m->polled) {
        if (err)
            bt_fail(err, "out of memory for the Modbus door");
        goto fail;
    }
    if (socketpair(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0, m->sp) != 0) {
        if (err)
            bt_fail(err, "socketpair: %s", strerror(errno));
        m->sp[0] = m->sp[1] = -1;
        goto fail;
    }
    /* The address is never connected to; the context only builds replies. */
    m->ctx = modbus_new_tcp("127.0.0.1", BT_MB_DEFAULT_PORT);
    if (!m->ctx) {
        if (err)
            bt_fail(err, "modbus_new_tcp: %s", modbus_strerror(errno));
        goto fail;
    }
    if (modbus_set_socket(m->ctx, m->sp[0]) != 0) {
        if (err)
            bt_fail(err, "modbus_set_socket: %s", modbus_strerror(errno));
        goto fail;
    }
    /* modbus_reply sleeps for the response timeout on a request it finds
     * bad; none reaches it, and should one ever, it sleeps 1 us. */
    modbus_set_response_timeout(m->ctx, 0, 1);
    m->map = modbus_mapping_new_start_address(0, BT_MB_COIL_COUNT, 0, BT_MB_DI_COUNT, 0,
                                              BT_MB_HR_COUNT, 0, BT_MB_IR_COUNT);
    if (!m->map) {
        if (err)
            bt_fail(err, "modbus_mapping_new: %s", modbus_strerror(errno));
        goto fail;
    }
    return m;
fail:
    bt_mb_free(m);
    return NULL;
}

static void conn_free(bt_mb *m, mb_conn *c)
{
    mb_conn **pp = &m->conns;
    while (*pp && *pp != c)
        pp = &(*pp)->next;
    if (*pp)
        *pp = c->next;
    m->nconns--;
    close(c->fd);
    bt_buf_free(&c->out);
    bt_debug("modbus client %llu (%s) closed", (unsigned long long)c->id, c->peer);
    free(c);
}

void bt_mb_free(bt_mb *m)
{
    if (!m)
        return;
    while (m->conns)
        conn_free(m, m->conns);
    if (m->lfd >= 0)
        close(m->lfd);
    if (m->map)
        modbus_mapping_free(m->map);
    if (m->ctx)
        modbus_free(m->ctx); /* does not close sp[0] */
    if (m->sp[0] >= 0)
        close(m->sp[0]);
    if (m->sp[1] >= 0)
        close(m->sp[1]);
    free(m->polled);
    free(m);
}

int bt_mb_listen(bt_mb *m, char err[BT_ERR_LEN])
{
    m->lfd = bt_listen(m->o.bind, m->o.port, 64, "modbus ", &m->port, m->addr, sizeof m->addr, err);
    return m->lfd < 0 ? -1 : 0;
}

int bt_mb_port(const bt_mb *m) { return m->port; }
const char *bt_mb_addr(const bt_mb *m) { return m->addr; }
int bt_mb_nclients(const bt_mb *m) { return m->nconns; }
const bt_mb_counters *bt_mb_counts(const bt_mb *m) { return &m->c; }

void bt_mb_stop_listening(bt_mb *m)
{
    if (m->lfd >= 0) {
        close(m->lfd);
        m->lfd = -1;
    }
}

/* ---- the render coil --------------------------------------------------- */

static int coil_value(const bt_mb *m) { return m->want || m->inflight; }

int bt_mb_take_render(bt_mb *m)
{
    if (!m->want)
        return 0;
    m->want = 0;
    m->inflight = 1;
    m->c.renders++;
    return 1;
}

void bt_mb_render_done(bt_mb *m, int ok)
{
    (void)ok; /* the outcome shows in the status registers (loop's bt_mb_status) */
    m->inflight = 0;
}

static void write_coil(bt_mb *m, int on)
{
    /* 0 cancels nothing: a render asked for is still done */
    if (on)
        m->want = 1;
}

/* ---- the map over the state ------------------------------------------- */

static uint16_t sat16(uint64_t v) { return v > 0xFFFFu ? 0xFFFFu : (uint16_t)v; }

static void put_u32(uint16_t *r, uint32_t v)
{
    r[0] = (uint16_t)(v >> 16);
    r[1] = (uint16_t)(v & 0xFFFFu);
}

/* Fills every table of the mapping from the state and the loop's status. */
static void refresh(bt_mb *m)
{
    const bt_scene *s = &m->st->scene;
    uint16_t *h = m->map->tab_registers;
    bt_scene tmp = *s;
    for (int k = 0; k < N_FLOATS; k++)
        put_double(&h[2 * k], *float_field(&tmp, k));
    h[BT_MB_HR_RED] = s->torus.color[0];
    h[BT_MB_HR_GREEN] = s->torus.color[1];
    h[BT_MB_HR_BLUE] = s->torus.color[2];
    h[BT_MB_HR_WIDTH] = sat16(s->cam.width);
    h[BT_MB_HR_HEIGHT] = sat16(s->cam.height);
    h[BT_MB_HR_METHOD] = (uint16_t)s->method;
    h[BT_MB_HR_POLICY] = (uint16_t)s->policy;
    h[BT_MB_HR_AA] = (uint16_t)bt_scene_aa(s);

    bt_mb_status ss;
    memset(&ss, 0, sizeof ss);
    if (m->status_fn)
        m->status_fn(m->status_ctx, &ss);
    int busy = ss.rendering || coil_value(m);
    uint16_t *ir = m->map->tab_input_registers;
    ir[BT_MB_IR_STATUS] = busy ? BT_MB_STATUS_RENDERING
                               : ss.last_error ? BT_MB_STATUS_ERROR : BT_MB_STATUS_IDLE;
    put_u32(&ir[BT_MB_IR_FRAMES], (uint32_t)ss.frames); /* wraps */
    double us = ss.last_render_ms * 1e3;
    put_u32(&ir[BT_MB_IR_RENDER_US],
            !(us > 0) ? 0 : us >= 4294967295.0 ? 0xFFFFFFFFu : (uint32_t)llround(us));
    ir[BT_MB_IR_LAST_ERROR] = ss.last_error;
    ir[BT_MB_IR_WORKERS] = sat16(ss.workers_alive < 0 ? 0 : (uint64_t)ss.workers_alive);
    ir[BT_MB_IR_CLIENTS] = sat16((uint64_t)(ss.proto_clients < 0 ? 0 : ss.proto_clients) +
                                 (uint64_t)m->nconns);
    put_u32(&ir[BT_MB_IR_GENERATION], m->st->generation);
    put_u32(&ir[BT_MB_IR_LAST_GEN], ss.has_last ? ss.last_generation : 0);
    ir[BT_MB_IR_LAST_WIDTH] = ss.has_last ? sat16(ss.last_width) : 0;
    ir[BT_MB_IR_LAST_HEIGHT] = ss.has_last ? sat16(ss.last_height) : 0;
    ir[BT_MB_IR_MB_CLIENTS] = sat16((uint64_t)m->nconns);
    ir[BT_MB_IR_FLAGS] = m->o.read_only ? BT_MB_FLAG_READ_ONLY : 0;

    m->map->tab_bits[BT_MB_COIL_RENDER] = (uint8_t)coil_value(m);
    m->map->tab_input_bits[BT_MB_DI_BUSY] = (uint8_t)busy;
}

static int scene_same(const bt_scene *a, const bt_scene *b)
{
    bt_scene x = *a, y = *b;
    for (int k = 0; k < N_FLOATS; k++)
        if (*float_field(&x, k) != *float_field(&y, k))
            return 0;
    return memcmp(a->torus.color, b->torus.color, 3) == 0 && a->cam.width == b->cam.width &&
           a->cam.height == b->cam.height && a->method == b->method && a->policy == b->policy &&
           bt_scene_aa(a) == bt_scene_aa(b);
}

/* Applies holding registers [addr, addr + qty) with the big-endian values
 * at data, all or nothing.  The caller has checked the range and the float
 * halves.  0, or an exception code with why set. */
static int write_holding(bt_mb *m, unsigned addr, unsigned qty, const uint8_t *data,
                         char why[BT_ERR_LEN])
{
    uint16_t v[BT_MB_HR_COUNT];
    uint8_t w[BT_MB_HR_COUNT];
    memset(w, 0, sizeof w);
    for (unsigned i = 0; i < qty; i++) {
        v[addr + i] = (uint16_t)be16(data + 2 * i);
        w[addr + i] = 1;
    }
    bt_scene s = m->st->scene;
    for (int k = 0; k < N_FLOATS; k++)
        if (w[2 * k]) {
            float f = bt_mb_get_f32(&v[2 * k]);
            if (!isfinite(f)) {
                snprintf(why, BT_ERR_LEN, "%s: not a finite number", float_name[k]);
                return BT_MB_EX_ILLEGAL_VALUE;
            }
            *float_field(&s, k) = f;
        }
    static const char *const col[3] = {"red", "green", "blue"};
    for (int i = 0; i < 3; i++)
        if (w[BT_MB_HR_RED + i]) {
            if (v[BT_MB_HR_RED + i] > 255) {
                snprintf(why, BT_ERR_LEN, "%s: %u is not in 0..255", col[i], v[BT_MB_HR_RED + i]);
                return BT_MB_EX_ILLEGAL_VALUE;
            }
            s.torus.color[i] = (uint8_t)v[BT_MB_HR_RED + i];
        }
    if (w[BT_MB_HR_WIDTH])
        s.cam.width = v[BT_MB_HR_WIDTH];
    if (w[BT_MB_HR_HEIGHT])
        s.cam.height = v[BT_MB_HR_HEIGHT];
    if (w[BT_MB_HR_METHOD]) {
        if (v[BT_MB_HR_METHOD] >= BT_METHOD_COUNT) {
            snprintf(why, BT_ERR_LEN, "method: %u is not in 0..%d", v[BT_MB_HR_METHOD],
                     BT_METHOD_COUNT - 1);
            return BT_MB_EX_ILLEGAL_VALUE;
        }
        s.method = (bt_method)v[BT_MB_HR_METHOD];
    }
    if (w[BT_MB_HR_POLICY]) {
        if (v[BT_MB_HR_POLICY] >= BT_POLICY_COUNT) {
            snprintf(why, BT_ERR_LEN, "policy: %u is not in 0..%d", v[BT_MB_HR_POLICY],
                     BT_POLICY_COUNT - 1);
            return BT_MB_EX_ILLEGAL_VALUE;
        }
        s.policy = (bt_policy)v[BT_MB_HR_POLICY];
    }
    if (w[BT_MB_HR_AA]) {
        if (v[BT_MB_HR_AA] < 1 || v[BT_MB_HR_AA] > BT_MAX_AA) {
            snprintf(why, BT_ERR_LEN, "aa: %u is not in 1..%u", v[BT_MB_HR_AA], BT_MAX_AA);
            return BT_MB_EX_ILLEGAL_VALUE;
        }
        s.aa = v[BT_MB_HR_AA];
    }
    if (bt_scene_validate(&s, &m->st->lim, why) != 0)
        return BT_MB_EX_ILLEGAL_VALUE;
    if (scene_same(&s, &m->st->scene))
        return 0; /* nothing changed: no new generation */
    if (bt_state_set_scene(m->st, &s, why) != 0)
        return BT_MB_EX_ILLEGAL_VALUE;
    m->c.writes++;
    bt_info("scene set over modbus (registers %u..%u): generation %u", addr, addr + qty - 1,
            m->st->generation);
    return 0;
}

/* A write of [addr, addr + qty) that takes one half of a float pair. */
static int splits_float(unsigned addr, unsigned qty)
{
    unsigned end = addr + qty; /* exclusive */
    if (addr < BT_MB_HR_FLOAT_END && (addr & 1u))
        return 1;
    if (end < BT_MB_HR_FLOAT_END && (end & 1u))
        return 1;
    return 0;
}

/* FC01..FC04: a read, checked (libmodbus answers it from the map). */
static int check_read(unsigned fc, unsigned addr, unsigned qty, size_t plen, char why[BT_ERR_LEN])
{
    unsigned maxq = fc <= FC_READ_DISCRETE ? MODBUS_MAX_READ_BITS : MODBUS_MAX_READ_REGISTERS;
    unsigned count = fc == FC_READ_COILS      ? BT_MB_COIL_COUNT
                     : fc == FC_READ_DISCRETE ? BT_MB_DI_COUNT
                     : fc == FC_READ_HOLDING  ? BT_MB_HR_COUNT
                                              : BT_MB_IR_COUNT;
    if (plen != 5) {
        snprintf(why, BT_ERR_LEN, "function %u: %zu data bytes, expected 4", fc, plen - 1);
        return BT_MB_EX_ILLEGAL_VALUE;
    }
    if (qty < 1 || qty > maxq) {
        snprintf(why, BT_ERR_LEN, "function %u: quantity %u not in 1..%u", fc, qty, maxq);
        return BT_MB_EX_ILLEGAL_VALUE;
    }
    if (addr + qty > count) {
        snprintf(why, BT_ERR_LEN, "function %u: %u..%u outside 0..%u", fc, addr, addr + qty - 1,
                 count - 1);
        return BT_MB_EX_ILLEGAL_ADDRESS;
    }
    return 0;
}

/* FC05, FC06: one coil or one register (the "quantity" field is its value). */
static int write_single(bt_mb *m, unsigned fc, unsigned addr, unsigned val, const uint8_t *pdu,
                        size_t plen, char why[BT_ERR_LEN])
{
    if (plen != 5) {
        snprintf(why, BT_ERR_LEN, "function %u: %zu data bytes, expected 4", fc, plen - 1);
        return BT_MB_EX_ILLEGAL_VALUE;
    }
    if (fc == FC_WRITE_COIL) {
        if (val != 0xFF00u && val != 0) {
            snprintf(why, BT_ERR_LEN, "coil value 0x%04X is not 0xFF00 or 0x0000", val);
            return BT_MB_EX_ILLEGAL_VALUE;
        }
        if (addr >= BT_MB_COIL_COUNT) {
            snprintf(why, BT_ERR_LEN, "coil %u outside 0..%u", addr, BT_MB_COIL_COUNT - 1);
            return BT_MB_EX_ILLEGAL_ADDRESS;
        }
        write_coil(m, val != 0);
        return 0;
    }
    if (addr >= BT_MB_HR_COUNT) {
        snprintf(why, BT_ERR_LEN, "holding register %u outside 0..%u", addr, BT_MB_HR_COUNT - 1);
        return BT_MB_EX_ILLEGAL_ADDRESS;
    }
    if (addr < BT_MB_HR_FLOAT_END) {
        snprintf(why, BT_ERR_LEN, "register %u is half of the float %s: write both with FC16",
                 addr, float_name[addr / 2]);
        return BT_MB_EX_ILLEGAL_ADDRESS;
    }
    return write_holding(m, addr, 1, pdu + 3, why);
}

/* FC15, FC16: address, quantity, byte count, values. */
static int write_multiple(bt_mb *m, unsigned fc, unsigned addr, unsigned qty, const uint8_t *pdu,
                          size_t plen, char why[BT_ERR_LEN])
{
    if (plen < 6) {
        snprintf(why, BT_ERR_LEN, "function %u: %zu data bytes, too short", fc, plen - 1);
        return BT_MB_EX_ILLEGAL_VALUE;
    }
    unsigned bc = pdu[5];
    unsigned maxq = fc == FC_WRITE_COILS ? MODBUS_MAX_WRITE_BITS : MODBUS_MAX_WRITE_REGISTERS;
    unsigned want_bc = fc == FC_WRITE_COILS ? (qty + 7) / 8 : 2 * qty;
    if (qty < 1 || qty > maxq) {
        snprintf(why, BT_ERR_LEN, "function %u: quantity %u not in 1..%u", fc, qty, maxq);
        return BT_MB_EX_ILLEGAL_VALUE;
    }
    if (bc != want_bc || plen != 6 + (size_t)bc) {
        snprintf(why, BT_ERR_LEN, "function %u: byte count %u and %zu value bytes for %u values",
                 fc, bc, plen - 6, qty);
        return BT_MB_EX_ILLEGAL_VALUE;
    }
    unsigned count = fc == FC_WRITE_COILS ? BT_MB_COIL_COUNT : BT_MB_HR_COUNT;
    if (addr + qty > count) {
        snprintf(why, BT_ERR_LEN, "function %u: %u..%u outside 0..%u", fc, addr, addr + qty - 1,
                 count - 1);
        return BT_MB_EX_ILLEGAL_ADDRESS;
    }
    if (fc == FC_WRITE_COILS) {
        write_coil(m, pdu[6] & 1);
        return 0;
    }
    if (splits_float(addr, qty)) {
        snprintf(why, BT_ERR_LEN, "registers %u..%u take half of a float", addr, addr + qty - 1);
        return BT_MB_EX_ILLEGAL_ADDRESS;
    }
    return write_holding(m, addr, qty, pdu + 6, why);
}

/* Checks the PDU (plen bytes: function code and data) completely, and
 * applies a write.  Returns 0 when the request is good (libmodbus may build
 * the normal reply), else the exception code, with why set. */
static int check_and_apply(bt_mb *m, const uint8_t *pdu, size_t plen, char why[BT_ERR_LEN])
{
    unsigned fc = pdu[0];
    unsigned addr = plen >= 3 ? be16(pdu + 1) : 0, qty = plen >= 5 ? be16(pdu + 3) : 0;
    switch (fc) {
    case FC_READ_COILS:
    case FC_READ_DISCRETE:
    case FC_READ_HOLDING:
    case FC_READ_INPUT:
        return check_read(fc, addr, qty, plen, why);
    case FC_WRITE_COIL:
    case FC_WRITE_COILS:
    case FC_WRITE_REGISTER:
    case FC_WRITE_REGISTERS:
        break;
    default:
        snprintf(why, BT_ERR_LEN, "function %u not supported", fc);
        return BT_MB_EX_ILLEGAL_FUNCTION;
    }
    if (m->o.read_only) {
        snprintf(why, BT_ERR_LEN, "function %u: writes are off (--modbus-read-only)", fc);
        return BT_MB_EX_ILLEGAL_FUNCTION;
    }
    if (fc == FC_WRITE_COIL || fc == FC_WRITE_REGISTER)
        return write_single(m, fc, addr, qty, pdu, plen, why);
    return write_multiple(m, fc, addr, qty, pdu, plen, why);
}

/* Runs one libmodbus reply call (its bytes land in sp[1]) and moves the
 * reply into out. */
static int take_reply(bt_mb *m, int rc, bt_buf *out, char err[BT_ERR_LEN])
{
    if (rc <= 0 || rc > (int)BT_MB_MAX_ADU) {
        if (err)
            bt_fail(err, "libmodbus reply failed: %s",
                     rc < 0 ? modbus_strerror(errno) : "empty");
        return -1;
    }
    uint8_t buf[BT_MB_MAX_ADU];
    size_t got = 0;
    while (got < (size_t)rc) {
        ssize_t n = recv(m->sp[1], buf + got, (size_t)rc - got, MSG_DONTWAIT);
        if (n > 0) {
            got += (size_t)n;
            continue;
        }
        if (n < 0 && errno == EINTR)
            continue;
        if (err)
            bt_fail(err, "reading libmodbus's reply: %s",
                     n == 0 ? "end of file" : strerror(errno));
        return -1;
    }
    return bt_buf_append(out, buf, got, err);
}

static void drain_pair(bt_mb *m)
{
    uint8_t sink[512];
    while (recv(m->sp[1], sink, sizeof sink, MSG_DONTWAIT) > 0)
        ;
}

int bt_mb_serve(bt_mb *m, const uint8_t *adu, size_t len, bt_buf *out, char err[BT_ERR_LEN])
{
    if (len < BT_MB_MBAP_SIZE + 1 || len > BT_MB_MAX_ADU) {
        if (err)
            bt_fail(err, "ADU of %zu bytes", len);
        return -1;
    }
    char why[BT_ERR_LEN] = "";
    m->c.requests++;
    m->c.by_function[adu[7]]++;
    drain_pair(m);
    int ex = check_and_apply(m, adu + BT_MB_MBAP_SIZE, len - BT_MB_MBAP_SIZE, why);
    int rc;
    if (ex) {
        m->c.exceptions++;
        m->c.by_exception[ex & 15]++;
        bt_debug("modbus: tid %u fc %u: exception %d: %s", be16(adu), adu[7], ex, why);
        if (adu[7] >= 0x80) {
            /* 0x80..0xFF are exception codes, never requests; libmodbus would
             * answer fc + 0x80 cut to 8 bits (0x83 -> 0x03, a normal FC03
             * reply in shape), so this one reply is built here: fc | 0x80 */
            uint8_t r[9];
            memcpy(r, adu, 4); /* transaction id, protocol id 0 */
            r[4] = 0;
            r[5] = 3;
            r[6] = adu[6];
            r[7] = adu[7];
            r[8] = (uint8_t)ex;
            return bt_buf_append(out, r, sizeof r, err);
        }
        rc = modbus_reply_exception(m->ctx, adu, (unsigned)ex);
    } else {
        refresh(m);
        rc = modbus_reply(m->ctx, adu, (int)len, m->map);
    }
    return take_reply(m, rc, out, err);
}

/* ---- connections ------------------------------------------------------- */

static size_t pending(const mb_conn *c) { return c->out.len - c->out_off; }

static void on_accept(bt_mb *m, double now)
{
    for (;;) {
        struct sockaddr_storage ss;
        char peer[64];
        int fd = bt_sock_accept(m->lfd, "modbus", now, &m->accept_paused_until, &ss, peer,
                                sizeof peer);
        if (fd < 0)
            return;
        if (!bt_mb_allowed(m->allow, m->nallow, (struct sockaddr *)&ss)) {
            bt_warn("modbus client %s refused: not in --modbus-allow", peer);
            close(fd);
            m->c.rejected++;
            continue;
        }
        if (m->nconns >= m->o.max_clients) {
            bt_warn("modbus client %s refused: %d connected (--modbus-max-clients)", peer,
                    m->nconns);
            close(fd);
            m->c.rejected++;
            continue;
        }
        mb_conn *c = calloc(1, sizeof *c);
        if (!c) {
            bt_warn("modbus client %s refused: out of memory", peer);
            close(fd);
            m->c.rejected++;
            continue;
        }
        bt_sock_nodelay(fd);
        c->fd = fd;
        c->id = ++m->next_id;
        snprintf(c->peer, sizeof c->peer, "%s", peer);
        bt_buf_init(&c->out, BT_MB_OUT_LOW + BT_MB_MAX_ADU);
        c->last_activity = now;
        c->next = m->conns;
        m->conns = c;
        m->nconns++;
        m->c.clients_total++;
        bt_debug("modbus client %llu connected from %s", (unsigned long long)c->id, peer);
    }
}

static void conn_read(bt_mb *m, mb_conn *c, double now)
{
    (void)m;
    if (c->read_eof)
        return;
    size_t got;
    bt_sock_rd r = bt_sock_read(c->fd, c->in, &c->in_len, sizeof c->in, &got);
    if (got > 0)
        c->last_activity = now;
    if (r == BT_SOCK_EOF) {
        c->read_eof = 1;
    } else if (r == BT_SOCK_ERROR) {
        bt_debug("modbus client %llu: read: %s", (unsigned long long)c->id, strerror(errno));
        c->dead = 1;
    }
}

static void conn_write(mb_conn *c, double now)
{
    while (pending(c) > 0) {
        ssize_t n = send(c->fd, c->out.data + c->out_off, pending(c), MSG_NOSIGNAL | MSG_DONTWAIT);
        if (n > 0) {
            c->out_off += (size_t)n;
            c->last_activity = now;
            continue;
        }
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK))
            return;
        bt_debug("modbus client %llu: send: %s", (unsigned long long)c->id, strerror(errno));
        c->dead = 1;
        return;
    }
    c->out.len = 0;
    c->out_off = 0;
    if (c->closing)
        c->dead = 1;
}

/* Serves the whole requests buffered while little output is unsent.
 * Returns 1 if it served any. */
static int conn_process(bt_mb *m, mb_conn *c)
{
    size_t off = 0;
    int served = 0;
    bt_mb_verdict v = BT_MB_NEED_MORE;
    while (!c->closing && !c->dead && pending(c) < BT_MB_OUT_LOW) {
        size_t alen = 0;
        v = bt_mb_frame(c->in + off, c->in_len - off, &alen);
        if (v == BT_MB_NEED_MORE)
            break;
        if (v == BT_MB_FRAME_BAD) {
            const uint8_t *h = c->in + off;
            bt_warn("modbus client %llu (%s): bad MBAP header (protocol id %u, length %u); "
                    "closing",
                    (unsigned long long)c->id, c->peer, be16(h + 2), be16(h + 4));
            m->c.bad_frames++;
            c->closing = 1;
            off = c->in_len;
            break;
        }
        char err[BT_ERR_LEN];
        if (bt_mb_serve(m, c->in + off, alen, &c->out, err) != 0) {
            bt_warn("modbus client %llu (%s): %s; closing", (unsigned long long)c->id, c->peer,
                    err);
            c->dead = 1;
            break;
        }
        served = 1;
        off += alen;
    }
    if (off > 0) {
        memmove(c->in, c->in + off, c->in_len - off);
        c->in_len -= off;
    }
    /* the peer sends nothing more and what is left is no whole request */
    if (c->read_eof && !c->closing && v == BT_MB_NEED_MORE) {
        c->closing = 1;
        c->in_len = 0;
    }
    if (c->closing && pending(c) == 0)
        c->dead = 1;
    return served;
}

static void conn_service(bt_mb *m, mb_conn *c, double now)
{
    for (int round = 0; round < 1000 && !c->dead; round++) {
        int served = conn_process(m, c);
        conn_write(c, now);
        if (!served || pending(c) >= BT_MB_OUT_LOW)
            break;
    }
}

size_t bt_mb_poll_max(const bt_mb *m) { return (size_t)m->nconns + 1; }

size_t bt_mb_poll_fill(bt_mb *m, struct pollfd *pfd, double now, double *deadline)
{
    size_t n = 0;
    if (m->lfd >= 0) {
        if (m->accept_paused_until <= now) {
            pfd[n] = (struct pollfd){m->lfd, POLLIN, 0};
            m->polled[n++] = NULL;
        } else if (*deadline < 0 || m->accept_paused_until < *deadline) {
            *deadline = m->accept_paused_until;
        }
    }
    for (mb_conn *c = m->conns; c && n < m->polled_cap; c = c->next) {
        if (c->dead)
            continue;
        if (m->o.idle_ms > 0) {
            double d = c->last_activity + m->o.idle_ms;
            if (*deadline < 0 || d < *deadline)
                *deadline = d;
        }
        short ev = 0;
        if (!c->read_eof && !c->closing && c->in_len < sizeof c->in)
            ev |= POLLIN;
        if (pending(c))
            ev |= POLLOUT;
        if (!ev)
            continue;
        pfd[n] = (struct pollfd){c->fd, ev, 0};
        m->polled[n++] = c;
    }
    m->npolled = n;
    return n;
}

void bt_mb_poll_done(bt_mb *m, const struct pollfd *pfd, size_t n, double now)
{
    if (n > m->npolled)
        n = m->npolled;
    int accept_ready = 0;
    for (size_t k = 0; k < n; k++) {
        if (!pfd[k].revents)
            continue;
        mb_conn *c = m->polled[k];
        if (!c) {
            accept_ready = 1;
            continue;
        }
        if (pfd[k].revents & POLLNVAL) {
            c->dead = 1;
            continue;
        }
        if (pfd[k].revents & (POLLIN | POLLHUP | POLLERR))
            conn_read(m, c, now);
        if (!c->dead)
            conn_service(m, c, now);
    }
    m->npolled = 0;
    if (accept_ready && m->lfd >= 0)
        on_accept(m, now);
    for (mb_conn *c = m->conns, *nx; c; c = nx) {
        nx = c->next;
        if (!c->dead && m->o.idle_ms > 0 && now - c->last_activity >= m->o.idle_ms) {
            bt_info("modbus client %llu (%s): idle for %d ms; closing", (unsigned long long)c->id,
                    c->peer, m->o.idle_ms);
            m->c.idle_closed++;
            c->dead = 1;
        }
        if (c->dead)
            conn_free(m, c);
    }
}
