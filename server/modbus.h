/* modbus.h - the Modbus TCP door: a register map over the server's current
 * scene and status, served from the server's one poll() loop
 * (spec and register map: proto/MODBUS.md).
 *
 * Who reads the sockets.  This module does, never libmodbus: libmodbus's
 * modbus_receive blocks on a partial frame, and its reply path sleeps and
 * flushes on a bad request.  Each connection has a bounded input buffer;
 * bt_mb_frame checks the MBAP header (protocol id 0, 2 <= length <= 254)
 * without blocking and says when one whole ADU is buffered; bt_mb_serve
 * validates the request completely (function code, quantity, address range,
 * half-float writes, values) and answers a bad one with
 * modbus_reply_exception (no sleep).  Only a request that cannot fail is
 * handed to modbus_reply, whose reply libmodbus writes into a private
 * socketpair that this module drains into the connection's output buffer.
 *
 * Writes.  A write is decoded into a candidate scene (the current scene with
 * the written fields replaced), validated with bt_scene_validate against the
 * server's limits and made current with bt_state_set_scene (which bumps the
 * generation) in one step, so one FC16 is atomic; a write that changes no
 * field leaves the generation alone.
 *
 * The "render now" coil.  Writing 1 asks for a render of the current scene.
 * The loop takes the request with bt_mb_take_render when the pool is free,
 * renders it through the normal frame path (the frame becomes the server's
 * last frame) and reports with bt_mb_render_done.  The coil reads 1 from the
 * write until that report.
 *
 * Status convention: 0 / -1 with char err[BT_ERR_LEN] (may be NULL).
 */
#ifndef BT_SRV_MODBUS_H
#define BT_SRV_MODBUS_H

#include <poll.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/socket.h>

#include "proto/proto.h"
#include "server/state.h"

/* ---- defaults and caps ------------------------------------------------ */

#define BT_MB_DEFAULT_PORT 1502        /* 502 needs root */
#define BT_MB_DEFAULT_MAX_CLIENTS 32   /* --modbus-max-clients */
#define BT_MB_DEFAULT_IDLE_MS 60000    /* --modbus-idle-timeout (ms): no traffic this long, closed */
#define BT_MB_MAX_ALLOW 32             /* CIDR entries in --modbus-allow */

#define BT_MB_MBAP_SIZE 7u             /* transaction id, protocol id, length, unit id */
#define BT_MB_MIN_LENGTH 2u            /* MBAP length field: unit id + function code at least */
#define BT_MB_MAX_LENGTH 254u          /* unit id + the largest PDU (253) */
#define BT_MB_MAX_ADU (6u + BT_MB_MAX_LENGTH) /* 260 bytes */
#define BT_MB_IN_CAP 4096u             /* input buffer per connection (pipelined requests) */
#define BT_MB_OUT_LOW 4096u            /* the next request is served only below this much unsent */

/* ---- the register map (wire addresses, 0-based; proto/MODBUS.md) ------- */

/* Holding registers (4xxxx): the current scene.  Floats take two registers,
 * high word first (ABCD). */
enum {
    BT_MB_HR_EYE = 0,        /* eye x, y, z at 0, 2, 4 */
    BT_MB_HR_TARGET = 6,     /* 6, 8, 10 */
    BT_MB_HR_UP = 12,        /* 12, 14, 16 */
    BT_MB_HR_FOV = 18,
    BT_MB_HR_R = 20,         /* major radius */
    BT_MB_HR_RMINOR = 22,    /* minor radius r */
    BT_MB_HR_CENTER = 24,    /* 24, 26, 28 */
    BT_MB_HR_AXIS = 30,      /* 30, 32, 34 */
    BT_MB_HR_LIGHT = 36,     /* 36, 38, 40 */
    BT_MB_HR_FLOAT_END = 42, /* registers below this are float halves */
    BT_MB_HR_RED = 42,
    BT_MB_HR_GREEN = 43,
    BT_MB_HR_BLUE = 44,
    BT_MB_HR_WIDTH = 45,
    BT_MB_HR_HEIGHT = 46,
    BT_MB_HR_METHOD = 47,    /* bt_method */
    BT_MB_HR_POLICY = 48,    /* bt_policy (added after the map) */
    BT_MB_HR_AA = 49,        /* anti-aliasing level 1..BT_MAX_AA (added) */
    BT_MB_HR_COUNT = 50
};

/* Input registers (3xxxx): status, read only. */
enum {
    BT_MB_IR_STATUS = 0,         /* BT_MB_STATUS_* */
    BT_MB_IR_FRAMES = 1,         /* u32, 1-2 */
    BT_MB_IR_RENDER_US = 3,      /* u32, 3-4 */
    BT_MB_IR_LAST_ERROR = 5,     /* bt_errcode of the last failed frame, 0 none */
    BT_MB_IR_WORKERS = 6,
    BT_MB_IR_CLIENTS = 7,        /* binary + Modbus connections */
    BT_MB_IR_GENERATION = 8,     /* u32, 8-9 */
    /* added after the map */
    BT_MB_IR_LAST_GEN = 10,      /* u32, 10-11: generation of the last frame (0: none / explicit RENDER) */
    BT_MB_IR_LAST_WIDTH = 12,    /* last frame's size, 0 if none */
    BT_MB_IR_LAST_HEIGHT = 13,
    BT_MB_IR_MB_CLIENTS = 14,    /* Modbus connections alone */
    BT_MB_IR_FLAGS = 15,         /* BT_MB_FLAG_* */
    BT_MB_IR_COUNT = 16
};

#define BT_MB_STATUS_IDLE 0
#define BT_MB_STATUS_RENDERING 1
#define BT_MB_STATUS_ERROR 2

#define BT_MB_FLAG_READ_ONLY 0x1u /* input register 15: --modbus-read-only */

/* Coils (0xxxx) and discrete inputs (1xxxx). */
#define BT_MB_COIL_RENDER 0
#define BT_MB_COIL_COUNT 1
#define BT_MB_DI_BUSY 0
#define BT_MB_DI_COUNT 1

/* Exception codes this door sends. */
#define BT_MB_EX_ILLEGAL_FUNCTION 0x01 /* unsupported function code; any write when read-only */
#define BT_MB_EX_ILLEGAL_ADDRESS 0x02  /* outside the map; a write to half a float */
#define BT_MB_EX_ILLEGAL_VALUE 0x03    /* bad quantity or byte count; a value the scene refuses */

/* ---- float helpers ---------------------------------------------------- */

/* IEEE-754 float32, high word first (ABCD): 123456.0f -> 0x47F1 0x2000.
 * (libmodbus 3.1.6's modbus_set_float_abcd swaps the bytes; not used.) */
void bt_mb_put_f32(uint16_t r[2], float f);
float bt_mb_get_f32(const uint16_t r[2]);

/* ---- MBAP framing ----------------------------------------------------- */

typedef enum bt_mb_verdict {
    BT_MB_NEED_MORE = 0, /* not yet one whole ADU */
    BT_MB_FRAME_OK = 1,  /* *adu_len bytes at the start are one request */
    BT_MB_FRAME_BAD = 2, /* protocol id not 0 or length out of 2..254: no way to resync, close */
} bt_mb_verdict;

/* Looks at what is buffered (len bytes); reads only the first 7 for the verdict. */
bt_mb_verdict bt_mb_frame(const uint8_t *in, size_t len, size_t *adu_len);

/* ---- allowlist -------------------------------------------------------- */

typedef struct bt_mb_cidr {
    int family;        /* AF_INET or AF_INET6 */
    uint8_t addr[16];  /* network byte order; 4 bytes used for AF_INET */
    int prefix;        /* bits */
} bt_mb_cidr;

/* "CIDR[,CIDR...]", each "ADDR" or "ADDR/BITS", IPv4 or IPv6.  Fills out
 * (cap entries) and *n.  0, or -1 with err. */
int bt_mb_allow_parse(const char *spec, bt_mb_cidr *out, int cap, int *n, char err[BT_ERR_LEN]);
/* 1 if n == 0 (no list: everyone) or sa matches an entry.  An IPv4-mapped
 * IPv6 peer (::ffff:a.b.c.d) is matched as the IPv4 address. */
int bt_mb_allowed(const bt_mb_cidr *list, int n, const struct sockaddr *sa);

/* ---- the door --------------------------------------------------------- */

/* What the input registers show that only the server knows; the loop fills
 * it on request (bt_mb_status_fn), so it is fresh for every request. */
typedef struct bt_mb_status {
    int rendering;          /* a frame is in the pool (either door) */
    uint16_t last_error;    /* bt_errcode of the last failed frame; 0 after a good one */
    uint64_t frames;        /* frames rendered since start (both doors) */
    double last_render_ms;  /* request to shaded frame, of the last frame */
    int workers_alive;
    int proto_clients;      /* binary-protocol connections */
    int has_last;           /* a last frame exists */
    uint32_t last_generation, last_width, last_height;
} bt_mb_status;

typedef void (*bt_mb_status_fn)(void *ctx, bt_mb_status *out);

typedef struct bt_mb_opts {
    const char *bind;     /* --modbus-bind, default 127.0.0.1 */
    int port;             /* --modbus-port, default BT_MB_DEFAULT_PORT; 0 picks a free one */
    const char *allow;    /* --modbus-allow, NULL: everyone who can reach bind */
    int read_only;        /* --modbus-read-only: every write gets exception 01 */
    int max_clients;      /* --modbus-max-clients; over it, a connection is closed at accept */
    int idle_ms;          /* --modbus-idle-timeout; 0: never */
} bt_mb_opts;

/* Defaults for every field. */
void bt_mb_opts_default(bt_mb_opts *o);

typedef struct bt_mb bt_mb;

/* The door over st (not owned; must outlive it).  status/ctx may be NULL
 * (then the status registers read as zeros).  Opens no socket yet: unit
 * tests drive bt_mb_serve directly.  NULL with err on failure (bad
 * --modbus-allow, out of memory, libmodbus refused). */
bt_mb *bt_mb_new(const bt_mb_opts *o, bt_state *st, bt_mb_status_fn status, void *ctx,
                 char err[BT_ERR_LEN]);
/* Closes every connection and the listener, frees m (NULL is fine). */
void bt_mb_free(bt_mb *m);

/* Binds and listens (non-blocking).  0, or -1 with err and errno from the
 * failing call (EADDRINUSE: the port is taken). */
int bt_mb_listen(bt_mb *m, char err[BT_ERR_LEN]);
/* The bound port (after bt_mb_listen), e.g. for the port file's modbus= line. */
int bt_mb_port(const bt_mb *m);
/* "127.0.0.1:1502" */
const char *bt_mb_addr(const bt_mb *m);
/* Stops accepting (shutdown); connections stay until freed. */
void bt_mb_stop_listening(bt_mb *m);
/* Modbus connections open. */
int bt_mb_nclients(const bt_mb *m);

/* Serves one whole ADU (as bt_mb_frame cut it): appends exactly one reply
 * (a normal response or an exception) to out.  0, or -1 with err if the
 * reply could not be built (the connection should be closed). */
int bt_mb_serve(bt_mb *m, const uint8_t *adu, size_t len, bt_buf *out, char err[BT_ERR_LEN]);

/* ---- the poll loop's side --------------------------------------------- */

/* Most pollfd entries bt_mb_poll_fill may write. */
size_t bt_mb_poll_max(const bt_mb *m);
/* Writes the listener's and the connections' entries into pfd (room for
 * bt_mb_poll_max) and returns their count; lowers *deadline (ms on the
 * bt_now_ms clock, -1 for none) to the next idle timeout. */
size_t bt_mb_poll_fill(bt_mb *m, struct pollfd *pfd, double now, double *deadline);
/* Given the same n entries back with revents: accepts, reads, serves,
 * writes, applies idle timeouts and frees closed connections. */
void bt_mb_poll_done(bt_mb *m, const struct pollfd *pfd, size_t n, double now);

/* 1 once for every "render now" write not yet taken (the loop then renders
 * the current scene); 0 when there is none. */
int bt_mb_take_render(bt_mb *m);
/* The taken render finished (ok) or failed: the coil clears unless another
 * render was asked for meanwhile. */
void bt_mb_render_done(bt_mb *m, int ok);

/* Counters for STATS. */
typedef struct bt_mb_counters {
    uint64_t requests, exceptions, writes, renders, clients_total, rejected, bad_frames, idle_closed;
    uint64_t by_function[256];  /* requests by function code (/metrics) */
    uint64_t by_exception[16];  /* exceptions sent by code */
} bt_mb_counters;
const bt_mb_counters *bt_mb_counts(const bt_mb *m);

#endif
