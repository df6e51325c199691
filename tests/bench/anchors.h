/* anchors.h - btbench's comparisons with things outside the project, and
 * its scene of several objects (anchors.c).  Each measures in one run,
 * rounds interleaved, and fills a result the caller turns into targets. */
#ifndef BT_BENCH_ANCHORS_H
#define BT_BENCH_ANCHORS_H

#include <stdint.h>
#include "worker/render.h"

/* The lab prototype (../shared/lab/torus.c, method D) built with the flags
 * this btbench was built with, against backtrace's figure 4.3 frame at
 * 1920x1080.  ok = 0 when the file is absent or failed (why in why). */
typedef struct bt_lab_result {
    int ok;
    char why[BT_ERR_LEN];
    char flags[96];     /* what both were built with */
    double bt_ms, lab_ms; /* medians over the rounds */
    double ratio;       /* median over the rounds of backtrace / lab, same round */
    double bound_share; /* backtrace: per-cell work over the sampling stage, split by
                           the time stamp counter inside the stage (bt_stats.bound_ms) */
    double alone_share; /* the stage with the per-cell work alone (no dicing) over the
                           whole stage, same round */
    double shade_ns;    /* backtrace: shading ns per covered pixel */
    int rounds;
} bt_lab_result;

void bt_bench_lab(const char *path, int rounds, bt_lab_result *out);

/* POV-Ray 3.7, one thread, no anti-aliasing, on the figure 4.3 scene at
 * w x h: its own "Trace Time" (parse and start-up excluded), beside the
 * backtrace frame of the same size in the same run. */
typedef struct bt_pov_result {
    int ok;
    char why[BT_ERR_LEN];
    double pov_ms, bt_ms, ratio; /* ratio = pov / backtrace */
} bt_pov_result;

void bt_bench_povray(uint32_t w, uint32_t h, int rounds, bt_pov_result *out);

/* docs/chain.scene's objects (tests/lib/chain.h: three tori, a sphere, a
 * floor plane) at w x h, with backtrace, against the same three tori alone
 * and against analytic, interleaved. */
typedef struct bt_chain_result {
    int ok;
    char why[BT_ERR_LEN];
    double chain_ms, tori_ms, analytic_ms;
    double chain_sample_ms, tori_sample_ms, chain_shade_ms, tori_shade_ms;
    uint64_t chain_covered, tori_covered;
    double prim_ns_px;  /* (chain - tori) sampling per pixel, per sphere or plane */
    double shade_ns;    /* chain shading per covered pixel */
    uint32_t w, h;
} bt_chain_result;

void bt_bench_chain(uint32_t w, uint32_t h, int rounds, bt_chain_result *out);

#endif
