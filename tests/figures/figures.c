/* figures.c - btfigures: the data behind `make figures` (paper section 4).
 *
 * usage: btfigures OUTDIR
 * Writes CSV files (and the two images that are pictures, not plots) into
 * OUTDIR; scripts/figures.gp turns the CSVs into PNGs.  Every number comes
 * from the worker library as it is built, on the figure 4.3 scene unless a
 * file says otherwise:
 *   fig4_1.csv        queue length and table size per queue pop, paper, h = 0.0012
 *   fig4_2_iter.csv   iterations against pixel count, paper and backtrace
 *   fig4_2_time.csv   frame time against pixel count, every method
 *   fig4_2_fit.gp     the fitted log-log slopes, as gnuplot variables
 *   fig4_3.png/.csv   the shaded torus and what each method did to draw it
 *   stats_h.csv       section 4's statistics over nine values of h
 *   holes_M.png, holes.csv   hole maps against analytic, hard grazing scene
 *
 * "Iteration" is one queue pop for paper (worker/paper.h) and one diced
 * parametric cell for backtrace (bt_stats.cells).  Pixel size h is in the
 * units of a screen one unit in front of the focus (l_f = 1): h =
 * 2 tan(fov / 2) / height.
 */
#include <errno.h>
#include <stdarg.h>
#include <unistd.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "client/image.h"
#include "tests/lib/refcmp.h"
#include "worker/paper.h"
#include "worker/render.h"
#include "worker/sampling.h"
#include "worker/view.h"

static const char *outdir;

/* ---- progress ---------------------------------------------------------------
 * On a terminal, stderr shows one line, rewritten in place: step k of N
 * (a render or a timed frame series), steps per second and the time left.
 * The findings go to stdout as before; each clears the line first. */
static struct {
    int on, shown;
    unsigned done, total;
    double t0;
} prog;

static void progress_init(unsigned total)
{
    prog.on = isatty(STDERR_FILENO);
    prog.total = total;
    prog.t0 = bt_now_ms();
}

static void progress_clear(void)
{
    if (prog.shown)
        fputs("\r\033[K", stderr);
    prog.shown = 0;
}

/* One step done. */
static void step(const char *what)
{
    prog.done++;
    if (!prog.on)
        return;
    double secs = (bt_now_ms() - prog.t0) / 1e3;
    double rate = secs > 0 ? prog.done / secs : 0.0;
    unsigned long left = rate > 0 ? (unsigned long)((prog.total - prog.done) / rate + 0.5) : 0;
    fprintf(stderr, "\r\033[Kfigures: step %u/%u, %.2f steps/s, ETA %lu:%02lu (%s)", prog.done,
            prog.total, rate, left / 60, left % 60, what);
    prog.shown = 1;
}

/* printf for the findings: under the progress line, not after it. */
__attribute__((format(printf, 1, 2))) static void say(const char *fmt, ...)
{
    progress_clear();
    va_list ap;
    va_start(ap, fmt);
    vprintf(fmt, ap);
    va_end(ap);
    fflush(stdout);
}

static FILE *open_out(const char *name)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", outdir, name);
    FILE *f = fopen(path, "w");
    if (!f) {
        fprintf(stderr, "btfigures: %s: %s\n", path, strerror(errno));
        exit(1);
    }
    return f;
}

static void progress_clear(void);

static void die(const char *what, const char *err)
{
    progress_clear();
    fprintf(stderr, "btfigures: %s: %s\n", what, err);
    exit(1);
}

/* the figure 4.3 scene at w x h, method m */
#define fig43 bt_cmp_fig43

/* h for a screen at l_f = 1 in front of the focus */
static double pixel_h(const bt_scene *s)
{
    return 2.0 * tan(0.5 * s->cam.fov_deg * M_PI / 180.0) / (double)s->cam.height;
}

/* One traced paper run of the whole domain. */
static void paper_trace(const bt_scene *s, bt_paper_trace *tr, bt_stats *st)
{
    char err[BT_ERR_LEN] = "";
    bt_view v;
    if (bt_view_init(&v, s, NULL, err) != 0)
        die("paper trace", err);
    bt_zbuf zb = {malloc((size_t)v.width * v.height * sizeof(uint64_t)), v.width, v.height};
    if (!zb.px)
        die("paper trace", "out of memory");
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
    bt_tile t = {0, 0, 0, 0};
    bt_domain(&v, &t.u1, &t.v1);
    bt_stats_init(st);
    if (bt_paper_render_traced(&v, &t, &zb, st, tr, err) != 0)
        die("paper trace", err);
    free(zb.px);
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Median frame time of `runs` frames after one warm-up, through a
 * bt_renderer (buffers kept, as btbench times them).  -1 if the method
 * refuses the scene. */
static double time_frame(const bt_scene *s, int runs, bt_stats *st)
{
    bt_renderer rd;
    bt_renderer_init(&rd);
    char err[BT_ERR_LEN];
    const bt_frame *f = bt_renderer_frame(&rd, s, NULL, err);
    if (!f) {
        bt_renderer_free(&rd);
        return -1.0;
    }
    *st = f->stats;
    double t[16];
    if (runs > 16)
        runs = 16;
    for (int k = 0; k < runs; k++) {
        double t0 = bt_now_ms();
        f = bt_renderer_frame(&rd, s, NULL, err);
        t[k] = bt_now_ms() - t0;
        if (!f)
            die("timed frame", err);
    }
    bt_renderer_free(&rd);
    qsort(t, (size_t)runs, sizeof *t, cmp_double);
    return runs % 2 ? t[runs / 2] : 0.5 * (t[runs / 2 - 1] + t[runs / 2]);
}

/* Least-squares slope of log y over log x. */
static double slope(const double *x, const double *y, int n)
{
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    int k = 0;
    for (int i = 0; i < n; i++) {
        if (!(x[i] > 0 && y[i] > 0))
            continue;
        double a = log(x[i]), b = log(y[i]);
        sx += a, sy += b, sxx += a * a, sxy += a * b;
        k++;
    }
    double den = k * sxx - sx * sx;
    return k >= 2 && den != 0 ? (k * sxy - sx * sy) / den : NAN;
}

/* ---- figure 4.1 --------------------------------------------------------- */

static void figure_4_1(void)
{
    /* h = 2 tan(25 deg) / 777 = 0.0012003 at l_f = 1 */
    bt_scene s = fig43(1382, 777, BT_METHOD_PAPER);
    static bt_paper_trace tr;
    bt_stats st;
    paper_trace(&s, &tr, &st);
    FILE *f = open_out("fig4_1.csv");
    fprintf(f, "# paper (recursive sampling) on the figure 4.3 scene at %ux%u, fov %.0f deg:\n"
               "# screen at l_f = 1, focal length %.1f pixels, pixel size h = %.7f\n"
               "# iteration = one queue pop; table = pixels filled so far\n"
               "# pops %llu, peak queue %llu at pop %llu, table %llu of %llu then\n"
               "pop,queue,table\n",
            s.cam.width, s.cam.height, s.cam.fov_deg, 0.5 * s.cam.height / tan(25 * M_PI / 180),
            pixel_h(&s), (unsigned long long)tr.pops, (unsigned long long)tr.peak_queue,
            (unsigned long long)tr.peak_pop, (unsigned long long)tr.peak_table,
            (unsigned long long)tr.final_table);
    for (uint32_t k = 0; k < tr.n; k++)
        fprintf(f, "%llu,%llu,%llu\n", (unsigned long long)tr.pt[k].pop,
                (unsigned long long)tr.pt[k].queue, (unsigned long long)tr.pt[k].table);
    fclose(f);
    say("fig 4.1: %ux%u h=%.7f pops=%llu peak queue %llu at %.1f%% of pops, table %.1f%%\n",
           s.cam.width, s.cam.height, pixel_h(&s), (unsigned long long)tr.pops,
           (unsigned long long)tr.peak_queue, 100.0 * tr.peak_pop / tr.pops,
           100.0 * tr.peak_table / tr.final_table);
}

/* ---- figure 4.2 --------------------------------------------------------- */

#define NSIZES 10
static const uint32_t heights[NSIZES] = {90, 126, 180, 252, 360, 504, 720, 900, 1080, 1440};

static void figure_4_2(void)
{
    double px[NSIZES], it_paper[NSIZES], it_bt[NSIZES], sm_paper[NSIZES];
    FILE *fi = open_out("fig4_2_iter.csv");
    fprintf(fi, "# figure 4.3 scene, 16:9; iterations: queue pops (paper), samples evaluated "
                "(backtrace, whose cells are a fixed base grid)\n"
                "method,width,height,pixels,covered,iterations,samples\n");
    for (int i = 0; i < NSIZES; i++) {
        uint32_t h = heights[i], w = h * 16 / 9;
        px[i] = (double)w * h;
        for (int m = 0; m < 2; m++) {
            bt_method me = m ? BT_METHOD_BACKTRACE : BT_METHOD_PAPER;
            bt_scene s = fig43(w, h, me);
            bt_frame fr;
            char err[BT_ERR_LEN];
            if (bt_render_frame(&s, NULL, &fr, err) != 0)
                die("figure 4.2", err);
            /* backtrace's base cells are a fixed grid: its unit of work is the sample */
            if (m)
                it_bt[i] = (double)fr.stats.samples;
            else
                it_paper[i] = (double)fr.stats.cells, sm_paper[i] = (double)fr.stats.samples;
            fprintf(fi, "%s,%u,%u,%.0f,%llu,%llu,%llu\n", bt_method_name(me), w, h, px[i],
                    (unsigned long long)fr.stats.covered,
                    (unsigned long long)(m ? fr.stats.samples : fr.stats.cells),
                    (unsigned long long)fr.stats.samples);
            bt_frame_free(&fr);
            step("fig 4.2: iterations");
        }
    }
    fclose(fi);
    double sp = slope(px, it_paper, NSIZES), sb = slope(px, it_bt, NSIZES);
    double ss = slope(px, sm_paper, NSIZES);

    FILE *ft = open_out("fig4_2_time.csv");
    fprintf(ft, "# figure 4.3 scene, 16:9, one process; median frame ms (clear + sample + "
                "shade), 1 warm-up; *_aimed: the scene aimed at 0,-3,0 (the PLC case)\n"
                "method,width,height,pixels,ms,samples,covered\n");
    FILE *fg = open_out("fig4_2_fit.gp");
    fprintf(fg, "# least-squares slopes of log(iterations) and log(ms) over log(pixels)\n");
    fprintf(fg, "slope_iter_paper = %.4f\nslope_samples_paper = %.4f\n"
                "slope_iter_backtrace = %.4f\n", sp, ss, sb);
    say("fig 4.2: log-log slope of iterations over pixels: paper pops %.3f (samples %.3f), "
           "backtrace samples %.3f (the paper reports 1.12)\n", sp, ss, sb);
    for (int m = 0; m < BT_METHOD_COUNT; m++) {
        double ms[NSIZES];
        /* the PLC methods refuse this scene: they are timed on it aimed at
         * the near tube's centre, and named so */
        int aimed = m == BT_METHOD_CONSTGRID || m == BT_METHOD_ITERATIVE;
        char label[64];
        snprintf(label, sizeof label, "%s%s", bt_method_name((bt_method)m), aimed ? "_aimed" : "");
        for (int i = 0; i < NSIZES; i++) {
            uint32_t h = heights[i], w = h * 16 / 9;
            bt_scene s = fig43(w, h, (bt_method)m);
            if (aimed)
                s.cam.target = v3(0, -3, 0);
            bt_stats st = {0};
            int runs = m == BT_METHOD_PAPER ? 3 : 7;
            ms[i] = time_frame(&s, runs, &st);
            step("fig 4.2: frame times");
            if (ms[i] < 0)
                continue; /* the method refuses this scene */
            fprintf(ft, "%s,%u,%u,%.0f,%.4f,%llu,%llu\n", label, w, h, px[i], ms[i],
                    (unsigned long long)st.samples, (unsigned long long)st.covered);
        }
        double sl = slope(px, ms, NSIZES);
        if (isnan(sl)) /* the method refused the scene */
            fprintf(fg, "slope_time_%s = NaN\n", label);
        else
            fprintf(fg, "slope_time_%s = %.4f\n", label, sl);
        say("fig 4.2: time slope %-16s %.3f\n", label, sl);
    }
    fclose(ft);
    fclose(fg);
}

/* ---- figure 4.3 --------------------------------------------------------- */

static void figure_4_3(void)
{
    bt_scene s = fig43(1280, 720, BT_METHOD_BACKTRACE);
    bt_frame fr;
    char err[BT_ERR_LEN];
    if (bt_render_frame(&s, NULL, &fr, err) != 0)
        die("figure 4.3", err);
    char path[4096];
    snprintf(path, sizeof path, "%s/fig4_3.png", outdir);
    if (bt_image_write(path, fr.width, fr.height, fr.rgb, NULL, err) != 0)
        die(path, err);
    bt_frame_free(&fr);
    FILE *f = open_out("fig4_3.csv");
    fprintf(f, "# fig4_3.png: torus at the origin, axis +z, R 3, r 0.5, colour 246,217,150, "
               "light 0,0,10, eye 0,-8,6, target 0,0,0, fov 50, 1280x720, method backtrace\n"
               "# every method on that scene, and on it aimed at the near tube's centre "
               "(target 0,-3,0: the PLC case of constgrid and iterative); against analytic\n"
               "target,method,samples,covered,spp,holes,extra,depth_rel_max\n");
    for (int aim = 0; aim < 2; aim++) {
        s.cam.target = aim ? v3(0, -3, 0) : v3(0, 0, 0);
        for (int m = 0; m < BT_METHOD_COUNT; m++) {
            bt_cmp c;
            bt_frame g;
            s.method = (bt_method)m;
            if (bt_cmp_scene(&s, (bt_method)m, &c, &g, NULL, err) != 0) {
                fprintf(f, "%s,%s,refused,,,,,\n", aim ? "0:-3:0" : "0:0:0",
                        bt_method_name((bt_method)m));
                continue;
            }
            fprintf(f, "%s,%s,%llu,%llu,%.3f,%llu,%llu,%.5f\n", aim ? "0:-3:0" : "0:0:0",
                    bt_method_name((bt_method)m), (unsigned long long)g.stats.samples,
                    (unsigned long long)c.covered, (double)g.stats.samples / (double)c.covered,
                    (unsigned long long)c.holes, (unsigned long long)c.extra, c.depth_rel_max);
            bt_frame_free(&g);
        }
    }
    fclose(f);
}

/* ---- section 4 statistics ------------------------------------------------ */

static void stats_h(void)
{
    static const uint32_t hs[9] = {240, 360, 480, 600, 777, 900, 1080, 1260, 1440};
    double pf[9], df[9];
    FILE *f = open_out("stats_h.csv");
    fprintf(f, "# paper on the figure 4.3 scene, 16:9, l_f = 1; iteration = one queue pop\n"
               "# peak_frac: pop of the longest queue / all pops; stored_frac: pixels "
               "filled by then / pixels filled at the end\n"
               "h,width,height,pops,peak_pop,peak_frac,peak_table,final_table,stored_frac\n");
    for (int k = 0; k < 9; k++) {
        bt_scene s = fig43(hs[k] * 16 / 9, hs[k], BT_METHOD_PAPER);
        static bt_paper_trace tr;
        bt_stats st;
        paper_trace(&s, &tr, &st);
        pf[k] = (double)tr.peak_pop / (double)tr.pops;
        df[k] = (double)tr.peak_table / (double)tr.final_table;
        fprintf(f, "%.7f,%u,%u,%llu,%llu,%.4f,%llu,%llu,%.4f\n", pixel_h(&s), s.cam.width,
                s.cam.height, (unsigned long long)tr.pops, (unsigned long long)tr.peak_pop, pf[k],
                (unsigned long long)tr.peak_table, (unsigned long long)tr.final_table, df[k]);
    }
    double mp = 0, md = 0, vp = 0, vd = 0;
    for (int k = 0; k < 9; k++)
        mp += pf[k] / 9, md += df[k] / 9;
    for (int k = 0; k < 9; k++)
        vp += (pf[k] - mp) * (pf[k] - mp) / 8, vd += (df[k] - md) * (df[k] - md) / 8;
    fprintf(f, "# mean peak_frac %.4f sd %.4f (paper: 0.17 sd 0.03); mean stored_frac %.4f "
               "sd %.4f (paper: 0.95 sd 0.02); sd with n - 1\n", mp, sqrt(vp), md, sqrt(vd));
    fclose(f);
    FILE *g = open_out("stats_h.gp");
    fprintf(g, "peak_mean = %.4f\npeak_sd = %.4f\nstored_mean = %.4f\nstored_sd = %.4f\n", mp,
            sqrt(vp), md, sqrt(vd));
    fclose(g);
    say("section 4: queue peak at %.1f%% +/- %.1f%% of pops (paper 17 +/- 3), %.1f%% +/- "
           "%.1f%% stored by then (paper 95 +/- 2)\n", 100 * mp, 100 * sqrt(vp), 100 * md,
           100 * sqrt(vd));
}

/* ---- hole maps ----------------------------------------------------------- */

/* The grazing scene: the eye barely above the torus plane, so the near
 * tube's silhouette runs across the image and the far side is seen at a few
 * pixels' height.  Aimed at the near tube's centre, so that the PLC methods
 * (constgrid, iterative) apply too. */
static bt_scene grazing(void)
{
    bt_scene s = fig43(640, 360, BT_METHOD_ANALYTIC);
    s.cam.eye = v3(0, -9, 0.35);
    s.cam.target = v3(0, -3, 0);
    return s;
}

static void hole_maps(void)
{
    bt_scene s = grazing();
    FILE *f = open_out("holes.csv");
    fprintf(f, "# grazing scene: figure 4.3 torus, eye 0,-9,0.35, target 0,-3,0, fov 50, "
               "640x360; against analytic\n# hole: analytic hits, the method left the pixel "
               "empty; extra: the method filled a background pixel\n"
               "method,kind,x,y\n");
    FILE *fs = open_out("holes_summary.csv");
    fprintf(fs, "method,ref_covered,covered,holes,extra,extra_far,depth_rel_max,status\n");
    char err[BT_ERR_LEN];
    for (int m = 0; m < BT_METHOD_COUNT; m++) {
        bt_cmp c;
        bt_frame fr, ref;
        const char *name = bt_method_name((bt_method)m);
        if (bt_cmp_scene(&s, (bt_method)m, &c, &fr, &ref, err) != 0) {
            fprintf(fs, "%s,,,,,,,\"refused: ", name);
            for (const char *p = err; *p; p++)
                fputc(*p == '"' ? '\'' : *p, fs);
            fprintf(fs, "\"\n");
            say("holes: %-10s refused: %s\n", name, err);
            continue;
        }
        fprintf(fs, "%s,%llu,%llu,%llu,%llu,%llu,%.5f,ok\n", name,
                (unsigned long long)c.ref_covered, (unsigned long long)c.covered,
                (unsigned long long)c.holes, (unsigned long long)c.extra,
                (unsigned long long)c.extra_far, c.depth_rel_max);
        say("holes: %-10s %llu holes, %llu extra of %llu reference pixels\n", name,
               (unsigned long long)c.holes, (unsigned long long)c.extra,
               (unsigned long long)c.ref_covered);
        /* grey: both cover; red: hole; blue: extra; black: both background */
        size_t n = (size_t)fr.width * fr.height;
        uint8_t *img = malloc(n * 3);
        if (!img)
            die("hole map", "out of memory");
        for (uint32_t j = 0; j < fr.height; j++)
            for (uint32_t i = 0; i < fr.width; i++) {
                size_t k = (size_t)j * fr.width + i;
                int r = isfinite(ref.depth[k]), a = isfinite(fr.depth[k]);
                uint8_t *o = img + 3 * k;
                o[0] = o[1] = o[2] = r && a ? 110 : 0;
                if (r && !a) {
                    o[0] = 255, o[1] = o[2] = 0;
                    fprintf(f, "%s,hole,%u,%u\n", name, i, j);
                } else if (a && !r) {
                    o[0] = o[1] = 60, o[2] = 255;
                    fprintf(f, "%s,extra,%u,%u\n", name, i, j);
                }
            }
        char path[4096];
        snprintf(path, sizeof path, "%s/holes_%s.png", outdir, name);
        if (bt_image_write(path, fr.width, fr.height, img, NULL, err) != 0)
            die(path, err);
        free(img);
        bt_frame_free(&fr);
        bt_frame_free(&ref);
    }
    fclose(f);
    fclose(fs);
}

/* ---- the hybrid's switch point ------------------------------------------- */

/* Median ms of the hybrid at 1920x1080 for one switch point; also the rays
 * its fill cast (st->samples minus the paper phase's is not separable, so
 * the fill's share is reported as samples - paper samples at that stop). */
static double hybrid_ms(const bt_view *v, bt_zbuf *zb, uint32_t level, double drop, int runs,
                        bt_stats *st)
{
    double t[16];
    char err[BT_ERR_LEN];
    for (int k = 0; k <= runs; k++) {
        bt_zbuf_clear(zb, bt_zbuf_full(zb));
        bt_stats_init(st);
        double t0 = bt_now_ms();
        if (bt_hybrid_render(v, zb, st, level, drop, err) != 0)
            die("hybrid", err);
        if (k > 0)
            t[k - 1] = bt_now_ms() - t0;
    }
    qsort(t, (size_t)runs, sizeof *t, cmp_double);
    return t[runs / 2];
}

/* Median ms of the paper method's sampling stage alone, the same way. */
static double paper_ms(const bt_view *v, bt_zbuf *zb, int runs, bt_stats *st)
{
    double t[16];
    char err[BT_ERR_LEN];
    bt_view pv = *v;
    pv.s.method = BT_METHOD_PAPER;
    for (int k = 0; k <= runs; k++) {
        bt_zbuf_clear(zb, bt_zbuf_full(zb));
        bt_stats_init(st);
        bt_tile tl = {0, 0, 0, 0};
        bt_domain(&pv, &tl.u1, &tl.v1);
        double t0 = bt_now_ms();
        if (bt_render_tile(&pv, &tl, zb, st, err) != 0)
            die("paper", err);
        if (k > 0)
            t[k - 1] = bt_now_ms() - t0;
    }
    qsort(t, (size_t)runs, sizeof *t, cmp_double);
    return t[runs / 2];
}

static void hybrid_switch(void)
{
    static const double drops[] = {0.9, 0.5, 0.1};
    static const uint32_t hs[] = {180, 360, 1080};
    FILE *f = open_out("hybrid_switch.csv");
    fprintf(f, "# hybrid on the figure 4.3 scene: the paper phase stops after the breadth-first "
               "layers above `level`, or once the queue has fallen to `drop` x its peak; "
               "sampling stage only (no shading), median of 5 (3 at 1080p); paper_ms: the paper "
               "method alone, the same way\n"
               "width,height,rule,value,ms,samples,queue_pops,paper_ms\n");
    for (size_t q = 0; q < sizeof hs / sizeof hs[0]; q++) {
        bt_scene s = fig43(hs[q] * 16 / 9, hs[q], BT_METHOD_HYBRID);
        bt_view v;
        char err[BT_ERR_LEN];
        if (bt_view_init(&v, &s, NULL, err) != 0)
            die("hybrid", err);
        bt_zbuf zb = {malloc((size_t)v.width * v.height * sizeof(uint64_t)), v.width, v.height};
        if (!zb.px)
            die("hybrid", "out of memory");
        int runs = hs[q] >= 1080 ? 3 : 5;
        bt_stats pst;
        double pms = paper_ms(&v, &zb, runs, &pst);
        for (uint32_t L = 1; L <= 9; L++) {
            bt_stats st;
            double ms = hybrid_ms(&v, &zb, L, 0.0, runs, &st);
            fprintf(f, "%u,%u,level,%u,%.3f,%llu,%llu,%.3f\n", v.width, v.height, L, ms,
                    (unsigned long long)st.samples, (unsigned long long)st.cells, pms);
            say("hybrid %ux%u: switch at level %u: %.2f ms (%llu samples, %llu pops); paper "
                   "%.2f ms\n", v.width, v.height, L, ms, (unsigned long long)st.samples,
                   (unsigned long long)st.cells, pms);
        }
        for (size_t k = 0; k < sizeof drops / sizeof drops[0]; k++) {
            bt_stats st;
            double ms = hybrid_ms(&v, &zb, 0, drops[k], runs, &st);
            fprintf(f, "%u,%u,drop,%.2f,%.3f,%llu,%llu,%.3f\n", v.width, v.height, drops[k], ms,
                    (unsigned long long)st.samples, (unsigned long long)st.cells, pms);
            say("hybrid %ux%u: switch at %.2f of the peak: %.2f ms; paper %.2f ms\n", v.width,
                   v.height, drops[k], ms, pms);
        }
        free(zb.px);
        step("hybrid switch");
    }
    fclose(f);
}

int main(int argc, char **argv)
{
    if (argc != 2 || argv[1][0] == '-') {
        fprintf(stderr, "usage: btfigures OUTDIR\n");
        return 2;
    }
    outdir = argv[1];
    if (getenv("BT_FIG_ONLY") && strcmp(getenv("BT_FIG_ONLY"), "hybrid") == 0) {
        hybrid_switch();
        return 0;
    }
    /* steps: 4.3, the hole maps, 3 hybrid sizes, 4.1, section 4's
     * statistics, then 4.2's renders and frame series */
    progress_init(4 + 3 + 2 * NSIZES + BT_METHOD_COUNT * NSIZES);
    figure_4_3();
    step("fig 4.3");
    hole_maps();
    step("hole maps");
    hybrid_switch();
    figure_4_1();
    step("fig 4.1");
    stats_h();
    step("section 4 statistics");
    figure_4_2();
    if (prog.shown)
        fputc('\n', stderr);
    return 0;
}
