/* anchors.c - the lab prototype, POV-Ray and the chain scene (anchors.h).
 *
 * Each comparison runs its parties in rounds, the order flipping every
 * round, so that the drift of a shared machine lands on all of them.  The
 * caller has pinned the process to one CPU; children inherit that.
 */
#define _GNU_SOURCE
#include "tests/bench/anchors.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/chain.h"
#include "tests/lib/median.h"
#include "tests/lib/pov.h"
#include "worker/render.h"

/* The flags the project was built with (Makefile: OPT and ARCH). */
#ifndef BT_BUILD_FLAGS
#define BT_BUILD_FLAGS "-O2 -march=native"
#endif

#define MAX_ROUNDS 101
#define LAB_RUNS 5 /* frames per prototype process per round (it reports their median) */

/* Median of n frames of s through rd, after one untimed frame (the other
 * party's turn has just pushed this one's buffers out of the caches; the
 * main table times warm frames too); fills *st from the last.  -1 on error. */
static int frames(bt_renderer *rd, const bt_scene *s, int n, double *ms, bt_stats *st,
                  char *why, size_t whylen)
{
    double t[LAB_RUNS * 4];
    char err[BT_ERR_LEN];
    if (n > (int)(sizeof t / sizeof t[0]))
        n = (int)(sizeof t / sizeof t[0]);
    if (!bt_renderer_frame(rd, s, NULL, err)) {
        snprintf(why, whylen, "%s", err);
        return -1;
    }
    for (int i = 0; i < n; i++) {
        double t0 = bt_now_ms();
        const bt_frame *f = bt_renderer_frame(rd, s, NULL, err);
        t[i] = bt_now_ms() - t0;
        if (!f) {
            snprintf(why, whylen, "%s", err);
            return -1;
        }
        *st = f->stats;
    }
    *ms = bt_median(t, n);
    return 0;
}

/* Builds the prototype into dir/lab with the project's flags. */
static int lab_build(const char *path, const char *dir, char *why, size_t whylen)
{
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "cc %s -o '%s/lab' '%s' -lm 2>'%s/cc.log'", BT_BUILD_FLAGS, dir,
             path, dir);
    int rc = system(cmd);
    if (rc != 0) {
        snprintf(why, whylen, "building %s with '%s' failed (status %d)", path, BT_BUILD_FLAGS,
                 rc);
        return -1;
    }
    return 0;
}

/* One prototype process: its "D: median X ms" at 1920x1080, or NAN. */
static double lab_frame(const char *dir)
{
    char cmd[512], line[512];
    snprintf(cmd, sizeof cmd, "cd '%s' && ONLY=D NRUNS=%d ./lab 1920 1080", dir, LAB_RUNS);
    FILE *p = popen(cmd, "r");
    if (!p)
        return NAN;
    double ms = NAN;
    while (fgets(line, sizeof line, p))
        if (strncmp(line, "D: median ", 10) == 0)
            ms = strtod(line + 10, NULL);
    if (pclose(p) != 0)
        return NAN;
    return ms;
}

void bt_bench_lab(const char *path, int rounds, bt_lab_result *out)
{
    memset(out, 0, sizeof *out);
    snprintf(out->flags, sizeof out->flags, "%s", BT_BUILD_FLAGS);
    if (access(path, R_OK) != 0) {
        snprintf(out->why, sizeof out->why, "%s not present", path);
        return;
    }
    rounds = rounds < 3 ? 3 : rounds > MAX_ROUNDS ? MAX_ROUNDS : rounds;
    char dir[] = "/tmp/btbench-lab.XXXXXX";
    if (!mkdtemp(dir)) {
        snprintf(out->why, sizeof out->why, "mkdtemp failed");
        return;
    }
    bt_renderer rd;
    bt_renderer_init(&rd);
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = 1920;
    s.cam.height = 1080;
    double bt[MAX_ROUNDS], lab[MAX_ROUNDS], ratio[MAX_ROUNDS], bound[MAX_ROUNDS],
        shade[MAX_ROUNDS], alone[MAX_ROUNDS];
    bt_stats st, st0;
    double warm;
    if (lab_build(path, dir, out->why, sizeof out->why) != 0 ||
        frames(&rd, &s, 1, &warm, &st, out->why, sizeof out->why) != 0)
        goto done;
    for (int r = 0; r < rounds; r++) {
        double b = NAN, l = NAN;
        for (int turn = 0; turn < 2; turn++) {
            if ((turn + r) % 2 == 0) {
                l = lab_frame(dir);
            } else if (frames(&rd, &s, LAB_RUNS, &b, &st, out->why, sizeof out->why) != 0) {
                goto done;
            }
        }
        if (!(l > 0.0)) {
            snprintf(out->why, sizeof out->why, "the prototype printed no 'D: median' line");
            goto done;
        }
        /* the per-cell work without the dicing it overlaps with, right after */
        double b0;
        bt_backtrace_set_dicing(0);
        int rc = frames(&rd, &s, LAB_RUNS, &b0, &st0, out->why, sizeof out->why);
        bt_backtrace_set_dicing(1);
        if (rc != 0)
            goto done;
        alone[r] = st.sample_ms > 0.0 ? st0.sample_ms / st.sample_ms : NAN;
        bt[r] = b;
        lab[r] = l;
        ratio[r] = b / l;
        bound[r] = st.sample_ms > 0.0 ? st.bound_ms / st.sample_ms : NAN;
        shade[r] = st.covered ? st.shade_ms * 1e6 / (double)st.covered : NAN;
    }
    out->bt_ms = bt_median(bt, rounds);
    out->lab_ms = bt_median(lab, rounds);
    out->ratio = bt_median(ratio, rounds);
    out->bound_share = bt_median(bound, rounds);
    out->alone_share = bt_median(alone, rounds);
    out->shade_ns = bt_median(shade, rounds);
    out->rounds = rounds;
    out->ok = 1;
done:
    bt_renderer_free(&rd);
    char cmd[128];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0)
        fprintf(stderr, "btbench: could not remove %s\n", dir);
}

void bt_bench_povray(uint32_t w, uint32_t h, int rounds, bt_pov_result *out)
{
    memset(out, 0, sizeof *out);
    if (!bt_pov_available()) {
        snprintf(out->why, sizeof out->why, "povray not installed");
        return;
    }
    rounds = rounds < 1 ? 1 : rounds > MAX_ROUNDS ? MAX_ROUNDS : rounds;
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = w;
    s.cam.height = h;
    static const char *const opts[] = {"-A", "+WT1", NULL};
    bt_renderer rd;
    bt_renderer_init(&rd);
    double pov[MAX_ROUNDS], bt[MAX_ROUNDS], warm;
    bt_stats st;
    char err[BT_ERR_LEN];
    if (frames(&rd, &s, 1, &warm, &st, out->why, sizeof out->why) != 0)
        goto done;
    for (int r = 0; r < rounds; r++) {
        bt_image im;
        if (bt_pov_render_timed(&s, BT_POV_SHADED, opts, 600.0, &im, &pov[r], err) != 0) {
            snprintf(out->why, sizeof out->why, "%s", err);
            goto done;
        }
        bt_image_free(&im);
        if (!(pov[r] > 0.0)) {
            snprintf(out->why, sizeof out->why, "povray's log has no Trace Time");
            goto done;
        }
        if (frames(&rd, &s, LAB_RUNS, &bt[r], &st, out->why, sizeof out->why) != 0)
            goto done;
    }
    out->pov_ms = bt_median(pov, rounds);
    out->bt_ms = bt_median(bt, rounds);
    out->ratio = out->pov_ms / out->bt_ms;
    out->ok = 1;
done:
    bt_renderer_free(&rd);
}

void bt_bench_chain(uint32_t w, uint32_t h, int rounds, bt_chain_result *out)
{
    memset(out, 0, sizeof *out);
    out->w = w;
    out->h = h;
    rounds = rounds < 1 ? 1 : rounds > MAX_ROUNDS ? MAX_ROUNDS : rounds;
    enum { CHAIN, TORI, ANALYTIC, N };
    bt_scene s[N];
    s[CHAIN] = bt_test_chain(3, 1, w, h);
    s[TORI] = bt_test_chain(3, 0, w, h);
    s[ANALYTIC] = s[CHAIN];
    s[ANALYTIC].method = BT_METHOD_ANALYTIC;
    bt_renderer rd[N];
    double ms[N][MAX_ROUNDS], smp[N][MAX_ROUNDS], shd[N][MAX_ROUNDS];
    bt_stats st[N];
    for (int k = 0; k < N; k++)
        bt_renderer_init(&rd[k]);
    double warm;
    for (int k = 0; k < N; k++)
        if (frames(&rd[k], &s[k], 1, &warm, &st[k], out->why, sizeof out->why) != 0)
            goto done;
    for (int r = 0; r < rounds; r++)
        for (int q = 0; q < N; q++) {
            int k = (q + r) % N;
            if (frames(&rd[k], &s[k], k == ANALYTIC ? 1 : 3, &ms[k][r], &st[k], out->why,
                       sizeof out->why) != 0)
                goto done;
            smp[k][r] = st[k].sample_ms;
            shd[k][r] = st[k].shade_ms;
        }
    out->chain_ms = bt_median(ms[CHAIN], rounds);
    out->tori_ms = bt_median(ms[TORI], rounds);
    out->analytic_ms = bt_median(ms[ANALYTIC], rounds);
    out->chain_sample_ms = bt_median(smp[CHAIN], rounds);
    out->tori_sample_ms = bt_median(smp[TORI], rounds);
    out->chain_shade_ms = bt_median(shd[CHAIN], rounds);
    out->tori_shade_ms = bt_median(shd[TORI], rounds);
    out->chain_covered = st[CHAIN].covered;
    out->tori_covered = st[TORI].covered;
    out->prim_ns_px = (out->chain_sample_ms - out->tori_sample_ms) * 1e6 /
                      ((double)w * h * (s[CHAIN].nspheres + s[CHAIN].nplanes));
    out->shade_ns = out->chain_covered ? out->chain_shade_ms * 1e6 / out->chain_covered : NAN;
    out->ok = 1;
done:
    for (int k = 0; k < N; k++)
        bt_renderer_free(&rd[k]);
}
