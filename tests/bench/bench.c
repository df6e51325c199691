/* bench.c - btbench: the four methods on the paper's figure 4.3 scene, one core.
 *
 * For each size every method gets one untimed warm-up frame (which also gives
 * its sample count and its holes against the analytic frame of that size),
 * then N rounds; inside a round the methods take turns, starting one further
 * along each round, so that drift in clock speed or a noisy neighbour is
 * spread over all of them instead of landing on one.  The median is reported.
 *
 * What is timed is what a frame costs the renderer (bt_renderer_frame):
 * clear what the last frame wrote, sample the whole domain as one tile,
 * shade what changed.  Buffers stay allocated per size, so page faults of
 * fresh mappings are not counted against whichever method runs first.
 *
 * A benchmark reports: a missed target prints FAIL, and only --strict turns
 * that into a non-zero exit status.
 */
#define _GNU_SOURCE /* sched_setaffinity, CPU_SET */
#include <errno.h>
#include <math.h>
#include <sched.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tests/bench/anchors.h"
#include "tests/lib/median.h"
#include "tests/lib/refcmp.h"
#include "worker/render.h"
#include "worker/view.h"

#define MAX_SIZES 8
#define MAX_RUNS 1000
/* A method whose warm-up frame takes longer than this gets SLOW_RUNS runs:
 * the paper's BFS at 3840x2160 takes seconds a frame. */
#define SLOW_MS 1000.0
#define SLOW_RUNS 3

/* Targets (the issue; PAPER-NOTES.md has the measurements behind them). */
#define TARGET_SPEEDUP 25.0   /* backtrace vs analytic at 1920x1080, at least */
#define TARGET_1080P_MS 6.0   /* backtrace per 1920x1080 frame, at most */
#define TARGET_SPP 5.0        /* backtrace samples per covered pixel, at most */
#define TARGET_SLOPE 1.05     /* backtrace log-log slope of time over pixels, at most */
#define TARGET_LAB 1.15       /* backtrace / lab prototype at 1080p, -march=native builds */
#define TARGET_LAB_GENERIC 1.3 /* the same, both built for generic x86-64 */
#define TARGET_BOUND 0.10     /* per-cell work over the sampling stage, at most */
#define TARGET_POV 100.0      /* POV-Ray trace time / backtrace frame at 1080p, at least */
#define TARGET_CHAIN 2.0      /* chain scene frame / its tori alone, at most */
#define TARGET_PRIM_NS 3.0    /* sampling ns per pixel per sphere or plane, at most */
#define TARGET_MSHADE_NS 5.0  /* multi-object shading ns per covered pixel, at most */
#define LAB_DEFAULT "../shared/lab/torus.c"
#define PAPER_SLOPE 1.12      /* what the paper reports, for comparison */

typedef struct size2 {
    uint32_t w, h;
} size2;

/* One method at one size. */
typedef struct cell {
    int ok;                 /* warm-up succeeded */
    char err[BT_ERR_LEN];   /* why not */
    int runs_wanted, runs;
    double ms[MAX_RUNS];
    double median_ms;
    double warm_ms;
    uint64_t samples, covered;
    int holes_known;
    uint64_t holes;
} cell;

typedef struct opts {
    int runs;
    int nsizes;
    size2 sizes[MAX_SIZES];
    int nmethods;
    bt_method methods[BT_METHOD_COUNT];
    int strict;
    int aimed;       /* --target given: the camera looks at target instead of the origin */
    bt_vec3 target;
    int anchors;     /* the lab prototype, POV-Ray and the chain scene (anchors.h) */
    const char *lab;
} opts;

static void usage(FILE *f)
{
    fprintf(f,
            "usage: btbench [--runs N] [--sizes WxH,...] [--methods NAME,...] [--strict]\n"
            "  --runs N        timed runs per method and size (default 5; the median is\n"
            "                  reported; a method slower than %.0f ms a frame gets %d)\n"
            "  --sizes LIST    default 640x480,1920x1080,3840x2160\n"
            "  --methods LIST  default backtrace,paper,analytic,march,hybrid (analytic is\n"
            "                  always rendered: it is the reference for holes and ratios);\n"
            "                  constgrid and iterative refuse the figure 4.3 scene, whose\n"
            "                  camera is not aimed at the PLC: give them with --target\n"
            "  --target X,Y,Z  aim the camera there instead of the origin (0,-3,0, the near\n"
            "                  tube's centre, is the PLC case of constgrid and iterative)\n"
            "  --lab PATH      the lab prototype to time beside backtrace at 1920x1080,\n"
            "                  built with this btbench's flags (default %s;\n"
            "                  skipped when absent)\n"
            "  --no-anchors    skip the prototype, POV-Ray and the chain scene\n"
            "  --strict        exit 1 if a target is missed\n",
            SLOW_MS, SLOW_RUNS, LAB_DEFAULT);
}

static int bad(const char *fmt, const char *v)
{
    fprintf(stderr, "btbench: ");
    fprintf(stderr, fmt, v);
    fprintf(stderr, "\n");
    usage(stderr);
    return -1;
}

static int parse_sizes(const char *v, opts *o)
{
    o->nsizes = 0;
    const char *s = v;
    while (*s) {
        char *e;
        if (o->nsizes == MAX_SIZES)
            return bad("--sizes: at most 8 sizes, got '%s'", v);
        if (*s < '0' || *s > '9')
            return bad("--sizes: expected WxH,WxH,..., got '%s'", v);
        unsigned long w = strtoul(s, &e, 10);
        if (*e != 'x' || e[1] < '0' || e[1] > '9')
            return bad("--sizes: expected WxH,WxH,..., got '%s'", v);
        unsigned long h = strtoul(e + 1, &e, 10);
        if (w == 0 || h == 0 || w > BT_DEFAULT_MAX_DIM || h > BT_DEFAULT_MAX_DIM ||
            (uint64_t)w * h > BT_DEFAULT_MAX_PIXELS || (*e && *e != ','))
            return bad("--sizes: expected WxH,WxH,... within 16384 a side and 7680x4320 "
                       "pixels, got '%s'", v);
        o->sizes[o->nsizes].w = (uint32_t)w;
        o->sizes[o->nsizes].h = (uint32_t)h;
        o->nsizes++;
        s = *e ? e + 1 : e;
    }
    return o->nsizes ? 0 : bad("--sizes: empty list '%s'", v);
}

static int parse_methods(const char *v, opts *o)
{
    char buf[256];
    snprintf(buf, sizeof buf, "%s", v);
    o->nmethods = 0;
    for (char *save = NULL, *t = strtok_r(buf, ",", &save); t; t = strtok_r(NULL, ",", &save)) {
        bt_method m;
        if (bt_method_parse(t, &m) != 0)
            return bad("--methods: unknown method in '%s' (backtrace, paper, analytic, march, "
                       "constgrid, iterative, hybrid)", v);
        int dup = 0;
        for (int i = 0; i < o->nmethods; i++)
            dup |= o->methods[i] == m;
        if (!dup)
            o->methods[o->nmethods++] = m;
    }
    return o->nmethods ? 0 : bad("--methods: empty list '%s'", v);
}

static int parse_args(int argc, char **argv, opts *o)
{
    o->runs = 5;
    o->strict = 0;
    o->anchors = 1;
    o->lab = LAB_DEFAULT;
    parse_sizes("640x480,1920x1080,3840x2160", o);
    parse_methods("backtrace,paper,analytic,march,hybrid", o);
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(stdout);
            exit(0);
        } else if (strcmp(a, "--strict") == 0) {
            o->strict = 1;
        } else if (strcmp(a, "--no-anchors") == 0) {
            o->anchors = 0;
        } else if (strcmp(a, "--lab") == 0 && v) {
            o->lab = v;
            i++;
        } else if (strcmp(a, "--runs") == 0 && v) {
            char *e;
            long n = strtol(v, &e, 10);
            if (*v < '0' || *v > '9' || *e || n < 1 || n > MAX_RUNS)
                return bad("--runs: expected a count in 1..1000, got '%s'", v);
            o->runs = (int)n;
            i++;
        } else if (strcmp(a, "--target") == 0 && v) {
            char *e;
            o->target.x = strtod(v, &e);
            if (*e == ',')
                o->target.y = strtod(e + 1, &e);
            if (*e == ',')
                o->target.z = strtod(e + 1, &e);
            if (*e || !v3_finite(o->target))
                return bad("--target: expected X,Y,Z, got '%s'", v);
            o->aimed = 1;
            i++;
        } else if (strcmp(a, "--sizes") == 0 && v) {
            if (parse_sizes(v, o) != 0)
                return -1;
            i++;
        } else if (strcmp(a, "--methods") == 0 && v) {
            if (parse_methods(v, o) != 0)
                return -1;
            i++;
        } else {
            return bad("unknown flag or missing value: '%s'", a);
        }
    }
    /* analytic is the yardstick of every row */
    int have = 0;
    for (int i = 0; i < o->nmethods; i++)
        have |= o->methods[i] == BT_METHOD_ANALYTIC;
    if (!have)
        o->methods[o->nmethods++] = BT_METHOD_ANALYTIC;
    return 0;
}

/* Pins the process to the highest-numbered CPU it may use, leaving CPU 0 to
 * interrupts and the rest of the system.  Returns the CPU, or -1. */
static int pin_one_cpu(void)
{
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof set, &set) != 0) {
        fprintf(stderr, "btbench: sched_getaffinity: %s\n", strerror(errno));
        return -1;
    }
    int cpu = -1;
    for (int c = 0; c < CPU_SETSIZE; c++)
        if (CPU_ISSET(c, &set))
            cpu = c;
    if (cpu < 0)
        return -1;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    if (sched_setaffinity(0, sizeof set, &set) != 0) {
        fprintf(stderr, "btbench: sched_setaffinity(%d): %s\n", cpu, strerror(errno));
        return -1;
    }
    return cpu;
}

/* The buffers one size needs, owned here. */
typedef struct bufs {
    bt_zbuf zb;
    uint8_t *rgb;
    float *depth;
    uint8_t *ref_rgb; /* the analytic frame, for holes */
    float *ref_depth;
} bufs;

static int bufs_alloc(bufs *b, uint32_t w, uint32_t h)
{
    size_t n = (size_t)w * h;
    b->zb.px = malloc(n * sizeof *b->zb.px);
    b->zb.width = w;
    b->zb.height = h;
    b->rgb = malloc(n * 3);
    b->depth = malloc(n * sizeof *b->depth);
    b->ref_rgb = malloc(n * 3);
    b->ref_depth = malloc(n * sizeof *b->ref_depth);
    if (!b->zb.px || !b->rgb || !b->depth || !b->ref_rgb || !b->ref_depth)
        return -1;
    /* touch every page now, not inside the first timed frame */
    memset(b->zb.px, 0xff, n * sizeof *b->zb.px);
    memset(b->rgb, 0, n * 3);
    memset(b->depth, 0, n * sizeof *b->depth);
    return 0;
}

static void bufs_free(bufs *b)
{
    free(b->zb.px);
    free(b->rgb);
    free(b->depth);
    free(b->ref_rgb);
    free(b->ref_depth);
    memset(b, 0, sizeof *b);
}

/* One frame of v's scene, timed as btclient --repeat and a real-time loop
 * run it: through a bt_renderer per method, which keeps its buffers and
 * clears and reshades only what the previous frame touched.  The result is
 * copied into b (untimed) for the hole count.  *ms is the frame's wall time. */
static bt_renderer renderers[BT_METHOD_COUNT];

static int render(const bt_view *v, bufs *b, bt_stats *st, double *ms, char *err)
{
    bt_renderer *rd = &renderers[v->s.method];
    double t0 = bt_now_ms();
    const bt_frame *f = bt_renderer_frame(rd, &v->s, NULL, err);
    *ms = bt_now_ms() - t0;
    if (!f)
        return -1;
    *st = f->stats;
    size_t n = (size_t)f->width * f->height;
    memcpy(b->rgb, f->rgb, n * 3);
    memcpy(b->depth, f->depth, n * sizeof *b->depth);
    return 0;
}

/* Benchmarks every method at one size into row[method]. */
static void bench_size(const opts *o, size2 sz, cell row[BT_METHOD_COUNT])
{
    bt_view views[BT_METHOD_COUNT];
    bufs b;
    memset(&b, 0, sizeof b);
    if (bufs_alloc(&b, sz.w, sz.h) != 0) {
        for (int k = 0; k < o->nmethods; k++)
            snprintf(row[o->methods[k]].err, BT_ERR_LEN, "out of memory for %ux%u", sz.w, sz.h);
        bufs_free(&b);
        return;
    }

    /* Warm-up, analytic first: its frame is the reference for the others. */
    int ref_ok = 0;
    bt_method order[BT_METHOD_COUNT];
    int n = 0;
    order[n++] = BT_METHOD_ANALYTIC;
    for (int k = 0; k < o->nmethods; k++)
        if (o->methods[k] != BT_METHOD_ANALYTIC)
            order[n++] = o->methods[k];
    for (int k = 0; k < n; k++) {
        bt_method m = order[k];
        cell *c = &row[m];
        bt_scene s;
        bt_scene_default(&s);
        s.cam.width = sz.w;
        s.cam.height = sz.h;
        s.method = m;
        if (o->aimed)
            s.cam.target = o->target;
        bt_stats st;
        if (bt_view_init(&views[m], &s, NULL, c->err) != 0 ||
            render(&views[m], &b, &st, &c->warm_ms, c->err) != 0)
            continue;
        c->ok = 1;
        c->samples = st.samples;
        c->covered = st.covered;
        c->runs_wanted = c->warm_ms > SLOW_MS && o->runs > SLOW_RUNS ? SLOW_RUNS : o->runs;
        size_t px = (size_t)sz.w * sz.h;
        if (m == BT_METHOD_ANALYTIC) {
            memcpy(b.ref_rgb, b.rgb, px * 3);
            memcpy(b.ref_depth, b.depth, px * sizeof *b.depth);
            ref_ok = 1;
        }
        if (ref_ok) {
            bt_frame f = {sz.w, sz.h, b.rgb, b.depth, st};
            bt_frame ref = {sz.w, sz.h, b.ref_rgb, b.ref_depth, st};
            bt_cmp cmp;
            bt_cmp_frames(&f, &ref, &cmp);
            c->holes = cmp.holes;
            c->holes_known = 1;
        }
    }

    /* Timed rounds, the starting method rotating. */
    int progress = isatty(STDERR_FILENO);
    for (int r = 0; r < o->runs; r++) {
        for (int k = 0; k < n; k++) {
            bt_method m = order[(k + r) % n];
            cell *c = &row[m];
            if (!c->ok || c->runs >= c->runs_wanted)
                continue;
            bt_stats st;
            double ms;
            if (render(&views[m], &b, &st, &ms, c->err) != 0) {
                c->ok = 0; /* it worked once and then did not: report that */
                continue;
            }
            c->ms[c->runs++] = ms;
        }
        if (progress)
            fprintf(stderr, "\r%ux%u: round %d/%d", sz.w, sz.h, r + 1, o->runs);
    }
    if (progress)
        fprintf(stderr, "\r%*s\r", 40, "");
    for (int k = 0; k < n; k++) {
        cell *c = &row[order[k]];
        if (c->ok && c->runs > 0)
            c->median_ms = bt_median(c->ms, c->runs);
        else if (c->ok) {
            c->ok = 0;
            snprintf(c->err, BT_ERR_LEN, "no timed run");
        }
    }
    bufs_free(&b);
    for (int m = 0; m < BT_METHOD_COUNT; m++)
        bt_renderer_free(&renderers[m]);
}

/* Least-squares slope of log(ms) over log(pixels); NAN with fewer than two points. */
static double loglog_slope(const opts *o, cell rows[][BT_METHOD_COUNT], bt_method m)
{
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    int k = 0;
    for (int i = 0; i < o->nsizes; i++) {
        const cell *c = &rows[i][m];
        if (!c->ok || !(c->median_ms > 0))
            continue;
        double x = log((double)o->sizes[i].w * o->sizes[i].h), y = log(c->median_ms);
        sx += x, sy += y, sxx += x * x, sxy += x * y;
        k++;
    }
    double den = k * sxx - sx * sx;
    if (k < 2 || fabs(den) < 1e-12)
        return NAN;
    return (k * sxy - sx * sy) / den;
}

static int n_fail, n_pass;

static void target(const char *what, int measured, int pass, const char *fmt, ...)
{
    char got[128];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(got, sizeof got, fmt, ap);
    va_end(ap);
    const char *verdict = !measured ? "SKIP" : pass ? "PASS" : "FAIL";
    if (!measured)
        snprintf(got, sizeof got, "not measured");
    if (measured && pass)
        n_pass++;
    else if (measured)
        n_fail++;
    printf("  %-4s  %-52s %s\n", verdict, what, got);
}

/* The prototype, POV-Ray and the chain scene (anchors.h): their tables,
 * machine-readable lines and targets. */
static void anchor_targets(const opts *o, double bt1080_ms)
{
    int rounds = 2 * o->runs + 1;
    bt_lab_result lab;
    bt_pov_result pov;
    bt_chain_result ch;
    fflush(stdout);
    bt_bench_lab(o->lab, rounds, &lab);
    bt_bench_povray(1920, 1080, 3, &pov);
    bt_bench_chain(1920, 1080, o->runs, &ch);
    int generic = strstr(lab.flags, "-march") == NULL;
    double want = generic ? TARGET_LAB_GENERIC : TARGET_LAB;
    if (lab.ok) {
        printf("  lab prototype (%s, both built '%s'), 1920x1080, %d rounds: backtrace %.3f ms, "
               "prototype %.3f ms\n", o->lab, lab.flags, lab.rounds, lab.bt_ms, lab.lab_ms);
        printf("bench anchor=lab flags=\"%s\" bt_ms=%.3f lab_ms=%.3f ratio=%.3f bound_share=%.3f "
               "alone_share=%.3f shade_ns=%.2f rounds=%d\n", lab.flags, lab.bt_ms, lab.lab_ms,
               lab.ratio, lab.bound_share, lab.alone_share, lab.shade_ns, lab.rounds);
    } else {
        printf("  (lab prototype: %s)\n", lab.why);
    }
    char what[96];
    snprintf(what, sizeof what, "at most %.2fx the lab prototype at 1920x1080 (%s)", want,
             generic ? "generic" : "native");
    target(what, lab.ok, lab.ratio <= want, "%.3fx (median of per-round ratios)", lab.ratio);
    /* both measures: inside the stage the counter splits work the processor
     * overlaps, so alone it can read low */
    target("per-cell bound work at most 10% of sampling (1080p)", lab.ok,
           lab.bound_share <= TARGET_BOUND && lab.alone_share <= TARGET_BOUND,
           "%.1f%% split in the stage, %.1f%% alone; shading %.2f ns/covered px",
           100.0 * lab.bound_share, 100.0 * lab.alone_share, lab.shade_ns);
    if (pov.ok)
        printf("bench anchor=povray size=1920x1080 trace_ms=%.1f bt_ms=%.3f ratio=%.1f "
               "(earlier rows: backtrace %.3f ms)\n", pov.pov_ms, pov.bt_ms, pov.ratio, bt1080_ms);
    else
        printf("  (POV-Ray: %s)\n", pov.why);
    target("at least 100x POV-Ray's trace time (1 thread, no AA, 1080p)", pov.ok,
           pov.ratio >= TARGET_POV, "%.1fx (%.0f ms / %.3f ms)", pov.ratio, pov.pov_ms, pov.bt_ms);
    if (ch.ok) {
        printf("  chain scene %ux%u: backtrace %.3f ms (sampling %.3f, shading %.3f over %llu "
               "covered), its tori alone %.3f ms (sampling %.3f, shading %.3f), analytic %.3f "
               "ms (%.1fx)\n", ch.w, ch.h, ch.chain_ms, ch.chain_sample_ms, ch.chain_shade_ms,
               (unsigned long long)ch.chain_covered, ch.tori_ms, ch.tori_sample_ms,
               ch.tori_shade_ms, ch.analytic_ms, ch.analytic_ms / ch.chain_ms);
        printf("bench anchor=chain size=%ux%u chain_ms=%.3f tori_ms=%.3f analytic_ms=%.3f "
               "prim_ns_px=%.2f shade_ns=%.2f\n", ch.w, ch.h, ch.chain_ms, ch.tori_ms,
               ch.analytic_ms, ch.prim_ns_px, ch.shade_ns);
    } else {
        printf("  (chain scene: %s)\n", ch.why);
    }
    target("chain scene at most 2.0x its tori alone (1080p)", ch.ok,
           ch.chain_ms <= TARGET_CHAIN * ch.tori_ms, "%.2fx", ch.chain_ms / ch.tori_ms);
    target("sphere, plane: at most 3 ns a pixel each (sampling)", ch.ok,
           ch.prim_ns_px <= TARGET_PRIM_NS, "%.2f ns", ch.prim_ns_px);
    target("multi-object shading at most 5 ns a covered pixel", ch.ok,
           ch.shade_ns <= TARGET_MSHADE_NS, "%.2f ns", ch.shade_ns);
}

int main(int argc, char **argv)
{
    opts o;
    if (parse_args(argc, argv, &o) != 0)
        return 2;
    static cell rows[MAX_SIZES][BT_METHOD_COUNT];
    memset(rows, 0, sizeof rows);

    int cpu = pin_one_cpu();
    printf("btbench: figure 4.3 scene (R=3 r=0.5, eye 0,-8,6, fov 50%s), ",
           o.aimed ? ", aimed at --target" : "");
    if (cpu >= 0)
        printf("pinned to CPU %d\n", cpu);
    else
        printf("NOT pinned (see the error above): timings may use any core\n");
    printf("timed: clear + sample + shade on preallocated buffers; 1 untimed warm-up; "
           "median of %d runs, methods interleaved per round\n", o.runs);
    fflush(stdout);

    for (int i = 0; i < o.nsizes; i++)
        bench_size(&o, o.sizes[i], rows[i]);

    /* The table. */
    printf("\n%-10s %-10s %11s %5s %9s %8s %7s %12s\n", "size", "method", "median_ms", "runs",
           "Mpix/s", "spp", "holes", "vs_analytic");
    for (int i = 0; i < o.nsizes; i++) {
        size2 sz = o.sizes[i];
        char szs[32];
        snprintf(szs, sizeof szs, "%ux%u", sz.w, sz.h);
        const cell *ref = &rows[i][BT_METHOD_ANALYTIC];
        for (int k = 0; k < o.nmethods; k++) {
            bt_method m = o.methods[k];
            const cell *c = &rows[i][m];
            if (!c->ok) {
                printf("%-10s %-10s error: %s\n", szs, bt_method_name(m), c->err);
                continue;
            }
            double mpix = (double)sz.w * sz.h / (c->median_ms * 1e3);
            double spp = c->covered ? (double)c->samples / c->covered : NAN;
            double ratio = ref->ok ? ref->median_ms / c->median_ms : NAN;
            char holes[24] = "n/a";
            if (c->holes_known)
                snprintf(holes, sizeof holes, "%llu", (unsigned long long)c->holes);
            printf("%-10s %-10s %11.3f %5d %9.2f %8.2f %7s %11.2fx%s\n", szs, bt_method_name(m),
                   c->median_ms, c->runs, mpix, spp, holes, ratio,
                   c->runs < o.runs ? "  (fewer runs: slow)" : "");
        }
    }
    printf("(vs_analytic = analytic median / method median, same size, same run: > 1 is faster; "
           "spp = samples per covered pixel)\n");
    for (int i = 0; i < o.nsizes; i++)
        for (int k = 0; k < o.nmethods; k++) {
            const cell *c = &rows[i][o.methods[k]];
            if (c->ok && c->runs < o.runs)
                printf("note: %s at %ux%u: %d runs instead of %d (its warm-up frame took "
                       "%.0f ms > %.0f ms)\n", bt_method_name(o.methods[k]), o.sizes[i].w,
                       o.sizes[i].h, c->runs, o.runs, c->warm_ms, SLOW_MS);
        }
    if (o.runs < 5)
        printf("note: %d runs per method; the targets are meant for a median of at least 5\n",
               o.runs);

    printf("\nlog-log slope of time over pixel count (least squares over the sizes; "
           "the paper reports %.2f):\n", PAPER_SLOPE);
    for (int k = 0; k < o.nmethods; k++) {
        double sl = loglog_slope(&o, rows, o.methods[k]);
        if (isnan(sl))
            printf("  %-10s n/a\n", bt_method_name(o.methods[k]));
        else
            printf("  %-10s %.3f\n", bt_method_name(o.methods[k]), sl);
    }

    /* Machine-readable lines: one per method and size, one slope per method. */
    printf("\n");
    for (int i = 0; i < o.nsizes; i++) {
        const cell *ref = &rows[i][BT_METHOD_ANALYTIC];
        for (int k = 0; k < o.nmethods; k++) {
            bt_method m = o.methods[k];
            const cell *c = &rows[i][m];
            printf("bench method=%s size=%ux%u", bt_method_name(m), o.sizes[i].w, o.sizes[i].h);
            if (!c->ok) {
                printf(" error=\"");
                for (const char *p = c->err; *p; p++)
                    putchar(*p == '"' ? '\'' : *p);
                printf("\"\n");
                continue;
            }
            printf(" median_ms=%.3f mpix_s=%.2f spp=%.3f holes=", c->median_ms,
                   (double)o.sizes[i].w * o.sizes[i].h / (c->median_ms * 1e3),
                   c->covered ? (double)c->samples / c->covered : NAN);
            if (c->holes_known)
                printf("%llu", (unsigned long long)c->holes);
            else
                printf("nan");
            printf(" ratio_vs_analytic=%.3f runs=%d\n",
                   ref->ok ? ref->median_ms / c->median_ms : NAN, c->runs);
        }
    }
    for (int k = 0; k < o.nmethods; k++)
        printf("bench method=%s slope=%.3f\n", bt_method_name(o.methods[k]),
               loglog_slope(&o, rows, o.methods[k]));

    /* Targets, all about backtrace; paper is reported as it is. */
    int i1080 = -1, bt_listed = 0;
    for (int i = 0; i < o.nsizes; i++)
        if (o.sizes[i].w == 1920 && o.sizes[i].h == 1080)
            i1080 = i;
    for (int k = 0; k < o.nmethods; k++)
        bt_listed |= o.methods[k] == BT_METHOD_BACKTRACE;
    printf("\ntargets (backtrace, one core):\n");
    const cell *b1080 = i1080 >= 0 ? &rows[i1080][BT_METHOD_BACKTRACE] : NULL;
    const cell *a1080 = i1080 >= 0 ? &rows[i1080][BT_METHOD_ANALYTIC] : NULL;
    int have1080 = bt_listed && b1080 && b1080->ok;
    double speedup = have1080 && a1080->ok ? a1080->median_ms / b1080->median_ms : NAN;
    target("at least 25x faster than analytic at 1920x1080", have1080 && a1080->ok,
           speedup >= TARGET_SPEEDUP, "%.1fx", speedup);
    target("at most 6 ms per 1920x1080 frame", have1080, have1080 && b1080->median_ms <= TARGET_1080P_MS,
           "%.3f ms", have1080 ? b1080->median_ms : NAN);
    double spp_max = NAN;
    uint64_t holes = 0;
    int holes_measured = 0, spp_measured = 0, all_ok = bt_listed;
    for (int i = 0; i < o.nsizes; i++) {
        const cell *c = &rows[i][BT_METHOD_BACKTRACE];
        if (!c->ok) {
            all_ok = 0;
            continue;
        }
        if (c->covered) {
            double spp = (double)c->samples / c->covered;
            spp_max = spp_measured && spp_max > spp ? spp_max : spp;
            spp_measured = 1;
        }
        if (c->holes_known) {
            holes += c->holes;
            holes_measured = 1;
        }
    }
    target("at most 5 samples per covered pixel (every size)", bt_listed && spp_measured,
           spp_max <= TARGET_SPP, "max %.3f", spp_max);
    double slope = bt_listed ? loglog_slope(&o, rows, BT_METHOD_BACKTRACE) : NAN;
    target("log-log slope of time over pixels at most 1.05", !isnan(slope) && all_ok,
           slope <= TARGET_SLOPE, "%.3f", slope);
    target("no holes against analytic (every size)", bt_listed && holes_measured, holes == 0,
           "%llu", (unsigned long long)holes);
    if (!bt_listed || !all_ok)
        printf("  (SKIP: backtrace not measured at every size)\n");
    if (o.anchors)
        anchor_targets(&o, have1080 ? b1080->median_ms : NAN);
    printf("targets: %d passed, %d failed%s\n", n_pass, n_fail,
           o.strict ? "" : " (reporting only; --strict makes a miss exit 1)");
    return o.strict && n_fail ? 1 : 0;
}
