/* test_modbus_map.c - the Modbus door without sockets: MBAP framing, float word
 * order, the register map over a bt_state, validation and atomicity of
 * writes, exception codes, the render coil, the allowlist.
 *
 * bt_mb_serve is driven with hand-built ADUs; every reply is checked byte
 * by byte (MBAP echo, function code, data or exception code).
 */
#include <criterion/criterion.h>

#include <arpa/inet.h>
#include <math.h>
#include <netinet/in.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>

#include <modbus/modbus.h> /* only to show the 3.1.6 float setter's byte order */

#include "server/modbus.h"
#include "worker/render.h"

static bt_state st;
static bt_mb *mb;
static bt_mb_status fake;

static void fake_status(void *ctx, bt_mb_status *out)
{
    (void)ctx;
    *out = fake;
}

static void open_door(int read_only)
{
    bt_limits lim;
    bt_limits_default(&lim);
    bt_state_init(&st, &lim);
    memset(&fake, 0, sizeof fake);
    bt_mb_opts o;
    bt_mb_opts_default(&o);
    o.read_only = read_only;
    char err[BT_ERR_LEN];
    mb = bt_mb_new(&o, &st, fake_status, NULL, err);
    cr_assert_not_null(mb, "bt_mb_new: %s", err);
}

static void setup(void) { open_door(0); }

static void teardown(void)
{
    bt_mb_free(mb);
    mb = NULL;
    bt_state_free(&st);
}

/* ---- request and reply helpers ------------------------------------------ */

typedef struct reply {
    uint8_t b[BT_MB_MAX_ADU];
    size_t len;
} reply;

/* ADU: tid, unit, then the PDU bytes. */
static size_t adu(uint8_t *out, uint16_t tid, uint8_t unit, const uint8_t *pdu, size_t plen)
{
    out[0] = (uint8_t)(tid >> 8);
    out[1] = (uint8_t)tid;
    out[2] = out[3] = 0;
    out[4] = (uint8_t)((plen + 1) >> 8);
    out[5] = (uint8_t)(plen + 1);
    out[6] = unit;
    memcpy(out + 7, pdu, plen);
    return 7 + plen;
}

static void serve_pdu(uint16_t tid, const uint8_t *pdu, size_t plen, reply *r)
{
    uint8_t req[BT_MB_MAX_ADU + 16];
    size_t n = adu(req, tid, 1, pdu, plen);
    bt_buf out;
    bt_buf_init(&out, 4096);
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_mb_serve(mb, req, n, &out, err), 0, "bt_mb_serve: %s", err);
    cr_assert_geq(out.len, 9u);
    cr_assert_leq(out.len, sizeof r->b);
    memcpy(r->b, out.data, out.len);
    r->len = out.len;
    bt_buf_free(&out);
    /* MBAP echo: same tid, protocol 0, a length that matches, same unit */
    cr_assert_eq((r->b[0] << 8) | r->b[1], tid);
    cr_assert_eq(r->b[2] | r->b[3], 0);
    cr_assert_eq((size_t)((r->b[4] << 8) | r->b[5]), r->len - 6);
    cr_assert_eq(r->b[6], 1);
}

/* Sends the PDU and expects exception `code` for its function. */
static void expect_ex(const uint8_t *pdu, size_t plen, int code)
{
    reply r;
    serve_pdu(7, pdu, plen, &r);
    cr_assert_eq(r.len, 9u, "exception reply is 9 bytes, got %zu (fc %02x)", r.len, r.b[7]);
    cr_assert_eq(r.b[7], pdu[0] | 0x80, "fc %02x", r.b[7]);
    cr_assert_eq(r.b[8], code, "function %02x: exception %d, expected %d", pdu[0], r.b[8], code);
}

static void read_regs(uint8_t fc, unsigned addr, unsigned qty, uint16_t *out)
{
    uint8_t pdu[5] = {fc, (uint8_t)(addr >> 8), (uint8_t)addr, (uint8_t)(qty >> 8), (uint8_t)qty};
    reply r;
    serve_pdu(1, pdu, 5, &r);
    cr_assert_eq(r.b[7], fc, "read fc %u answered with %02x (exception %u)", fc, r.b[7], r.b[8]);
    cr_assert_eq(r.b[8], 2 * qty);
    for (unsigned i = 0; i < qty; i++)
        out[i] = (uint16_t)((r.b[9 + 2 * i] << 8) | r.b[10 + 2 * i]);
}

static int read_bit(uint8_t fc, unsigned addr)
{
    uint8_t pdu[5] = {fc, 0, (uint8_t)addr, 0, 1};
    reply r;
    serve_pdu(1, pdu, 5, &r);
    cr_assert_eq(r.b[7], fc);
    cr_assert_eq(r.b[8], 1);
    return r.b[9] & 1;
}

/* FC16; returns 0 on the normal echo, else the exception code. */
static int write_regs(unsigned addr, unsigned qty, const uint16_t *v)
{
    uint8_t pdu[256];
    pdu[0] = 0x10;
    pdu[1] = (uint8_t)(addr >> 8);
    pdu[2] = (uint8_t)addr;
    pdu[3] = (uint8_t)(qty >> 8);
    pdu[4] = (uint8_t)qty;
    pdu[5] = (uint8_t)(2 * qty);
    for (unsigned i = 0; i < qty; i++) {
        pdu[6 + 2 * i] = (uint8_t)(v[i] >> 8);
        pdu[7 + 2 * i] = (uint8_t)v[i];
    }
    reply r;
    serve_pdu(3, pdu, 6 + 2 * qty, &r);
    if (r.b[7] == 0x90)
        return r.b[8];
    cr_assert_eq(r.b[7], 0x10);
    cr_assert_eq(r.len, 12u);
    cr_assert_eq(memcmp(r.b + 8, pdu + 1, 4), 0, "FC16 echo: address and quantity");
    return 0;
}

static int write_reg(unsigned addr, uint16_t v)
{
    uint8_t pdu[5] = {0x06, (uint8_t)(addr >> 8), (uint8_t)addr, (uint8_t)(v >> 8), (uint8_t)v};
    reply r;
    serve_pdu(4, pdu, 5, &r);
    if (r.b[7] == 0x86)
        return r.b[8];
    cr_assert_eq(r.b[7], 0x06);
    cr_assert_eq(r.len, 12u);
    cr_assert_eq(memcmp(r.b + 7, pdu, 5), 0, "FC06 echo");
    return 0;
}

static int write_float(unsigned addr, float f)
{
    uint16_t v[2];
    bt_mb_put_f32(v, f);
    return write_regs(addr, 2, v);
}

static float reg_float(unsigned addr)
{
    uint16_t v[2];
    read_regs(0x03, addr, 2, v);
    return bt_mb_get_f32(v);
}

/* ---- floats and framing ------------------------------------------------- */

Test(modbus_float, abcd_word_order)
{
    uint16_t r[2];
    bt_mb_put_f32(r, 123456.0f);
    cr_assert_eq(r[0], 0x47F1, "high word %04x", r[0]);
    cr_assert_eq(r[1], 0x2000, "low word %04x", r[1]);
    cr_assert_eq(bt_mb_get_f32(r), 123456.0f);
    /* libmodbus 3.1.6's getter agrees; its setter swaps the bytes (not used) */
    cr_assert_eq(modbus_get_float_abcd(r), 123456.0f);
    uint16_t lib[2];
    modbus_set_float_abcd(123456.0f, lib);
    cr_log_info("modbus_set_float_abcd(123456.0) = %04X %04X (ours %04X %04X)", lib[0], lib[1],
                r[0], r[1]);
    bt_mb_put_f32(r, -1.5f);
    cr_assert_eq(r[0], 0xBFC0);
    cr_assert_eq(r[1], 0x0000);
}

Test(modbus_frame, mbap_checks)
{
    uint8_t b[300];
    size_t n = 0;
    memset(b, 0, sizeof b);
    cr_assert_eq(bt_mb_frame(b, 0, &n), BT_MB_NEED_MORE);
    cr_assert_eq(bt_mb_frame(b, 6, &n), BT_MB_NEED_MORE);
    /* length 6: unit + FC03 request */
    uint8_t ok[12] = {0x12, 0x34, 0, 0, 0, 6, 1, 3, 0, 0, 0, 1};
    for (size_t k = 0; k < sizeof ok; k++)
        cr_assert_eq(bt_mb_frame(ok, k, &n), k < 7 ? BT_MB_NEED_MORE : BT_MB_NEED_MORE);
    cr_assert_eq(bt_mb_frame(ok, sizeof ok, &n), BT_MB_FRAME_OK);
    cr_assert_eq(n, 12u);
    memcpy(b, ok, sizeof ok);
    memcpy(b + 12, ok, sizeof ok);
    cr_assert_eq(bt_mb_frame(b, 24, &n), BT_MB_FRAME_OK);
    cr_assert_eq(n, 12u, "the first of two pipelined frames");
    /* protocol id not 0 */
    uint8_t bad[12];
    memcpy(bad, ok, sizeof ok);
    bad[3] = 1;
    cr_assert_eq(bt_mb_frame(bad, 7, &n), BT_MB_FRAME_BAD);
    /* length 0, 1, 255, 65535 */
    uint16_t lens[] = {0, 1, 255, 65535};
    for (size_t i = 0; i < 4; i++) {
        memcpy(bad, ok, sizeof ok);
        bad[4] = (uint8_t)(lens[i] >> 8);
        bad[5] = (uint8_t)lens[i];
        cr_assert_eq(bt_mb_frame(bad, 7, &n), BT_MB_FRAME_BAD, "length %u", lens[i]);
    }
    /* 2 and 254 are the bounds */
    memcpy(bad, ok, sizeof ok);
    bad[5] = 2;
    cr_assert_eq(bt_mb_frame(bad, 8, &n), BT_MB_FRAME_OK);
    cr_assert_eq(n, 8u);
    memset(b, 0, sizeof b);
    b[5] = 254;
    cr_assert_eq(bt_mb_frame(b, 259, &n), BT_MB_NEED_MORE);
    cr_assert_eq(bt_mb_frame(b, 260, &n), BT_MB_FRAME_OK);
    cr_assert_eq(n, 260u);
}

/* ---- the map ------------------------------------------------------------ */

TestSuite(modbus_map, .init = setup, .fini = teardown);

Test(modbus_map, holding_registers_show_the_scene)
{
    uint16_t h[BT_MB_HR_COUNT];
    read_regs(0x03, 0, BT_MB_HR_COUNT, h);
    bt_scene d;
    bt_scene_default(&d);
    cr_assert_eq(bt_mb_get_f32(&h[0]), (float)d.cam.eye.x);
    cr_assert_eq(bt_mb_get_f32(&h[2]), (float)d.cam.eye.y);
    cr_assert_eq(bt_mb_get_f32(&h[4]), (float)d.cam.eye.z);
    cr_assert_eq(bt_mb_get_f32(&h[16]), (float)d.cam.up.z);
    cr_assert_eq(bt_mb_get_f32(&h[18]), (float)d.cam.fov_deg);
    cr_assert_eq(bt_mb_get_f32(&h[20]), (float)d.torus.R);
    cr_assert_eq(bt_mb_get_f32(&h[22]), (float)d.torus.r);
    cr_assert_eq(bt_mb_get_f32(&h[34]), (float)d.torus.axis.z);
    cr_assert_eq(bt_mb_get_f32(&h[40]), (float)d.light.z);
    cr_assert_eq(h[42], d.torus.color[0]);
    cr_assert_eq(h[43], d.torus.color[1]);
    cr_assert_eq(h[44], d.torus.color[2]);
    cr_assert_eq(h[45], d.cam.width);
    cr_assert_eq(h[46], d.cam.height);
    cr_assert_eq(h[47], (uint16_t)d.method);
    cr_assert_eq(h[48], (uint16_t)d.policy);
    cr_assert_eq(h[49], 1, "aa");
}

/* Register 49 is the anti-aliasing level: 1..BT_MAX_AA, and only where
 * the method takes it. */
Test(modbus_map, aa_register)
{
    cr_assert_eq(write_reg(49, 4), 0);
    cr_assert_eq(st.scene.aa, 4u);
    uint16_t h[BT_MB_HR_COUNT];
    read_regs(0x03, 0, BT_MB_HR_COUNT, h);
    cr_assert_eq(h[49], 4);
    uint32_t gen = st.generation;
    cr_assert_eq(write_reg(49, 0), 3, "aa 0");
    cr_assert_eq(write_reg(49, BT_MAX_AA + 1), 3, "aa 9");
    cr_assert_eq(write_reg(47, BT_METHOD_CONSTGRID), 3, "constgrid refuses aa 4");
    cr_assert_eq(st.generation, gen);
    cr_assert_eq(write_reg(49, 1), 0);
    cr_assert_eq(write_reg(47, BT_METHOD_CONSTGRID), 0, "constgrid at aa 1");
}

Test(modbus_map, float_write_and_the_123456_value)
{
    cr_assert_eq(write_float(0, 123456.0f), 0);
    uint16_t v[2];
    read_regs(0x03, 0, 2, v);
    cr_assert_eq(v[0], 0x47F1);
    cr_assert_eq(v[1], 0x2000);
    cr_assert_eq(st.scene.cam.eye.x, 123456.0);
    cr_assert_eq(st.generation, 2u);
    cr_assert_eq(write_float(18, 35.5f), 0);
    cr_assert_eq(st.scene.cam.fov_deg, 35.5);
    cr_assert_eq(reg_float(18), 35.5f);
    cr_assert_eq(st.generation, 3u);
}

/* The paper's other methods (constgrid 4, iterative 5, hybrid 6) are
 * writable like the first four. */
Test(modbus_map, method_register_takes_the_paper_methods)
{
    for (uint16_t m = BT_METHOD_CONSTGRID; m <= BT_METHOD_HYBRID; m++) {
        cr_assert_eq(write_reg(47, m), 0, "method %u", m);
        cr_assert_eq(st.scene.method, (bt_method)m);
    }
}

Test(modbus_map, uint16_writes)
{
    cr_assert_eq(write_reg(45, 640), 0);
    cr_assert_eq(write_reg(46, 480), 0);
    cr_assert_eq(write_reg(47, 2), 0);
    cr_assert_eq(write_reg(48, 1), 0);
    cr_assert_eq(write_reg(42, 10), 0);
    cr_assert_eq(st.scene.cam.width, 640u);
    cr_assert_eq(st.scene.cam.height, 480u);
    cr_assert_eq(st.scene.method, BT_METHOD_ANALYTIC);
    cr_assert_eq(st.scene.policy, BT_POLICY_CENTER);
    cr_assert_eq(st.scene.torus.color[0], 10);
    cr_assert_eq(st.generation, 6u);
    /* the same value again is no change: no new generation */
    cr_assert_eq(write_reg(45, 640), 0);
    cr_assert_eq(write_float(18, 50.0f), 0);
    cr_assert_eq(st.generation, 6u);
}

Test(modbus_map, invalid_values_get_03_and_change_nothing)
{
    bt_scene before = st.scene;
    uint32_t gen = st.generation;
    cr_assert_eq(write_float(18, NAN), 3, "NaN fov");
    cr_assert_eq(write_float(0, INFINITY), 3, "inf eye.x");
    cr_assert_eq(write_float(18, 180.0f), 3, "fov 180");
    cr_assert_eq(write_float(18, 0.0f), 3, "fov 0");
    cr_assert_eq(write_float(20, -1.0f), 3, "R < 0");
    uint16_t zero[6] = {0};
    cr_assert_eq(write_regs(12, 6, zero), 3, "zero up");
    /* up parallel to target - eye = (0, 8, -6) */
    uint16_t par[6];
    bt_mb_put_f32(&par[0], 0.0f);
    bt_mb_put_f32(&par[2], 4.0f);
    bt_mb_put_f32(&par[4], -3.0f);
    cr_assert_eq(write_regs(12, 6, par), 3, "view-parallel up");
    cr_assert_eq(write_reg(45, 16385), 3, "width over the cap");
    cr_assert_eq(write_reg(45, 0), 3, "width 0");
    cr_assert_eq(write_reg(42, 256), 3, "red 256");
    cr_assert_eq(write_reg(47, BT_METHOD_COUNT), 3, "method past the last (hybrid, 6)");
    cr_assert_eq(write_reg(48, 3), 3, "policy 3");
    /* 16384 x 16384 passes each side but not the pixel cap */
    uint16_t wh[2] = {16384, 16384};
    cr_assert_eq(write_regs(45, 2, wh), 3, "size over the pixel cap");
    cr_assert_eq(st.generation, gen);
    cr_assert_eq(memcmp(&st.scene, &before, sizeof before), 0);
}

Test(modbus_map, fc16_is_atomic)
{
    /* colours fine, method bad: nothing of it applies */
    uint16_t v[6] = {1, 2, 3, 320, 200, 9};
    cr_assert_eq(write_regs(42, 6, v), 3);
    cr_assert_eq(st.scene.torus.color[0], 246);
    cr_assert_eq(st.scene.cam.width, 1280u);
    cr_assert_eq(st.generation, 1u);
    /* eye above the torus with up (0, 1, 0): each write alone would make up
     * parallel to the view (eye first) -- together they are fine */
    uint16_t cam[18];
    float f[9] = {0, 0, 10, 0, 0, 0, 0, 1, 0};
    for (int i = 0; i < 9; i++)
        bt_mb_put_f32(&cam[2 * i], f[i]);
    cr_assert_eq(write_regs(0, 6, cam), 3, "eye alone: up (0,0,1) parallel to the view");
    cr_assert_eq(write_regs(0, 18, cam), 0);
    cr_assert_eq(st.generation, 2u, "one FC16, one generation");
    cr_assert_eq(st.scene.cam.eye.z, 10.0);
    cr_assert_eq(st.scene.cam.up.y, 1.0);
}

Test(modbus_map, half_floats_get_02)
{
    cr_assert_eq(write_reg(18, 0x4200), 2, "FC06 to the high half of fov");
    cr_assert_eq(write_reg(19, 0), 2, "FC06 to the low half of fov");
    uint16_t v[4] = {0x4200, 0, 0x4200, 0};
    cr_assert_eq(write_regs(19, 2, v), 2, "starts mid-float");
    cr_assert_eq(write_regs(18, 1, v), 2, "ends mid-float");
    cr_assert_eq(write_regs(17, 4, v), 2, "both ends mid-float");
    cr_assert_eq(write_regs(41, 2, v), 2, "light.z low half + red");
    cr_assert_eq(st.generation, 1u);
    /* a half-float read is fine */
    uint16_t r[1];
    read_regs(0x03, 19, 1, r);
}

Test(modbus_map, addresses_outside_get_02)
{
    uint8_t a[5] = {0x03, 0, 41, 0, 10};
    expect_ex(a, 5, 2);
    uint8_t b[5] = {0x03, 0, 50, 0, 1};
    expect_ex(b, 5, 2);
    uint8_t c[5] = {0x04, 0, BT_MB_IR_COUNT, 0, 1};
    expect_ex(c, 5, 2);
    uint8_t d[5] = {0x01, 0, 0, 0, 2};
    expect_ex(d, 5, 2);
    uint8_t e[5] = {0x02, 0, 1, 0, 1};
    expect_ex(e, 5, 2);
    uint8_t f[5] = {0x05, 0, 1, 0xFF, 0};
    expect_ex(f, 5, 2);
    uint8_t g[5] = {0x06, 0, 50, 0, 1};
    expect_ex(g, 5, 2);
    uint8_t h[5] = {0x03, 0xFF, 0xFF, 0, 1};
    expect_ex(h, 5, 2);
    cr_assert_eq(write_reg(200, 1), 2);
}

Test(modbus_map, bad_quantities_and_lengths_get_03)
{
    uint8_t a[5] = {0x03, 0, 0, 0, 0};
    expect_ex(a, 5, 3);
    uint8_t b[5] = {0x03, 0, 0, 0, 126};
    expect_ex(b, 5, 3);
    uint8_t c[5] = {0x01, 0, 0, 0x07, 0xD1}; /* 2001 bits */
    expect_ex(c, 5, 3);
    uint8_t d[4] = {0x03, 0, 0, 1}; /* short */
    expect_ex(d, 4, 3);
    uint8_t e[6] = {0x04, 0, 0, 0, 1, 0}; /* long */
    expect_ex(e, 6, 3);
    uint8_t f[5] = {0x05, 0, 0, 0x12, 0x34}; /* coil value */
    expect_ex(f, 5, 3);
    /* FC16: byte count not 2 * quantity, or fewer bytes than it says */
    uint8_t g[10] = {0x10, 0, 45, 0, 2, 2, 0, 1, 0, 1};
    expect_ex(g, 10, 3);
    uint8_t h[8] = {0x10, 0, 45, 0, 2, 4, 0, 1};
    expect_ex(h, 8, 3);
    uint8_t i[6] = {0x10, 0, 45, 0, 0, 0};
    expect_ex(i, 6, 3);
    uint8_t j[1] = {0x03};
    expect_ex(j, 1, 3);
    /* FC15: byte count */
    uint8_t k[8] = {0x0F, 0, 0, 0, 1, 2, 1, 0};
    expect_ex(k, 8, 3);
}

Test(modbus_map, unsupported_functions_get_01_fast)
{
    /* 0x80..0xFF are exception codes: answered fc | 0x80 (= fc), exception 01 */
    static const uint8_t fcs[] = {0x00, 0x07, 0x08, 0x0B, 0x11, 0x14, 0x16, 0x17,
                                  0x2B, 0x41, 0x7F, 0x80, 0x83, 0x90, 0xFF};
    double t0 = bt_now_ms();
    for (int round = 0; round < 10; round++)
        for (size_t i = 0; i < sizeof fcs; i++) {
            uint8_t pdu[5] = {fcs[i], 0, 0, 0, 1};
            expect_ex(pdu, 5, 1);
        }
    double ms = bt_now_ms() - t0;
    cr_assert_lt(ms, 100.0, "150 exceptions took %.1f ms: something sleeps", ms);
    /* the bad-request paths of libmodbus would sleep: ours do not */
    t0 = bt_now_ms();
    for (int round = 0; round < 50; round++) {
        uint8_t a[5] = {0x03, 0, 0, 0, 0};
        expect_ex(a, 5, 3);
    }
    ms = bt_now_ms() - t0;
    cr_assert_lt(ms, 100.0, "50 quantity exceptions took %.1f ms", ms);
}

Test(modbus_map, unit_id_and_tid_echoed)
{
    uint8_t pdu[5] = {0x03, 0, 45, 0, 1};
    uint8_t req[16];
    size_t n = adu(req, 0xBEEF, 0xFF, pdu, 5);
    bt_buf out;
    bt_buf_init(&out, 4096);
    cr_assert_eq(bt_mb_serve(mb, req, n, &out, NULL), 0);
    cr_assert_eq(out.len, 11u);
    cr_assert_eq(out.data[0], 0xBE);
    cr_assert_eq(out.data[1], 0xEF);
    cr_assert_eq(out.data[6], 0xFF);
    cr_assert_eq((out.data[9] << 8) | out.data[10], 1280);
    bt_buf_free(&out);
}

Test(modbus_map, input_registers)
{
    fake.rendering = 0;
    fake.last_error = 0;
    fake.frames = 0x12345678u;
    fake.last_render_ms = 12.345;
    fake.workers_alive = 2;
    fake.proto_clients = 3;
    fake.has_last = 1;
    fake.last_generation = 0x10002u;
    fake.last_width = 320;
    fake.last_height = 240;
    uint16_t ir[BT_MB_IR_COUNT];
    read_regs(0x04, 0, BT_MB_IR_COUNT, ir);
    cr_assert_eq(ir[0], BT_MB_STATUS_IDLE);
    cr_assert_eq(ir[1], 0x1234);
    cr_assert_eq(ir[2], 0x5678);
    cr_assert_eq(((uint32_t)ir[3] << 16) | ir[4], 12345u);
    cr_assert_eq(ir[5], 0);
    cr_assert_eq(ir[6], 2);
    cr_assert_eq(ir[7], 3, "3 binary clients, no Modbus connection in this test");
    cr_assert_eq(((uint32_t)ir[8] << 16) | ir[9], st.generation);
    cr_assert_eq(((uint32_t)ir[10] << 16) | ir[11], 0x10002u);
    cr_assert_eq(ir[12], 320);
    cr_assert_eq(ir[13], 240);
    cr_assert_eq(ir[14], 0);
    cr_assert_eq(ir[15], 0);
    fake.last_error = 12;
    read_regs(0x04, 0, 1, ir);
    cr_assert_eq(ir[0], BT_MB_STATUS_ERROR);
    fake.rendering = 1;
    read_regs(0x04, 0, 1, ir);
    cr_assert_eq(ir[0], BT_MB_STATUS_RENDERING);
    cr_assert_eq(read_bit(0x02, 0), 1, "busy");
    fake.rendering = 0;
    cr_assert_eq(read_bit(0x02, 0), 0);
    /* the generation follows a write */
    cr_assert_eq(write_reg(45, 800), 0);
    read_regs(0x04, 8, 2, ir);
    cr_assert_eq(((uint32_t)ir[0] << 16) | ir[1], 2u);
}

Test(modbus_map, render_coil)
{
    cr_assert_eq(read_bit(0x01, 0), 0);
    cr_assert_eq(bt_mb_take_render(mb), 0);
    uint8_t on[5] = {0x05, 0, 0, 0xFF, 0};
    reply r;
    serve_pdu(9, on, 5, &r);
    cr_assert_eq(r.len, 12u);
    cr_assert_eq(memcmp(r.b + 7, on, 5), 0, "FC05 echo");
    cr_assert_eq(read_bit(0x01, 0), 1);
    cr_assert_eq(read_bit(0x02, 0), 1, "busy while a render is asked for");
    cr_assert_eq(bt_mb_take_render(mb), 1);
    cr_assert_eq(bt_mb_take_render(mb), 0, "taken once");
    cr_assert_eq(read_bit(0x01, 0), 1, "still 1 while in flight");
    bt_mb_render_done(mb, 1);
    cr_assert_eq(read_bit(0x01, 0), 0, "cleared when done");
    cr_assert_eq(read_bit(0x02, 0), 0);
    /* FC15 sets it too; a second request while in flight renders again */
    uint8_t on15[7] = {0x0F, 0, 0, 0, 1, 1, 1};
    serve_pdu(10, on15, 7, &r);
    cr_assert_eq(r.b[7], 0x0F);
    cr_assert_eq(bt_mb_take_render(mb), 1);
    serve_pdu(11, on, 5, &r);
    bt_mb_render_done(mb, 1);
    cr_assert_eq(read_bit(0x01, 0), 1, "asked again while in flight");
    cr_assert_eq(bt_mb_take_render(mb), 1);
    bt_mb_render_done(mb, 0);
    cr_assert_eq(read_bit(0x01, 0), 0);
    /* writing 0 is accepted and does nothing */
    uint8_t off[5] = {0x05, 0, 0, 0, 0};
    serve_pdu(12, off, 5, &r);
    cr_assert_eq(r.b[7], 0x05);
    cr_assert_eq(bt_mb_take_render(mb), 0);
}

Test(modbus_ro, writes_get_01)
{
    open_door(1);
    uint8_t coil[5] = {0x05, 0, 0, 0xFF, 0};
    expect_ex(coil, 5, 1);
    cr_assert_eq(write_reg(45, 640), 1);
    cr_assert_eq(write_float(18, 30.0f), 1);
    uint8_t c15[7] = {0x0F, 0, 0, 0, 1, 1, 1};
    expect_ex(c15, 7, 1);
    cr_assert_eq(st.generation, 1u);
    cr_assert_eq(bt_mb_take_render(mb), 0);
    uint16_t ir[BT_MB_HR_COUNT];
    read_regs(0x04, 15, 1, ir);
    cr_assert_eq(ir[0], BT_MB_FLAG_READ_ONLY);
    read_regs(0x03, 0, BT_MB_HR_COUNT, ir);
    teardown();
}

/* ---- allowlist ---------------------------------------------------------- */

static struct sockaddr_storage v4(const char *a)
{
    struct sockaddr_storage ss;
    memset(&ss, 0, sizeof ss);
    struct sockaddr_in *s = (struct sockaddr_in *)&ss;
    s->sin_family = AF_INET;
    cr_assert_eq(inet_pton(AF_INET, a, &s->sin_addr), 1);
    return ss;
}

static struct sockaddr_storage v6(const char *a)
{
    struct sockaddr_storage ss;
    memset(&ss, 0, sizeof ss);
    struct sockaddr_in6 *s = (struct sockaddr_in6 *)&ss;
    s->sin6_family = AF_INET6;
    cr_assert_eq(inet_pton(AF_INET6, a, &s->sin6_addr), 1);
    return ss;
}

Test(modbus_allow, parse_and_match)
{
    bt_mb_cidr l[8];
    int n;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_mb_allow_parse("10.0.0.0/8,192.168.1.5,fd00::/8,127.0.0.1/32", l, 8, &n, err),
                 0, "%s", err);
    cr_assert_eq(n, 4);
    struct sockaddr_storage a;
    a = v4("10.1.2.3");
    cr_assert(bt_mb_allowed(l, n, (struct sockaddr *)&a));
    a = v4("11.1.2.3");
    cr_assert_not(bt_mb_allowed(l, n, (struct sockaddr *)&a));
    a = v4("192.168.1.5");
    cr_assert(bt_mb_allowed(l, n, (struct sockaddr *)&a));
    a = v4("192.168.1.6");
    cr_assert_not(bt_mb_allowed(l, n, (struct sockaddr *)&a));
    a = v6("fd12::1");
    cr_assert(bt_mb_allowed(l, n, (struct sockaddr *)&a));
    a = v6("fe80::1");
    cr_assert_not(bt_mb_allowed(l, n, (struct sockaddr *)&a));
    a = v6("::ffff:10.9.9.9");
    cr_assert(bt_mb_allowed(l, n, (struct sockaddr *)&a), "v4-mapped peer matches the v4 entry");
    cr_assert(bt_mb_allowed(l, 0, (struct sockaddr *)&a), "no list: everyone");
    cr_assert_eq(bt_mb_allow_parse("10.0.0.0/12,0.0.0.0/0", l, 8, &n, err), 0);
    a = v4("8.8.8.8");
    cr_assert(bt_mb_allowed(l, n, (struct sockaddr *)&a));
    const char *bad[] = {"", ",", "10.0.0.0/33", "10.0.0.0/", "fd00::/129", "host.example",
                         "10.0.0.1,", "1.2.3.4/-1", "1.2.3.4/8x"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++)
        cr_assert_eq(bt_mb_allow_parse(bad[i], l, 8, &n, err), -1, "\"%s\" accepted", bad[i]);
    cr_assert_eq(bt_mb_allow_parse("1.1.1.1,2.2.2.2,3.3.3.3", l, 2, &n, err), -1, "over cap");
}
