/* http.h - the HTTP door: live view and monitoring over HTTP/1.1 on the
 * server's one poll loop (server/HTTP.md has the routes and the bounds).
 *
 * libmicrohttpd parses the requests.  It runs with no thread of its own:
 * in epoll mode its one epoll descriptor goes into the loop's poll set
 * (bt_http_poll_fill) and MHD_run serves what is ready (bt_http_poll_done),
 * its timeout folded into the loop's deadline.  A request that waits for
 * a frame is suspended (MHD_suspend_connection) and resumed when it is done.
 *
 * Frames.  The door asks the loop for frames as the Modbus render coil
 * does: bt_http_take_render hands the loop a scene when the pool is free,
 * and bt_http_render_done gets the shaded frame (or the failure) back.  Two
 * kinds: a snapshot (/frame.png, /frame.jpg: the current scene with the
 * query's overrides, encoded for that request alone) and a stream frame
 * (the current scene, wanted while /stream.mjpg has viewers and the scene
 * generation differs from the last stream frame's, at most --http-max-fps
 * a second).  A stream frame is JPEG-encoded once into one part that every
 * viewer sends from; a viewer that has sent its part takes the newest one
 * (never a queue: a slow viewer skips frames), or waits suspended.
 *
 * Status convention: 0 / -1 with char err[BT_ERR_LEN].
 */
#ifndef BT_SRV_HTTP_H
#define BT_SRV_HTTP_H

#include <poll.h>
#include <stddef.h>
#include <stdint.h>

#include "proto/proto.h"
#include "server/state.h"

#define BT_HTTP_DEFAULT_PORT 7880
#define BT_HTTP_DEFAULT_MAX_CLIENTS 64  /* --http-max-clients */
#define BT_HTTP_DEFAULT_MAX_FPS 30      /* --http-max-fps */
#define BT_HTTP_TIMEOUT_S 10            /* a connection that moves no byte this long is closed */
#define BT_HTTP_MEMORY 32768            /* per connection: request line, headers, buffers */
#define BT_HTTP_MAX_SNAPSHOTS 16        /* snapshots waiting for the pool; more get 503 */

typedef struct bt_http_opts {
    const char *bind;  /* --http-bind, default 127.0.0.1 */
    int port;          /* --http-port, default BT_HTTP_DEFAULT_PORT; 0 picks a free one */
    int port_set;      /* --http-port given: failing to bind it is fatal */
    int max_clients;   /* --http-max-clients */
    int max_fps;       /* --http-max-fps, 1..1000 */
    int read_only;     /* --http-read-only: PUT /scene gets 405 */
} bt_http_opts;

void bt_http_opts_default(bt_http_opts *o);

/* What the door needs from the server; the callbacks get ctx. */
typedef struct bt_http_host {
    bt_state *st;                    /* the scene and its generation (not owned) */
    const uint8_t *token;            /* BT_MAX_TOKEN bytes, zero-padded; token_len 0: none */
    size_t token_len;
    void *ctx;
    char *(*metrics)(void *ctx, size_t *len);  /* the /metrics page, malloc'd */
    int (*healthy)(void *ctx, char *why, size_t cap); /* 1: up; why says what either way */
} bt_http_host;

typedef struct bt_http bt_http;

bt_http *bt_http_new(const bt_http_opts *o, const bt_http_host *host, char err[BT_ERR_LEN]);
/* Stops the door (on SIGTERM): every suspended request resumed, the
 * daemon stopped, which closes the listener and every connection (a
 * snapshot waiting for its frame gets no reply).  h stays: its calls do
 * nothing from then on. */
void bt_http_stop(bt_http *h);
/* bt_http_stop, then frees h (NULL is fine). */
void bt_http_free(bt_http *h);
/* Binds, listens and starts the daemon.  -1 with err and errno
 * (EADDRINUSE: the port is taken). */
int bt_http_listen(bt_http *h, char err[BT_ERR_LEN]);
int bt_http_port(const bt_http *h);
const char *bt_http_addr(const bt_http *h);   /* "127.0.0.1:7880" */

/* The poll loop's side: at most one entry (the epoll descriptor); lowers
 * *deadline to libmicrohttpd's timeout and to the next stream frame's time. */
size_t bt_http_poll_fill(bt_http *h, struct pollfd *pfd, double now, double *deadline);
void bt_http_poll_done(bt_http *h, const struct pollfd *pfd, size_t n, double now);

/* 1 with *scene and *generation (0: a scene with overrides) filled when the
 * door wants a frame now; 0 otherwise.  One frame of the door at a time. */
int bt_http_take_render(bt_http *h, double now, bt_scene *scene, uint32_t *generation);
/* The frame taken: f is the shaded frame (read now, not kept), or NULL
 * when it failed with bt_errcode code and message err. */
void bt_http_render_done(bt_http *h, const bt_frame *f, uint16_t code, const char *err);

typedef struct bt_http_counters {
    uint64_t requests;
    uint64_t by_code[600];    /* responses by status code */
    uint64_t stream_parts;    /* parts encoded for /stream.mjpg */
    uint64_t stream_skipped;  /* parts a viewer never sent because a newer one came */
    uint64_t snapshots;       /* frames rendered for /frame.* */
    int connections;          /* open now */
    int viewers;              /* /stream.mjpg responses open now */
    double jpeg_ms;           /* the last stream part's encode time */
} bt_http_counters;
const bt_http_counters *bt_http_counts(const bt_http *h);

#endif
