/* srvbench - the server benchmark behind `make bench-server`.
 *
 * Starts real btservers ($BT_BIN/btserver, port 0) and measures, per
 * worker count 1..N and frame size:
 *   - the server's stage breakdown of each FRAME (dispatch, render, merge,
 *     shade) and "send": what the client sees beyond the server's total
 *     (encoding, loopback transfer, decoding), medians over the frames;
 *   - the end-to-end time of a frame on one connection against the
 *     in-process render of the same scene (bt_renderer, as btclient --repeat);
 *   - frames per second of 256x256 frames with 8 concurrent clients;
 *   - `btclient --host` against `btclient` in process, as a user would run it.
 * Targets (issue 3): merge <= 10% of a 1080p frame with 2 workers; render
 * stage with 2 workers >= 1.8x faster than with 1 at 1080p and 2160p;
 * end to end at 1080p <= 1.2x the in-process render.
 *
 * usage: srvbench [--frames N] [--workers N] [--quick]
 */
#include <errno.h>
#include <malloc.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

#define IO_MS 60000

static int cmp_d(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, cmp_d);
    return n ? (n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2])) : 0;
}

typedef struct stages {
    double dispatch, render, merge, shade, send, total, e2e;
} stages;

static void scene_at(bt_scene *s, uint32_t w, uint32_t h)
{
    bt_scene_default(s);
    s->cam.width = w;
    s->cam.height = h;
}

/* Medians over `frames` frames (after warm-up) on one connection. */
static int measure(int port, const bt_scene *s, int frames, stages *out)
{
    int fd = bt_tcp_connect(port, IO_MS);
    if (fd < 0)
        return -1;
    double *v[7];
    for (int k = 0; k < 7; k++)
        v[k] = calloc((size_t)frames, sizeof(double));
    int got = 0, rc = 0;
    for (int i = -3; i < frames; i++) {
        bt_wire_frame f;
        double t0 = bt_ms();
        if (w_render(fd, (uint32_t)(i + 10), s, BT_OUT_STATS, &f, NULL, IO_MS) != 0) {
            rc = -1;
            break;
        }
        double e2e = bt_ms() - t0;
        if (i >= 0) {
            v[0][got] = f.stats.dispatch_ms;
            v[1][got] = f.stats.render_ms;
            v[2][got] = f.stats.merge_ms;
            v[3][got] = f.stats.shade_ms;
            v[4][got] = e2e - f.stats.total_ms;
            v[5][got] = f.stats.total_ms;
            v[6][got] = e2e;
            got++;
        }
        bt_wire_frame_free(&f);
    }
    close(fd);
    out->dispatch = median(v[0], got);
    out->render = median(v[1], got);
    out->merge = median(v[2], got);
    out->shade = median(v[3], got);
    out->send = median(v[4], got);
    out->total = median(v[5], got);
    out->e2e = median(v[6], got);
    for (int k = 0; k < 7; k++)
        free(v[k]);
    return rc;
}

static double inproc(const bt_scene *s, int frames)
{
    bt_renderer rd;
    bt_renderer_init(&rd);
    double *t = calloc((size_t)frames, sizeof(double));
    char err[BT_ERR_LEN];
    for (int i = -3; i < frames; i++) {
        double t0 = bt_ms();
        if (!bt_renderer_frame(&rd, s, NULL, err)) {
            fprintf(stderr, "in-process render: %s\n", err);
            exit(1);
        }
        if (i >= 0)
            t[i] = bt_ms() - t0;
    }
    double m = median(t, frames);
    free(t);
    bt_renderer_free(&rd);
    return m;
}

/* 256x256 frames per second with `clients` concurrent connections. */
static double fps(int port, int clients, double seconds)
{
    int p[2];
    if (pipe(p) != 0)
        return -1;
    pid_t kids[64];
    double t0 = bt_ms() + 200, t1 = t0 + seconds * 1000;
    for (int i = 0; i < clients; i++) {
        kids[i] = fork();
        if (kids[i] == 0) {
            bt_scene s;
            scene_at(&s, 256, 256);
            int fd = bt_tcp_connect(port, IO_MS);
            long n = 0;
            while (fd >= 0 && bt_ms() < t0)
                usleep(1000);
            while (fd >= 0 && bt_ms() < t1) {
                bt_wire_frame f;
                if (w_render(fd, (uint32_t)n + 1, &s, 0, &f, NULL, IO_MS) != 0)
                    break;
                bt_wire_frame_free(&f);
                n++;
            }
            if (write(p[1], &n, sizeof n) != sizeof n)
                _exit(1);
            _exit(0);
        }
    }
    close(p[1]);
    long total = 0, n;
    while (read(p[0], &n, sizeof n) == sizeof n)
        total += n;
    close(p[0]);
    for (int i = 0; i < clients; i++)
        waitpid(kids[i], NULL, 0);
    return (double)total / seconds;
}

/* Median time btclient prints for --repeat ("median X ms"), or -1. */
static double btclient_median(const char *host, const char *size, int repeat)
{
    const char *bin = getenv("BT_BIN");
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "%s/btclient %s%s --size %s --repeat %d -o /tmp/srvbench-%d.ppm 2>&1",
             bin && *bin ? bin : "bin", host ? "--host " : "", host ? host : "", size, repeat,
             (int)getpid());
    FILE *f = popen(cmd, "r");
    if (!f)
        return -1;
    char line[512];
    double med = -1;
    while (fgets(line, sizeof line, f)) {
        char *m = strstr(line, "median ");
        if (m && strstr(line, "render x"))
            med = atof(m + 7);
    }
    pclose(f);
    char out[64];
    snprintf(out, sizeof out, "/tmp/srvbench-%d.ppm", (int)getpid());
    unlink(out);
    return med;
}

int main(int argc, char **argv)
{
    int frames = 30, maxw = (int)sysconf(_SC_NPROCESSORS_ONLN), quick = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--frames") && i + 1 < argc)
            frames = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--workers") && i + 1 < argc)
            maxw = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--quick"))
            quick = 1;
        else {
            fprintf(stderr, "usage: srvbench [--frames N] [--workers N] [--quick]\n");
            return 2;
        }
    }
    if (quick)
        frames = 8;
    if (maxw < 2)
        maxw = 2;
    if (maxw > 16)
        maxw = 16;
    signal(SIGPIPE, SIG_IGN);
    /* Keep freed frames in the heap: a fresh page costs a fault (~14 us on
     * the 2-core VM, 90 ms for one 4K frame), which would be measured here
     * as "send" although it is the decoder's malloc, not the server. */
    mallopt(M_MMAP_THRESHOLD, 32 << 20);
    mallopt(M_TRIM_THRESHOLD, 1 << 30);

    static const struct { uint32_t w, h; const char *name; } sizes[] = {
        {1920, 1080, "1920x1080"}, {3840, 2160, "3840x2160"}};
    stages st[17][2];
    double in[2];
    for (int z = 0; z < 2; z++) {
        bt_scene s;
        scene_at(&s, sizes[z].w, sizes[z].h);
        in[z] = inproc(&s, frames);
    }
    printf("server benchmark: backtrace, the default scene, medians of %d frames (ms)\n\n", frames);
    printf("%-10s %7s %9s %8s %7s %7s %7s %8s %8s %9s\n", "size", "workers", "dispatch", "render",
           "merge", "shade", "send", "total", "e2e", "e2e/inproc");
    for (int w = 1; w <= maxw; w++) {
        bt_srv srv;
        char err[BT_SRVUTIL_ERR], wn[16];
        snprintf(wn, sizeof wn, "%d", w);
        const char *args[] = {"--workers", wn, "--log-level", "warn", NULL};
        if (bt_srv_start(&srv, args, 20000, err) != 0) {
            fprintf(stderr, "srvbench: %s\n", err);
            return 1;
        }
        for (int z = 0; z < 2; z++) {
            bt_scene s;
            scene_at(&s, sizes[z].w, sizes[z].h);
            if (measure(srv.port, &s, frames, &st[w][z]) != 0) {
                fprintf(stderr, "srvbench: frames failed\n");
                bt_srv_dump_log(&srv);
                return 1;
            }
            stages *q = &st[w][z];
            printf("%-10s %7d %9.3f %8.3f %7.3f %7.3f %7.3f %8.3f %8.3f %9.2fx\n", sizes[z].name, w,
                   q->dispatch, q->render, q->merge, q->shade, q->send, q->total, q->e2e,
                   q->e2e / in[z]);
        }
        bt_srv_stop(&srv, SIGTERM, 20000);
        bt_srv_cleanup(&srv);
    }
    for (int z = 0; z < 2; z++)
        printf("%-10s in-process (bt_renderer, one core): %.3f ms\n", sizes[z].name, in[z]);

    printf("\n");
    for (int z = 0; z < 2; z++)
        printf("render stage, 1 vs 2 workers at %s: %.3f / %.3f ms = %.2fx (target >= 1.8x)\n",
               sizes[z].name, st[1][z].render, st[2][z].render, st[1][z].render / st[2][z].render);
    printf("merge share of a 1920x1080 frame, 2 workers: %.3f / %.3f ms = %.1f%% (target <= 10%%)\n",
           st[2][0].merge, st[2][0].total, 100 * st[2][0].merge / st[2][0].total);
    printf("end to end 1920x1080 over loopback vs in process: 1 worker %.2fx, 2 workers %.2fx "
           "(target <= 1.2x)\n",
           st[1][0].e2e / in[0], st[2][0].e2e / in[0]);

    /* fps with 8 clients, and btclient as a user runs it */
    bt_srv srv;
    char err[BT_SRVUTIL_ERR];
    const char *args[] = {"--log-level", "warn", NULL};
    if (bt_srv_start(&srv, args, 20000, err) != 0) {
        fprintf(stderr, "srvbench: %s\n", err);
        return 1;
    }
    double f8 = fps(srv.port, 8, quick ? 1.0 : 3.0);
    double f1 = fps(srv.port, 1, quick ? 1.0 : 2.0);
    printf("256x256 frames/s, default workers: 8 concurrent clients %.0f, 1 client %.0f\n", f8, f1);
    char host[64];
    snprintf(host, sizeof host, "127.0.0.1:%d", srv.port);
    int rep = quick ? 5 : 20;
    double remote = btclient_median(host, "1920x1080", rep);
    double local = btclient_median(NULL, "1920x1080", rep);
    if (remote > 0 && local > 0)
        printf("btclient --host (default workers) vs in process at 1920x1080: %.3f / %.3f ms = "
               "%.2fx\n",
               remote, local, remote / local);
    else
        printf("btclient --repeat: no median to compare (remote %.3f, local %.3f)\n", remote,
               local);
    bt_srv_stop(&srv, SIGTERM, 20000);
    bt_srv_cleanup(&srv);
    return 0;
}
