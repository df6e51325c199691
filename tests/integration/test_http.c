/* test_http.c - the HTTP door (server/HTTP.md) against a real btserver on
 * loopback: snapshots byte for byte against btclient's in-process frame,
 * the 400s naming the field, PUT /scene seen by `btclient scene get` and by
 * mbpoll, the token and --http-read-only, /metrics through promtool, the
 * stream's parts, and hostile HTTP that must not stall the other doors.
 * Requests are HTTP/1.0 (the server closes after each reply: no chunking). */
#define _GNU_SOURCE
#include <criterion/criterion.h>
#include <errno.h>
#include <png.h>
#include <pthread.h>
#include <stdatomic.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/median.h"
#include "tests/lib/srvcheck.h"
#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

#define IO_MS 10000

static bt_srv srv;
static int http_port, mb_port;

static void stop(void)
{
    if (srv.pid > 0)
        bt_srv_stop(&srv, SIGKILL, 5000);
    bt_srv_cleanup(&srv);
}

static int port_line(const char *key)
{
    FILE *f = fopen(srv.port_file, "r");
    if (!f)
        return 0;
    char line[128], fmt[32];
    int p = 0;
    snprintf(fmt, sizeof fmt, "%s=%%d", key);
    while (fgets(line, sizeof line, f))
        if (sscanf(line, fmt, &p) == 1)
            break;
    fclose(f);
    return p;
}

static void start(const char *const *extra)
{
    const char *args[40] = {"--workers", "2", "--modbus-port", "0", "--http-port", "0"};
    int n = 6;
    for (int i = 0; extra && extra[i] && n < 38; i++)
        args[n++] = extra[i];
    args[n] = NULL;
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);
    http_port = port_line("http");
    mb_port = port_line("modbus");
    cr_assert_gt(http_port, 0, "no http= line in the port file");
}

/* ---- a small HTTP/1.0 client ------------------------------------------------ */

typedef struct resp {
    int status;
    char *head;   /* the status line and headers, NUL-terminated */
    char *body;   /* NUL-terminated too (and len bytes) */
    size_t len;
} resp;

static void resp_free(resp *r)
{
    free(r->head);
    free(r->body);
    memset(r, 0, sizeof *r);
}

/* Sends req whole and reads the reply to EOF.  0, or -1. */
static int http(const char *req, size_t req_len, resp *r)
{
    memset(r, 0, sizeof *r);
    int fd = bt_tcp_connect(http_port, IO_MS);
    if (fd < 0 || bt_send_all(fd, req, req_len) != 0) {
        if (fd >= 0)
            close(fd);
        return -1;
    }
    size_t cap = 65536, n = 0;
    char *buf = malloc(cap);
    for (;;) {
        if (n + 4096 > cap)
            buf = realloc(buf, cap *= 2);
        ssize_t k = recv(fd, buf + n, cap - n - 1, 0);
        if (k <= 0)
            break;
        n += (size_t)k;
    }
    close(fd);
    buf[n] = 0;
    char *end = strstr(buf, "\r\n\r\n");
    if (!end || sscanf(buf, "HTTP/1.%*d %d", &r->status) != 1) {
        free(buf);
        return -1;
    }
    size_t hl = (size_t)(end - buf);
    r->head = strndup(buf, hl);
    r->len = n - hl - 4;
    r->body = malloc(r->len + 1);
    memcpy(r->body, end + 4, r->len);
    r->body[r->len] = 0;
    free(buf);
    return 0;
}

static int get(const char *path, resp *r)
{
    char req[2048];
    int n = snprintf(req, sizeof req, "GET %s HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n", path);
    return http(req, (size_t)n, r);
}

static int put_scene(const char *json, const char *auth, resp *r)
{
    char req[8192];
    int n = snprintf(req, sizeof req,
                     "PUT /scene HTTP/1.0\r\nHost: 127.0.0.1\r\n%s%s%sContent-Type: "
                     "application/json\r\nContent-Length: %zu\r\n\r\n%s",
                     auth ? "Authorization: " : "", auth ? auth : "", auth ? "\r\n" : "",
                     strlen(json), json);
    return http(req, (size_t)n, r);
}

/* ---- PNG and PPM --------------------------------------------------------------- */

typedef struct rd {
    const uint8_t *p;
    size_t n, off;
} rd;

static void png_get(png_structp png, png_bytep out, png_size_t n)
{
    rd *r = png_get_io_ptr(png);
    if (r->off + n > r->n)
        png_error(png, "short");
    memcpy(out, r->p + r->off, n);
    r->off += n;
}

/* 8-bit RGB pixels of a PNG (RGBA: the alpha dropped) into *rgb
 * (malloc'd).  0, or -1. */
static int png_rgb(const uint8_t *data, size_t n, uint32_t *w, uint32_t *h, uint8_t **rgb)
{
    rd r = {data, n, 0};
    png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
    png_infop info = png_create_info_struct(png);
    uint8_t *volatile px = NULL;
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_read_struct(&png, &info, NULL);
        free(px);
        return -1;
    }
    png_set_read_fn(png, &r, png_get);
    png_read_info(png, info);
    *w = png_get_image_width(png, info);
    *h = png_get_image_height(png, info);
    int ct = png_get_color_type(png, info);
    if ((ct != PNG_COLOR_TYPE_RGB && ct != PNG_COLOR_TYPE_RGBA) || png_get_bit_depth(png, info) != 8)
        png_error(png, "not 8-bit RGB");
    if (ct == PNG_COLOR_TYPE_RGBA) /* a browser's screenshot */
        png_set_strip_alpha(png);
    png_read_update_info(png, info);
    px = malloc((size_t)*w * *h * 3);
    for (uint32_t y = 0; y < *h; y++)
        png_read_row(png, px + (size_t)y * *w * 3, NULL);
    png_destroy_read_struct(&png, &info, NULL);
    *rgb = px;
    return 0;
}

/* A binary PPM (P6, maxval 255) file's pixels.  0, or -1. */
static int ppm_rgb(const char *path, uint32_t *w, uint32_t *h, uint8_t **rgb)
{
    FILE *f = fopen(path, "rb");
    unsigned mx;
    if (!f || fscanf(f, "P6 %u %u %u", w, h, &mx) != 3 || mx != 255 || fgetc(f) == EOF) {
        if (f)
            fclose(f);
        return -1;
    }
    size_t n = (size_t)*w * *h * 3;
    *rgb = malloc(n);
    int ok = fread(*rgb, 1, n, f) == n;
    fclose(f);
    return ok ? 0 : -1;
}

static int sh(const char *cmd, char *out, size_t cap)
{
    FILE *p = popen(cmd, "r");
    if (!p)
        return -1;
    size_t n = fread(out, 1, cap - 1, p);
    out[n] = 0;
    int st = pclose(p);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static const char *bin_dir(void)
{
    const char *b = getenv("BT_BIN");
    return b && *b ? b : "bin";
}

/* ---- snapshots ------------------------------------------------------------------- */

#define OVERRIDES "size=200x150&fov=38&eye=1,-7,5&method=backtrace&color=200,120,90"
#define FLAGS "--size 200x150 --fov 38 --eye 1,-7,5 --method backtrace --color 200,120,90"

Test(snapshot, png_is_the_in_process_frame_byte_for_byte, .fini = stop, .timeout = 120)
{
    start(NULL);
    resp r;
    cr_assert_eq(get("/frame.png?" OVERRIDES, &r), 0);
    cr_assert_eq(r.status, 200, "%s", r.body);
    cr_expect(strstr(r.head, "Content-Type: image/png") != NULL, "%s", r.head);
    uint32_t w, h, pw, ph;
    uint8_t *rgb, *ref;
    cr_assert_eq(png_rgb((uint8_t *)r.body, r.len, &w, &h, &rgb), 0, "not a PNG");
    resp_free(&r);

    char ppm[256], cmd[1024], out[4096];
    snprintf(ppm, sizeof ppm, "%s/ref.ppm", srv.dir);
    snprintf(cmd, sizeof cmd, "%s/btclient %s -q -o %s 2>&1", bin_dir(), FLAGS, ppm);
    cr_assert_eq(sh(cmd, out, sizeof out), 0, "%s: %s", cmd, out);
    cr_assert_eq(ppm_rgb(ppm, &pw, &ph, &ref), 0, "cannot read %s", ppm);
    cr_assert_eq(w, 200);
    cr_assert_eq(h, 150);
    cr_assert_eq(pw, w);
    cr_assert_eq(ph, h);
    size_t diff = 0, lit = 0;
    for (size_t i = 0; i < (size_t)w * h * 3; i++) {
        diff += rgb[i] != ref[i];
        lit += ref[i] != 0;
    }
    cr_expect_gt(lit, 1000, "the in-process frame shows no torus");
    cr_expect_eq(diff, 0, "%zu bytes differ from btclient's in-process frame", diff);
    free(rgb);
    free(ref);

    /* the overrides were for that frame only */
    cr_assert_eq(get("/scene", &r), 0);
    cr_expect(strstr(r.body, "\"width\": 1280") != NULL, "%s", r.body);
    resp_free(&r);
    /* JPEG: a JFIF of the asked size */
    cr_assert_eq(get("/frame.jpg?size=64x48", &r), 0);
    cr_assert_eq(r.status, 200, "%s", r.body);
    cr_expect(r.len > 100 && (uint8_t)r.body[0] == 0xff && (uint8_t)r.body[1] == 0xd8);
    resp_free(&r);
}

Test(snapshot, bad_values_are_400s_naming_the_field, .fini = stop, .timeout = 60)
{
    start(NULL);
    static const struct {
        const char *q, *needle;
    } cases[] = {
        {"fov=abc", "--fov"},           {"fov=200", "--fov"},
        {"size=0x10", "--size"},        {"size=big", "--size"},
        {"eye=1,2", "--eye"},           {"method=raytrace", "--method"},
        {"aa=99", "--aa"},              {"torus=3,-1", "--torus"},
        {"color=300,0,0", "--color"},   {"zoom=2", "unknown parameter 'zoom'"},
        {"scene=/etc/passwd", "scene"}, {"size=100000x100000", "--size"},
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        char path[256];
        resp r;
        snprintf(path, sizeof path, "/frame.png?%s", cases[i].q);
        cr_assert_eq(get(path, &r), 0, "%s", path);
        cr_expect_eq(r.status, 400, "%s: %d %s", path, r.status, r.body);
        cr_expect(strstr(r.body, cases[i].needle) != NULL, "%s: '%s' lacks '%s'", path, r.body,
                  cases[i].needle);
        resp_free(&r);
    }
    resp r;
    cr_assert_eq(get("/nothing", &r), 0);
    cr_expect_eq(r.status, 404);
    resp_free(&r);
    cr_assert_eq(http("DELETE /scene HTTP/1.0\r\n\r\n", 26, &r), 0);
    cr_expect_eq(r.status, 405);
    resp_free(&r);
}

/* ---- the scene ------------------------------------------------------------------- */

static float mbpoll_fov(void)
{
    char cmd[256], out[2048];
    snprintf(cmd, sizeof cmd, "mbpoll -m tcp -p %d -0 -1 -o 5 -t 4:float -B -r 18 127.0.0.1", mb_port);
    cr_assert_eq(sh(cmd, out, sizeof out), 0, "%s", out);
    const char *p = strstr(out, "[18]:");
    cr_assert_not_null(p, "%s", out);
    return strtof(p + 5, NULL);
}

Test(scene, put_is_seen_by_scene_get_and_modbus, .fini = stop, .timeout = 120)
{
    start(NULL);
    resp r;
    cr_assert_eq(put_scene("{\"fov\": 33.5, \"width\": 320, \"tori\": [{\"R\": 2.5}, "
                           "{\"R\": 1, \"r\": 0.25, \"center\": [1, 0, 0.5]}]}",
                           NULL, &r), 0);
    cr_assert_eq(r.status, 200, "%s", r.body);
    cr_expect(strstr(r.body, "\"generation\": 2") != NULL, "%s", r.body);
    resp_free(&r);

    char cmd[512], out[4096];
    snprintf(cmd, sizeof cmd, "%s/btclient scene get --host 127.0.0.1:%d 2>&1", bin_dir(), srv.port);
    cr_assert_eq(sh(cmd, out, sizeof out), 0, "%s", out);
    cr_expect(strstr(out, "--fov 33.5") != NULL, "%s", out);
    cr_expect(strstr(out, "--size 320x720") != NULL, "%s", out);
    cr_expect(strstr(out, "--torus 2.5,0.5") != NULL, "%s", out);
    cr_expect(strstr(out, "--torus 1,0.25 --center 1,0,0.5") != NULL, "%s", out);
    cr_expect_float_eq(mbpoll_fov(), 33.5f, 1e-6);

    /* GET /scene is the JSON of scene get --json */
    snprintf(cmd, sizeof cmd, "%s/btclient scene get --json --host 127.0.0.1:%d 2>&1", bin_dir(),
             srv.port);
    cr_assert_eq(sh(cmd, out, sizeof out), 0, "%s", out);
    cr_assert_eq(get("/scene", &r), 0);
    char *sc = strstr(out, "\"scene\": ");
    cr_assert_not_null(sc, "%s", out);
    sc += 9;
    char *last = strrchr(sc, '}');
    cr_assert_not_null(last);
    *last = 0; /* the wrapper's closing brace */
    cr_expect_eq(strncmp(r.body, sc, strlen(sc)), 0, "GET /scene %s\nscene get --json %s", r.body, sc);
    /* and PUT of what GET gave changes nothing */
    char *same = strdup(r.body);
    resp_free(&r);
    cr_assert_eq(put_scene(same, NULL, &r), 0);
    cr_expect(strstr(r.body, "\"generation\": 2") != NULL, "%s", r.body);
    free(same);
    resp_free(&r);

    /* a refused PUT changes nothing and names the field */
    static const char *const bad[] = {"{\"fov\": 400}", "{\"fov\": \"x\"}", "{\"zoom\": 1}",
                                      "{\"eye\": [1, 2]}", "[1]", "{\"fov\": 30",
                                      "{\"spheres\": [{\"radius\": 1}]}"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        cr_assert_eq(put_scene(bad[i], NULL, &r), 0);
        cr_expect_eq(r.status, 400, "%s: %d %s", bad[i], r.status, r.body);
        resp_free(&r);
    }
    cr_expect_float_eq(mbpoll_fov(), 33.5f, 1e-6);
}

Test(scene, token_and_read_only, .fini = stop, .timeout = 60)
{
    char tok[128];
    bt_srv_cleanup(&srv);
    snprintf(tok, sizeof tok, "/tmp/bt_http_tok.%d", (int)getpid());
    FILE *f = fopen(tok, "w");
    cr_assert_not_null(f);
    fputs("s3cret-token\n", f);
    fclose(f);
    chmod(tok, 0600);
    const char *args[] = {"--token-file", tok, NULL};
    start(args);
    unlink(tok);
    resp r;
    cr_assert_eq(put_scene("{\"fov\": 40}", NULL, &r), 0);
    cr_expect_eq(r.status, 401, "%s", r.body);
    cr_expect(strstr(r.head, "WWW-Authenticate: Bearer") != NULL, "%s", r.head);
    resp_free(&r);
    cr_assert_eq(put_scene("{\"fov\": 40}", "Bearer wrong", &r), 0);
    cr_expect_eq(r.status, 403, "%s", r.body);
    resp_free(&r);
    cr_assert_eq(put_scene("{\"fov\": 40}", "Bearer s3cret-token", &r), 0);
    cr_expect_eq(r.status, 200, "%s", r.body);
    resp_free(&r);
    bt_srv_stop(&srv, SIGTERM, 10000);
    bt_srv_cleanup(&srv);

    const char *ro[] = {"--http-read-only", NULL};
    start(ro);
    cr_assert_eq(put_scene("{\"fov\": 40}", NULL, &r), 0);
    cr_expect_eq(r.status, 405, "%s", r.body);
    resp_free(&r);
    cr_assert_eq(get("/scene", &r), 0);
    cr_expect(strstr(r.body, "\"fov\": 50") != NULL, "%s", r.body);
    resp_free(&r);
}

/* ---- metrics and health ------------------------------------------------------------ */

static double metric(const char *page, const char *name)
{
    const char *p = page;
    size_t n = strlen(name);
    while ((p = strstr(p, name))) {
        if ((p == page || p[-1] == '\n') && p[n] == ' ')
            return strtod(p + n + 1, NULL);
        p += n;
    }
    return -1;
}

Test(metrics, promtool_accepts_them_and_counters_move, .fini = stop, .timeout = 120)
{
    if (access("/usr/bin/promtool", X_OK) != 0)
        cr_skip_test("promtool (Debian prometheus) not installed");
    start(NULL);
    resp r;
    cr_assert_eq(get("/metrics", &r), 0);
    cr_assert_eq(r.status, 200);
    cr_expect(strstr(r.head, "text/plain; version=0.0.4") != NULL, "%s", r.head);
    double frames0 = metric(r.body, "btserver_frames_total");
    cr_expect_eq(frames0, 0);
    resp_free(&r);

    resp f;
    cr_assert_eq(get("/frame.png?size=64x48", &f), 0);
    cr_assert_eq(f.status, 200);
    resp_free(&f);
    char cmd[256], out[2048];
    snprintf(cmd, sizeof cmd, "mbpoll -m tcp -p %d -0 -1 -o 5 -t 3 -r 0 -c 4 127.0.0.1 2>&1", mb_port);
    cr_assert_eq(sh(cmd, out, sizeof out), 0, "%s", out);

    cr_assert_eq(get("/metrics", &r), 0);
    char path[128];
    snprintf(path, sizeof path, "%s/metrics.txt", srv.dir);
    FILE *mf = fopen(path, "w");
    cr_assert_not_null(mf);
    fwrite(r.body, 1, r.len, mf);
    fclose(mf);
    snprintf(cmd, sizeof cmd, "promtool check metrics < %s 2>&1", path);
    int rc = sh(cmd, out, sizeof out);
    cr_expect_eq(rc, 0, "promtool: %s", out);
    cr_expect_eq(metric(r.body, "btserver_frames_total"), 1, "%s", r.body);
    cr_expect_eq(metric(r.body, "btserver_modbus_requests_total{function=\"4\",name=\"read_input_registers\"}"), 1);
    cr_expect_eq(metric(r.body, "btserver_http_requests_total{code=\"200\"}"), 2);
    cr_expect_eq(metric(r.body, "btserver_frame_duration_seconds_count{stage=\"total\"}"), 1);
    cr_expect_eq(metric(r.body, "btserver_workers_alive"), 2);
    cr_expect_eq(metric(r.body, "btserver_clients{door=\"http\"}"), 1);
    static const char *const names[] = {
        "btserver_frame_errors_total", "btserver_clients", "btserver_worker_restarts_total",
        "btserver_modbus_exceptions_total", "btserver_scene_generation",
        "btserver_frame_duration_seconds"};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
        char t[128];
        snprintf(t, sizeof t, "# TYPE %s ", names[i]);
        cr_expect(strstr(r.body, t) != NULL, "no %s", names[i]);
    }
    resp_free(&r);

    cr_assert_eq(get("/healthz", &r), 0);
    cr_expect_eq(r.status, 200, "%s", r.body);
    resp_free(&r);
    /* a worker down: 503 until it is back.  One killed after a second of
     * life is respawned at once; its replacement killed at once waits a
     * second for its own (server/SERVER.md): that second is the window */
    pid_t kids[8], again[8];
    int nk = bt_children(srv.pid, kids, 8);
    cr_assert_gt(nk, 0);
    kill(kids[0], SIGKILL);
    pid_t fresh = 0;
    for (int i = 0; i < 500 && !fresh; i++) {
        usleep(2000);
        int na = bt_children(srv.pid, again, 8);
        for (int k = 0; k < na; k++)
            if (again[k] != kids[0] && (nk < 2 || again[k] != kids[1]))
                fresh = again[k];
    }
    cr_assert_gt(fresh, 0, "no respawned worker");
    kill(fresh, SIGKILL);
    int saw503 = 0;
    for (int i = 0; i < 100 && !saw503; i++) {
        cr_assert_eq(get("/healthz", &r), 0);
        saw503 = r.status == 503;
        resp_free(&r);
        usleep(5000);
    }
    cr_expect(saw503, "no 503 while a worker was down");
    int back = 0;
    for (int i = 0; i < 300 && !back; i++) {
        usleep(10000);
        cr_assert_eq(get("/healthz", &r), 0);
        back = r.status == 200;
        resp_free(&r);
    }
    cr_expect(back, "not 200 again after the respawn");
}

/* ---- the stream ------------------------------------------------------------------- */

/* tests/integration/<name>, next to this source or under the working directory. */
static void script(const char *name, char *out, size_t cap)
{
    snprintf(out, cap, "%s", __FILE__);
    char *slash = strrchr(out, '/');
    if (slash)
        snprintf(slash + 1, cap - (size_t)(slash + 1 - out), "%s", name);
    if (access(out, R_OK) != 0)
        snprintf(out, cap, "tests/integration/%s", name);
}

Test(stream, part_within_300ms_of_a_modbus_write, .fini = stop, .timeout = 120)
{
    if (system("/usr/bin/python3 -c 'import pymodbus' 2>/dev/null") != 0)
        cr_skip_test("python3-pymodbus not installed");
    start(NULL);
    resp r;
    cr_assert_eq(put_scene("{\"width\": 640, \"height\": 480}", NULL, &r), 0);
    cr_assert_eq(r.status, 200);
    resp_free(&r);
    char py[512], cmd[1024], out[8192];
    script("http_stream.py", py, sizeof py);
    snprintf(cmd, sizeof cmd, "/usr/bin/python3 %s 127.0.0.1 %d %d 20 2>&1", py, http_port, mb_port);
    int rc = sh(cmd, out, sizeof out);
    cr_log_info("%s", out);
    fprintf(stderr, "stream after a Modbus fov write (640x480, 20 writes): %s", out);
    cr_assert_eq(rc, 0, "%s", out);
    double first, med, mx;
    const char *p = strstr(out, "first part ");
    cr_assert(p && sscanf(p, "first part %lf", &first) == 1, "%s", out);
    p = strstr(out, "median ");
    cr_assert(p && sscanf(p, "median %lf max %lf", &med, &mx) == 2, "%s", out);
    cr_expect_lt(first, 1000, "first part after %.1f ms", first);
    cr_expect_lt(mx, 300, "a part came %.1f ms after its write", mx);
}

/* Reads from fd for ms, returns the bytes seen. */
static size_t drain_for(int fd, int ms, char *keep, size_t cap)
{
    size_t n = 0;
    double end = bt_ms() + ms;
    while (bt_ms() < end) {
        struct pollfd p = {fd, POLLIN, 0};
        if (poll(&p, 1, 20) <= 0)
            continue;
        char buf[65536];
        ssize_t k = recv(fd, buf, sizeof buf, 0);
        if (k <= 0)
            break;
        if (keep && n + (size_t)k < cap)
            memcpy(keep + n, buf, (size_t)k);
        n += (size_t)k;
    }
    if (keep)
        keep[n < cap ? n : cap - 1] = 0;
    return n;
}

static int count_parts(const char *buf, size_t n)
{
    int parts = 0;
    for (size_t i = 0; i + 9 <= n; i++)
        parts += memcmp(buf + i, "--btframe", 9) == 0;
    return parts;
}

static int open_stream(int rcvbuf)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    if (rcvbuf)
        setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
    close(fd);
    fd = bt_tcp_connect(http_port, IO_MS);
    if (fd >= 0 && rcvbuf)
        setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
    const char *req = "GET /stream.mjpg HTTP/1.0\r\n\r\n";
    if (fd >= 0 && bt_send_all(fd, req, strlen(req)) != 0) {
        close(fd);
        return -1;
    }
    return fd;
}

/* A ping over the binary door, timed (ms), or -1. */
static double ping_ms(void)
{
    char cmd[256], out[1024];
    double t = bt_ms();
    snprintf(cmd, sizeof cmd, "%s/btclient ping --host 127.0.0.1:%d --timeout 5000 2>&1", bin_dir(),
             srv.port);
    return sh(cmd, out, sizeof out) == 0 ? bt_ms() - t : -1;
}

Test(stream, parts_follow_the_scene_and_skip_for_slow_viewers, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--http-max-fps", "10", NULL};
    start(args);
    resp r;
    cr_assert_eq(put_scene("{\"width\": 320, \"height\": 240}", NULL, &r), 0);
    resp_free(&r);
    static char seen[1 << 20];
    int fd = open_stream(0);
    cr_assert_geq(fd, 0);
    size_t n = drain_for(fd, 500, seen, sizeof seen);
    cr_expect(strstr(seen, "multipart/x-mixed-replace; boundary=btframe") != NULL, "%.300s", seen);
    cr_expect_eq(count_parts(seen, n), 1, "one part for one generation");
    /* a viewer that never reads, with a small receive buffer */
    int idle = open_stream(4096);
    cr_assert_geq(idle, 0);
    /* 30 scene changes 50 ms apart: at most --http-max-fps 10 parts a second
     * over the time they and the drain took (longer than 2 s under a
     * sanitizer on a loaded machine) */
    const double t0 = bt_ms();
    for (int i = 0; i < 30; i++) {
        char js[64];
        snprintf(js, sizeof js, "{\"fov\": %d}", 30 + i);
        cr_assert_eq(put_scene(js, NULL, &r), 0);
        cr_assert_eq(r.status, 200);
        resp_free(&r);
        usleep(50000);
    }
    n = drain_for(fd, 600, seen, sizeof seen);
    const double secs = (bt_ms() - t0) / 1000.0;
    int parts = count_parts(seen, n);
    cr_expect_geq(parts, 5, "%d parts for 30 changes", parts);
    /* 30 parts, one a change, would be the limiter not working */
    cr_expect_leq(parts, (int)(10.0 * secs) + 2, "%d parts for 30 changes in %.2f s at 10 fps",
                  parts, secs);
    cr_expect_lt(parts, 30, "%d parts for 30 changes", parts);
    cr_expect(memmem(seen, n, "X-Scene-Generation: 32", 22) != NULL, "the last scene's part never came");
    /* the other doors and a new viewer are served while idle holds its part */
    cr_expect_geq(ping_ms(), 0);
    int again = open_stream(0);
    n = drain_for(again, 300, seen, sizeof seen);
    cr_expect_eq(count_parts(seen, n), 1, "a new viewer gets the newest part at once");
    cr_expect(memmem(seen, n, "X-Scene-Generation: 32", 22) != NULL);
    cr_assert_eq(get("/metrics", &r), 0);
    cr_expect_eq(metric(r.body, "btserver_http_stream_viewers"), 3, "%s", r.body);
    resp_free(&r);
    close(again);
    close(idle);
    close(fd);
}

/* ---- hostile HTTP ------------------------------------------------------------------ */

Test(hostile, big_headers_floods_and_slowloris_do_not_stall_the_doors, .fini = stop, .timeout = 120)
{
    const char *args[] = {"--http-max-clients", "16", NULL};
    start(args);
    /* a request line of 100 KB, then one header of 100 KB: refused, closed */
    size_t big = 100000;
    char *req = malloc(big + 64);
    memcpy(req, "GET /", 5);
    memset(req + 5, 'a', big);
    memcpy(req + 5 + big, " HTTP/1.0\r\n\r\n", 14);
    resp r;
    int rc = http(req, big + 5 + 13, &r);
    cr_expect(rc != 0 || r.status == 414 || r.status == 431 || r.status == 400,
              "a 100 KB request line got %d", r.status);
    resp_free(&r);
    int n = snprintf(req, 64, "GET / HTTP/1.0\r\nX-Big: ");
    memset(req + n, 'b', big - 100);
    memcpy(req + n + big - 100, "\r\n\r\n", 5);
    rc = http(req, (size_t)n + big - 100 + 4, &r);
    cr_expect(rc != 0 || r.status == 431 || r.status == 413 || r.status == 400,
              "a 100 KB header got %d", r.status);
    resp_free(&r);
    free(req);
    /* a header flood: 5000 small headers */
    {
        size_t cap = 5000 * 16 + 64, m = 0;
        char *flood = malloc(cap);
        m += (size_t)snprintf(flood, cap, "GET /healthz HTTP/1.0\r\n");
        for (int i = 0; i < 5000; i++)
            m += (size_t)snprintf(flood + m, cap - m, "X-%d: y\r\n", i);
        m += (size_t)snprintf(flood + m, cap - m, "\r\n");
        rc = http(flood, m, &r);
        cr_expect(rc != 0 || r.status >= 400, "a 5000-header flood got %d", r.status);
        resp_free(&r);
        free(flood);
    }
    /* slowloris: every slot held by a request that never ends */
    int slow[16];
    for (int i = 0; i < 16; i++) {
        slow[i] = bt_tcp_connect(http_port, IO_MS);
        cr_assert_geq(slow[i], 0);
        bt_send_all(slow[i], "GET /scene HTTP/1.1\r\nHost: x\r\n", 30);
    }
    usleep(100000);
    /* the binary door and Modbus answer at once meanwhile */
    double ms = ping_ms();
    cr_expect(ms >= 0 && ms < 2000, "ping took %.0f ms", ms);
    char cmd[256], out[2048];
    snprintf(cmd, sizeof cmd, "mbpoll -m tcp -p %d -0 -1 -o 2 -t 3 -r 0 -c 2 127.0.0.1 2>&1", mb_port);
    double t = bt_ms();
    cr_expect_eq(sh(cmd, out, sizeof out), 0, "%s", out);
    cr_expect_lt(bt_ms() - t, 2000);
    /* every slot taken: one more HTTP connection is not served (it waits in
     * the listen backlog) until the slots are free */
    int extra = bt_tcp_connect(http_port, IO_MS);
    cr_assert_geq(extra, 0);
    bt_send_all(extra, "GET /healthz HTTP/1.0\r\n\r\n", 26);
    char got[512];
    cr_expect_eq(drain_for(extra, 300, got, sizeof got), 0, "a 17th connection was served: %s", got);
    for (int i = 0; i < 16; i++)
        close(slow[i]);
    close(extra);
    usleep(200000);
    resp fresh;
    cr_assert_eq(get("/healthz", &fresh), 0);
    cr_expect_eq(fresh.status, 200);
    resp_free(&fresh);
}

/* ---- a real browser ---------------------------------------------------------------- */

Test(browser, chromium_shows_the_frame_on_the_page, .fini = stop, .timeout = 120)
{
    if (access("/usr/bin/chromium-headless-shell", X_OK) != 0)
        cr_skip_test("chromium-headless-shell not installed");
    start(NULL);
    resp r;
    cr_assert_eq(put_scene("{\"width\": 640, \"height\": 360}", NULL, &r), 0);
    cr_assert_eq(r.status, 200);
    resp_free(&r);
    char shot[128], ppm[128], cmd[1024], out[8192];
    snprintf(shot, sizeof shot, "%s/shot.png", srv.dir);
    snprintf(ppm, sizeof ppm, "%s/ref.ppm", srv.dir);
    /* the page's image is a snapshot until the page has loaded, then the
     * stream; the screenshot is taken once it has loaded */
    snprintf(cmd, sizeof cmd,
             "HOME=%s timeout 60 /usr/bin/chromium-headless-shell --no-sandbox --disable-gpu "
             "--hide-scrollbars --window-size=640,480 --screenshot=%s http://127.0.0.1:%d/ 2>&1",
             srv.dir, shot, http_port);
    int rc = sh(cmd, out, sizeof out);
    cr_assert_eq(rc, 0, "chromium: %s", out);
    snprintf(cmd, sizeof cmd, "%s/btclient --size 640x360 -q -o %s 2>&1", bin_dir(), ppm);
    cr_assert_eq(sh(cmd, out, sizeof out), 0, "%s", out);

    FILE *f = fopen(shot, "rb");
    cr_assert_not_null(f, "no screenshot");
    static uint8_t data[8 << 20];
    size_t n = fread(data, 1, sizeof data, f);
    fclose(f);
    uint32_t w, h, rw, rh;
    uint8_t *px, *ref;
    cr_assert_eq(png_rgb(data, n, &w, &h, &px), 0, "the screenshot is not a PNG");
    cr_assert_eq(ppm_rgb(ppm, &rw, &rh, &ref), 0);
    cr_assert(w >= 640 && h >= 360, "screenshot %ux%u", w, h);
    /* the image sits at the page's top left, unscaled: where the in-process
     * frame has the torus (a channel over 16) the screenshot must too, and
     * its colour within the JPEG's error (quality 90, 4:2:0) */
    size_t torus = 0, agree = 0, lit = 0;
    double err = 0;
    for (uint32_t y = 0; y < 360; y++)
        for (uint32_t x = 0; x < 640; x++) {
            const uint8_t *a = ref + ((size_t)y * 640 + x) * 3, *b = px + ((size_t)y * w + x) * 3;
            int ta = a[0] > 16 || a[1] > 16 || a[2] > 16, tb = b[0] > 16 || b[1] > 16 || b[2] > 16;
            agree += ta == tb;
            if (ta) {
                torus++;
                lit += tb;
                for (int c = 0; c < 3; c++)
                    err += abs((int)a[c] - (int)b[c]);
            }
        }
    double agree_pct = 100.0 * (double)agree / (640.0 * 360.0);
    double mean = torus ? err / (3.0 * (double)torus) : 999;
    fprintf(stderr, "browser: torus pixels %zu, shown %zu; mask agreement %.2f%%; mean |diff| %.2f "
                    "on the torus\n", torus, lit, agree_pct, mean);
    cr_expect_gt(torus, 10000, "the in-process frame shows no torus");
    cr_expect_geq(agree_pct, 99.0, "torus and background agree on %.2f%% of pixels", agree_pct);
    cr_expect_leq(mean, 6.0, "mean difference %.2f on the torus", mean);
    free(px);
    free(ref);
    /* and the page opened the stream */
    cr_assert_eq(get("/metrics", &r), 0);
    cr_expect_geq(metric(r.body, "btserver_http_stream_parts_total"), 1, "the page never asked "
                  "for the stream");
    resp_free(&r);
}

/* ---- many viewers beside a binary client ----------------------------------------------- */

#define N_VIEWERS 50
#define N_STUCK 10          /* of them, never read */
#define N_TIMED 15

static atomic_int viewers_run;
static int viewer_fd[N_VIEWERS];
static atomic_long viewer_bytes;

/* Drains the reading viewers and changes the scene's fov 5 times a second. */
static void *viewers_main(void *arg)
{
    (void)arg;
    double next_put = bt_ms();
    int k = 0;
    while (atomic_load(&viewers_run)) {
        struct pollfd p[N_VIEWERS];
        int n = 0;
        for (int i = N_STUCK; i < N_VIEWERS; i++)
            p[n++] = (struct pollfd){viewer_fd[i], POLLIN, 0};
        if (poll(p, (nfds_t)n, 20) > 0)
            for (int i = 0; i < n; i++)
                if (p[i].revents & POLLIN) {
                    char buf[65536];
                    ssize_t got = recv(p[i].fd, buf, sizeof buf, MSG_DONTWAIT);
                    if (got > 0)
                        atomic_fetch_add(&viewer_bytes, got);
                }
        if (bt_ms() >= next_put) {
            char js[64];
            resp r;
            snprintf(js, sizeof js, "{\"fov\": %d}", 40 + (k++ % 10));
            if (put_scene(js, NULL, &r) == 0)
                resp_free(&r);
            next_put += 200;
        }
    }
    return NULL;
}

static void timed_binary(int fd, uint32_t *rid, const bt_scene *s, const bt_frame *ref, double *med)
{
    double t[N_TIMED];
    for (int i = 0; i < N_TIMED; i++) {
        bt_wire_frame f;
        double t0 = bt_ms();
        cr_assert_eq(w_render(fd, ++*rid, s, 0, &f, NULL, IO_MS), 0, "frame %d", i);
        t[i] = bt_ms() - t0;
        char why[256];
        int same = w_frame_equal(&f, ref, why, sizeof why);
        bt_wire_frame_free(&f);
        cr_assert(same, "frame %d differs from the in-process render: %s", i, why);
        usleep(40000);
    }
    *med = bt_median(t, N_TIMED);
}

Test(load, fifty_viewers_beside_a_binary_client, .fini = stop, .timeout = 180)
{
    const char *args[] = {"--http-max-fps", "10", "--http-max-clients", "64", NULL};
    start(args);
    resp r;
    /* the stream's frames small, so what is measured is the fan-out to the
     * viewers, not the stream's renders taking turns in the pool */
    cr_assert_eq(put_scene("{\"width\": 160, \"height\": 120}", NULL, &r), 0);
    resp_free(&r);
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = 640;
    s.cam.height = 480;
    bt_limits lim;
    bt_limits_default(&lim);
    bt_frame ref;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_render_frame(&s, &lim, &ref, err), 0, "%s", err);
    int fd = bt_tcp_connect(srv.port, IO_MS);
    cr_assert_geq(fd, 0);
    uint32_t rid = 0;
    double idle, loaded;
    timed_binary(fd, &rid, &s, &ref, &idle); /* warm */
    timed_binary(fd, &rid, &s, &ref, &idle);

    for (int i = 0; i < N_VIEWERS; i++) {
        viewer_fd[i] = open_stream(i < N_STUCK ? 4096 : 0);
        cr_assert_geq(viewer_fd[i], 0, "viewer %d", i);
    }
    usleep(300000);
    long rss0 = bt_rss_kb(srv.pid);
    atomic_store(&viewers_run, 1);
    pthread_t th;
    pthread_create(&th, NULL, viewers_main, NULL);
    usleep(500000);
    timed_binary(fd, &rid, &s, &ref, &loaded);
    long rss1 = bt_rss_kb(srv.pid);
    timed_binary(fd, &rid, &s, &ref, &loaded);
    long rss2 = bt_rss_kb(srv.pid);
    atomic_store(&viewers_run, 0);
    pthread_join(th, NULL);
    cr_assert_eq(get("/metrics", &r), 0);
    double parts = metric(r.body, "btserver_http_stream_parts_total");
    double skipped = metric(r.body, "btserver_http_stream_skipped_total");
    double viewers = metric(r.body, "btserver_http_stream_viewers");
    resp_free(&r);
    fprintf(stderr,
            "http load: 640x480 binary frames, median of %d: idle %.2f ms, with %d stream viewers "
            "(%d not reading, the scene changed 5/s) %.2f ms (%.2fx); %g parts, %g skipped, "
            "%ld KB read by viewers; RSS %ld -> %ld -> %ld KiB\n",
            N_TIMED, idle, N_VIEWERS, N_STUCK, loaded, loaded / idle, parts, skipped,
            atomic_load(&viewer_bytes) / 1024, rss0, rss1, rss2);
    cr_expect_eq(viewers, N_VIEWERS);
    cr_expect_geq(parts, 5, "the stream did not follow the scene");
    /* 1.5x (the bound); under ASan or valgrind every byte the loop
     * moves costs several times more, so only a stall is caught there */
    double factor = bt_srv_rss_meaningful(&srv) ? 1.5 : 3.0;
    cr_expect_leq(loaded, factor * idle + 2.0, "binary frames %.2f ms against %.2f idle (%.1fx allowed)",
                  loaded, idle, factor);
    /* each viewer holds one shared part at most: RSS flat while the scene moves */
    cr_expect(!bt_srv_rss_meaningful(&srv) || rss2 - rss0 < 8192, "RSS grew %ld KiB", rss2 - rss0);
    for (int i = 0; i < N_VIEWERS; i++)
        close(viewer_fd[i]);
    close(fd);
    bt_frame_free(&ref);
}
