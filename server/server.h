/* server.h - the server as a whole: options, the shared struct the loop and
 * the connection code work on, and the one entry point main() calls.
 *
 * Processes: one parent (this loop) and --workers worker processes
 * (pool.h).  The parent is single-threaded; everything below is touched only
 * from its poll loop, and signal handlers only write a byte to a self-pipe.
 *
 * A frame's way: conn.c decodes a RENDER / RENDER_CURRENT into the
 * connection's pending request and appends the connection to the frame
 * queue (one entry per connection at most).  When the pool is free, loop.c
 * takes the queue's head, plans the tiles (frame.h), publishes them on the
 * shared tile board and sends each live worker one FRAME job; the workers
 * pull tiles from the board themselves and answer once each (pool.h).  When
 * every tile is done it merges and shades into the state's last frame, has
 * the workers clear what they wrote, starts the next queued frame, and
 * encodes the FRAME into the connection's output buffer.
 *
 * Fairness: one frame at a time in the pool, connections served round-robin
 * from the queue; a connection's pipelined requests wait behind its own
 * frame, so N busy clients each get every N-th frame.
 */
#ifndef BT_SRV_SERVER_H
#define BT_SRV_SERVER_H

#include <stddef.h>
#include <stdint.h>
#include "proto/proto.h"
#include "server/door.h"
#include "server/flight.h"
#include "server/frame.h"
#include "server/http.h"
#include "server/log.h"
#include "server/metrics.h"
#include "server/modbus.h"
#include "server/pool.h"
#include "server/state.h"

#define BT_SRV_DEFAULT_MAX_CLIENTS 256
#define BT_SRV_OUT_LOW (256u * 1024u)      /* parse the next request only below this much unsent output */
#define BT_SRV_OUT_KEEP (1u << 20)        /* a drained output buffer larger than this is freed; a
                                              freed blob larger than this may be kept as a spare */
#define BT_SRV_SPARES 2                    /* freed blob mappings kept for the next frames: fresh
                                              pages cost a fault each, ~14 us here (90 ms per 4K frame) */
#define BT_SRV_SEND_STALL_MS 30000.0       /* a reader that takes nothing for this long is dropped */
#define BT_SRV_LINGER_MS 1000.0            /* after a fatal error: drain the peer this long, then close */
#define BT_SRV_SHUTDOWN_MS 10000.0         /* on SIGTERM: finish the frame in flight and flush, this long at most */
#define BT_SRV_WORKER_GRACE_MS 2000        /* SIGTERM to the workers, then SIGKILL after this */
#define BT_SRV_ROUND_TIMEOUT_MS 60000.0    /* a worker that has not answered a round for this long
                                              is killed (its tiles are retried, BT_TILE_MAX_TRIES) */
#define BT_SRV_DEFAULT_FRAME_TIMEOUT_MS 60000  /* --frame-timeout: a frame in the pool this long fails */
#define BT_SRV_DEFAULT_IDLE_TIMEOUT_MS 300000  /* --idle-timeout: a silent connection is closed */
#define BT_SRV_MAX_REJECTING 64            /* refused connections kept flushing their ERROR at once */
#define BT_SRV_DEFAULT_REQUEST_TIMEOUT_MS 10000 /* --request-timeout: a begun request must be
                                                   whole within this */
#define BT_SRV_EVICT_MIN_MS 1000.0         /* with every slot taken, a connection whose last whole
                                              request (or connect) is older than this may be
                                              dropped for a new one */

/* A frame plane copied out of the shared planes (or encoded, the depth
 * plane) and shared by every connection still sending it: kept once,
 * however many readers have not taken it, and freed with its last one.
 * Its own mapping, so that freeing it gives the pages back at once. */
typedef struct bt_blob {
    size_t refs;
    size_t len;                      /* bytes of data used */
    size_t map;                      /* bytes mapped */
    uint8_t *data;
} bt_blob;

/* A stretch of a connection's output it does not own: a plane lying in
 * the shared planes (blob NULL), or in a blob it holds a reference to. */
typedef struct bt_seg {
    const uint8_t *p;
    size_t len;
    bt_blob *blob;
} bt_seg;
#define BT_SRV_SEGS 3                /* a FRAME's RGB plane (or runs), depth and linear planes */

typedef struct bt_srv_opts {
    const char *bind;          /* --bind, default 127.0.0.1 */
    int port;                  /* --port, default BT_DEFAULT_PORT; 0 picks a free one */
    const char *port_file;     /* --port-file, NULL for none */
    int workers;               /* --workers, default: online cores */
    int cpu_affinity;          /* --cpu-affinity auto (1, default) | none (0): pin workers */
    uint64_t max_pixels;       /* --max-pixels */
    int max_clients;           /* --max-clients */
    int frame_timeout_ms;      /* --frame-timeout: deadline of a frame in the pool; 0 none */
    int idle_timeout_ms;       /* --idle-timeout: close a connection silent this long; 0 never */
    int request_timeout_ms;    /* --request-timeout: a request begun must be whole within this;
                                  0 never */
    uint64_t max_output_bytes; /* --max-output-bytes: unsent output of all connections; 0: sized
                                  to the machine at start */
    size_t token_len;          /* --token-file: 0 = no token; else RENDER, RENDER_CURRENT and */
    uint8_t token[BT_MAX_TOKEN]; /* SET_SCENE need a HELLO carrying these bytes (zero-padded) */
    const char *user;          /* --user: drop to this user after binding (when root) */
    int modbus;                /* the Modbus door (modbus.h); 0 with --no-modbus */
    int modbus_port_set;       /* --modbus-port given: failing to bind it is fatal */
    bt_mb_opts mb;             /* --modbus-bind, --modbus-port, --modbus-allow, ... */
    int http;                  /* the HTTP door (http.h); 0 with --no-http */
    bt_http_opts web;          /* --http-bind, --http-port, --http-max-clients, ... */
} bt_srv_opts;

/* Connection states. */
typedef enum bt_cstate {
    BT_CS_READY = 0,   /* parsing requests */
    BT_CS_FRAME = 1,   /* a RENDER is queued or in the pool; later requests wait */
    BT_CS_WAIT = 2,    /* a WAIT_SCENE is held */
    BT_CS_CLOSING = 3, /* flush the output (ends with a fatal ERROR or EOF), then linger */
    BT_CS_LINGER = 4,  /* output shut down; discard input until EOF or the deadline */
    BT_CS_DEAD = 5,    /* to be freed by the loop */
} bt_cstate;

typedef struct bt_client {
    struct bt_client *prev, *next;   /* all clients */
    struct bt_client *qnext;         /* frame queue */
    int fd;
    uint64_t id;
    char peer[64];
    bt_cstate state;
    int read_eof;                    /* the peer shut down its side */
    int queued;                      /* in the frame queue */
    int authed;                      /* its HELLO carried the server's token */
    int refused;                     /* over --max-clients: only flushes its ERROR BUSY */
    double last_active;              /* last byte read, or last reply fully sent (idle clock) */
    double req_t0;                   /* when the first byte of the request in `in` came */
    double last_request;             /* when its last whole request was parsed (or it connected) */
    int evicted;                     /* dropped to make room for a new connection (dead soon) */
    int close_req;                   /* its last request carried CLOSE: so does the reply */

    uint8_t in[BT_HDR_SIZE + BT_MAX_REQUEST]; /* one whole request always fits */
    size_t in_len;
    bt_buf out;                      /* max: one max frame + BT_SRV_OUT_LOW + slack */
    size_t out_off;                  /* bytes of out already written */
    /* A FRAME's planes sent from where they lie instead of copied into out:
     * the stream is out[0, ext_at), then seg[seg_i] from seg_off, the
     * segments after it, then out[ext_at, out.len).  The RGB plane (or its
     * runs) lies in the state's last frame until that plane set is to be
     * painted again, when it moves to a blob shared by every connection
     * still sending it (bt_server_detach_frames); the depth plane is
     * encoded once per frame into a blob its readers share. */
    bt_seg seg[BT_SRV_SEGS];
    int nseg, seg_i;                 /* nseg 0: none */
    size_t seg_off, ext_at;
    double last_progress;            /* last time a write took bytes, or out became non-empty */
    double deadline;                 /* WAIT: reply time; LINGER: close time */
    double send_t0;                  /* > 0: a FRAME is in out, appended at this time */

    /* the request being served in BT_CS_FRAME / BT_CS_WAIT */
    uint8_t req_type;
    uint32_t rid, want, generation;
    bt_scene scene;
    double t_req;                    /* when it was parsed */
} bt_client;

typedef struct bt_counters {
    uint64_t frames, errors, requests, clients_total, bytes_in, bytes_out, tiles;
    uint64_t rejected, dropped_slow;
    uint64_t idle_closed, frame_timeouts, auth_refused;
    uint64_t slow_request, evicted, dropped_output;
} bt_counters;

typedef struct bt_server {
    bt_srv_opts o;
    bt_limits lim;
    int lfd;
    char listen_addr[80];            /* "127.0.0.1:7878" */
    int port;
    int sig_r, sig_w;                /* self-pipe */
    double t_start;

    bt_pool pool;
    bt_state state;

    bt_client *clients;
    int nclients;                    /* in the list, the refused ones included */
    int n_ext;                       /* clients with segments (bt_client.seg) */
    /* unsent output, all connections together (--max-output-bytes): their
       buffers, the blobs and the spares */
    uint64_t max_output;             /* the budget */
    size_t blob_bytes;               /* mapped by live blobs */
    bt_blob *depth_blob;             /* the last frame's depth plane, encoded (one reference) */
    uint64_t depth_blob_frame;       /* c.frames when it was made */
    struct { uint8_t *data; size_t map; } bspare[BT_SRV_SPARES]; /* blob mappings kept */
    int nrefused;                    /* of them, refused (over --max-clients), flushing */
    int nevicted;                    /* of them, evicted and not freed yet */
    uint64_t next_id;
    bt_client *qhead, *qtail;        /* frame queue, round-robin over connections */

    bt_flight fl;                    /* the frame in the pool (flight.h) */
    int mb_prev;                     /* the last frame started was the coil's: the queue goes next */
    uint16_t last_error;             /* bt_errcode of the last failed frame; 0 after a good one */
    uint32_t frame_seq;
    size_t scratch_ready;            /* entries of the pool's merge scratch known to hold EMPTY */
    int ncpu;                        /* online cores, at start */
    /* how fast each shader went, by slot, the parent's last: the weights
       of the next frames' split (bt_shade_rate, frame.h); this frame's
       band cost of each (0: none) and its area to shade */
    bt_shade_rate shade_rate[BT_POOL_MAX_WORKERS + 1];

    /* last frame's stage times: dispatch, render, merge, shade, send, total (ms) */
    double stage_ms[6];
    bt_counters c;

    int more;                        /* some client has requests left to serve: poll(0) */
    double accept_paused_until;      /* after EMFILE: let the listener rest */
    int stopping;                    /* SIGINT/SIGTERM seen */
    double stop_deadline;
    size_t max_frame_bytes;          /* the largest FRAME message for --max-pixels */
    bt_mb *mb;                       /* the Modbus door; NULL when off */
    bt_door doors[BT_SRV_MAX_DOORS]; /* the other doors the loop runs (door.h) */
    int ndoors;
    /* the HTTP door (http.h), one of the doors: NULL when off; its frames
       alternate with the queue like the Modbus coil's */
    bt_http *http;
    int fr_http, http_prev;
    bt_metrics met;                  /* what /metrics shows beyond the counters */
} bt_server;

/* The largest FRAME message for max_pixels: header, fixed fields,
 * statistics, RGB and depth planes. */
static inline size_t bt_srv_max_frame_bytes(uint64_t max_pixels)
{
    return BT_HDR_SIZE + BT_FRAME_FIXED_SIZE + BT_STATS_WIRE_SIZE +
           (size_t)max_pixels * (3 + sizeof(float));
}

/* Runs the server until SIGINT/SIGTERM.  Returns the process exit code. */
int bt_server_run(const bt_srv_opts *o);

/* ---- conn.c: connections, their buffers and their requests ------------- */

bt_client *bt_client_new(bt_server *s, int fd, const char *peer);
/* Closes the socket, takes the client off every list, frees it.  A frame in
 * flight for it is cancelled. */
void bt_client_free(bt_server *s, bt_client *c);
/* Reads what the socket has (bounded by the input buffer). */
void bt_client_on_read(bt_server *s, bt_client *c);
/* Writes what the output buffer holds. */
void bt_client_on_write(bt_server *s, bt_client *c);
/* Parses and serves buffered requests while the state allows it. */
void bt_client_process(bt_server *s, bt_client *c);
/* Appends an ERROR; a fatal code moves the client to BT_CS_CLOSING. */
void bt_client_error(bt_server *s, bt_client *c, uint32_t rid, uint16_t code, const char *fmt, ...)
    __attribute__((format(printf, 5, 6)));
/* Queues ERROR BUSY (why) with CLOSE: c is flushed, drained briefly, closed. */
void bt_client_refuse(bt_server *s, bt_client *c, const char *why);
/* Replies to a held WAIT_SCENE with the current scene. */
void bt_client_wake(bt_server *s, bt_client *c);
/* Frees c's drained output buffer if it is big (small buffers stay with
 * the connection). */
void bt_client_shed(bt_server *s, bt_client *c);
/* Unsent output bytes (the segments' included). */
size_t bt_client_pending(const bt_client *c);
/* Copies what c has left of its segments (if any) into its output buffer,
 * in place in the stream.  0, or -1 (no memory: c is marked dead). */
int bt_client_detach(bt_server *s, bt_client *c);
/* Lets go of the server's reference to the last frame's encoded depth
 * plane (a new frame is the last one now). */
void bt_server_forget_depth(bt_server *s);
/* Output memory in use: every live connection's buffer, the blobs and the
 * spares. */
uint64_t bt_server_output_bytes(const bt_server *s);
/* Makes room for `extra` more bytes of output under --max-output-bytes:
 * spares go first, then the connection holding the most unsent output
 * (what it shares with others counted in part), while it holds more than
 * its share (the budget over the connections with output unsent), is
 * dropped with a log line.  self (may be NULL) is about to get the extra
 * bytes, and may be the one dropped.  Returns 0, or -1 if self was. */
int bt_server_output_fit(bt_server *s, size_t extra, bt_client *self);
/* Poll events wanted for c (0: none). */
short bt_client_events(const bt_server *s, const bt_client *c);
/* Encodes FRAME of the state's last frame for c's request.  The RGB plane
 * is not copied: c sends it from the state's last frame (bt_client.seg). */
int bt_server_reply_frame(bt_server *s, bt_client *c, uint32_t rid, uint32_t want);
/* Every client's external plane that lies in plane set `set` (its RGB
 * plane or its runs) copied into a blob or the client's own buffer: call
 * before that set is painted again.  Clients sending from the other set
 * keep sending from it. */
void bt_server_detach_frames(bt_server *s, const bt_planes *set);

/* ---- loop.c: the queue, the frame in flight, the doors, STATS --------- */

/* Adds a door to the loop (door.h).  0, or -1 when BT_SRV_MAX_DOORS are in. */
int bt_server_add_door(bt_server *s, const bt_door *d);
/* c (the frame's client) is going away: the frame in flight for it, if
 * any, is cancelled (its running tiles settle, nobody is answered). */
void bt_server_cancel_frame(bt_server *s, const bt_client *c, const char *why);

/* Puts c (in BT_CS_FRAME with its request filled) at the queue's tail. */
void bt_server_enqueue(bt_server *s, bt_client *c);
/* Removes c from the queue if it is there. */
void bt_server_dequeue(bt_server *s, bt_client *c);
/* Text of STATS into kv (cap entries); returns the count. */
uint32_t bt_server_stats(const bt_server *s, bt_stat_kv *kv, uint32_t cap);

/* ---- httpdoor.c: the HTTP door wired to the server -------------------- */

/* Opens the door (s->http) with its /metrics and /healthz over s.  The
 * default port taken is not fatal (a second server here): the server runs
 * without the door, as with Modbus.  0, or -1 with err. */
int bt_server_open_http(bt_server *s, char err[BT_ERR_LEN]);

#endif
