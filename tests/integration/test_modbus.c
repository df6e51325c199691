/* test_modbus.c - the Modbus door of a real btserver (proto/MODBUS.md),
 * driven by masters nobody here wrote -- mbpoll and pymodbus -- and by raw
 * sockets for what they cannot do: half an MBAP frame held open while
 * others are served, 20 concurrent clients, deep pipelines, hostile
 * headers, the connection cap, the allowlist, the idle timeout; and both
 * doors over one scene (SET_SCENE shows in the registers, a register write
 * shows in GET_SCENE, a coil render is GET_LAST_FRAME's frame).
 *
 * Every server runs with --port 0 --modbus-port 0 and the ports come from
 * the port file (proto= and modbus= lines).  The binary comes from $BT_BIN
 * (exported by `make test`), else bin/.
 */
#include <criterion/criterion.h>

#include <errno.h>
#include <libgen.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/chain.h"
#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"

#define IO_MS 30000 /* bound on one reply; generous: the machine is shared */

static bt_srv srv;
static int mb_port;

static void stop(void)
{
    if (srv.pid > 0)
        bt_srv_stop(&srv, SIGKILL, 5000);
    bt_srv_cleanup(&srv);
}

/* Reads "modbus=PORT" from the port file; 0 if there is none. */
static int port_file_modbus(void)
{
    FILE *f = fopen(srv.port_file, "r");
    if (!f)
        return 0;
    char line[128];
    int p = 0;
    while (fgets(line, sizeof line, f))
        if (sscanf(line, "modbus=%d", &p) == 1)
            break;
    fclose(f);
    return p;
}

/* Starts btserver with --modbus-port 0 plus extra (NULL-terminated, may be NULL). */
static void start(const char *const *extra)
{
    const char *args[40] = {"--workers", "2", "--modbus-port", "0"};
    int n = 4;
    for (int i = 0; extra && extra[i] && n < 38; i++)
        args[n++] = extra[i];
    args[n] = NULL;
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);
    mb_port = port_file_modbus();
    cr_assert_gt(mb_port, 0, "no modbus= line in the port file");
}

static int mb_conn(void)
{
    int fd = bt_tcp_connect(mb_port, IO_MS);
    cr_assert_geq(fd, 0, "connect to modbus port %d: %s", mb_port, strerror(errno));
    return fd;
}

static int proto_conn(void)
{
    int fd = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(fd, 0, "connect to proto port %d: %s", srv.port, strerror(errno));
    return fd;
}

/* ---- raw Modbus ------------------------------------------------------------ */

static size_t mb_adu(uint8_t *out, uint16_t tid, const uint8_t *pdu, size_t plen)
{
    out[0] = (uint8_t)(tid >> 8);
    out[1] = (uint8_t)tid;
    out[2] = out[3] = 0;
    out[4] = (uint8_t)((plen + 1) >> 8);
    out[5] = (uint8_t)(plen + 1);
    out[6] = 1;
    memcpy(out + 7, pdu, plen);
    return 7 + plen;
}

/* Reads one reply into r (at least 260 bytes); returns its length, or -1. */
static int mb_read(int fd, uint8_t *r, int timeout_ms)
{
    if (bt_recv_all(fd, r, 7, timeout_ms) != 0)
        return -1;
    unsigned len = ((unsigned)r[4] << 8) | r[5];
    if (len < 2 || len > 254)
        return -1;
    if (bt_recv_all(fd, r + 7, len - 1, timeout_ms) != 0)
        return -1;
    return (int)(6 + len);
}

/* One request, one reply with the same tid; returns the reply length. */
static int mb_call(int fd, uint16_t tid, const uint8_t *pdu, size_t plen, uint8_t *r)
{
    uint8_t req[300];
    size_t n = mb_adu(req, tid, pdu, plen);
    cr_assert_eq(bt_send_all(fd, req, n), 0);
    int len = mb_read(fd, r, IO_MS);
    cr_assert_gt(len, 0, "no Modbus reply to fc %u", pdu[0]);
    cr_assert_eq((r[0] << 8) | r[1], tid, "reply tid");
    return len;
}

static void mb_read_regs(int fd, uint8_t fc, unsigned addr, unsigned qty, uint16_t *out)
{
    uint8_t pdu[5] = {fc, (uint8_t)(addr >> 8), (uint8_t)addr, 0, (uint8_t)qty};
    uint8_t r[300];
    mb_call(fd, 5, pdu, 5, r);
    cr_assert_eq(r[7], fc, "fc %u answered %02x %02x", fc, r[7], r[8]);
    for (unsigned i = 0; i < qty; i++)
        out[i] = (uint16_t)((r[9 + 2 * i] << 8) | r[10 + 2 * i]);
}

static int mb_bit(int fd, uint8_t fc)
{
    uint8_t pdu[5] = {fc, 0, 0, 0, 1};
    uint8_t r[300];
    mb_call(fd, 6, pdu, 5, r);
    cr_assert_eq(r[7], fc);
    return r[9] & 1;
}

/* FC16; 0 or the exception code. */
static int mb_write_regs(int fd, unsigned addr, unsigned qty, const uint16_t *v)
{
    uint8_t pdu[260] = {0x10, (uint8_t)(addr >> 8), (uint8_t)addr, 0, (uint8_t)qty,
                        (uint8_t)(2 * qty)};
    for (unsigned i = 0; i < qty; i++) {
        pdu[6 + 2 * i] = (uint8_t)(v[i] >> 8);
        pdu[7 + 2 * i] = (uint8_t)v[i];
    }
    uint8_t r[300];
    mb_call(fd, 7, pdu, 6 + 2 * qty, r);
    return r[7] == 0x90 ? r[8] : 0;
}

static void put_f32(uint16_t *r, float f)
{
    uint32_t u;
    memcpy(&u, &f, 4);
    r[0] = (uint16_t)(u >> 16);
    r[1] = (uint16_t)u;
}

static float get_f32(const uint16_t *r)
{
    uint32_t u = ((uint32_t)r[0] << 16) | r[1];
    float f;
    memcpy(&f, &u, 4);
    return f;
}

static uint32_t mb_generation(int fd)
{
    uint16_t ir[2];
    mb_read_regs(fd, 0x04, 8, 2, ir);
    return ((uint32_t)ir[0] << 16) | ir[1];
}

/* Waits for the render coil to read 0. */
static void mb_wait_render(int fd)
{
    double end = bt_ms() + 120000;
    while (mb_bit(fd, 0x01)) {
        cr_assert_lt(bt_ms(), end, "the render coil stayed 1");
        usleep(5000);
    }
}

/* ---- binary protocol ------------------------------------------------------- */

static uint32_t get_scene(int fd, bt_scene *s)
{
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_empty(&b, BT_MSG_GET_SCENE, 11, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_SCENE);
    uint32_t gen = 0;
    cr_assert_eq(bt_dec_scene_reply(m.p, m.h.len, &gen, s, NULL), 0);
    w_free(&m);
    return gen;
}

static uint32_t set_scene(int fd, const bt_scene *s)
{
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_set_scene(&b, 12, s, NULL), 0);
    cr_assert_eq(w_flush(fd, &b), 0);
    bt_buf_free(&b);
    wmsg m;
    cr_assert_eq(w_read(fd, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_SCENE, "SET_SCENE answered type %02x", m.h.type);
    uint32_t gen = 0;
    bt_scene back;
    cr_assert_eq(bt_dec_scene_reply(m.p, m.h.len, &gen, &back, NULL), 0);
    w_free(&m);
    return gen;
}

/* ---- external masters -------------------------------------------------- */

/* Runs cmd through the shell; output (stdout + stderr) into out.  Returns
 * the exit status, or -1. */
static int run(const char *cmd, char *out, size_t cap)
{
    char full[2048];
    snprintf(full, sizeof full, "%s 2>&1", cmd);
    FILE *p = popen(full, "r");
    cr_assert_not_null(p, "popen %s", cmd);
    size_t len = fread(out, 1, cap - 1, p);
    out[len] = 0;
    int st = pclose(p);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static int mbpoll(char *out, size_t cap, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static int mbpoll(char *out, size_t cap, const char *fmt, ...)
{
    char args[512], cmd[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(args, sizeof args, fmt, ap);
    va_end(ap);
    snprintf(cmd, sizeof cmd, "mbpoll -m tcp -p %d -0 -1 -o 5 %s", mb_port, args);
    int rc = run(cmd, out, cap);
    cr_log_info("$ %s -> %d", cmd, rc);
    return rc;
}

/* Value printed by mbpoll for reference ref ("[ref]: \tvalue"). */
static int mbpoll_value(const char *out, int ref, char *val, size_t cap)
{
    char key[32];
    snprintf(key, sizeof key, "[%d]:", ref);
    const char *p = strstr(out, key);
    if (!p)
        return -1;
    p += strlen(key);
    while (*p == ' ' || *p == '\t')
        p++;
    size_t n = strcspn(p, "\r\n");
    if (n >= cap)
        n = cap - 1;
    memcpy(val, p, n);
    val[n] = 0;
    return 0;
}

static int has_tool(const char *path) { return access(path, X_OK) == 0; }

/* ---- mbpoll ------------------------------------------------------------ */

Test(masters, mbpoll_floats_integers_coil_inputs, .fini = stop, .timeout = 180)
{
    if (!has_tool("/usr/bin/mbpoll"))
        cr_skip_test("mbpoll not installed");
    start(NULL);
    static char out[16384];
    char v[64];
    int p = proto_conn();
    bt_scene s;
    uint32_t g0 = get_scene(p, &s);

    /* floats, high word first */
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4:float -B -r 18 127.0.0.1 35.5"), 0, "%s", out);
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4:float -B -r 0 127.0.0.1 123456"), 0, "%s", out);
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4:hex -r 0 -c 2 127.0.0.1"), 0, "%s", out);
    cr_assert_eq(mbpoll_value(out, 0, v, sizeof v), 0, "%s", out);
    cr_expect_str_eq(v, "0x47F1", "123456.0 high word");
    cr_assert_eq(mbpoll_value(out, 1, v, sizeof v), 0, "%s", out);
    cr_expect_str_eq(v, "0x2000", "123456.0 low word");
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4:float -B -r 0 127.0.0.1 0"), 0, "%s", out);
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4:float -B -r 0 -c 12 127.0.0.1"), 0, "%s", out);
    cr_assert_eq(mbpoll_value(out, 18, v, sizeof v), 0, "%s", out);
    cr_expect_str_eq(v, "35.5");
    cr_assert_eq(mbpoll_value(out, 2, v, sizeof v), 0, "%s", out);
    cr_expect_str_eq(v, "-8", "eye.y untouched");

    /* integers: size and method */
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4 -r 45 127.0.0.1 200 150"), 0, "%s", out);
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4 -r 47 127.0.0.1 2"), 0, "%s", out);
    cr_assert_eq(mbpoll(out, sizeof out, "-t 4 -r 45 -c 3 127.0.0.1"), 0, "%s", out);
    cr_assert_eq(mbpoll_value(out, 45, v, sizeof v), 0, "%s", out);
    cr_expect_str_eq(v, "200");
    cr_assert_eq(mbpoll_value(out, 47, v, sizeof v), 0, "%s", out);
    cr_expect_str_eq(v, "2");

    /* the scene changed, on the other door too */
    uint32_t g1 = get_scene(p, &s);
    cr_expect_eq(s.cam.fov_deg, 35.5);
    cr_expect_eq(s.cam.eye.x, 0.0);
    cr_expect_eq(s.cam.width, 200u);
    cr_expect_eq(s.cam.height, 150u);
    cr_expect_eq(s.method, BT_METHOD_ANALYTIC);
    cr_expect_eq(g1, g0 + 5, "fov, eye.x twice, size, method: generation %u -> %u", g0, g1);

    /* a refused write: mbpoll reports the exception and fails */
    cr_expect_neq(mbpoll(out, sizeof out, "-t 4 -r 18 127.0.0.1 5"), 0, "FC06 to half a float");
    cr_expect(strstr(out, "Illegal data address") != NULL, "%s", out);
    cr_expect_neq(mbpoll(out, sizeof out, "-t 4:float -B -r 18 127.0.0.1 200"), 0, "fov 200");
    cr_expect(strstr(out, "Illegal data value") != NULL, "%s", out);

    /* the coil renders; the inputs show it */
    cr_assert_eq(mbpoll(out, sizeof out, "-t 3 -r 0 -c 10 127.0.0.1"), 0, "%s", out);
    cr_assert_eq(mbpoll_value(out, 2, v, sizeof v), 0, "%s", out);
    long frames0 = atol(v);
    cr_assert_eq(mbpoll(out, sizeof out, "-t 0 -r 0 127.0.0.1 1"), 0, "%s", out);
    double end = bt_ms() + 120000;
    for (;;) {
        cr_assert_eq(mbpoll(out, sizeof out, "-t 0 -r 0 127.0.0.1"), 0, "%s", out);
        cr_assert_eq(mbpoll_value(out, 0, v, sizeof v), 0, "%s", out);
        if (strcmp(v, "0") == 0)
            break;
        cr_assert_lt(bt_ms(), end, "coil never cleared");
        usleep(20000);
    }
    cr_assert_eq(mbpoll(out, sizeof out, "-t 3 -r 0 -c 10 127.0.0.1"), 0, "%s", out);
    cr_log_info("input registers after the render:\n%s", out);
    cr_assert_eq(mbpoll_value(out, 0, v, sizeof v), 0);
    cr_expect_str_eq(v, "0", "status idle");
    cr_assert_eq(mbpoll_value(out, 2, v, sizeof v), 0);
    cr_expect_eq(atol(v), frames0 + 1, "frames rendered");
    cr_assert_eq(mbpoll_value(out, 6, v, sizeof v), 0);
    cr_expect_eq(atol(v), 2, "workers alive");
    cr_assert_eq(mbpoll_value(out, 9, v, sizeof v), 0);
    cr_expect_eq((uint32_t)atol(v), g1, "generation low word");
    cr_assert_eq(mbpoll(out, sizeof out, "-t 3:int -B -r 3 127.0.0.1"), 0, "%s", out);
    cr_assert_eq(mbpoll_value(out, 3, v, sizeof v), 0, "%s", out);
    cr_expect_gt(atol(v), 0, "last render time in us");

    /* the coil's frame is the server's last frame */
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 13, 0, NULL), 0);
    cr_assert_eq(w_flush(p, &b), 0);
    bt_buf_free(&b);
    wmsg m;
    cr_assert_eq(w_read(p, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_FRAME, "GET_LAST_FRAME answered %02x", m.h.type);
    bt_wire_frame f;
    cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
    cr_expect_eq(f.width, 200u);
    cr_expect_eq(f.height, 150u);
    cr_expect_eq(f.generation, g1);
    /* the same scene rendered in-process gives the same bytes */
    bt_frame ref;
    memset(&ref, 0, sizeof ref);
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_render_frame(&s, NULL, &ref, err), 0, "%s", err);
    char why[256];
    cr_expect(w_frame_equal(&f, &ref, why, sizeof why), "coil frame vs in-process: %s", why);
    bt_frame_free(&ref);
    bt_wire_frame_free(&f);
    w_free(&m);
    close(p);
}

/* ---- pymodbus ---------------------------------------------------------- */

/* tests/integration/modbus_master.py: next to this source file, found from
 * the working directory (make runs in the repo root) or from $BT_BIN. */
static int find_script(char *out, size_t cap)
{
    char here[512];
    snprintf(here, sizeof here, "%s", __FILE__);
    snprintf(out, cap, "%s/modbus_master.py", dirname(here));
    if (access(out, R_OK) == 0)
        return 0;
    const char *bin = getenv("BT_BIN");
    if (!bin)
        return -1;
    char dir[512];
    snprintf(dir, sizeof dir, "%s", bin);
    for (int up = 0; up < 6; up++) {
        snprintf(out, cap, "%s/tests/integration/modbus_master.py", dir);
        if (access(out, R_OK) == 0)
            return 0;
        char *slash = strrchr(dir, '/');
        if (!slash || slash == dir)
            break;
        *slash = 0;
    }
    return -1;
}

Test(masters, pymodbus_values_render_and_exceptions, .fini = stop, .timeout = 180)
{
    if (!has_tool("/usr/bin/python3") || system("/usr/bin/python3 -c 'import pymodbus' 2>/dev/null"))
        cr_skip_test("python3-pymodbus not installed");
    char script[600];
    cr_assert_eq(find_script(script, sizeof script), 0, "modbus_master.py not found");
    start(NULL);
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "/usr/bin/python3 %s 127.0.0.1 %d", script, mb_port);
    static char out[16384];
    int rc = run(cmd, out, sizeof out);
    cr_log_info("%s:\n%s", cmd, out);
    cr_assert_eq(rc, 0, "pymodbus master failed:\n%s", out);
    cr_expect(strstr(out, "\nPASS") != NULL, "%s", out);
    cr_expect(strstr(out, "exception 01") && strstr(out, "exception 02") &&
                  strstr(out, "exception 03"),
              "01, 02 and 03 all checked");
    /* what the script left is what the binary door sees */
    int p = proto_conn();
    bt_scene s;
    get_scene(p, &s);
    cr_expect_eq(s.cam.width, 160u);
    cr_expect_eq(s.cam.height, 120u);
    cr_expect_eq(s.torus.color[1], 200);
    cr_expect_eq(s.cam.eye.z, 10.0);
    cr_expect_eq(s.cam.up.y, 1.0);
    close(p);
}

/* ---- a half frame stalls no one -------------------------------------------- */

Test(latency, half_frames_delay_no_one, .fini = stop, .timeout = 120)
{
    start(NULL);
    /* three stallers: half an MBAP header; a whole header and part of the
     * PDU; a whole header announcing more than it sends */
    uint8_t full[12];
    uint8_t pdu[5] = {0x03, 0, 45, 0, 1};
    mb_adu(full, 0x7777, pdu, 5);
    int st[3];
    size_t part[3] = {4, 9, 11};
    for (int i = 0; i < 3; i++) {
        st[i] = mb_conn();
        cr_assert_eq(bt_send_all(st[i], full, part[i]), 0);
    }
    usleep(50000);
    int fd = mb_conn(), p = proto_conn();
    double worst = 0, worst_proto = 0, sum = 0;
    const int N = 200;
    for (int i = 0; i < N; i++) {
        uint8_t r[300];
        double t0 = bt_ms();
        mb_call(fd, (uint16_t)i, pdu, 5, r);
        double dt = bt_ms() - t0;
        cr_assert_eq(r[7], 0x03);
        sum += dt;
        if (dt > worst)
            worst = dt;
        if (i % 10 == 0) {
            t0 = bt_ms();
            cr_assert_eq(w_ping(p, (uint32_t)i + 1, IO_MS), 0);
            dt = bt_ms() - t0;
            if (dt > worst_proto)
                worst_proto = dt;
        }
    }
    cr_log_info("with 3 half-frame clients: %d Modbus replies, mean %.3f ms, worst %.3f ms; "
                "worst PING %.3f ms",
                N, sum / N, worst, worst_proto);
    fprintf(stderr, "test_modbus: half-frame latency: mean %.3f ms, worst %.3f ms (Modbus), "
                    "worst %.3f ms (PING)\n",
            sum / N, worst, worst_proto);
    double bound = bt_srv_under_valgrind(&srv) ? 500.0 : 50.0; /* memcheck: ~20x slower */
    cr_expect_lt(worst, bound, "a Modbus reply took %.1f ms while others hold half frames", worst);
    cr_expect_lt(worst_proto, bound, "a PING took %.1f ms", worst_proto);
    /* the stallers finish their frames and are answered */
    for (int i = 0; i < 3; i++) {
        cr_assert_eq(bt_send_all(st[i], full + part[i], sizeof full - part[i]), 0);
        uint8_t r[300];
        cr_assert_eq(mb_read(st[i], r, IO_MS), 11, "staller %d", i);
        cr_expect_eq((r[0] << 8) | r[1], 0x7777);
        close(st[i]);
    }
    close(fd);
    close(p);
}

/* ---- 20 concurrent clients ------------------------------------------------ */

Test(clients, twenty_concurrent, .fini = stop, .timeout = 120)
{
    start(NULL);
    enum { N = 20, ROUNDS = 25 };
    int fd[N];
    for (int i = 0; i < N; i++)
        fd[i] = mb_conn();
    for (int round = 0; round < ROUNDS; round++) {
        /* everyone sends, then everyone reads: the server has 20 requests at once */
        for (int i = 0; i < N; i++) {
            uint8_t pdu[5] = {(uint8_t)(i % 2 ? 0x03 : 0x04), 0, (uint8_t)(i % 8), 0, 2};
            uint8_t req[16];
            size_t n = mb_adu(req, (uint16_t)(round * 100 + i), pdu, 5);
            cr_assert_eq(bt_send_all(fd[i], req, n), 0);
        }
        for (int i = 0; i < N; i++) {
            uint8_t r[300];
            cr_assert_eq(mb_read(fd[i], r, IO_MS), 13, "client %d round %d", i, round);
            cr_assert_eq((r[0] << 8) | r[1], round * 100 + i);
            cr_assert_eq(r[7], i % 2 ? 0x03 : 0x04);
        }
    }
    /* clients connected counts all of them (plus one binary client) */
    int p = proto_conn();
    cr_assert_eq(w_ping(p, 1, IO_MS), 0);
    uint16_t ir[15];
    mb_read_regs(fd[0], 0x04, 0, 15, ir);
    cr_expect_eq(ir[7], N + 1, "clients connected: %u", ir[7]);
    cr_expect_eq(ir[14], N, "Modbus connections: %u", ir[14]);
    /* twenty writers at once: every write lands, one generation each */
    uint32_t g0 = mb_generation(fd[0]);
    for (int i = 0; i < N; i++) {
        uint8_t pdu[5] = {0x06, 0, 42, 0, (uint8_t)(100 + i)};
        uint8_t req[16];
        size_t n = mb_adu(req, (uint16_t)i, pdu, 5);
        cr_assert_eq(bt_send_all(fd[i], req, n), 0);
    }
    for (int i = 0; i < N; i++) {
        uint8_t r[300];
        cr_assert_eq(mb_read(fd[i], r, IO_MS), 12);
        cr_assert_eq(r[7], 0x06);
    }
    cr_expect_eq(mb_generation(fd[0]), g0 + N);
    for (int i = 0; i < N; i++)
        close(fd[i]);
    close(p);
}

/* ---- pipelining ---------------------------------------------------------- */

Test(pipeline, all_answered_in_order_without_delay, .fini = stop, .timeout = 120)
{
    start(NULL);
    int fd = mb_conn();
    enum { N = 600 }; /* ~7 KB: more than the server's 4 KB input buffer */
    static uint8_t buf[N * 20];
    uint8_t expect_fc[N];
    size_t len = 0;
    for (int i = 0; i < N; i++) {
        uint8_t pdu[8];
        size_t pl = 5;
        switch (i % 6) {
        case 0: /* read holding */
            memcpy(pdu, (uint8_t[]){0x03, 0, 0, 0, 4}, 5);
            expect_fc[i] = 0x03;
            break;
        case 1: /* unsupported: libmodbus would sleep 0.5 s and flush the rest */
            memcpy(pdu, (uint8_t[]){0x2B, 0x0E, 1, 0, 0}, 5);
            expect_fc[i] = 0x2B | 0x80;
            break;
        case 2: /* bad quantity: libmodbus's other sleeping path */
            memcpy(pdu, (uint8_t[]){0x03, 0, 0, 0, 0}, 5);
            expect_fc[i] = 0x83;
            break;
        case 3: /* write width */
            memcpy(pdu, (uint8_t[]){0x06, 0, 45, 0x01, (uint8_t)(i % 200)}, 5);
            expect_fc[i] = 0x06;
            break;
        case 4: /* outside the map */
            memcpy(pdu, (uint8_t[]){0x04, 0, 100, 0, 1}, 5);
            expect_fc[i] = 0x84;
            break;
        default: /* read inputs */
            memcpy(pdu, (uint8_t[]){0x04, 0, 0, 0, 10}, 5);
            expect_fc[i] = 0x04;
            break;
        }
        len += mb_adu(buf + len, (uint16_t)i, pdu, pl);
    }
    double t0 = bt_ms();
    cr_assert_eq(bt_send_all(fd, buf, len), 0);
    for (int i = 0; i < N; i++) {
        uint8_t r[300];
        cr_assert_gt(mb_read(fd, r, IO_MS), 0, "reply %d missing", i);
        cr_assert_eq((r[0] << 8) | r[1], i, "reply %d out of order", i);
        cr_assert_eq(r[7], expect_fc[i], "reply %d: fc %02x, expected %02x", i, r[7],
                     expect_fc[i]);
    }
    double ms = bt_ms() - t0;
    cr_log_info("%d pipelined requests (200 exceptions) answered in %.1f ms", N, ms);
    cr_expect_lt(ms, 2000.0, "%d pipelined requests took %.0f ms", N, ms);
    close(fd);
}

/* ---- both doors, one scene ------------------------------------------------ */

Test(doors, set_scene_shows_in_registers_and_back, .fini = stop, .timeout = 120)
{
    start(NULL);
    int p = proto_conn(), fd = mb_conn();
    bt_scene s;
    bt_scene_default(&s);
    s.cam.eye = v3(1.25, -7.5, 4.0);
    s.cam.fov_deg = 40.0;
    s.torus.R = 2.5;
    s.torus.r = 0.75;
    s.torus.color[2] = 77;
    s.cam.width = 321;
    s.cam.height = 123;
    s.method = BT_METHOD_MARCH;
    uint32_t g = set_scene(p, &s);
    uint16_t h[49];
    mb_read_regs(fd, 0x03, 0, 49, h);
    cr_expect_eq(get_f32(&h[0]), 1.25f);
    cr_expect_eq(get_f32(&h[2]), -7.5f);
    cr_expect_eq(get_f32(&h[4]), 4.0f);
    cr_expect_eq(get_f32(&h[18]), 40.0f);
    cr_expect_eq(get_f32(&h[20]), 2.5f);
    cr_expect_eq(get_f32(&h[22]), 0.75f);
    cr_expect_eq(h[44], 77);
    cr_expect_eq(h[45], 321);
    cr_expect_eq(h[46], 123);
    cr_expect_eq(h[47], BT_METHOD_MARCH);
    cr_expect_eq(mb_generation(fd), g, "SET_SCENE's generation in the input registers");

    /* the reverse: a WAIT_SCENE held on the binary door wakes on a Modbus write */
    bt_buf b;
    w_buf(&b);
    cr_assert_eq(bt_enc_wait_scene(&b, 21, g, 20000, NULL), 0);
    cr_assert_eq(w_flush(p, &b), 0);
    bt_buf_free(&b);
    usleep(50000);
    uint16_t v[6];
    put_f32(&v[0], 2.0f);
    put_f32(&v[2], 0.5f); /* R, r */
    put_f32(&v[4], 1.5f); /* centre.x */
    cr_assert_eq(mb_write_regs(fd, 20, 6, v), 0);
    wmsg m;
    double t0 = bt_ms();
    cr_assert_eq(w_read(p, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_SCENE);
    cr_assert_eq(m.h.rid, 21u);
    uint32_t g2 = 0;
    bt_scene back;
    cr_assert_eq(bt_dec_scene_reply(m.p, m.h.len, &g2, &back, NULL), 0);
    w_free(&m);
    cr_expect_lt(bt_ms() - t0, 5000.0);
    cr_expect_eq(g2, g + 1, "one FC16, one generation");
    cr_expect_eq(back.torus.R, 2.0);
    cr_expect_eq(back.torus.r, 0.5);
    cr_expect_eq(back.torus.center.x, 1.5);
    cr_expect_eq(back.cam.eye.x, 1.25, "fields not written keep their value");
    cr_expect_eq(back.cam.width, 321u);
    bt_scene now;
    cr_expect_eq(get_scene(p, &now), g2);
    cr_expect_eq(memcmp(&now, &back, sizeof now), 0);

    /* a refused Modbus write leaves both doors unchanged */
    put_f32(&v[0], NAN);
    cr_expect_eq(mb_write_regs(fd, 20, 2, v), 3);
    cr_expect_eq(get_scene(p, &now), g2);
    cr_expect_eq(now.torus.R, 2.0);

    /* RENDER_CURRENT renders what the registers say */
    uint16_t wh[2] = {96, 64};
    cr_assert_eq(mb_write_regs(fd, 45, 2, wh), 0);
    w_buf(&b);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_RENDER_CURRENT, 22, 0, NULL), 0);
    cr_assert_eq(w_flush(p, &b), 0);
    bt_buf_free(&b);
    cr_assert_eq(w_read(p, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_FRAME);
    bt_wire_frame f;
    cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
    cr_expect_eq(f.width, 96u);
    cr_expect_eq(f.height, 64u);
    cr_expect_eq(f.generation, g2 + 1);
    bt_wire_frame_free(&f);
    w_free(&m);

    /* frames from both doors count; the coil's frame is the last frame */
    uint16_t ir[14];
    mb_read_regs(fd, 0x04, 0, 14, ir);
    uint32_t frames = ((uint32_t)ir[1] << 16) | ir[2];
    cr_expect_eq(frames, 1u, "RENDER_CURRENT counted");
    uint16_t wh2[2] = {80, 60};
    cr_assert_eq(mb_write_regs(fd, 45, 2, wh2), 0);
    uint8_t coil[5] = {0x05, 0, 0, 0xFF, 0}, r[300];
    mb_call(fd, 30, coil, 5, r);
    cr_assert_eq(r[7], 0x05);
    mb_wait_render(fd);
    mb_read_regs(fd, 0x04, 0, 14, ir);
    cr_expect_eq(((uint32_t)ir[1] << 16) | ir[2], 2u);
    cr_expect_eq(((uint32_t)ir[10] << 16) | ir[11], g2 + 2, "last frame generation");
    cr_expect_eq(ir[12], 80);
    cr_expect_eq(ir[13], 60);
    w_buf(&b);
    cr_assert_eq(bt_enc_want(&b, BT_MSG_GET_LAST_FRAME, 23, 0, NULL), 0);
    cr_assert_eq(w_flush(p, &b), 0);
    bt_buf_free(&b);
    cr_assert_eq(w_read(p, &m, IO_MS), 0);
    cr_assert_eq(m.h.type, BT_MSG_FRAME);
    cr_assert_eq(bt_dec_frame(m.p, m.h.len, &f, NULL), 0);
    cr_expect_eq(f.width, 80u);
    cr_expect_eq(f.generation, g2 + 2);
    bt_wire_frame_free(&f);
    w_free(&m);
    close(p);
    close(fd);
}

/* The registers address the first torus of a scene of several objects; a
 * write changes it and leaves the other objects as they were. */
Test(doors, registers_address_the_first_torus, .fini = stop, .timeout = 120)
{
    start(NULL);
    int p = proto_conn(), fd = mb_conn();
    bt_scene s = bt_test_chain(2, 1, 160, 100);
    uint32_t g = set_scene(p, &s);
    uint16_t h[4];
    mb_read_regs(fd, 0x03, 20, 4, h);
    cr_expect_eq(get_f32(&h[0]), 1.5f, "register 20 is the first torus's R");
    cr_expect_eq(get_f32(&h[2]), 0.4f);
    uint16_t v[4];
    put_f32(&v[0], 2.0f);
    put_f32(&v[2], 0.5f);
    cr_assert_eq(mb_write_regs(fd, 20, 4, v), 0);
    uint16_t red[1] = {9};
    cr_assert_eq(mb_write_regs(fd, 42, 1, red), 0);
    bt_scene now;
    cr_expect_eq(get_scene(p, &now), g + 2);
    cr_expect(now.torus.R == 2.0 && now.torus.r == 0.5 && now.torus.color[0] == 9);
    bt_scene want = s;
    want.torus = now.torus;
    cr_expect_eq(memcmp(&now, &want, sizeof now), 0, "the other objects are untouched");
    cr_expect_eq(bt_scene_ntori(&now), 2u);
    cr_expect_eq(now.nspheres + now.nplanes, 2u);
    close(p);
    close(fd);
}

/* ---- security and hostile input -------------------------------------------- */

Test(security, cap_allowlist_read_only_idle, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--modbus-max-clients", "2", "--modbus-read-only",
                          "--modbus-idle-timeout", "400", NULL};
    start(args);
    int a = mb_conn(), b = mb_conn();
    cr_assert_eq(mb_bit(a, 0x02), 0);
    cr_assert_eq(mb_bit(b, 0x02), 0);
    int c = mb_conn();
    cr_expect_eq(bt_wait_closed(c, 5000), 1, "third connection over --modbus-max-clients");
    close(c);
    /* read only: every write is 01, reads work */
    uint8_t pdu[5] = {0x06, 0, 45, 0, 100}, r[300];
    mb_call(a, 1, pdu, 5, r);
    cr_expect_eq(r[7], 0x86);
    cr_expect_eq(r[8], 1);
    uint8_t coil[5] = {0x05, 0, 0, 0xFF, 0};
    mb_call(a, 2, coil, 5, r);
    cr_expect_eq(r[7], 0x85);
    cr_expect_eq(r[8], 1);
    uint16_t flags;
    mb_read_regs(a, 0x04, 15, 1, &flags);
    cr_expect_eq(flags, 1);
    /* idle: a connection that says nothing is closed after --modbus-idle-timeout */
    double t0 = bt_ms();
    cr_expect_eq(bt_wait_closed(b, 5000), 1, "idle connection not closed");
    double dt = bt_ms() - t0;
    cr_expect(dt > 200 && dt < 3000, "idle close after %.0f ms (timeout 400)", dt);
    close(a);
    close(b);
}

Test(security, allowlist_refuses_at_accept, .fini = stop, .timeout = 60)
{
    const char *args[] = {"--modbus-allow", "10.0.0.0/8,192.168.0.0/16", NULL};
    start(args);
    int c = mb_conn();
    cr_expect_eq(bt_wait_closed(c, 5000), 1, "127.0.0.1 is not in the allowlist");
    close(c);
    stop();
    const char *args2[] = {"--modbus-allow", "10.0.0.0/8,127.0.0.0/8", NULL};
    start(args2);
    c = mb_conn();
    cr_expect_eq(mb_bit(c, 0x02), 0);
    close(c);
}

Test(security, no_modbus_and_bad_flags, .fini = stop, .timeout = 60)
{
    const char *args[] = {"--workers", "1", "--no-modbus", NULL};
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "%s", err);
    cr_expect_eq(port_file_modbus(), 0, "--no-modbus still wrote a modbus= line");
    int p = proto_conn();
    cr_expect_eq(w_ping(p, 1, IO_MS), 0);
    close(p);
    stop();
    /* bad values are refused with exit code 2 */
    const char *bad[][3] = {{"--modbus-port", "70000", NULL},
                            {"--modbus-allow", "10.0.0.0/33", NULL},
                            {"--modbus-allow", "nonsense", NULL},
                            {"--modbus-max-clients", "0", NULL},
                            {"--modbus-idle-timeout", "x", NULL}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        char cmd[600];
        const char *bin = getenv("BT_BIN");
        snprintf(cmd, sizeof cmd, "%s/btserver --port 0 %s %s", bin && *bin ? bin : "bin",
                 bad[i][0], bad[i][1]);
        char out[4096];
        cr_expect_eq(run(cmd, out, sizeof out), 2, "%s: not refused (%s)", cmd, out);
    }
}

Test(hostile, bad_mbap_closes_only_that_connection, .fini = stop, .timeout = 60)
{
    start(NULL);
    int good = mb_conn();
    struct {
        const char *what;
        uint8_t b[12];
    } bad[] = {
        {"protocol id 1", {0, 1, 0, 1, 0, 6, 1, 3, 0, 0, 0, 1}},
        {"length 0", {0, 1, 0, 0, 0, 0, 1, 3, 0, 0, 0, 1}},
        {"length 1", {0, 1, 0, 0, 0, 1, 1, 3, 0, 0, 0, 1}},
        {"length 255", {0, 1, 0, 0, 0, 255, 1, 3, 0, 0, 0, 1}},
        {"length 65535", {0, 1, 0, 0, 0xFF, 0xFF, 1, 3, 0, 0, 0, 1}},
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        int fd = mb_conn();
        /* a good request first: it is answered before the close */
        uint8_t req[12];
        uint8_t pdu[5] = {0x03, 0, 45, 0, 1};
        mb_adu(req, 42, pdu, 5);
        cr_assert_eq(bt_send_all(fd, req, sizeof req), 0);
        cr_assert_eq(bt_send_all(fd, bad[i].b, sizeof bad[i].b), 0);
        uint8_t r[300];
        cr_expect_eq(mb_read(fd, r, IO_MS), 11, "%s: the good request first", bad[i].what);
        cr_expect_eq(bt_wait_closed(fd, 5000), 1, "%s: connection not closed", bad[i].what);
        close(fd);
        cr_expect_eq(mb_bit(good, 0x02), 0, "the other connection is fine");
    }
    /* a peer that closes mid-frame leaves nothing behind */
    for (int i = 0; i < 50; i++) {
        int fd = mb_conn();
        uint8_t half[5] = {0, 1, 0, 0, 0};
        bt_send_all(fd, half, sizeof half);
        close(fd);
        if (i % 10 == 9)
            usleep(20000); /* let the closes be seen: stay under --modbus-max-clients */
    }
    usleep(100000);
    uint16_t ir[15];
    mb_read_regs(good, 0x04, 0, 15, ir);
    cr_expect_eq(ir[14], 1, "Modbus connections: %u", ir[14]);
    close(good);
}
