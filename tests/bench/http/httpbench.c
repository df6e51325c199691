/* httpbench.c - the HTTP door's stream, measured (make bench-http).
 *
 * One btserver (2 workers, --http-max-fps 1000 so the cap is not what is
 * measured), the current scene set to each size by PUT /scene.  For each
 * size (1280x720, 1920x1080) and viewer count (1, 20):
 *   - stream fps: a raw Modbus TCP master writes a new fov (FC16 on the
 *     registers 18-19) as fast as the server answers, for SECONDS; every
 *     viewer reads its stream; the parts that reached the first viewer,
 *     per second;
 *   - write-to-part latency: LAT writes one at a time, each timed from
 *     just before the write to the first viewer's whole part of the new
 *     generation; median and max.
 * And the JPEG encode alone (server/img.c, TurboJPEG, quality 90) of the
 * in-process frame of each size: median of 20.
 *
 * Rounds are interleaved (size by size, both viewer counts in a row) on the
 * same server; the numbers go to stdout with the load average.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "server/img.h"
#include "tests/lib/median.h"
#include "tests/lib/srvutil.h"
#include "worker/render.h"

#define SECONDS 3.0
#define LAT 20
#define MAXV 20

static int http_port, mb_port;

static int port_line(const bt_srv *s, const char *key)
{
    FILE *f = fopen(s->port_file, "r");
    char line[128], fmt[32];
    int p = 0;
    snprintf(fmt, sizeof fmt, "%s=%%d", key);
    while (f && fgets(line, sizeof line, f))
        if (sscanf(line, fmt, &p) == 1)
            break;
    if (f)
        fclose(f);
    return p;
}

static int put_size(uint32_t w, uint32_t h)
{
    char body[128], req[512], buf[1024];
    int bl = snprintf(body, sizeof body, "{\"width\": %u, \"height\": %u}", w, h);
    int n = snprintf(req, sizeof req, "PUT /scene HTTP/1.0\r\nContent-Length: %d\r\n\r\n%s", bl, body);
    int fd = bt_tcp_connect(http_port, 10000);
    if (fd < 0 || bt_send_all(fd, req, (size_t)n) != 0)
        return -1;
    ssize_t k = recv(fd, buf, sizeof buf - 1, MSG_WAITALL);
    close(fd);
    return k > 12 && strncmp(buf + 9, "200", 3) == 0 ? 0 : -1;
}

/* ---- viewers ----------------------------------------------------------------- */

typedef struct viewer {
    int fd;
    char buf[1 << 20];
    size_t len;
    long parts;
    unsigned last_gen;   /* generation of the last whole part */
} viewer;

static viewer V[MAXV];
static int nv;
static atomic_int run_viewers;
static atomic_uint gen_seen; /* the first viewer's last whole part */

/* Parses what v has buffered: whole parts counted, the rest kept. */
static void parse(viewer *v)
{
    for (;;) {
        char *head = memmem(v->buf, v->len, "--btframe\r\n", 11);
        if (!head)
            break;
        char *end = memmem(head, v->len - (size_t)(head - v->buf), "\r\n\r\n", 4);
        if (!end)
            break;
        *end = 0;
        char *cl = strstr(head, "Content-Length: "), *g = strstr(head, "X-Scene-Generation: ");
        size_t len = cl ? strtoul(cl + 16, NULL, 10) : 0;
        unsigned gen = g ? (unsigned)strtoul(g + 20, NULL, 10) : 0;
        size_t at = (size_t)(end + 4 - v->buf);
        if (at + len + 2 > v->len) {
            *end = '\r';
            if (at + len + 2 > sizeof v->buf) /* a part larger than the buffer: skip its bytes */
                v->len = 0;
            break;
        }
        v->parts++;
        v->last_gen = gen;
        memmove(v->buf, v->buf + at + len + 2, v->len - at - len - 2);
        v->len -= at + len + 2;
    }
}

static void *viewers_main(void *arg)
{
    (void)arg;
    while (atomic_load(&run_viewers)) {
        struct pollfd p[MAXV];
        for (int i = 0; i < nv; i++)
            p[i] = (struct pollfd){V[i].fd, POLLIN, 0};
        if (poll(p, (nfds_t)nv, 10) <= 0)
            continue;
        for (int i = 0; i < nv; i++) {
            if (!(p[i].revents & POLLIN))
                continue;
            viewer *v = &V[i];
            ssize_t k = recv(v->fd, v->buf + v->len, sizeof v->buf - v->len, MSG_DONTWAIT);
            if (k <= 0)
                continue;
            v->len += (size_t)k;
            parse(v);
            if (i == 0)
                atomic_store(&gen_seen, v->last_gen);
        }
    }
    return NULL;
}

static int open_viewers(int n)
{
    static const char req[] = "GET /stream.mjpg HTTP/1.0\r\n\r\n";
    nv = n;
    for (int i = 0; i < n; i++) {
        memset(&V[i], 0, sizeof V[i]);
        V[i].fd = bt_tcp_connect(http_port, 10000);
        if (V[i].fd < 0 || bt_send_all(V[i].fd, req, sizeof req - 1) != 0)
            return -1;
    }
    return 0;
}

/* ---- Modbus ---------------------------------------------------------------------- */

/* FC16 of fov to registers 18-19; waits for the reply.  0, or -1. */
static int write_fov(int fd, uint16_t tid, float fov)
{
    uint32_t bits;
    memcpy(&bits, &fov, 4);
    uint8_t a[17] = {(uint8_t)(tid >> 8), (uint8_t)tid, 0, 0, 0, 11, 1, 16, 0, 18, 0, 2, 4,
                     (uint8_t)(bits >> 24), (uint8_t)(bits >> 16), (uint8_t)(bits >> 8),
                     (uint8_t)bits};
    uint8_t r[12];
    if (bt_send_all(fd, a, sizeof a) != 0 || bt_recv_all(fd, r, sizeof r, 5000) != 0)
        return -1;
    return r[7] == 16 ? 0 : -1;
}

/* ---- one round -------------------------------------------------------------------- */

static void round_of(uint32_t w, uint32_t h, int viewers, int mb)
{
    static uint16_t tid;
    if (put_size(w, h) != 0 || open_viewers(viewers) != 0) {
        fprintf(stderr, "httpbench: cannot set up %ux%u with %d viewers\n", w, h, viewers);
        exit(1);
    }
    atomic_store(&run_viewers, 1);
    pthread_t th;
    pthread_create(&th, NULL, viewers_main, NULL);
    usleep(300000);
    long p0 = V[0].parts;
    double t0 = bt_ms();
    int k = 0;
    while (bt_ms() - t0 < SECONDS * 1000)
        if (write_fov(mb, ++tid, 30.0f + (float)(k++ % 20)) != 0)
            break;
    usleep(200000);
    double fps = (double)(V[0].parts - p0) / (SECONDS + 0.2);

    double lat[LAT];
    for (int i = 0; i < LAT; i++) {
        usleep(20000);
        unsigned g0 = atomic_load(&gen_seen);
        double t = bt_ms();
        write_fov(mb, ++tid, 60.0f + (float)i);
        while (atomic_load(&gen_seen) <= g0 && bt_ms() - t < 5000)
            usleep(200);
        lat[i] = bt_ms() - t;
    }
    atomic_store(&run_viewers, 0);
    pthread_join(th, NULL);
    for (int i = 0; i < viewers; i++)
        close(V[i].fd);
    double med = bt_median(lat, LAT), mx = 0;
    for (int i = 0; i < LAT; i++)
        mx = lat[i] > mx ? lat[i] : mx;
    printf("stream %ux%u, %2d viewer%s: %6.1f parts/s (%d Modbus writes in %.0f s); "
           "write to part median %.1f ms, max %.1f ms\n",
           w, h, viewers, viewers == 1 ? " " : "s", fps, k, SECONDS, med, mx);
    fflush(stdout);
}

static void jpeg_cost(uint32_t w, uint32_t h)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = w;
    s.cam.height = h;
    bt_limits lim;
    bt_limits_default(&lim);
    bt_frame f;
    char err[BT_ERR_LEN];
    if (bt_render_frame(&s, &lim, &f, err) != 0) {
        fprintf(stderr, "httpbench: %s\n", err);
        exit(1);
    }
    double t[20];
    size_t len = 0;
    for (int i = 0; i < 20; i++) {
        double t0 = bt_ms();
        uint8_t *j = bt_img_jpeg(f.rgb, w, h, BT_IMG_JPEG_QUALITY, &len, err);
        t[i] = bt_ms() - t0;
        free(j);
    }
    printf("jpeg %ux%u quality %d: median %.2f ms (%zu bytes)\n", w, h, BT_IMG_JPEG_QUALITY,
           bt_median(t, 20), len);
    bt_frame_free(&f);
}

int main(void)
{
    signal(SIGPIPE, SIG_IGN);
    double la[3] = {0};
    if (getloadavg(la, 3) > 0)
        printf("httpbench: load average %.2f %.2f %.2f\n", la[0], la[1], la[2]);
    jpeg_cost(1280, 720);
    jpeg_cost(1920, 1080);
    const char *args[] = {"--workers", "2", "--modbus-port", "0", "--http-port", "0",
                          "--http-max-fps", "1000", NULL};
    bt_srv srv;
    char err[BT_SRVUTIL_ERR];
    if (bt_srv_start(&srv, args, 20000, err) != 0) {
        fprintf(stderr, "httpbench: %s\n", err);
        return 1;
    }
    http_port = port_line(&srv, "http");
    mb_port = port_line(&srv, "modbus");
    int mb = bt_tcp_connect(mb_port, 10000);
    if (!http_port || mb < 0) {
        fprintf(stderr, "httpbench: no HTTP or Modbus door\n");
        return 1;
    }
    static const uint32_t sizes[2][2] = {{1280, 720}, {1920, 1080}};
    for (int k = 0; k < 2; k++) {
        round_of(sizes[k][0], sizes[k][1], 1, mb);
        round_of(sizes[k][0], sizes[k][1], 20, mb);
    }
    close(mb);
    bt_srv_stop(&srv, SIGTERM, 10000);
    bt_srv_cleanup(&srv);
    if (getloadavg(la, 3) > 0)
        printf("httpbench: load average %.2f %.2f %.2f\n", la[0], la[1], la[2]);
    return 0;
}
