/* aabench - what anti-aliasing costs and buys (make bench).
 *
 * 1. Speed: the figure 4.3 scene and docs/chain.scene's objects at --size
 *    (1920x1080), backtrace at aa 1, 2, 4 and 8, rendered by one
 *    bt_renderer each (as btclient --repeat does), the levels interleaved
 *    round by round on one pinned CPU; medians, and each level's ratio to
 *    aa 1 from the same run.  Target: aa 4 at most 2.0x aa 1.
 * 2. Quality against time, at --pov-size (640x360): the mean edge error
 *    (tests/lib/aaref.h: edge pixels are those whose 16 x 16 exact
 *    reference block spans more than 24 levels) of backtrace at each level
 *    and of POV-Ray 3.7 (one thread) with its adaptive anti-aliasing at
 *    falling thresholds, with the wall time of each; then the cheapest
 *    POV-Ray setting at least as accurate as backtrace --aa 4.
 */
#define _GNU_SOURCE
#include <math.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tests/lib/median.h"
#include "tests/lib/aaref.h"
#include "tests/lib/chain.h"
#include "tests/lib/pov.h"
#include "worker/render.h"

enum { NLEV = 4 };
static const uint32_t levels[NLEV] = {1, 2, 4, 8};

static int pin(void)
{
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof set, &set) != 0)
        return -1;
    int last = -1;
    for (int c = 0; c < CPU_SETSIZE; c++)
        if (CPU_ISSET(c, &set))
            last = c;
    if (last < 0)
        return -1;
    CPU_ZERO(&set);
    CPU_SET(last, &set);
    return sched_setaffinity(0, sizeof set, &set) == 0 ? last : -1;
}

/* Median frame times of s at every level, interleaved; 0, or -1. */
static int speed(const char *name, bt_scene s, int runs, double ms[NLEV])
{
    bt_renderer rd[NLEV];
    double *t = calloc((size_t)NLEV * (size_t)runs, sizeof *t);
    if (!t)
        return -1;
    char err[BT_ERR_LEN];
    int rc = 0;
    for (int l = 0; l < NLEV; l++)
        bt_renderer_init(&rd[l]);
    for (int round = -1; round < runs && rc == 0; round++)
        for (int l = 0; l < NLEV && rc == 0; l++) {
            s.aa = levels[l];
            double t0 = bt_now_ms();
            if (!bt_renderer_frame(&rd[l], &s, NULL, err)) {
                fprintf(stderr, "aabench: %s aa %u: %s\n", name, levels[l], err);
                rc = -1;
            }
            if (round >= 0) /* round -1 warms up */
                t[l * runs + round] = bt_now_ms() - t0;
        }
    for (int l = 0; l < NLEV && rc == 0; l++)
        ms[l] = bt_median(t + l * runs, runs);
    for (int l = 0; l < NLEV; l++)
        bt_renderer_free(&rd[l]);
    free(t);
    return rc;
}

static int parse_size(const char *v, uint32_t *w, uint32_t *h)
{
    return sscanf(v, "%ux%u", w, h) == 2 && *w > 0 && *h > 0 && *w <= 7680 && *h <= 4320 ? 0 : -1;
}

int main(int argc, char **argv)
{
    int runs = 9;
    uint32_t w = 1920, h = 1080, pw = 640, ph = 360;
    for (int i = 1; i < argc; i++) {
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(argv[i], "--runs") == 0 && v && atoi(v) > 0 && atoi(v) <= 1000) {
            runs = atoi(v);
            i++;
        } else if (strcmp(argv[i], "--size") == 0 && v && parse_size(v, &w, &h) == 0) {
            i++;
        } else if (strcmp(argv[i], "--pov-size") == 0 && v && parse_size(v, &pw, &ph) == 0) {
            i++;
        } else {
            fprintf(stderr, "usage: aabench [--runs N] [--size WxH] [--pov-size WxH]\n");
            return 2;
        }
    }
    int cpu = pin();
    printf("aabench: backtrace's anti-aliasing; %s CPU %d; median of %d runs, levels "
           "interleaved\n", cpu >= 0 ? "pinned to" : "NOT pinned, last tried", cpu, runs);

    /* 1. speed */
    bt_scene fig;
    bt_scene_default(&fig);
    fig.cam.width = w;
    fig.cam.height = h;
    bt_scene chain = bt_test_chain(3, 1, w, h);
    chain.method = BT_METHOD_BACKTRACE;
    const struct { const char *name; bt_scene *s; } scenes[] = {{"figure 4.3", &fig},
                                                               {"chain", &chain}};
    double fig_ratio4 = NAN;
    printf("\n%-11s %-9s %6s %11s %9s\n", "scene", "size", "aa", "median_ms", "vs_aa1");
    for (int k = 0; k < 2; k++) {
        double ms[NLEV];
        if (speed(scenes[k].name, *scenes[k].s, runs, ms) != 0)
            return 1;
        for (int l = 0; l < NLEV; l++) {
            printf("%-11s %4ux%-4u %6u %11.3f %8.2fx\n", scenes[k].name, w, h, levels[l], ms[l],
                   ms[l] / ms[0]);
            printf("aabench scene=%s size=%ux%u aa=%u median_ms=%.3f ratio_vs_aa1=%.3f\n",
                   k ? "chain" : "fig43", w, h, levels[l], ms[l], ms[l] / ms[0]);
        }
        if (k == 0)
            fig_ratio4 = ms[2] / ms[0];
    }

    /* 2. quality against time */
    bt_scene q = fig;
    q.cam.width = pw;
    q.cam.height = ph;
    char err[BT_ERR_LEN];
    bt_aaref ref;
    if (bt_aaref_exact(&q, 16, &ref, err) != 0) {
        fprintf(stderr, "aabench: reference: %s\n", err);
        return 1;
    }
    printf("\nedge error at %ux%u against the exact 16x16 box filter (levels, channels "
           "averaged):\n", pw, ph);
    double bt_err4 = NAN;
    for (int l = 0; l < NLEV; l++) {
        q.aa = levels[l];
        bt_renderer rd;
        bt_renderer_init(&rd);
        double t[5];
        const bt_frame *f = NULL;
        for (int r = 0; r < 6; r++) {
            double t0 = bt_now_ms();
            f = bt_renderer_frame(&rd, &q, NULL, err);
            if (!f) {
                fprintf(stderr, "aabench: %s\n", err);
                return 1;
            }
            if (r)
                t[r - 1] = bt_now_ms() - t0;
        }
        bt_aa_score sc;
        bt_aa_score_frame(f->rgb, &ref, &sc);
        double m = bt_median(t, 5);
        printf("  backtrace --aa %u   %6.2f   %9.3f ms\n", levels[l], sc.mean, m);
        printf("aabench quality=backtrace aa=%u edge_error=%.3f ms=%.3f\n", levels[l], sc.mean, m);
        if (levels[l] == 4)
            bt_err4 = sc.mean;
        bt_renderer_free(&rd);
    }
    int pov_ok = bt_pov_available(), matched = 0;
    if (!pov_ok) {
        printf("  POV-Ray: skipped (no povray on PATH)\n");
    } else {
        /* POV-Ray's adaptive supersampling (+AM2: corners, then subdivided
         * where they differ by more than the threshold, to depth +R) */
        static const char *const settings[][6] = {
            {"-A", "+WT1", NULL},
            {"+A0.3", "+AM2", "+R2", "+WT1", NULL},
            {"+A0.1", "+AM2", "+R3", "+WT1", NULL},
            {"+A0.05", "+AM2", "+R3", "+WT1", NULL},
            {"+A0.02", "+AM2", "+R4", "+WT1", NULL},
            {"+A0.0", "+AM2", "+R4", "+WT1", NULL},
        };
        for (size_t k = 0; k < sizeof settings / sizeof settings[0]; k++) {
            char label[64] = "";
            for (int a = 0; settings[k][a]; a++)
                snprintf(label + strlen(label), sizeof label - strlen(label), "%s ",
                         settings[k][a]);
            bt_image im;
            double t0 = bt_now_ms();
            if (bt_pov_render_opts(&q, BT_POV_SHADED, settings[k], 600, &im, err) != 0) {
                printf("  POV-Ray %s: %s\n", label, err);
                continue;
            }
            double ms = bt_now_ms() - t0;
            bt_aa_score sc;
            bt_aa_score_frame(im.rgb, &ref, &sc);
            bt_image_free(&im);
            printf("  POV-Ray %-24s %6.2f   %9.1f ms (wall, one thread)\n", label, sc.mean, ms);
            printf("aabench quality=povray options=\"%s\" edge_error=%.3f ms=%.1f\n", label,
                   sc.mean, ms);
            if (!matched && sc.mean <= bt_err4) {
                printf("  -> the first POV-Ray setting as accurate as backtrace --aa 4\n");
                matched = 1;
            }
        }
        if (!matched)
            printf("  -> no POV-Ray setting tried reached backtrace --aa 4's %.2f\n", bt_err4);
    }
    bt_aaref_free(&ref);

    int pass = fig_ratio4 <= 2.0;
    printf("\ntarget: --aa 4 at most 2.0x --aa 1 (figure 4.3, %ux%u): %.2fx %s\n", w, h,
           fig_ratio4, pass ? "PASS" : "FAIL");
    return 0;
}
