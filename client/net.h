/* net.h - the client side of the binary protocol (proto/PROTOCOL.md).
 *
 * A bt_conn is one blocking TCP connection to a btserver.  Every call sends
 * one request and waits for its reply, up to the connection's timeout.  On a
 * server ERROR reply the call returns -1 and err reads
 *     "server error <code> (<NAME>): <message>"
 * so btclient can print it as it is.  The rendering call returns the same
 * bt_frame the in-process path fills (worker/render.h).
 */
#ifndef BT_CLIENT_NET_H
#define BT_CLIENT_NET_H

#include <signal.h>
#include <stddef.h>
#include <stdint.h>
#include "worker/render.h"

typedef struct bt_conn bt_conn;

/* What a RENDER asks the server for, beyond the RGB8 plane.  The plane
 * travels run-coded (a tenth of the bytes for a torus on black) unless
 * BT_WANT_RAW; either way the caller gets the same pixels. */
#define BT_WANT_DEPTH 0x1u /* the float32 depth plane */
#define BT_WANT_STATS 0x2u /* per-frame statistics */
#define BT_WANT_RAW 0x4u   /* the RGB plane as raw bytes on the wire (for measuring) */
/* out holds the frame this connection returned last, unmodified (or is
 * all zero): its RGB plane is decoded over in place when the size matches,
 * writing only what can differ, as bt_renderer rewrites only what changed.
 * For a caller rendering frame after frame; out is freed and refilled like
 * any other frame when the size changes, and left as it was (its pixels
 * unknown) when the call fails. */
#define BT_WANT_OVER 0x8u
/* The frame's linear planes (bt_frame lin and alpha: the shading's values
 * before rounding, and coverage) as the server shaded them, (PROTOCOL.md 6.6): what an EXR keeps. */
#define BT_WANT_LINEAR 0x10u

/* The server's per-frame statistics (FRAME message). */
typedef struct bt_remote_stats {
    double dispatch_ms, render_ms, merge_ms, shade_ms, total_ms; /* server side */
    uint64_t samples, covered;
    uint32_t tiles, workers;
    uint32_t generation; /* scene generation the frame was rendered from */
} bt_remote_stats;

/* host_port: "HOST", "HOST:PORT" or "[V6]:PORT"; the default port is the
 * protocol's (PROTOCOL.md).  timeout_ms bounds connect and every reply
 * (0: no bound).  Performs the version handshake if the protocol has one. */
bt_conn *bt_conn_open(const char *host_port, int timeout_ms, char err[BT_ERR_LEN]);
/* The same, the HELLO carrying token (token_len bytes, at most
 * BT_MAX_TOKEN; 0: none) for a token-protected server.  The caller reads
 * the token (bt_token_read, proto/token.h); only the HELLO holds a copy. */
bt_conn *bt_conn_open_token(const char *host_port, int timeout_ms, const uint8_t *token,
                            size_t token_len, char err[BT_ERR_LEN]);
void bt_conn_close(bt_conn *c);
/* 1 while c can take another request; 0 once the stream is gone or out of
 * step (the server closed it, a timeout, a fatal ERROR): a caller that
 * wants to go on must open a new connection. */
int bt_conn_alive(const bt_conn *c);

/* 0 if host_port is an address bt_conn_open would accept (the syntax and a
 * port in 1..65535; nothing is resolved), else -1 with err saying why. */
int bt_addr_check(const char *host_port, char err[BT_ERR_LEN]);

/* Once *flag is nonzero, a wait that a signal interrupts (connect, send,
 * reply) fails with "interrupted" instead of going on.  NULL: none. */
void bt_net_set_cancel(const volatile sig_atomic_t *flag);

int bt_conn_ping(bt_conn *c, char err[BT_ERR_LEN]);

/* Renders s on the server.  out is filled like bt_render_frame's (depth only
 * with BT_WANT_DEPTH, else NULL); rs (may be NULL) with BT_WANT_STATS. */
int bt_conn_render(bt_conn *c, const bt_scene *s, unsigned want, bt_frame *out,
                   bt_remote_stats *rs, char err[BT_ERR_LEN]);
/* Renders the server's current scene (RENDER_CURRENT). */
int bt_conn_render_current(bt_conn *c, unsigned want, bt_frame *out, bt_remote_stats *rs,
                           char err[BT_ERR_LEN]);

/* The server's current scene and its generation. */
int bt_conn_get_scene(bt_conn *c, bt_scene *s, uint32_t *generation, char err[BT_ERR_LEN]);
/* Replaces the current scene (validated by the server); *generation gets the new one. */
int bt_conn_set_scene(bt_conn *c, const bt_scene *s, uint32_t *generation, char err[BT_ERR_LEN]);

/* Blocks until the server's scene generation differs from `known` or
 * timeout_ms passes (the server holds the request; no polling).  Returns 1
 * and sets *generation on a change, 0 on timeout, -1 on error. */
int bt_conn_wait_scene(bt_conn *c, uint32_t known, int timeout_ms, uint32_t *generation,
                       char err[BT_ERR_LEN]);

/* Server counters as text, one "name value" pair per line, NUL-terminated
 * (truncated to cap).  Includes the protocol version. */
int bt_conn_stats(bt_conn *c, char *text, size_t cap, char err[BT_ERR_LEN]);

#endif
