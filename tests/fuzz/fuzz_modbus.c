/* fuzz_modbus.c - libFuzzer target: arbitrary bytes through the Modbus
 * door's MBAP framing and request validation, without sockets.
 *
 * The input is what one Modbus TCP connection sends.  It is read the way
 * server/modbus.c conn_process reads it: a BT_MB_IN_CAP input buffer,
 * bt_mb_frame cuts whole ADUs (a bad MBAP header closes), each ADU goes to
 * bt_mb_serve over a bt_state that is reset for every input.  The same
 * bytes go through a read-write door and a --modbus-read-only one.
 *
 * Invariants checked (abort, so libFuzzer reports them):
 *   - a FRAME_OK ADU is 8..260 bytes and lies inside what is buffered;
 *   - every request gets exactly one reply: 9..260 bytes, the MBAP echoed
 *     (transaction id, protocol 0, length = bytes that follow, unit id),
 *     function code echoed, or fc | 0x80 with exception 1, 2 or 3 in a
 *     9-byte reply (a request with fc >= 0x80 may instead close);
 *   - an exception leaves the scene and its generation untouched (a write
 *     is all or nothing), and the current scene always validates;
 *   - the read-only door answers every write with exception 01 and its
 *     scene never changes.
 *
 * The entry point is bt_fuzz_modbus_one (replayed by test_fuzz_regress.c).
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "server/log.h"
#include "server/modbus.h"

#include "tests/fuzz/fuzz.h"

typedef struct fm_door {
    bt_state st;
    bt_mb *mb;
    int read_only;
    unsigned served; /* requests this input: picks the status shown */
} fm_door;

static fm_door fm_doors[2];
static bt_buf fm_out; /* the replies, reused from input to input */
static int fm_ready;

/* What the loop would report, varied per request, edge values included
 * (the status is the server's, not the client's, but refresh() converts
 * every field). */
static void fm_status(void *ctx, bt_mb_status *out)
{
    fm_door *d = ctx;
    memset(out, 0, sizeof *out);
    switch (d->served % 4) {
    case 1:
        out->rendering = 1;
        out->frames = UINT64_MAX;
        out->last_render_ms = 1e300;
        out->workers_alive = -1;
        out->proto_clients = -5;
        out->has_last = 1;
        out->last_generation = UINT32_MAX;
        out->last_width = UINT32_MAX;
        out->last_height = 70000;
        break;
    case 2:
        out->last_error = BT_E_INTERNAL;
        out->last_render_ms = 0.0 / 0.0; /* NaN */
        out->workers_alive = 1 << 30;
        out->proto_clients = 1 << 30;
        break;
    case 3:
        out->frames = 12345;
        out->last_render_ms = 4294967.2955; /* just under the u32 microsecond cap */
        out->has_last = 1;
        out->last_width = 640;
        out->last_height = 360;
        break;
    default:
        break;
    }
}

static void fm_setup(void)
{
    if (fm_ready)
        return;
    bt_log_set_level(BT_LOG_ERROR); /* per-request lines would drown the fuzzer */
    bt_buf_init(&fm_out, 4096);
    for (int i = 0; i < 2; i++) {
        fm_door *d = &fm_doors[i];
        bt_limits lim;
        bt_limits_default(&lim);
        bt_state_init(&d->st, &lim);
        bt_mb_opts o;
        bt_mb_opts_default(&o);
        o.read_only = d->read_only = i;
        char err[BT_ERR_LEN];
        d->mb = bt_mb_new(&o, &d->st, fm_status, d, err);
        if (!d->mb) {
            fprintf(stderr, "bt_mb_new: %s\n", err);
            abort();
        }
    }
    fm_ready = 1;
}

static unsigned fm_be16(const uint8_t *p) { return ((unsigned)p[0] << 8) | p[1]; }

static int fm_is_write(unsigned fc) { return fc == 0x05 || fc == 0x06 || fc == 0x0F || fc == 0x10; }

/* Serves one ADU and checks its reply; 1 if the door closes the connection. */
static int fm_serve(fm_door *d, const uint8_t *adu, size_t len, bt_buf *out)
{
    bt_scene before = d->st.scene;
    uint8_t wb[BT_SCENE_WIRE_SIZE], wa[BT_SCENE_WIRE_SIZE];
    bt_scene_put(wb, &before);
    uint32_t gen = d->st.generation;
    unsigned fc = adu[7];
    char err[BT_ERR_LEN];
    out->len = 0;
    int rc = bt_mb_serve(d->mb, adu, len, out, err);
    d->served++;
    /* Function codes 0x80..0xFF are exception replies, never requests: the
     * door may refuse to answer one (close); any other request is answered. */
    if (rc != 0) {
        CHECK(fc >= 0x80);
        return 1;
    }

    const uint8_t *r = out->data;
    CHECK(out->len >= 9 && out->len <= BT_MB_MAX_ADU);
    CHECK(fm_be16(r) == fm_be16(adu));             /* transaction id */
    CHECK(fm_be16(r + 2) == 0);                    /* protocol id */
    CHECK(fm_be16(r + 4) == out->len - 6);         /* length */
    CHECK(r[6] == adu[6]);                         /* unit id */
    int exception = (r[7] & 0x80u) != 0;
    if (exception) {
        CHECK(out->len == 9);
        CHECK(r[8] >= 1 && r[8] <= 3);
    }
    CHECK(r[7] == (exception ? (fc | 0x80u) : fc));
    if (exception || d->read_only) {
        bt_scene_put(wa, &d->st.scene);
        CHECK(memcmp(wa, wb, sizeof wa) == 0);     /* all or nothing */
        CHECK(d->st.generation == gen);
    }
    if (d->read_only && fm_is_write(fc))
        CHECK(exception && r[8] == BT_MB_EX_ILLEGAL_FUNCTION);
    CHECK(bt_scene_validate(&d->st.scene, &d->st.lim, err) == 0);
    return 0;
}

/* conn_process over a connection that sends `data`, then shuts down. */
static void fm_stream(fm_door *d, const uint8_t *data, size_t size)
{
    uint8_t in[BT_MB_IN_CAP];
    size_t in_len = 0, off = 0;
    bt_buf *out = &fm_out;
    for (;;) {
        size_t k = sizeof in - in_len;
        if (k > size - off)
            k = size - off;
        memcpy(in + in_len, data + off, k);
        in_len += k;
        off += k;

        size_t pos = 0, alen = 0;
        bt_mb_verdict v;
        while ((v = bt_mb_frame(in + pos, in_len - pos, &alen)) == BT_MB_FRAME_OK) {
            CHECK(alen >= BT_MB_MBAP_SIZE + 1 && alen <= BT_MB_MAX_ADU && alen <= in_len - pos);
            CHECK(alen == 6 + fm_be16(in + pos + 4));
            if (fm_serve(d, in + pos, alen, out))
                return; /* closed */
            pos += alen;
        }
        if (v == BT_MB_FRAME_BAD) {
            const uint8_t *h = in + pos;
            unsigned length = fm_be16(h + 4);
            CHECK(fm_be16(h + 2) != 0 || length < BT_MB_MIN_LENGTH || length > BT_MB_MAX_LENGTH);
            break; /* closed */
        }
        memmove(in, in + pos, in_len - pos);
        in_len -= pos;
        if (off == size)
            break; /* EOF with no whole request left */
        CHECK(in_len < sizeof in); /* a partial ADU never fills the buffer */
    }
}

int bt_fuzz_modbus_one(const uint8_t *data, size_t size);
int bt_fuzz_modbus_one(const uint8_t *data, size_t size)
{
    fm_setup();
    for (int i = 0; i < 2; i++) {
        fm_door *d = &fm_doors[i];
        bt_scene_default(&d->st.scene);
        d->st.generation = 1;
        d->served = 0;
        while (bt_mb_take_render(d->mb)) /* clear the render coil */
            bt_mb_render_done(d->mb, 1);
        bt_mb_render_done(d->mb, 1);
        fm_stream(d, data, size);
    }
    return 0;
}

/* For the regression test: close the doors so nothing is left behind. */
void bt_fuzz_modbus_teardown(void);
void bt_fuzz_modbus_teardown(void)
{
    if (!fm_ready)
        return;
    for (int i = 0; i < 2; i++) {
        bt_mb_free(fm_doors[i].mb);
        fm_doors[i].mb = NULL;
        bt_state_free(&fm_doors[i].st);
    }
    bt_buf_free(&fm_out);
    fm_ready = 0;
}

BT_FUZZ_ENTRY(bt_fuzz_modbus_one)
