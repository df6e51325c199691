/* test_fuzz_regress.c - every input the fuzzers found (and the nastiest ones
 * built by hand) replayed through the very entry points of the libFuzzer
 * targets in tests/fuzz/, with their invariants, as ordinary unit tests.
 *
 * The targets are included here with BT_FUZZ_NO_MAIN (no
 * LLVMFuzzerTestOneInput); their CHECK is Criterion's assertion, so a
 * failure names the invariant.
 *
 * Findings of make fuzz (see the test names), all fixed since:
 *   scene_underflowing_scale  a torus of size and distance from the eye
 *                           under about 1e-155 (the fuzzer's radii were
 *                           5e-315 next to the eye): zmin * zmin underflowed
 *                           in backtrace.c deriv_bound, every rate was over
 *                           the cap, every cell split to BT_MAX_LEVEL; a
 *                           RENDER of it stalled the server's frame slot.
 *                           Fixed by 714341e (radii >= 1e-6).
 *   scene_shade_inf         R 1.4e-309, light 6e-39 from the centre: the
 *                           Lambert factor came out inf and (uint8_t) of it
 *                           in render.c bt_shade_region is UB.  Fixed by
 *                           0e848f8 (clamp).
 *   scene_overflowing_eye   eye at 1e300: differences overflowed, NaN camera
 *                           frame, backtrace split every cell to the depth
 *                           cap (a hang).  Fixed by c06ee16 (BT_MAX_COORD).
 *   scene_tiny_fov          fov 1.8e-304: focal overflowed, UB (int) of
 *                           6e238 in backtrace.c choose_rates, then a hang.
 *                           Fixed by c06ee16 (BT_MIN_FOV, rate guard).
 *   scene_tiny_scale        the default scene scaled by 1e-10: every cell
 *                           within backtrace.c's absolute 1e-9 of the eye
 *                           plane split to BT_MAX_LEVEL; a RENDER of it
 *                           stalled a worker and the server's one frame
 *                           slot.  Fixed by 69302ec (relative test).
 *   scene_eye_inside_thin_tube  the eye 1.5e-5 inside a tube of radius 3e-5,
 *                           fov 2: backtrace's recursion asked for 3.6e9
 *                           samples, 9 s a frame at any size (10 s an exec
 *                           under the fuzzer, reported as slow units).
 *                           Fixed by the work bound in backtrace.c: the tile
 *                           fails at once, naming the eye's distance.
 *   modbus_fc_over_0x80     a request with function code >= 0x80 got
 *                           libmodbus's exception with fc + 0x80 cut to 8
 *                           bits: 0x83 was answered 03 01, a normal FC03
 *                           reply in shape.  Fixed in 5536614 (bt_mb_serve).
 */
#include <criterion/criterion.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define CHECK(c) cr_assert((c), "fuzz invariant failed: %s", #c)
#define BT_FUZZ_NO_MAIN
#include "tests/lib/chain.h"
#include "tests/fuzz/fuzz_modbus.c"
#include "tests/fuzz/fuzz_proto.c"
#include "tests/fuzz/fuzz_scene.c"

/* ---- helpers -------------------------------------------------------------- */

/* Bytes from hex text; spaces ignored.  Returns the count. */
static size_t unhex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    int hi = -1;
    for (; *s; s++) {
        int v;
        if (*s >= '0' && *s <= '9')
            v = *s - '0';
        else if (*s >= 'a' && *s <= 'f')
            v = *s - 'a' + 10;
        else if (*s >= 'A' && *s <= 'F')
            v = *s - 'A' + 10;
        else
            continue;
        if (hi < 0) {
            hi = v;
            continue;
        }
        cr_assert_lt(n, cap, "hex input over %zu bytes", cap);
        out[n++] = (uint8_t)(hi << 4 | v);
        hi = -1;
    }
    cr_assert_eq(hi, -1, "odd number of hex digits");
    return n;
}

static void proto_hex(const char *hex)
{
    static uint8_t b[16384];
    bt_fuzz_proto_one(b, unhex(hex, b, sizeof b));
}

static void modbus_hex(const char *hex)
{
    uint8_t b[8192];
    bt_fuzz_modbus_one(b, unhex(hex, b, sizeof b));
}

/* The wire form of the default scene with some fields replaced. */
static void scene_bytes(uint8_t w[BT_SCENE_WIRE_SIZE], void (*edit)(bt_scene *))
{
    bt_scene s;
    bt_scene_default(&s);
    if (edit)
        edit(&s);
    bt_scene_put(w, &s);
}

static void scene_run(void (*edit)(bt_scene *), const uint8_t *ctl, size_t nctl)
{
    uint8_t b[BT_SCENE_WIRE_SIZE + 8];
    scene_bytes(b, edit);
    memcpy(b + BT_SCENE_WIRE_SIZE, ctl, nctl);
    bt_fuzz_scene_one(b, BT_SCENE_WIRE_SIZE + nctl);
}

static void modbus_fini(void) { bt_fuzz_modbus_teardown(); }

/* ---- the protocol's own vectors ------------------------------------------- */

static char *slurp_doc(void)
{
    const char *env = getenv("BT_PROTOCOL_MD");
    const char *tries[] = {env, "proto/PROTOCOL.md", "../proto/PROTOCOL.md",
                           "../../proto/PROTOCOL.md", "../../../proto/PROTOCOL.md"};
    for (size_t i = 0; i < sizeof tries / sizeof tries[0]; i++) {
        FILE *f = tries[i] ? fopen(tries[i], "rb") : NULL;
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

/* Every "#### Vector" block of PROTOCOL.md, alone, then all of them as one
 * stream; the scenes inside RENDER, SET_SCENE and SCENE through the scene
 * target.  The seeds of make fuzz are these same bytes (tests/fuzz/seeds.sh). */
Test(fuzz_regress, protocol_md_vectors, .timeout = 60)
{
    char *doc = slurp_doc();
    static uint8_t all[16384];
    size_t nall = 0;
    int count = 0;
    for (char *p = strstr(doc, "#### Vector `"); p; p = strstr(p + 1, "#### Vector `")) {
        char *open = strstr(p, "```\n"), *close = open ? strstr(open + 4, "```") : NULL;
        cr_assert(open && close, "vector without a code block near \"%.30s\"", p);
        uint8_t b[1024];
        size_t n = 0;
        for (const char *line = open + 4; line < close;) {
            const char *eol = strchr(line, '\n');
            char row[128];
            cr_assert(eol && eol - line < (long)sizeof row);
            memcpy(row, line, (size_t)(eol - line));
            row[eol - line] = '\0';
            n += unhex(row + 4, b + n, sizeof b - n); /* after the 4-digit offset */
            line = eol + 1;
        }
        bt_fuzz_proto_one(b, n);
        cr_assert_leq(nall + n, sizeof all);
        memcpy(all + nall, b, n);
        nall += n;
        if (n == BT_HDR_SIZE + 4 + BT_SCENE_WIRE_SIZE) /* RENDER, SCENE */
            bt_fuzz_scene_one(b + BT_HDR_SIZE + 4, BT_SCENE_WIRE_SIZE);
        if (n == BT_HDR_SIZE + BT_SCENE_WIRE_SIZE) /* SET_SCENE */
            bt_fuzz_scene_one(b + BT_HDR_SIZE, BT_SCENE_WIRE_SIZE);
        count++;
    }
    cr_assert_geq(count, 18, "only %d vectors in PROTOCOL.md", count);
    bt_fuzz_proto_one(all, nall);
    free(doc);
}

/* ---- hostile protocol input ----------------------------------------------- */

/* Lengths at, one under and one over every cap, with and without the
 * payload, for each side. */
Test(fuzz_regress, proto_lengths_at_the_caps, .timeout = 60)
{
    static uint8_t b[BT_HDR_SIZE + 2 * BT_MAX_REQUEST + 64];
    for (unsigned type = 0; type < 256; type++) {
        uint32_t cap = bt_msg_max_payload((uint8_t)type);
        uint32_t lens[] = {0, cap ? cap - 1 : 0, cap, cap + 1, BT_MAX_REQUEST, BT_MAX_REQUEST + 1,
                           0xFFFFFFFFu};
        for (size_t k = 0; k < sizeof lens / sizeof lens[0]; k++) {
            bt_hdr h = {BT_PROTO_MAGIC, BT_PROTO_VERSION, (uint8_t)type, 0, 7, lens[k]};
            bt_hdr_write(b, &h);
            size_t body = lens[k] <= sizeof b - BT_HDR_SIZE ? lens[k] : 0;
            memset(b + BT_HDR_SIZE, 0, body);
            bt_fuzz_proto_one(b, BT_HDR_SIZE);        /* header alone: truncated */
            bt_fuzz_proto_one(b, BT_HDR_SIZE + body); /* with a zero payload */
        }
    }
}

/* The RENDER vector cut at every length; a PING with CLOSE followed by more. */
Test(fuzz_regress, proto_truncated_and_closed)
{
    proto_hex("42545250 01 03 0000 00000003 000000bc 00000003");
    proto_hex("42545250 01 02 0001 00000009 00000000 42545250 01 02 0000 00000002 00000000");
    uint8_t b[BT_HDR_SIZE + 4 + BT_SCENE_WIRE_SIZE];
    bt_hdr h = {BT_PROTO_MAGIC, BT_PROTO_VERSION, BT_MSG_RENDER, 0, 3, 4 + BT_SCENE_WIRE_SIZE};
    bt_hdr_write(b, &h);
    memset(b + BT_HDR_SIZE, 0, 4);
    scene_bytes(b + BT_HDR_SIZE + 4, NULL);
    for (size_t n = 0; n <= sizeof b; n++)
        bt_fuzz_proto_one(b, n);
}

/* Found by fuzz_proto (an over-strict check of the harness, kept): a FRAME
 * with an undefined flag bit and 16 MB announced is SKIP, not fatal, and
 * bounded by the FRAME cap rather than BT_MAX_REQUEST. */
Test(fuzz_regress, proto_frame_bad_flag_is_skippable)
{
    proto_hex("42545250 01 84 0020 00070003 00fc0010 00004000 00000050 00000001");
}

/* Frames whose planes would be huge, counters and strings at their caps. */
Test(fuzz_regress, proto_sizes_over_the_caps)
{
    /* FRAME 16384 x 16384 (over the pixel cap); 7680 x 4320 + depth + stats, cut */
    proto_hex("42545250 01 84 0000 00000003 00000010 00004000 00004000 00000001 00000001");
    proto_hex("42545250 01 84 0000 00000003 0dd7c050 00001e00 000010e0 00000003 00000001");
    /* FRAME 1 x 1 whose length disagrees with its planes by one byte either way */
    proto_hex("42545250 01 84 0000 00000004 00000012 00000001 00000001 00000000 0000002a ff80");
    proto_hex("42545250 01 84 0000 00000004 00000014 00000001 00000001 00000000 0000002a ff800100");
    /* STATS_REPLY: 256 counters announced, none there; 257; a name of 64 */
    proto_hex("42545250 01 89 0000 00000009 00000004 00000100");
    proto_hex("42545250 01 89 0000 00000009 00000004 00000101");
    /* HELLO: token length 256 and 257 against the payload */
    proto_hex("42545250 01 01 0000 00000001 00000104 0001 0100");
    proto_hex("42545250 01 01 0000 00000001 00000005 0001 0101 00");
    /* ERROR: 255 bytes ending in a cut UTF-8 sequence, and a BAD_VERSION one */
    static char hex[700];
    int o = snprintf(hex, sizeof hex, "42545250 01 ff 0000 00000003 00000103 0006 00ff ");
    for (int i = 0; i < 253; i++)
        o += snprintf(hex + o, sizeof hex - (size_t)o, "78");
    snprintf(hex + o, sizeof hex - (size_t)o, "e282");
    proto_hex(hex);
    proto_hex("42545250 02 ff 0000 00000000 00000004 0002 0000");
    /* WAIT_SCENE at the timeout cap and one over it */
    proto_hex("42545250 01 07 0000 00000008 00000008 00000029 000927c0");
    proto_hex("42545250 01 07 0000 00000008 00000008 00000029 000927c1");
}

/* ---- scenes --------------------------------------------------------------- */

/* Found by fuzz_scene (the seed eye_1e300); fixed by c06ee16. */
Test(fuzz_regress, scene_overflowing_eye, .timeout = 10)
{
    uint8_t b[BT_SCENE_WIRE_SIZE];
    scene_bytes(b, NULL);
    uint8_t e[24];
    unhex("7e37e43c8800759c 7e37e43c8800759c 7e37e43c8800759c", e, sizeof e);
    memcpy(b, e, sizeof e); /* eye (1e300, 1e300, 1e300) */
    bt_fuzz_scene_one(b, sizeof b);
    bt_scene s;
    cr_assert_eq(bt_scene_get(b, &s, NULL), 0);
    cr_assert_neq(bt_scene_validate(&s, NULL, NULL), 0, "an eye at 1e300 must be refused");
}

/* Found by fuzz_scene after 2015 execs (crash-9909c470...); fixed by c06ee16. */
Test(fuzz_regress, scene_tiny_fov, .timeout = 10)
{
    static const uint8_t crash[128] = {
        0x40, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0xdf, 0xdf, 0x40, 0x44, 0x00, 0x00, 0x70, 0x60, 0x00, 0x00, 0xdf,
        0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0x9f, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf,
        0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xde, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xdf,
        0xdf, 0xdf, 0xdf, 0xdf, 0xdf, 0xe9, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xdf, 0xdf,
        0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd,
        0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd,
        0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xcd, 0xdf, 0xdf, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0xfd, 0x00, 0x00, 0x00, 0x00,
    };
    bt_fuzz_scene_one(crash, sizeof crash);
}

/* Found by fuzz_scene (timeout-dab16aa1..., radii 5e-315 next to the eye),
 * reduced to the default scene scaled by 1e-10.  worker/backtrace.c cell()
 * tested `zmin <= 1e-9 * (1.0 + p.z)`, an absolute distance; at scale 1e-9
 * the frame took milliseconds, at 1e-10 it did not finish.  Fixed by 69302ec. */
static void tiny_scale(bt_scene *s)
{
    const double k = 1e-10;
    s->cam.eye = v3(0, -8 * k, 6 * k);
    s->torus.R = 3 * k;
    s->torus.r = 0.5 * k;
    s->light = v3(0, 0, 10 * k);
    s->cam.width = s->cam.height = 16;
}

Test(fuzz_regress, scene_tiny_scale, .timeout = 10)
{
    uint8_t ctl[4] = {0xC0, 3, 0x00, 3};
    scene_run(tiny_scale, ctl, sizeof ctl);
}

/* Found by fuzz_scene (slow-unit-9d69a53d..., 10 s an exec), reduced to its
 * camera and torus: the eye 1.53e-5 from the tube's centre circle, inside a
 * tube of radius 3.05e-5.  Every method must settle it quickly; backtrace
 * does by refusing (its message is the harness's business). */
static void eye_inside_thin_tube(bt_scene *s)
{
    s->cam.eye = v3(3.0000152589927893, 0, 0);
    s->cam.target = v3(0, 0, 0);
    s->cam.up = v3(0, 0, 1);
    s->cam.fov_deg = 2.000000000028876;
    s->torus.R = 3.0000000000071623;
    s->torus.r = 3.0517585287270776e-05;
    s->cam.width = s->cam.height = 16;
}

Test(fuzz_regress, scene_eye_inside_thin_tube, .timeout = 30)
{
    /* the input as found (204 bytes: the scene, a tile, an object list) */
    static uint8_t found[256];
    size_t n = unhex(
                     "4008000000070000000000000000000000000000000000b80000000000000000"
                     "0000ff0b00000000000000000000000000000000000000000000000000000000"
                     "3ff0000000000049400000000000fdff00000501000002d00000000000ee0000"
                     "0000000000000000000000000000000000000000000000000000000000000000"
                     "3ff00000000000004008000000023f003f0000003f0000000000e00000000000"
                     "00000000ff030000a400000000000000bebebe0000be0006000080ff00000000"
                     "000000402400000000000000",
                     found, sizeof found);
    cr_assert_eq(n, 204);
    bt_fuzz_scene_one(found, n);
    uint8_t ctl[4] = {0x00, 0xff, 0x00, 0xff};
    scene_run(eye_inside_thin_tube, ctl, sizeof ctl);
    /* and the refusal itself, on the whole domain */
    bt_scene s;
    bt_scene_default(&s);
    eye_inside_thin_tube(&s);
    bt_view v;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "%s", err);
    static uint64_t px[16 * 16];
    bt_zbuf zb = {px, 16, 16};
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
    bt_tile t = {0, 0, 0, 0};
    bt_domain(&v, &t.u1, &t.v1);
    bt_stats st;
    bt_stats_init(&st);
    cr_expect_eq(bt_render_tile(&v, &t, &zb, &st, err), -1, "the view was rendered");
    cr_expect(strstr(err, "needs more than") && strstr(err, "from the surface"), "message: %s", err);
    cr_expect_leq(st.samples, 16u * 16 * 16 + (1u << 22), "%llu samples spent",
                  (unsigned long long)st.samples);
}

/* Found by fuzz_scene (timeout-dab16aa1..., radii 5e-315 next to the eye)
 * after 69302ec, reduced: a torus at 1e-200 in front of the eye, 1 to the
 * target.  At 1e-150 the frame took milliseconds (and showed nothing); at
 * 1e-160 it did not finish.  Fixed by 714341e: the scene is now refused. */
static void underflowing_scale(bt_scene *s)
{
    const double k = 1e-200;
    s->cam.eye = v3(0, 0, 0);
    s->cam.target = v3(1, 0, 0);
    s->cam.up = v3(0, 0, 1);
    s->torus.center = v3(k, 0, 0.2 * k);
    s->torus.axis = v3(0, 0.3, 1);
    s->torus.R = 0.3 * k;
    s->torus.r = 0.1 * k;
    s->cam.width = s->cam.height = 16;
}

Test(fuzz_regress, scene_underflowing_scale, .timeout = 10)
{
    uint8_t ctl[4] = {0x00, 3, 0x00, 3};
    scene_run(underflowing_scale, ctl, sizeof ctl);
}

/* Found by fuzz_scene after about 450 000 execs (crash-b343b02e...). */
Test(fuzz_regress, scene_shade_inf, .timeout = 10)
{
    static const uint8_t crash[188] = {
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0x20, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x40, 0x18, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x3f, 0x23, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x49, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x10, 0x00, 0x00, 0x00, 0x10, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xb8, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x3f, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x80, 0x00,
        0xbf, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xb8, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf6, 0xd9, 0x96, 0x02,
        0x00, 0x00, 0x00, 0x00, 0x10, 0xf0, 0x20, 0xe0,
    };
    bt_fuzz_scene_one(crash, sizeof crash);
}

static void fov_tiny(bt_scene *s) { s->cam.fov_deg = 1e-300; s->cam.width = s->cam.height = 16; }
static void fov_wide(bt_scene *s) { s->cam.fov_deg = 179.9999; s->cam.width = s->cam.height = 16; }
static void eye_in_tube(bt_scene *s) { s->cam.eye = v3(3, 0, 0); s->cam.width = s->cam.height = 9; }
static void eye_at_centre(bt_scene *s) { s->cam.eye = v3(0, 0, 0); s->cam.target = v3(0, 1, 0); s->cam.width = 16; s->cam.height = 3; }
static void spindle(bt_scene *s) { s->torus.R = 0.5; s->torus.r = 3; s->cam.width = s->cam.height = 16; }
static void far_huge(bt_scene *s)
{
    s->cam.eye = v3(-1e6, -1e6, 1e6);
    s->torus.center = v3(1e6, 1e6, -1e6);
    s->torus.R = 1e6;
    s->torus.r = 1;
    s->cam.width = s->cam.height = 16;
}
static void one_pixel(bt_scene *s) { s->cam.width = s->cam.height = 1; }
static void nan_fov(bt_scene *s) { s->cam.fov_deg = 0.0 / 0.0; }

/* Edge scenes, each tile corner of the domain, paper forced by the hash
 * only where the bytes happen to select it: these must neither crash nor hang. */
Test(fuzz_regress, scene_edges, .timeout = 60)
{
    void (*edits[])(bt_scene *) = {fov_tiny, fov_wide,  eye_in_tube, eye_at_centre,
                                   spindle,  far_huge, one_pixel,   nan_fov};
    static const uint8_t ctls[][4] = {
        {0x00, 0x03, 0x00, 0x03}, {0xff, 0x03, 0xff, 0x03}, {0xc0, 0x01, 0x80, 0x00}, {0x40, 0x00, 0x40, 0x02}};
    for (size_t e = 0; e < sizeof edits / sizeof edits[0]; e++)
        for (size_t c = 0; c < sizeof ctls / sizeof ctls[0]; c++)
            scene_run(edits[e], ctls[c], 4);
}

/* Every method of the default scene at 16 x 16, paper included: the tile
 * bytes are varied until fs_hash selects paper, four times. */
Test(fuzz_regress, scene_all_methods_with_paper, .timeout = 60)
{
    uint8_t b[BT_SCENE_WIRE_SIZE + 4];
    scene_bytes(b, NULL);
    memcpy(b + 80, "\0\0\0\x10\0\0\0\x10", 8); /* width, height 16 */
    int papered = 0;
    for (unsigned k = 0; k < 65536 && papered < 4; k++) {
        b[BT_SCENE_WIRE_SIZE] = (uint8_t)k;
        b[BT_SCENE_WIRE_SIZE + 1] = (uint8_t)(k >> 8);
        b[BT_SCENE_WIRE_SIZE + 2] = 0x00;
        b[BT_SCENE_WIRE_SIZE + 3] = 0x03;
        if (fs_hash(b, sizeof b) % FS_PAPER_EVERY != 0)
            continue;
        bt_fuzz_scene_one(b, sizeof b);
        papered++;
    }
    cr_assert_eq(papered, 4);
}

/* A chain of links with a sphere and a plane through the harness: the object
 * list after the tile bytes (fuzz_scene.c), at 16 x 16, every tile corner. */
Test(fuzz_regress, scene_of_several_objects, .timeout = 60)
{
    bt_scene s = bt_test_chain(3, 1, 16, 16);
    static uint8_t w[BT_SCENE_WIRE_MAX], b[BT_SCENE_WIRE_MAX + 4];
    bt_scene_put_all(w, &s);
    size_t n = bt_scene_wire_size(&s);
    memcpy(b, w, BT_SCENE_WIRE_SIZE);
    memcpy(b + BT_SCENE_WIRE_SIZE + 4, w + BT_SCENE_WIRE_SIZE, n - BT_SCENE_WIRE_SIZE);
    for (unsigned k = 0; k < 16; k++) {
        uint8_t ctl[4] = {(uint8_t)(k * 16), 3, (uint8_t)(k * 16), 3};
        memcpy(b + BT_SCENE_WIRE_SIZE, ctl, 4);
        bt_fuzz_scene_one(b, n + 4);
    }
}

/* ---- Modbus --------------------------------------------------------------- */

/* Found by fuzz_modbus on its seed fc_over_0x80: bt_mb_serve passed fc 0x83
 * to modbus_reply_exception, whose reply function code is
 * (uint8_t)(0x83 + 0x80) = 0x03.  Expected: an exception reply 0x83 0x01
 * (or closing the connection).  Fixed in 5536614. */
Test(fuzz_regress, modbus_fc_over_0x80, .fini = modbus_fini)
{
    modbus_hex("000c 0000 0006 01 83 0000 0001");
    modbus_hex("000c 0000 0002 01 ff");
}

/* Every function the door serves, once well formed and once at each edge. */
Test(fuzz_regress, modbus_requests, .fini = modbus_fini)
{
    modbus_hex("0001 0000 0006 01 03 0000 0031");             /* all 49 holding */
    modbus_hex("0001 0000 0006 01 03 0000 007d");             /* 125: past the map */
    modbus_hex("0001 0000 0006 01 03 0000 007e");             /* 126: over the FC03 cap */
    modbus_hex("0001 0000 0006 01 03 ffff 0001");             /* address 65535 */
    modbus_hex("0002 0000 0006 01 04 0000 0010 0003 0000 0006 01 04 000f 0002");
    modbus_hex("0003 0000 0006 01 01 0000 07d0 0003 0000 0006 01 02 0000 07d1");
    modbus_hex("0004 0000 0006 01 05 0000 ff00 0004 0000 0006 01 05 0000 1234");
    modbus_hex("0005 0000 0006 01 06 002d 0000");             /* width 0: refused */
    modbus_hex("0005 0000 0006 01 06 002f 0004");             /* method 4: refused */
    modbus_hex("0005 0000 0006 01 06 0012 4248");             /* half of fov */
    modbus_hex("0006 0000 000b 01 10 0012 0002 04 7fc0 0000"); /* fov NaN */
    modbus_hex("0006 0000 000b 01 10 0012 0002 04 4248 0000"); /* fov 50 */
    modbus_hex("0006 0000 000b 01 10 0012 0002 05 4248 0000"); /* byte count lies */
    modbus_hex("0006 0000 0009 01 10 0014 0001 02 4040");      /* R, one word of two */
    modbus_hex("0007 0000 0008 01 0f 0000 0001 01 01 0007 0000 0008 01 0f 0000 07b1 01 01");
    /* the whole map in one FC16: the default scene's values, width 0 at the end */
    char hex[512];
    int o = snprintf(hex, sizeof hex, "0008 0000 0069 01 10 0000 0031 62");
    for (int i = 0; i < 49; i++)
        o += snprintf(hex + o, sizeof hex - (size_t)o, " %04x", i == 45 ? 0 : 0x3f80);
    modbus_hex(hex);
}

/* MBAP headers the door must close on, and a stream cut mid-ADU. */
Test(fuzz_regress, modbus_framing, .fini = modbus_fini)
{
    modbus_hex("000d 0001 0006 01 03 0000 0001");                  /* protocol id 1 */
    modbus_hex("000e 0000 0001 01");                               /* length 1 */
    modbus_hex("000e 0000 0000");                                  /* length 0 */
    modbus_hex("000f 0000 00ff 01 03");                            /* length 255 */
    modbus_hex("0010 0000 00fe 01 10 0000 007b f6");               /* 254, cut */
    modbus_hex("0011 0000 0006 01 03 0000 0001 0011 0000 0006 01"); /* second one cut */
    /* 4096 bytes of whole requests back to back, then one more */
    static uint8_t b[4096 + 12];
    size_t n = 0;
    while (n + 12 <= sizeof b) {
        uint8_t req[12] = {0, 1, 0, 0, 0, 6, 1, 3, 0, 0, 0, 1};
        memcpy(b + n, req, 12);
        n += 12;
    }
    bt_fuzz_modbus_one(b, n);
    /* an ADU of the largest length (254) of garbage after the unit id */
    uint8_t big[6 + 254];
    memset(big, 0xA5, sizeof big);
    big[2] = big[3] = 0;
    big[4] = 0;
    big[5] = 254;
    big[7] = 0x10;
    bt_fuzz_modbus_one(big, sizeof big);
}
