/* test_renderer.c - bt_renderer frame after frame, as btclient --repeat,
 * --orbit and srvbench use it in process: it keeps its buffers, clears only
 * what the last frame wrote and repaints only what the last frame showed
 * and this one covers.  Every frame must still be the one a fresh
 * bt_render_frame gives, byte for byte in RGB and depth, whatever came
 * before it: a moving eye, another size, another method, more objects, a
 * frame that failed.
 */
#include <criterion/criterion.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tests/lib/refcmp.h"
#include "worker/render.h"
#include "worker/scene.h"
#include "worker/vec.h"

/* The frame rd gives for s against a fresh render of s. */
static void expect_fresh(bt_renderer *rd, const bt_scene *s, const char *what, int k)
{
    char err[BT_ERR_LEN];
    const bt_frame *got = bt_renderer_frame(rd, s, NULL, err);
    cr_assert_not_null(got, "%s %d: %s", what, k, err);
    bt_frame want;
    cr_assert_eq(bt_render_frame(s, NULL, &want, err), 0, "%s %d: %s", what, k, err);
    cr_assert_eq(got->width, want.width);
    cr_assert_eq(got->height, want.height);
    size_t n = (size_t)want.width * want.height;
    size_t bad = 0, first = n;
    for (size_t i = 0; i < n; i++)
        if (memcmp(got->rgb + 3 * i, want.rgb + 3 * i, 3) != 0 ||
            memcmp(&got->depth[i], &want.depth[i], sizeof(float)) != 0) {
            if (!bad)
                first = i;
            bad++;
        }
    cr_expect_eq(bad, 0, "%s %d: %zu of %zu pixels differ from a fresh render, the first at (%zu, %zu)",
                 what, k, bad, n, first % want.width, first / want.width);
    cr_expect_eq(got->stats.samples, want.stats.samples, "%s %d", what, k);
    cr_expect_eq(got->stats.covered, want.stats.covered, "%s %d", what, k);
    bt_frame_free(&want);
}

/* the eye turned by angle a about the z axis through the target */
static void turn(bt_scene *s, double a)
{
    bt_vec3 e = s->cam.eye;
    s->cam.eye = v3(e.x * cos(a) - e.y * sin(a), e.x * sin(a) + e.y * cos(a), e.z);
}

Test(renderer, an_orbit_frame_after_frame)
{
    bt_renderer rd;
    bt_renderer_init(&rd);
    bt_scene s = bt_cmp_fig43(320, 240, BT_METHOD_BACKTRACE);
    for (int k = 0; k < 12; k++) {
        expect_fresh(&rd, &s, "orbit", k);
        turn(&s, 2 * M_PI / 12);
    }
    /* closer and closer, then away: the torus grows past the frame, shrinks to a few pixels */
    for (int k = 0; k < 8; k++) {
        double f = k < 4 ? 1.0 - 0.2 * k : 1.0 + 3.0 * (k - 3);
        s = bt_cmp_fig43(320, 240, BT_METHOD_BACKTRACE);
        s.cam.eye = v3_scale(s.cam.eye, f);
        expect_fresh(&rd, &s, "dolly", k);
    }
    bt_renderer_free(&rd);
}

Test(renderer, sizes_methods_and_objects_change_between_frames)
{
    bt_renderer rd;
    bt_renderer_init(&rd);
    const bt_method methods[] = {BT_METHOD_BACKTRACE, BT_METHOD_ANALYTIC, BT_METHOD_MARCH,
                                 BT_METHOD_PAPER, BT_METHOD_BACKTRACE};
    const uint32_t sizes[][2] = {{200, 150}, {200, 150}, {97, 61}, {200, 150}, {64, 64}};
    int k = 0;
    for (int m = 0; m < 5; m++)
        for (int z = 0; z < 5; z++, k++) {
            bt_scene s = bt_cmp_fig43(sizes[z][0], sizes[z][1], methods[m]);
            turn(&s, 0.3 * k);
            if (k % 3 == 1) { /* a sphere through the ring and a floor */
                s.nspheres = 1;
                s.spheres[0] = (bt_sphere){v3(0, 0, 0.5), 1.2, {90, 160, 220}};
                s.nplanes = 1;
                s.planes[0] = (bt_plane){v3(0, 0, -1), v3(0, 0, 1), {120, 120, 120}};
            }
            expect_fresh(&rd, &s, bt_method_name(s.method), k);
        }
    bt_renderer_free(&rd);
}

Test(renderer, a_failed_frame_leaves_the_next_one_whole)
{
    bt_renderer rd;
    bt_renderer_init(&rd);
    bt_scene s = bt_cmp_fig43(160, 120, BT_METHOD_BACKTRACE);
    expect_fresh(&rd, &s, "before", 0);
    /* the eye 1.5e-5 inside a tube of radius 3e-5: backtrace gives up on
       its work bound (test_fuzz_regress.c), after writing samples */
    bt_scene bad = s;
    bad.cam.eye = v3(3.0000152589927893, 0, 0);
    bad.cam.target = v3(0, 0, 0);
    bad.cam.up = v3(0, 0, 1);
    bad.cam.fov_deg = 2.000000000028876;
    bad.torus.R = 3.0000000000071623;
    bad.torus.r = 3.0517585287270776e-05;
    char err[BT_ERR_LEN];
    cr_assert_null(bt_renderer_frame(&rd, &bad, NULL, err), "the view was rendered");
    cr_expect(strstr(err, "needs more than") != NULL, "%s", err);
    /* an invalid scene fails before anything is drawn */
    bt_scene inval = s;
    inval.torus.r = -1;
    cr_assert_null(bt_renderer_frame(&rd, &inval, NULL, err));
    for (int k = 0; k < 3; k++) { /* none where the first frame was: its samples must go */
        turn(&s, 0.4);
        expect_fresh(&rd, &s, "after", k);
    }
    bt_renderer_free(&rd);
}
