/* test_holes.c - both backtracing methods against the analytic reference.
 *
 * For each scene: holes == 0 (a pixel whose centre ray hits the torus but
 * that received no sample), no filled pixel farther than one pixel from the
 * reference silhouette, and the depth error bounded where the surface is
 * smooth.  The stored depth is the sample's own distance from the eye, and
 * the sample lies within half a pixel (in x and y) of the pixel centre; on a
 * surface whose depth changes by less than EDGE_STEP (5%) per pixel, that
 * bounds the difference to the centre ray's depth by about 0.71 * 5% = 3.5%
 * at the very worst; we require 4% max and 1% mean (the mean grows with the
 * pixel's angular size: 0.6% at 64x64, 0.04% at 1080p).
 */
#include <criterion/criterion.h>
#include <stdio.h>
#include <stdlib.h>

#include "tests/lib/refcmp.h"

#define DEPTH_MAX 0.04
#define DEPTH_MEAN 0.01

typedef struct named_scene {
    char name[64];
    bt_scene s;
} named_scene;

static bt_scene base(uint32_t w, uint32_t h)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = w;
    s.cam.height = h;
    return s;
}

/* Deterministic pseudo-random numbers for the random poses. */
static uint64_t rng = 0x9e3779b97f4a7c15ull;
static double urand(void)
{
    rng = rng * 6364136223846793005ull + 1442695040888963407ull;
    return (double)(rng >> 11) / 9007199254740992.0;
}
static bt_vec3 rand_dir(void)
{
    for (;;) {
        bt_vec3 d = v3(2 * urand() - 1, 2 * urand() - 1, 2 * urand() - 1);
        double l = v3_len(d);
        if (l > 0.1 && l <= 1.0)
            return v3_scale(d, 1.0 / l);
    }
}

static int build_scenes(named_scene *out)
{
    int n = 0;
#define ADD(nm) (snprintf(out[n].name, sizeof out[n].name, "%s", nm), &out[n++].s)
    bt_scene *s;

    s = ADD("figure 4.3, 640x480");
    *s = base(640, 480);
    s = ADD("figure 4.3, 1920x1080");
    *s = base(1920, 1080);
    s = ADD("figure 4.3, 3840x2160");
    *s = base(3840, 2160);
    s = ADD("64x64");
    *s = base(64, 64);

    s = ADD("straight down the axis");
    *s = base(400, 400);
    s->cam.eye = v3(0, 0, 9);
    s->cam.up = v3(0, 1, 0);

    s = ADD("grazing: eye in the torus plane");
    *s = base(640, 360);
    s->cam.eye = v3(0, -9, 0.0);

    s = ADD("grazing: just above the plane");
    *s = base(640, 360);
    s->cam.eye = v3(0, -9, 0.35);

    s = ADD("eye close to the tube");
    *s = base(480, 360);
    s->cam.eye = v3(0, -3.0 - 0.5 - 0.15, 0.3);
    s->cam.target = v3(1.5, 0, 0);
    s->cam.fov_deg = 90;

    s = ADD("eye inside the hole, wide fov");
    *s = base(480, 360);
    s->cam.eye = v3(0.5, 0.3, 0.2);
    s->cam.target = v3(3, 0, 0);
    s->cam.fov_deg = 120;

    s = ADD("tilted torus, off centre");
    *s = base(512, 384);
    s->torus.center = v3(0.7, -0.4, 0.3);
    s->torus.axis = v3(0.3, 0.8, 0.5);

    s = ADD("tilted fat torus");
    *s = base(512, 512);
    s->torus.axis = v3(1, 0, 1);
    s->torus.r = 1.4;

    s = ADD("horn torus r == R");
    *s = base(480, 360);
    s->torus.R = 1.5;
    s->torus.r = 1.5;

    s = ADD("spindle torus r > R");
    *s = base(480, 360);
    s->torus.R = 1.0;
    s->torus.r = 1.8;
    s->torus.axis = v3(0.2, 0.3, 1.0);

    s = ADD("spindle seen along the axis");
    *s = base(300, 300);
    s->torus.R = 0.6;
    s->torus.r = 1.5;
    s->cam.eye = v3(0, 0.001, 8);

    s = ADD("a few pixels wide");
    *s = base(640, 480);
    s->cam.eye = v3(0, -400, 300);

    s = ADD("filling the frame");
    *s = base(800, 600);
    s->cam.eye = v3(0, -4.2, 1.2);
    s->cam.target = v3(0, -3, 0);
    s->cam.fov_deg = 40;

    s = ADD("thin ring, narrow fov");
    *s = base(640, 480);
    s->torus.r = 0.05;
    s->cam.fov_deg = 30;

    for (int k = 0; k < 8; k++) {
        char nm[64];
        snprintf(nm, sizeof nm, "random pose %d", k);
        s = ADD(nm);
        *s = base(320 + 64 * (uint32_t)k, 240 + 32 * (uint32_t)k);
        s->cam.eye = v3_scale(rand_dir(), 5.0 + 9.0 * urand());
        s->cam.target = v3(urand() - 0.5, urand() - 0.5, urand() - 0.5);
        s->cam.up = rand_dir();
        s->cam.fov_deg = 20 + 60 * urand();
        s->torus.axis = rand_dir();
        s->torus.r = 0.2 + 1.2 * urand();
        s->light = v3_scale(rand_dir(), 10);
    }
#undef ADD
    return n;
}

static void check_method(bt_method m, int max_pixels_for_paper)
{
    named_scene sc[40];
    int n = build_scenes(sc);
    cr_assert_geq(n, 20, "at least 20 scenes");
    int checked = 0;
    for (int k = 0; k < n; k++) {
        bt_scene *s = &sc[k].s;
        if (m == BT_METHOD_PAPER && (int64_t)s->cam.width * s->cam.height > max_pixels_for_paper)
            continue;
        char err[BT_ERR_LEN];
        bt_cmp c;
        int rc = bt_cmp_scene(s, m, &c, NULL, NULL, err);
        cr_assert_eq(rc, 0, "%s: %s", sc[k].name, err);
        cr_log_info("%s %-34s ref %7llu covered %7llu holes %llu extra %llu (far %llu) depth max %.4f "
                    "mean %.5f\n",
                    bt_method_name(m), sc[k].name, (unsigned long long)c.ref_covered,
                    (unsigned long long)c.covered, (unsigned long long)c.holes,
                    (unsigned long long)c.extra, (unsigned long long)c.extra_far, c.depth_rel_max,
                    c.depth_rel_mean);
        cr_expect_gt(c.ref_covered, 0, "%s: the reference sees the torus", sc[k].name);
        cr_expect_eq(c.holes, 0, "%s: %llu holes", sc[k].name, (unsigned long long)c.holes);
        cr_expect_eq(c.extra_far, 0, "%s: %llu pixels filled away from the silhouette",
                     sc[k].name, (unsigned long long)c.extra_far);
        cr_expect_leq(c.depth_rel_max, DEPTH_MAX, "%s: depth error %.4f", sc[k].name,
                      c.depth_rel_max);
        cr_expect_leq(c.depth_rel_mean, DEPTH_MEAN, "%s: mean depth error %.5f", sc[k].name,
                      c.depth_rel_mean);
        checked++;
    }
    cr_expect_geq(checked, 20, "%d scenes checked", checked);
}

Test(holes, backtrace_against_analytic, .timeout = 300)
{
    check_method(BT_METHOD_BACKTRACE, 1 << 30);
}

Test(holes, paper_against_analytic, .timeout = 600)
{
    check_method(BT_METHOD_PAPER, 1 << 30);
}

/* A hole test must see holes: remove every other written row from a good
 * frame and the comparison has to count them. */
Test(holes, comparison_counts_holes)
{
    bt_scene s = base(320, 240);
    bt_cmp c;
    bt_frame f, ref;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_cmp_scene(&s, BT_METHOD_ANALYTIC, &c, &f, &ref, err), 0, "%s", err);
    cr_assert_eq(c.holes, 0);
    uint64_t removed = 0;
    for (uint32_t j = 0; j < f.height; j += 2)
        for (uint32_t i = 0; i < f.width; i++) {
            float *d = &f.depth[(size_t)j * f.width + i];
            if (isfinite(*d)) {
                *d = INFINITY;
                removed++;
            }
        }
    bt_cmp_frames(&f, &ref, &c);
    cr_expect_gt(removed, 1000);
    cr_expect_eq(c.holes, removed);
    bt_frame_free(&f);
    bt_frame_free(&ref);
}
