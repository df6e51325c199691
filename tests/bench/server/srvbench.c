/* srvbench - the server benchmark behind `make bench-server`.
 *
 * Starts real btservers ($BT_BIN/btserver, port 0), one per worker count
 * 1..N, all at once, and renders round after round: in each round the scene
 * once in process (bt_renderer, as btclient --repeat) and once on every
 * server, received as btclient --host receives it (client/net.c).  So a
 * slow moment of this shared machine falls on every configuration alike,
 * and each ratio is also given "paired": the median over the rounds of the
 * ratio within a round.  Per worker count and frame size it reports:
 *   - the server's stage breakdown of each FRAME (dispatch, render, merge,
 *     shade) and "send": what the client sees beyond the server's total
 *     (encoding, loopback transfer, receiving), medians over the rounds;
 *   - the end-to-end time of a frame against the in-process render;
 *   - frames per second of 256x256 frames with 8 concurrent clients;
 *   - `btclient --host` against `btclient` in process, as a user would run it.
 * The in-process render runs once on every CPU of the set in each round
 * (pinned there): the 2-core VM's CPUs were seen to differ by 40% for
 * minutes at a time (one shares its host core with someone else), and a
 * server's workers are pinned (--cpu-affinity auto).  A server is compared
 * with the in-process render on its workers' CPU, or the fastest of their
 * CPUs: the same hardware, one core.
 * Targets (issue 3): merge <= 10% of a 1080p frame with 2 workers; render
 * stage with 2 workers >= 1.8x faster than with 1 at 1080p and 2160p;
 * end to end at 1080p <= 1.2x the in-process render.
 *
 * usage: srvbench [--frames N] [--workers N] [--quick]
 */
#define _GNU_SOURCE /* sched_setaffinity */
#include <errno.h>
#include <malloc.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/srvutil.h"
#include "client/net.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

#define IO_MS 60000
#define MAX_CPUS 8 /* CPUs the in-process render is measured on */
/* Each configuration renders a burst of BURST frames in a row in every
 * round.  WARM is the last of them: a client's stream of frames, as
 * btclient --repeat runs.  COLD is the first: a frame that follows the
 * other configurations' frames, whose buffers have pushed its own out of
 * the caches. */
#define BURST 3
enum { COLD, WARM };

/* Which figure frame b of a burst gives: COLD, WARM, or -1 (none). */
static int burst_place(int b) { return b == 0 ? COLD : b == BURST - 1 ? WARM : -1; }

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

/* One frame through c (as btclient --host receives it: client/net.c,
 * decoded over the connection's last frame f) into the next slot of the
 * sample arrays.  0, or -1 with a message. */
static int one_remote(bt_conn *c, const bt_scene *s, bt_frame *f, double **v, int at)
{
    char err[BT_ERR_LEN];
    bt_remote_stats rs;
    double t0 = bt_ms();
    /* run-coded, as btclient */
    if (bt_conn_render(c, s, BT_WANT_STATS | BT_WANT_OVER, f, &rs, err) != 0) {
        fprintf(stderr, "srvbench: %s\n", err);
        return -1;
    }
    double e2e = bt_ms() - t0;
    if (at >= 0) {
        v[0][at] = rs.dispatch_ms;
        v[1][at] = rs.render_ms;
        v[2][at] = rs.merge_ms;
        v[3][at] = rs.shade_ms;
        v[4][at] = e2e - rs.total_ms;
        v[5][at] = rs.total_ms;
        v[6][at] = e2e;
    }
    return 0;
}

/* The same frame with the RGB plane raw on the wire: its end-to-end time. */
static int one_raw(bt_conn *c, const bt_scene *s, bt_frame *f, double *e2e)
{
    char err[BT_ERR_LEN];
    double t0 = bt_ms();
    if (bt_conn_render(c, s, BT_WANT_RAW | BT_WANT_OVER, f, NULL, err) != 0) {
        fprintf(stderr, "srvbench: %s\n", err);
        return -1;
    }
    *e2e = bt_ms() - t0;
    return 0;
}

/* One frame in process; *sample and *shade get its stages. */
static double one_inproc(bt_renderer *rd, const bt_scene *s, double *sample, double *shade)
{
    char err[BT_ERR_LEN];
    double t0 = bt_ms();
    const bt_frame *f = bt_renderer_frame(rd, s, NULL, err);
    if (!f) {
        fprintf(stderr, "in-process render: %s\n", err);
        exit(1);
    }
    double t = bt_ms() - t0;
    *sample = f->stats.sample_ms;
    *shade = f->stats.shade_ms;
    return t;
}

/* The measurement, interleaved so that the machine's slow moments (it is
 * shared) fall on every configuration alike: each round renders the scene
 * once in process and once on every server, one after the other.  Ratios
 * are taken round by round and their median reported ("paired"), next to
 * the ratio of the medians. */
typedef struct run {
    int n;              /* servers: 1..n workers */
    bt_conn *conn[17];  /* conn[w]: the server with w workers */
    bt_conn *conn_raw[17]; /* a second connection to each, for the raw frames */
    bt_frame got[17], got_raw[17]; /* the last frame on each, decoded over (BT_WANT_OVER) */
    /* [p]: COLD, the first frame of a burst, or WARM, its last */
    double *v[2][17][7]; /* per round: dispatch render merge shade send total e2e */
    double *raw[17];    /* per round: e2e with the RGB plane raw (after the burst) */
    int ncpu;           /* the CPUs of our set, cpu[0..ncpu) */
    int cpu[MAX_CPUS];
    uint64_t wmask[17]; /* the CPUs server w's workers may run on */
    double *in[2][MAX_CPUS]; /* per round: in-process, pinned to cpu[k] */
    double *in_sample[2][MAX_CPUS], *in_shade[2][MAX_CPUS]; /* its sampling and shading stages */
    double *ref[2][17]; /* per round: what server w is compared with (the in-process render on
                           the fastest of its workers' CPUs, at the same place in its burst) */
    stages st[2][17];   /* medians */
    double raw_e2e[17];
    double inproc[2][MAX_CPUS], inproc_sample[2][MAX_CPUS], inproc_shade[2][MAX_CPUS];
    double ref_med[2][17];
} run;

static double median_of(const double *x, int n)
{
    double *t = malloc((size_t)n * sizeof *t);
    memcpy(t, x, (size_t)n * sizeof *t);
    double m = median(t, n);
    free(t);
    return m;
}

/* Median over the rounds of a[r] / b[r]. */
static double paired(const double *a, const double *b, int n)
{
    double *t = malloc((size_t)n * sizeof *t);
    for (int r = 0; r < n; r++)
        t[r] = b[r] > 0 ? a[r] / b[r] : 0;
    double m = median(t, n);
    free(t);
    return m;
}

/* Pins this process to CPU c (c < 0: back to the whole set). */
static void pin_to(int c, const cpu_set_t *all)
{
    cpu_set_t one;
    CPU_ZERO(&one);
    if (c >= 0)
        CPU_SET(c, &one);
    if (sched_setaffinity(0, sizeof one, c >= 0 ? &one : all) != 0)
        fprintf(stderr, "srvbench: sched_setaffinity: %s\n", strerror(errno));
}

static int measure_all(run *R, const bt_scene *s, int frames, const cpu_set_t *all)
{
    bt_renderer rd[MAX_CPUS]; /* one per CPU: a burst on one must not warm the next's */
    for (int k = 0; k < R->ncpu; k++) {
        bt_renderer_init(&rd[k]);
        for (int p = 0; p < 2; p++) {
            R->in[p][k] = calloc((size_t)frames, sizeof(double));
            R->in_sample[p][k] = calloc((size_t)frames, sizeof(double));
            R->in_shade[p][k] = calloc((size_t)frames, sizeof(double));
        }
    }
    for (int w = 1; w <= R->n; w++) {
        for (int p = 0; p < 2; p++) {
            for (int k = 0; k < 7; k++)
                R->v[p][w][k] = calloc((size_t)frames, sizeof(double));
            R->ref[p][w] = calloc((size_t)frames, sizeof(double));
        }
        R->raw[w] = calloc((size_t)frames, sizeof(double));
    }
    for (int r = -3; r < frames; r++) {
        double e;
        for (int k = 0; k < R->ncpu; k++) {
            pin_to(R->cpu[k], all);
            for (int b = 0; b < BURST; b++) {
                double sa, sh, t = one_inproc(&rd[k], s, &sa, &sh);
                int p = burst_place(b);
                if (r >= 0 && p >= 0) {
                    R->in[p][k][r] = t;
                    R->in_sample[p][k][r] = sa;
                    R->in_shade[p][k][r] = sh;
                }
            }
        }
        pin_to(-1, all);
        for (int w = 1; w <= R->n; w++) {
            for (int b = 0; b < BURST; b++) {
                int p = burst_place(b);
                if (one_remote(R->conn[w], s, &R->got[w], p >= 0 ? R->v[p][w] : NULL,
                               p >= 0 ? r : -1) != 0)
                    return -1;
            }
            if (one_raw(R->conn_raw[w], s, &R->got_raw[w], &e) != 0)
                return -1;
            if (r < 0)
                continue;
            R->raw[w][r] = e;
            for (int p = 0; p < 2; p++) {
                double best = -1;
                for (int pass = 0; pass < 2 && best < 0; pass++) /* none of ours: any CPU */
                    for (int k = 0; k < R->ncpu; k++)
                        if ((pass || (R->wmask[w] >> R->cpu[k] & 1)) &&
                            (best < 0 || R->in[p][k][r] < best))
                            best = R->in[p][k][r];
                R->ref[p][w][r] = best;
            }
        }
    }
    for (int k = 0; k < R->ncpu; k++) {
        bt_renderer_free(&rd[k]);
        for (int p = 0; p < 2; p++) {
            R->inproc[p][k] = median_of(R->in[p][k], frames);
            R->inproc_sample[p][k] = median_of(R->in_sample[p][k], frames);
            R->inproc_shade[p][k] = median_of(R->in_shade[p][k], frames);
        }
    }
    for (int w = 1; w <= R->n; w++) {
        for (int p = 0; p < 2; p++) {
            double m[7];
            for (int k = 0; k < 7; k++)
                m[k] = median_of(R->v[p][w][k], frames);
            R->st[p][w] = (stages){m[0], m[1], m[2], m[3], m[4], m[5], m[6]};
            R->ref_med[p][w] = median_of(R->ref[p][w], frames);
        }
        R->raw_e2e[w] = median_of(R->raw[w], frames);
    }
    return 0;
}

static void run_free(run *R)
{
    for (int p = 0; p < 2; p++) {
        for (int k = 0; k < R->ncpu; k++) {
            free(R->in[p][k]);
            free(R->in_sample[p][k]);
            free(R->in_shade[p][k]);
        }
        for (int w = 1; w <= R->n; w++) {
            for (int k = 0; k < 7; k++)
                free(R->v[p][w][k]);
            free(R->ref[p][w]);
        }
    }
    for (int w = 1; w <= R->n; w++) {
        free(R->raw[w]);
        bt_frame_free(&R->got[w]);
        bt_frame_free(&R->got_raw[w]);
    }
}

/* Sampling work per ms the CPUs in mask can do, from the in-process
 * sampling medians on each (all CPUs if mask names none of ours): what a
 * pool pinned there could reach, so that a speedup over CPUs of unequal
 * speed can be judged against what they allow. */
static double capacity(const run *R, int p, uint64_t mask)
{
    double c = 0;
    for (int pass = 0; pass < 2 && c == 0; pass++)
        for (int k = 0; k < R->ncpu; k++)
            if ((pass || (mask >> R->cpu[k] & 1)) && R->inproc_sample[p][k] > 0)
                c += 1.0 / R->inproc_sample[p][k];
    return c;
}

/* "0,1" for the CPUs in mask. */
static const char *cpu_list(uint64_t mask, char *buf, size_t cap)
{
    size_t o = 0;
    buf[0] = 0;
    for (int c = 0; c < 64 && o + 4 < cap; c++)
        if (mask >> c & 1)
            o += (size_t)snprintf(buf + o, cap - o, "%s%d", o ? "," : "", c);
    return buf;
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
                if (w_render(fd, (uint32_t)n + 1, &s, BT_OUT_RUNS, &f, NULL, IO_MS) != 0)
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
    /* every server up at once: an idle one only sleeps in poll() */
    bt_srv srvs[17];
    run R[2];
    memset(R, 0, sizeof R);
    cpu_set_t all;
    if (sched_getaffinity(0, sizeof all, &all) != 0) {
        fprintf(stderr, "srvbench: sched_getaffinity: %s\n", strerror(errno));
        return 1;
    }
    for (int c = 0; c < CPU_SETSIZE && c < 64 && R[0].ncpu < MAX_CPUS; c++)
        if (CPU_ISSET(c, &all))
            R[0].cpu[R[0].ncpu++] = c;
    for (int w = 1; w <= maxw; w++) {
        char err[BT_SRVUTIL_ERR], wn[16];
        snprintf(wn, sizeof wn, "%d", w);
        const char *args[] = {"--workers", wn, "--log-level", "warn", NULL};
        if (bt_srv_start(&srvs[w], args, 20000, err) != 0) {
            fprintf(stderr, "srvbench: %s\n", err);
            return 1;
        }
        pid_t kids[64];
        int nk = bt_children(srvs[w].pid, kids, 64);
        for (int i = 0; i < nk; i++)
            R[0].wmask[w] |= bt_cpus_allowed(kids[i]);
        for (int z = 0; z < 2; z++) {
            char hp[32], cerr[BT_ERR_LEN];
            snprintf(hp, sizeof hp, "127.0.0.1:%d", srvs[w].port);
            R[z].n = w;
            R[z].wmask[w] = R[0].wmask[w];
            R[z].ncpu = R[0].ncpu;
            memcpy(R[z].cpu, R[0].cpu, sizeof R[z].cpu);
            R[z].conn[w] = bt_conn_open(hp, IO_MS, cerr);
            R[z].conn_raw[w] = R[z].conn[w] ? bt_conn_open(hp, IO_MS, cerr) : NULL;
            if (!R[z].conn[w] || !R[z].conn_raw[w]) {
                fprintf(stderr, "srvbench: %s\n", cerr);
                return 1;
            }
        }
    }
    for (int z = 0; z < 2; z++) {
        bt_scene s;
        scene_at(&s, sizes[z].w, sizes[z].h);
        if (measure_all(&R[z], &s, frames, &all) != 0) {
            for (int w = 1; w <= maxw; w++)
                bt_srv_dump_log(&srvs[w]);
            return 1;
        }
    }
    for (int w = 1; w <= maxw; w++) {
        for (int z = 0; z < 2; z++) {
            bt_conn_close(R[z].conn[w]);
            bt_conn_close(R[z].conn_raw[w]);
        }
        bt_srv_stop(&srvs[w], SIGTERM, 20000);
        bt_srv_cleanup(&srvs[w]);
    }

    printf("server benchmark: backtrace, the default scene, %d rounds; in each round every "
           "configuration (in process on each CPU, then each server) renders %d frames in a "
           "row; medians (ms)\n",
           frames, BURST);
    for (int p = WARM; p >= COLD; p--) {
        printf("\n%s\n", p == WARM ? "WARM: the last frame of each burst (a client's stream)"
                                    : "COLD: the first frame of each burst (after the other "
                                      "configurations' frames)");
        printf("%-10s %7s %5s %9s %8s %7s %7s %7s %8s %8s %9s", "size", "workers", "cpus",
               "dispatch", "render", "merge", "shade", "send", "total", "e2e", "e2e/inproc");
        printf(p == WARM ? " %8s %9s\n" : "\n", "raw e2e", "raw/inproc");
        for (int z = 0; z < 2; z++)
            for (int w = 1; w <= maxw; w++) {
                stages *q = &R[z].st[p][w];
                char cl[64];
                printf("%-10s %7d %5s %9.3f %8.3f %7.3f %7.3f %7.3f %8.3f %8.3f %9.2fx",
                       sizes[z].name, w, cpu_list(R[z].wmask[w], cl, sizeof cl), q->dispatch,
                       q->render, q->merge, q->shade, q->send, q->total, q->e2e,
                       paired(R[z].v[p][w][6], R[z].ref[p][w], frames));
                if (p == WARM)
                    printf(" %8.3f %9.2fx", R[z].raw_e2e[w],
                           paired(R[z].raw[w], R[z].ref[WARM][w], frames));
                printf("\n");
            }
        for (int z = 0; z < 2; z++)
            for (int k = 0; k < R[z].ncpu; k++)
                printf("%-10s in-process (bt_renderer) on CPU %d: %.3f ms (sampling %.3f, shade "
                       "%.3f; the rest: setup and clearing what the last frame wrote)\n",
                       sizes[z].name, R[z].cpu[k], R[z].inproc[p][k], R[z].inproc_sample[p][k],
                       R[z].inproc_shade[p][k]);
    }
    printf("(cpus: where the workers may run; e2e: the RGB plane run-coded on the wire, as "
           "btclient asks and decodes it, over its last frame; raw e2e: the same frame with it "
           "raw, right after the burst, on a connection of its own; send = e2e - total; x = "
           "paired ratio to the in-process render on the fastest of the workers' CPUs, at the "
           "same place in its burst)\n");

    for (int p = WARM; p >= COLD; p--) {
        const char *ph = p == WARM ? "warm" : "cold";
        printf("\n");
        for (int z = 0; z < 2; z++)
            for (int w = 2; w <= maxw; w++) {
                double sp = paired(R[z].v[p][1][1], R[z].v[p][w][1], frames);
                double ideal =
                    capacity(&R[z], p, R[z].wmask[w]) / capacity(&R[z], p, R[z].wmask[1]);
                printf("%s: render stage, 1 vs %d workers at %s: %.3f / %.3f ms = %.2fx, paired "
                       "%.2fx (target >= 1.8x for 2); the CPUs' in-process sampling speeds "
                       "allow %.2fx: %.0f%% of it (1.8x of 2x is 90%%)\n",
                       ph, w, sizes[z].name, R[z].st[p][1].render, R[z].st[p][w].render,
                       R[z].st[p][1].render / R[z].st[p][w].render, sp, ideal, 100 * sp / ideal);
            }
        printf("%s: merge share of a 1920x1080 frame, 2 workers: %.3f / %.3f ms = %.1f%% "
               "(target <= 10%%)\n",
               ph, R[0].st[p][2].merge, R[0].st[p][2].total,
               100 * R[0].st[p][2].merge / R[0].st[p][2].total);
        for (int w = 1; w <= maxw; w++) {
            printf("%s: end to end 1920x1080 over loopback vs in process (one core, the "
                   "workers'), %d worker%s: %.3f / %.3f ms = %.2fx, paired %.2fx (target <= 1.2x)",
                   ph, w, w > 1 ? "s" : "", R[0].st[p][w].e2e, R[0].ref_med[p][w],
                   R[0].st[p][w].e2e / R[0].ref_med[p][w],
                   paired(R[0].v[p][w][6], R[0].ref[p][w], frames));
            if (p == WARM)
                printf("; raw plane %.2fx, paired %.2fx", R[0].raw_e2e[w] / R[0].ref_med[p][w],
                       paired(R[0].raw[w], R[0].ref[p][w], frames));
            printf("\n");
        }
    }
    for (int z = 0; z < 2; z++)
        run_free(&R[z]);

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
