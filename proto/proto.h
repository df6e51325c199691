/* proto.h - the wire: one codec for server and client (spec: proto/PROTOCOL.md).
 *
 * Every message is a 16-byte header followed by `len` payload bytes.  All
 * integers are big-endian on the wire and every float is an IEEE-754 value
 * sent as its big-endian bit pattern; bytes are converted exactly once, in
 * the get/put helpers of proto.c, so no caller ever sees wire order.
 *
 * Reading: a receiver buffers bytes, calls bt_hdr_parse on what it has, and
 * only once it holds BT_HDR_SIZE + h.len bytes hands the payload to the
 * bt_dec_* function of h.type.  bt_hdr_parse bounds h.len by a hard per-type
 * cap before anyone allocates for it.
 *
 * Writing: bt_enc_* append one whole message (header and payload) to a
 * bt_buf, a growable buffer that refuses to grow past its own cap.
 *
 * Status convention: 0 on success, -1 on failure with a one-line message in
 * the caller's char err[BT_ERR_LEN] (err may be NULL).  bt_hdr_parse is the
 * one exception: it returns a bt_parse verdict (below).
 */
#ifndef BT_PROTO_H
#define BT_PROTO_H

#include <stddef.h>
#include <stdint.h>

#include "worker/render.h"
#include "worker/scene.h"

/* ---- constants ------------------------------------------------------- */

#define BT_PROTO_MAGIC 0x42545250u /* "BTRP" as the first four bytes of every message */
/* The release of btserver and btclient, which both print with --version. */
#define BT_VERSION "0.1.0"
#define BT_PROTO_VERSION 4u        /* the version this codec speaks (header byte 4) */
/* The oldest version this codec accepts.  Version 2 added the object list
 * to every scene, version 3 its anti-aliasing level (scene byte 181), and
 * version 4 the linear plane of a FRAME (want and planes bit 0x8).  A
 * version 3 peer is still served: a server answers it in headers of its own
 * version (bt_buf.version) and refuses it the linear bit, which is all that
 * differs; an older peer is refused with ERROR BAD_VERSION (whose layout is
 * frozen, so it can read why) rather than shown a scene without objects. */
#define BT_PROTO_MIN_VERSION 3u
/* The first version with the linear plane (BT_OUT_LINEAR). */
#define BT_PROTO_LINEAR_VERSION 4u
#define BT_DEFAULT_PORT 7878       /* TCP port when "HOST" carries none */

#define BT_HDR_SIZE 16u /* bytes of the fixed header on the wire */

/* Hard caps.  A header whose length exceeds the cap of its type is fatal:
 * the receiver sends ERROR TOO_BIG and closes, because it cannot afford to
 * skip that many bytes to find the next header. */
#define BT_MAX_REQUEST 4096u            /* any client->server message, known type or not */
#define BT_MAX_TOKEN 256u               /* HELLO token bytes */
#define BT_MAX_ERROR_MSG 255u           /* ERROR message bytes; fits BT_ERR_LEN with the NUL */
#define BT_MAX_STAT_NAME 63u            /* STATS_REPLY counter name bytes */
#define BT_MAX_STATS 256u               /* STATS_REPLY counters */
#define BT_MAX_WAIT_MS 600000u          /* WAIT_SCENE hold time, 10 minutes */
#define BT_WIRE_MAX_DIM 16384u          /* FRAME width or height */
#define BT_WIRE_MAX_PIXELS (7680u * 4320u) /* FRAME width * height (8K UHD) */

/* Fixed payload sizes (bytes). */
#define BT_SCENE_WIRE_SIZE 184u      /* a scene's fixed part: camera, first torus, light */
/* The object list after it: counts, then the records (PROTOCOL.md). */
#define BT_OBJS_FIXED_SIZE 4u        /* more_tori, nspheres, nplanes, reserved: u8 each */
#define BT_TORUS_WIRE_SIZE 68u
#define BT_SPHERE_WIRE_SIZE 36u
#define BT_PLANE_WIRE_SIZE 52u
/* The largest encoded scene: 15 more tori and 16 planes (2040 bytes). */
#define BT_SCENE_WIRE_MAX                                                                          \
    (BT_SCENE_WIRE_SIZE + BT_OBJS_FIXED_SIZE + (BT_MAX_TORI - 1u) * BT_TORUS_WIRE_SIZE +          \
     BT_MAX_PRIMS * BT_PLANE_WIRE_SIZE)
#define BT_STATS_WIRE_SIZE 64u       /* the statistics block of a FRAME */
#define BT_FRAME_FIXED_SIZE 16u      /* FRAME width, height, planes, generation */
#define BT_RUNS_LEN_SIZE 4u          /* the byte count before a run-coded RGB plane */
/* Everything of a FRAME before its RGB bytes, at most. */
#define BT_FRAME_HEAD_MAX (BT_FRAME_FIXED_SIZE + BT_STATS_WIRE_SIZE + BT_RUNS_LEN_SIZE)
#define BT_HELLO_FIXED_SIZE 4u       /* HELLO version, token length */
#define BT_HELLO_OK_SIZE 28u         /* HELLO_OK, all of it */
#define BT_ERROR_FIXED_SIZE 4u       /* ERROR code, message length */

/* The largest FRAME: fixed part, statistics, RGB8, float32 depth and
 * float32 RGBA planes at BT_WIRE_MAX_PIXELS (763,084,880 bytes); the cap is
 * rounded up. */
#define BT_MAX_PAYLOAD (768u * 1024u * 1024u)

/* ---- header ---------------------------------------------------------- */

/* Header flag bits (bt_hdr.flags).  Bits not listed must be zero; a message
 * with any other bit set is refused with ERROR BAD_FLAGS (recoverable). */
#define BT_HF_CLOSE 0x0001u /* the sender closes the connection after this message */
#define BT_HF_KNOWN 0x0001u /* every flag bit this version defines */

/* The header in host order.  Wire layout (big-endian):
 *   0  u32 magic   4  u8 version   5  u8 type   6  u16 flags
 *   8  u32 request id (a reply echoes its request's)   12  u32 payload length */
typedef struct bt_hdr {
    uint32_t magic;
    uint8_t version;
    uint8_t type;
    uint16_t flags;
    uint32_t rid;
    uint32_t len;
} bt_hdr;
_Static_assert(sizeof(uint32_t) + 2 * sizeof(uint8_t) + sizeof(uint16_t) + 2 * sizeof(uint32_t) ==
                   BT_HDR_SIZE,
               "wire header is 16 bytes");
_Static_assert(sizeof(bt_hdr) == BT_HDR_SIZE, "bt_hdr has no padding");

/* ---- message types (header byte 5) ------------------------------------ */

/* Requests have the high bit clear, replies have it set.  Values are fixed
 * forever; a new message takes a new number. */
typedef enum bt_msg {
    BT_MSG_HELLO = 0x01,          /* version + optional token -> HELLO_OK */
    BT_MSG_PING = 0x02,           /* empty -> PONG */
    BT_MSG_RENDER = 0x03,         /* want + scene -> FRAME */
    BT_MSG_RENDER_CURRENT = 0x04, /* want -> FRAME of the server's current scene */
    BT_MSG_GET_SCENE = 0x05,      /* empty -> SCENE */
    BT_MSG_SET_SCENE = 0x06,      /* scene -> SCENE (the new generation) */
    BT_MSG_WAIT_SCENE = 0x07,     /* known generation + timeout -> SCENE */
    BT_MSG_GET_LAST_FRAME = 0x08, /* want -> FRAME last rendered, or ERROR NO_FRAME */
    BT_MSG_STATS = 0x09,          /* empty -> STATS_REPLY */

    BT_MSG_HELLO_OK = 0x81,    /* server version and limits */
    BT_MSG_PONG = 0x82,        /* empty */
    BT_MSG_FRAME = 0x84,       /* planes and statistics */
    BT_MSG_SCENE = 0x85,       /* generation + scene */
    BT_MSG_STATS_REPLY = 0x89, /* named u64 counters */
    BT_MSG_ERROR = 0xFF,       /* code + UTF-8 message; frozen for all versions */
} bt_msg;

#define BT_MSG_REPLY_BIT 0x80u /* set in every reply type */

/* ---- error codes (ERROR payload) ------------------------------------- */

/* "fatal": the sender of the ERROR sets BT_HF_CLOSE and closes after it. */
typedef enum bt_errcode {
    BT_E_BAD_MAGIC = 1,     /* fatal: the stream is not this protocol */
    BT_E_BAD_VERSION = 2,   /* fatal: header version not spoken here */
    BT_E_TOO_BIG = 3,       /* fatal: payload length over the type's cap */
    BT_E_UNKNOWN_TYPE = 4,  /* type not known (or a reply sent as a request) */
    BT_E_BAD_FLAGS = 5,     /* undefined header flag bit set */
    BT_E_MALFORMED = 6,     /* payload does not decode: size, enum, reserved byte */
    BT_E_INVALID_SCENE = 7, /* decoded, but bt_scene_validate refused it */
    BT_E_AUTH_REQUIRED = 8, /* this request needs a HELLO with a good token first */
    BT_E_AUTH_FAILED = 9,   /* fatal: HELLO token wrong */
    BT_E_BUSY = 10,         /* server at capacity; retry later */
    BT_E_NO_FRAME = 11,     /* GET_LAST_FRAME before any frame was rendered */
    BT_E_INTERNAL = 12,     /* render failed, out of memory, worker lost */
    BT_E_SHUTDOWN = 13,     /* fatal: server is stopping */
    BT_E_TIMEOUT = 14,      /* the frame missed the server's deadline (--frame-timeout) */
    BT_E_CANNOT_RENDER = 15, /* a valid scene this method cannot render: over its work budget,
                                or a precondition of the method fails (the message says which) */
    BT_E_COUNT
} bt_errcode;

/* ---- payload flag bits ------------------------------------------------ */

/* RENDER / RENDER_CURRENT / GET_LAST_FRAME "want" (same bits as client/net.h). */
#define BT_OUT_DEPTH 0x1u /* send the float32 depth plane */
#define BT_OUT_STATS 0x2u /* send the statistics block */
#define BT_OUT_RUNS 0x4u  /* run-code the RGB plane, if that makes it smaller */
#define BT_OUT_LINEAR 0x8u /* send the linear RGBA float32 plane (version 4) */
#define BT_OUT_KNOWN 0xFu /* every defined bit; others are MALFORMED */

/* FRAME "planes": what the payload carries after the fixed part.  RGB8 is
 * always present.  Same bit values as the want bits on purpose. */
#define BT_PLANE_DEPTH 0x1u /* a float32 depth plane follows the RGB plane */
#define BT_PLANE_STATS 0x2u /* a statistics block precedes the RGB plane */
#define BT_PLANE_RUNS 0x4u  /* the RGB plane is run-coded (PROTOCOL.md 6.6) */
#define BT_PLANE_LINEAR 0x8u /* a linear RGBA float32 plane follows the depth plane (or RGB) */
#define BT_PLANE_KNOWN 0xFu
/* Bytes a pixel of the linear plane: R, G, B, A as big-endian float32, the
 * shading's own values, so a client's files are the in-process ones. */
#define BT_LINEAR_PX 16u

/* HELLO_OK server flags. */
#define BT_SRV_TOKEN_REQUIRED 0x1u /* RENDER, RENDER_CURRENT, SET_SCENE need a good token */
#define BT_SRV_AUTHENTICATED 0x2u  /* this connection's HELLO carried a good token */
#define BT_SRV_KNOWN 0x3u

/* ---- message bodies in host form ------------------------------------- */

typedef struct bt_hello {
    uint16_t version;                /* the client's BT_PROTO_VERSION */
    uint16_t token_len;              /* 0: no token */
    uint8_t token[BT_MAX_TOKEN];     /* opaque bytes, not NUL-terminated */
} bt_hello;

typedef struct bt_hello_ok {
    uint16_t version;     /* the server's BT_PROTO_VERSION */
    uint16_t min_version; /* the oldest client version it accepts */
    uint32_t flags;       /* BT_SRV_* */
    uint32_t max_width, max_height;
    uint64_t max_pixels;  /* the server's scene limits (--max-pixels) */
    uint32_t max_request; /* largest request payload it accepts */
} bt_hello_ok;

/* The per-frame statistics block.  Same fields as client/net.h's
 * bt_remote_stats except generation, which every FRAME carries anyway. */
typedef struct bt_wire_stats {
    double dispatch_ms, render_ms, merge_ms, shade_ms, total_ms;
    uint64_t samples, covered;
    uint32_t tiles, workers;
} bt_wire_stats;

/* A decoded FRAME.  rgb and depth are malloc'd by bt_dec_frame; release
 * with bt_wire_frame_free.  depth is NULL unless planes has BT_PLANE_DEPTH. */
typedef struct bt_wire_frame {
    uint32_t width, height;
    uint32_t planes;     /* BT_PLANE_* */
    uint32_t generation; /* scene generation it was rendered from */
    uint32_t runs_len;   /* bytes of the run-coded RGB plane (BT_PLANE_RUNS), else 0 */
    bt_wire_stats stats; /* zero unless planes has BT_PLANE_STATS */
    uint8_t *rgb;
    float *depth;
    float *lin, *alpha;  /* the linear plane as floats (3 and 1 a pixel), else NULL */
} bt_wire_frame;

typedef struct bt_stat_kv {
    char name[BT_MAX_STAT_NAME + 1]; /* NUL-terminated; [a-z0-9_.] on the wire */
    uint64_t value;
} bt_stat_kv;

typedef struct bt_error_msg {
    uint16_t code;                       /* bt_errcode, or a newer one */
    char msg[BT_MAX_ERROR_MSG + 1];      /* NUL-terminated UTF-8 */
} bt_error_msg;

/* ---- growable output buffer ------------------------------------------ */

typedef struct bt_buf {
    uint8_t *data;
    size_t len; /* bytes written */
    size_t cap; /* bytes allocated */
    size_t max; /* never grows past this */
    uint8_t version; /* header version of what is encoded into it; 0: BT_PROTO_VERSION */
} bt_buf;

/* max: the most bytes the buffer may ever hold (e.g. BT_HDR_SIZE +
 * BT_MAX_PAYLOAD).  Allocates nothing until the first write. */
void bt_buf_init(bt_buf *b, size_t max);
void bt_buf_free(bt_buf *b);
/* Drops the first n bytes (sent ones), keeping the rest. */
void bt_buf_consume(bt_buf *b, size_t n);
/* Makes room for n more bytes.  -1 if that would pass max or malloc fails. */
int bt_buf_reserve(bt_buf *b, size_t n, char err[BT_ERR_LEN]);
int bt_buf_append(bt_buf *b, const void *p, size_t n, char err[BT_ERR_LEN]);

/* ---- header ---------------------------------------------------------- */

/* Which side is parsing: a server reads requests, a client reads replies.
 * A type of the other direction is "unknown" to that side. */
typedef enum bt_role { BT_ROLE_SERVER = 0, BT_ROLE_CLIENT = 1 } bt_role;

typedef enum bt_parse {
    BT_PARSE_OK = 0,        /* h is valid; the message is BT_HDR_SIZE + h->len bytes */
    BT_PARSE_NEED_MORE = 1, /* fewer than BT_HDR_SIZE bytes buffered; h untouched */
    BT_PARSE_SKIP = 2,      /* well framed but refused (unknown type, bad flags):
                             * skip BT_HDR_SIZE + h->len bytes, reply ERROR *code,
                             * and keep the connection */
    BT_PARSE_FATAL = 3,     /* bad magic, bad version or length over the cap:
                             * reply ERROR *code with BT_HF_CLOSE, then close */
} bt_parse;

/* Parses the header at buf (len bytes buffered; only the first 16 are read).
 * Fills *h whenever 16 bytes are there, even on SKIP and FATAL, so a client
 * can still read an ERROR sent by a server of another version (the header
 * and ERROR layouts never change).  *code (may be NULL) gets the bt_errcode
 * to answer with on SKIP/FATAL.  Allocates nothing. */
bt_parse bt_hdr_parse(const uint8_t *buf, size_t len, bt_role role, bt_hdr *h, uint16_t *code,
                      char err[BT_ERR_LEN]);

/* Writes a header in wire order into out[BT_HDR_SIZE]. */
void bt_hdr_write(uint8_t out[BT_HDR_SIZE], const bt_hdr *h);

/* Largest payload a message of this type may have (the cap bt_hdr_parse
 * enforces for that role); unknown types get BT_MAX_REQUEST. */
uint32_t bt_msg_max_payload(uint8_t type);
/* 1 if type is a message this version defines (either direction). */
int bt_msg_known(uint8_t type);
/* "RENDER", "ERROR", ...; "UNKNOWN" for others. */
const char *bt_msg_name(uint8_t type);
/* "BAD_MAGIC", ...; "UNKNOWN" for others. */
const char *bt_err_name(uint16_t code);
/* 1 if the code obliges the sender to close after the ERROR. */
int bt_err_fatal(uint16_t code);

/* ---- encoders: each appends one whole message to b -------------------- */

/* Messages with an empty payload: PING, PONG, GET_SCENE, STATS. */
int bt_enc_empty(bt_buf *b, uint8_t type, uint32_t rid, char err[BT_ERR_LEN]);
int bt_enc_hello(bt_buf *b, uint32_t rid, const bt_hello *m, char err[BT_ERR_LEN]);
int bt_enc_hello_ok(bt_buf *b, uint32_t rid, const bt_hello_ok *m, char err[BT_ERR_LEN]);
int bt_enc_render(bt_buf *b, uint32_t rid, uint32_t want, const bt_scene *s,
                  char err[BT_ERR_LEN]);
/* RENDER_CURRENT and GET_LAST_FRAME: a want word alone. */
int bt_enc_want(bt_buf *b, uint8_t type, uint32_t rid, uint32_t want, char err[BT_ERR_LEN]);
int bt_enc_set_scene(bt_buf *b, uint32_t rid, const bt_scene *s, char err[BT_ERR_LEN]);
int bt_enc_wait_scene(bt_buf *b, uint32_t rid, uint32_t known, uint32_t timeout_ms,
                      char err[BT_ERR_LEN]);
int bt_enc_scene_reply(bt_buf *b, uint32_t rid, uint32_t generation, const bt_scene *s,
                       char err[BT_ERR_LEN]);
/* FRAME from a rendered frame.  planes selects the depth plane, the
 * statistics block (st may be NULL without BT_PLANE_STATS) and run coding of
 * the RGB plane; f->depth must be set when BT_PLANE_DEPTH is asked.  With
 * BT_PLANE_RUNS the plane is sent raw (the bit cleared) when its runs would
 * not be smaller. */
int bt_enc_frame(bt_buf *b, uint32_t rid, const bt_frame *f, uint32_t planes, uint32_t generation,
                 const bt_wire_stats *st, char err[BT_ERR_LEN]);
/* The same FRAME in parts, for a sender that writes the RGB plane from where
 * it lies (server/conn.c): bt_enc_frame_head appends the header (announcing
 * the whole payload), the fixed fields, the statistics and, with
 * BT_PLANE_RUNS, the plane's byte count runs_len (from bt_runs_encode;
 * ignored without the bit): everything before the RGB bytes, after the same
 * checks.  The RGB bytes (3 * width * height of f->rgb, or the runs_len
 * bytes of runs) must follow on the wire, then, with BT_PLANE_DEPTH, the
 * depth plane that bt_enc_depth_plane appends, then, with BT_PLANE_LINEAR,
 * the linear plane (bt_enc_linear; f->lin and f->alpha are not read here).
 * bt_enc_frame is these. */
int bt_enc_frame_head(bt_buf *b, uint32_t rid, const bt_frame *f, uint32_t planes,
                      uint32_t generation, const bt_wire_stats *st, size_t runs_len,
                      char err[BT_ERR_LEN]);
int bt_enc_depth_plane(bt_buf *b, const float *depth, size_t px, char err[BT_ERR_LEN]);
/* The linear plane of n pixels in wire form (BT_LINEAR_PX bytes each: R, G,
 * B from lin, A from alpha, big-endian float32) into out; bt_enc_frame and
 * the server's shaders, band by band, go through here. */
void bt_enc_linear(uint8_t *out, const float *lin, const float *alpha, size_t n);
/* And back: n pixels of wire form into lin (3 floats each) and alpha. */
void bt_dec_linear(const uint8_t *in, size_t n, float *lin, float *alpha);

/* Run-codes a w x h RGB8 plane into out (room for cap bytes): background
 * (0, 0, 0) runs and literal runs, as PROTOCOL.md 6.6 lays out.  box, if not
 * NULL, is {x0, y0, x1, y1}: every pixel outside it is known to be
 * background, so only the pixels inside are read.  Returns the bytes
 * written, or 0 when the runs would take cap bytes or more (out then holds
 * garbage).  Pass cap = 3 * w * h to get runs only when they are smaller. */
size_t bt_runs_encode(const uint8_t *rgb, uint32_t w, uint32_t h, const uint32_t *box,
                      uint8_t *out, size_t cap);
/* The same for rows [y0, y1) of the plane only (rgb still points at row 0;
 * box as above, in frame coordinates): runs that cover exactly those
 * (y1 - y0) * w pixels.  Runs of consecutive row ranges, put one after the
 * other, are the runs of their union (PROTOCOL.md lets a run have count 0
 * anywhere), so rows can be coded side by side.  bt_runs_encode is rows
 * [0, h). */
size_t bt_runs_encode_rows(const uint8_t *rgb, uint32_t w, uint32_t y0, uint32_t y1,
                           const uint32_t *box, uint8_t *out, size_t cap);
int bt_enc_stats_reply(bt_buf *b, uint32_t rid, const bt_stat_kv *kv, uint32_t n,
                       char err[BT_ERR_LEN]);
/* ERROR: msg is truncated to BT_MAX_ERROR_MSG bytes (at a UTF-8 boundary);
 * flags is BT_HF_CLOSE for fatal codes, else 0.  The header carries
 * BT_PROTO_VERSION. */
int bt_enc_error(bt_buf *b, uint32_t rid, uint16_t flags, uint16_t code, const char *msg,
                 char err[BT_ERR_LEN]);

/* ---- decoders: each parses one complete payload (p, len = h.len) -------- */

/* Every length is checked against len; any mismatch, out-of-range enum or
 * nonzero reserved byte fails with -1 (answer ERROR MALFORMED).  Floats
 * are passed through untouched, NaN included: semantics are
 * bt_scene_validate's business. */
int bt_dec_empty(const uint8_t *p, size_t len, char err[BT_ERR_LEN]);
int bt_dec_hello(const uint8_t *p, size_t len, bt_hello *m, char err[BT_ERR_LEN]);
int bt_dec_hello_ok(const uint8_t *p, size_t len, bt_hello_ok *m, char err[BT_ERR_LEN]);
int bt_dec_render(const uint8_t *p, size_t len, uint32_t *want, bt_scene *s, char err[BT_ERR_LEN]);
int bt_dec_want(const uint8_t *p, size_t len, uint32_t *want, char err[BT_ERR_LEN]);
int bt_dec_set_scene(const uint8_t *p, size_t len, bt_scene *s, char err[BT_ERR_LEN]);
int bt_dec_wait_scene(const uint8_t *p, size_t len, uint32_t *known, uint32_t *timeout_ms,
                      char err[BT_ERR_LEN]);
int bt_dec_scene_reply(const uint8_t *p, size_t len, uint32_t *generation, bt_scene *s,
                       char err[BT_ERR_LEN]);
/* Allocates f->rgb (and f->depth, f->lin, f->alpha) only after every size is checked; on
 * failure nothing is left allocated. */
int bt_dec_frame(const uint8_t *p, size_t len, bt_wire_frame *f, char err[BT_ERR_LEN]);
/* The same in steps, for a reader that receives the planes straight into
 * their own buffers: the head (fixed fields, the statistics when the planes
 * have them, the run count with BT_PLANE_RUNS) from the first avail bytes of
 * a payload of len bytes, len checked against the shape; f is filled except
 * rgb and depth, and *head gets where the RGB bytes start (3 * width *
 * height of them, or f->runs_len; the depth plane follows them).
 * avail >= BT_FRAME_HEAD_MAX (or len) always suffices. */
int bt_dec_frame_head(const uint8_t *p, size_t avail, size_t len, bt_wire_frame *f,
                      size_t *head, char err[BT_ERR_LEN]);
/* Expands n bytes of runs into a w x h RGB8 plane.  -1 with err when they do
 * not describe exactly w * h pixels in exactly n bytes. */
int bt_runs_decode(const uint8_t *in, size_t n, uint32_t w, uint32_t h, uint8_t *rgb,
                   char err[BT_ERR_LEN]);
/* The same over a plane that already holds a frame whose pixels outside
 * lit (x0, y0, x1, y1) are all black, as a receiver of frame after frame
 * has: skipped pixels are written only inside lit, since the rest are
 * black already (at 1080p the default scene lights 23% of the frame, and
 * writing the other 77% was most of a decode).  On success lit becomes the
 * box of the pixels the runs wrote; on failure the whole frame, as the
 * plane's pixels are then unknown.  lit {0, 0, w, h} decodes as
 * bt_runs_decode. */
int bt_runs_decode_over(const uint8_t *in, size_t n, uint32_t w, uint32_t h, uint8_t *rgb,
                        uint32_t lit[4], char err[BT_ERR_LEN]);
/* Turns a depth plane as it came off the wire into floats, in place. */
void bt_dec_depth_plane(float *depth, size_t px);
void bt_wire_frame_free(bt_wire_frame *f);
/* kv has room for cap entries; *n gets the count (more than cap: -1). */
int bt_dec_stats_reply(const uint8_t *p, size_t len, bt_stat_kv *kv, uint32_t cap, uint32_t *n,
                       char err[BT_ERR_LEN]);
/* Invalid UTF-8 in the message is replaced by '?', so it prints safely. */
int bt_dec_error(const uint8_t *p, size_t len, bt_error_msg *m, char err[BT_ERR_LEN]);

/* The scene's fixed part alone, BT_SCENE_WIRE_SIZE bytes (for the Modbus
 * door's tests and anything else that needs the wire form of a scene);
 * get leaves a scene of one torus. */
void bt_scene_put(uint8_t out[BT_SCENE_WIRE_SIZE], const bt_scene *s);
int bt_scene_get(const uint8_t in[BT_SCENE_WIRE_SIZE], bt_scene *s, char err[BT_ERR_LEN]);

/* The whole scene: fixed part and object list.  size: its length on the
 * wire (s must hold valid counts); put writes that many bytes; get reads a
 * scene of exactly len bytes, checking the counts (BT_MAX_TORI,
 * BT_MAX_PRIMS) before it reads a record. */
size_t bt_scene_wire_size(const bt_scene *s);
void bt_scene_put_all(uint8_t *out, const bt_scene *s);
int bt_scene_get_all(const uint8_t *in, size_t len, bt_scene *s, char err[BT_ERR_LEN]);

#endif
