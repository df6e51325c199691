/* test_backtrace.c - the default method's contracts beyond the hole counts:
 * tiling does not change a byte, the stated rule is what keeps holes out, and
 * the statistics describe what was written. */
#include <criterion/criterion.h>
#include <stdlib.h>

#include "tests/lib/refcmp.h"
#include "worker/render.h"

static bt_scene scene(uint32_t w, uint32_t h)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = w;
    s.cam.height = h;
    return s;
}

static bt_zbuf zalloc(const bt_view *v)
{
    bt_zbuf z = {malloc((size_t)v->width * v->height * sizeof(uint64_t)), v->width, v->height};
    cr_assert_not_null(z.px);
    bt_zbuf_clear(&z, bt_zbuf_full(&z));
    return z;
}

/* Renders the domain cut into tiles of tw x th units, each into a fresh
 * buffer merged by its bbox, as the server does. */
static void render_tiled(const bt_view *v, uint32_t tw, uint32_t th, bt_zbuf *out)
{
    uint32_t nu, nv;
    bt_domain(v, &nu, &nv);
    bt_zbuf tmp = zalloc(v);
    char err[BT_ERR_LEN];
    for (uint32_t u = 0; u < nu; u += tw)
        for (uint32_t w = 0; w < nv; w += th) {
            bt_tile t = {u, u + tw > nu ? nu : u + tw, w, w + th > nv ? nv : w + th};
            bt_stats st;
            bt_stats_init(&st);
            cr_assert_eq(bt_render_tile(v, &t, &tmp, &st, err), 0, "%s", err);
            /* every written pixel lies in the reported box */
            for (uint32_t y = 0; y < v->height; y++)
                for (uint32_t x = 0; x < v->width; x++)
                    if (tmp.px[(size_t)y * v->width + x] != BT_Z_EMPTY)
                        cr_assert(x >= (uint32_t)st.bbox.x0 && x < (uint32_t)st.bbox.x1 &&
                                      y >= (uint32_t)st.bbox.y0 && y < (uint32_t)st.bbox.y1,
                                  "pixel %u,%u outside the tile's bbox", x, y);
            bt_zbuf_merge(out, &tmp, st.bbox);
            bt_zbuf_clear(&tmp, st.bbox);
        }
    free(tmp.px);
}

Test(backtrace, tiling_is_bit_identical)
{
    bt_scene scenes[3] = {scene(320, 200), scene(256, 256), scene(300, 170)};
    scenes[1].torus.axis = v3(0.4, 0.2, 1.0);
    scenes[1].torus.r = 1.6; /* spindle: r > R */
    scenes[1].torus.R = 1.2;
    scenes[2].cam.eye = v3(0.5, 0.3, 0.2); /* from inside the hole */
    scenes[2].cam.target = v3(3, 0, 0);
    scenes[2].cam.fov_deg = 120;
    for (int k = 0; k < 3; k++) {
        bt_view v;
        char err[BT_ERR_LEN];
        cr_assert_eq(bt_view_init(&v, &scenes[k], NULL, err), 0, "%s", err);
        uint32_t nu, nv;
        bt_domain(&v, &nu, &nv);
        bt_zbuf whole = zalloc(&v);
        render_tiled(&v, nu, nv, &whole);
        uint32_t shapes[4][2] = {{1, 1}, {3, 2}, {7, 5}, {nu / 2 + 1, nv}};
        for (int q = 0; q < 4; q++) {
            bt_zbuf part = zalloc(&v);
            render_tiled(&v, shapes[q][0], shapes[q][1], &part);
            size_t n = (size_t)v.width * v.height, diff = 0, set = 0;
            for (size_t i = 0; i < n; i++) {
                diff += whole.px[i] != part.px[i];
                set += whole.px[i] != BT_Z_EMPTY;
            }
            cr_expect_gt(set, 1000, "scene %d draws something", k);
            cr_expect_eq(diff, 0, "scene %d, tiles of %ux%u cells: %zu pixels differ", k,
                         shapes[q][0], shapes[q][1], diff);
            free(part.px);
        }
        free(whole.px);
    }
}

/* The rule T < 1 is what keeps holes out: loosen it and the comparison
 * must see them, tighten it back and they are gone. */
Test(backtrace, loosening_the_rule_makes_holes)
{
    bt_scene s = scene(960, 540);
    bt_cmp c;
    char err[BT_ERR_LEN];
    bt_backtrace_set_extent(2.4);
    int rc = bt_cmp_scene(&s, BT_METHOD_BACKTRACE, &c, NULL, NULL, err);
    bt_backtrace_set_extent(0.0); /* back to the default */
    cr_assert_eq(rc, 0, "%s", err);
    cr_expect_gt(c.holes, 50, "T = 2.4 should leave holes, saw %llu", (unsigned long long)c.holes);
    cr_assert_eq(bt_cmp_scene(&s, BT_METHOD_BACKTRACE, &c, NULL, NULL, err), 0, "%s", err);
    cr_expect_eq(c.holes, 0);
}

Test(backtrace, stats_are_consistent)
{
    bt_scene s = scene(640, 480);
    bt_frame f;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_render_frame(&s, NULL, &f, err), 0, "%s", err);
    cr_expect_gt(f.stats.cells, 100);
    cr_expect_geq(f.stats.samples, f.stats.written);
    cr_expect_geq(f.stats.written, f.stats.covered, "every covered pixel got a write");
    cr_expect_lt((double)f.stats.samples / (double)f.stats.covered, 8.0);
    bt_frame_free(&f);
}

Test(backtrace, bad_tile_is_an_error)
{
    bt_scene s = scene(64, 64);
    bt_view v;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0);
    uint32_t nu, nv;
    bt_domain(&v, &nu, &nv);
    bt_zbuf z = zalloc(&v);
    bt_stats st;
    bt_stats_init(&st);
    bt_tile t = {0, nu + 1, 0, nv};
    cr_expect_eq(bt_render_tile(&v, &t, &z, &st, err), -1);
    cr_expect(strstr(err, "outside") != NULL, "%s", err);
    bt_zbuf small = {z.px, 32, 32};
    bt_tile ok = {0, nu, 0, nv};
    cr_expect_eq(bt_render_tile(&v, &ok, &small, &st, err), -1, "buffer of the wrong size");
    free(z.px);
}

/* The eye right against the tube, looking along it: the surface crosses the
 * eye plane, so cells must be split; nothing behind the eye may show up and
 * the run must end. */
Test(backtrace, eye_against_the_tube, .timeout = 60)
{
    bt_scene s = scene(400, 300);
    s.cam.eye = v3(3.0, 0.0, 0.5 + 1e-3);
    s.cam.target = v3(3.0, 3.0, 0.5);
    s.cam.up = v3(0, 0, 1);
    s.cam.fov_deg = 100;
    bt_cmp c;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_cmp_scene(&s, BT_METHOD_BACKTRACE, &c, NULL, NULL, err), 0, "%s", err);
    cr_log_info("eye against the tube: ref %llu holes %llu extra far %llu\n",
                (unsigned long long)c.ref_covered, (unsigned long long)c.holes,
                (unsigned long long)c.extra_far);
    cr_expect_gt(c.ref_covered, 1000);
    cr_expect_eq(c.extra_far, 0);
    cr_expect_leq(c.holes, c.ref_covered / 1000, "holes only where the surface touches the eye");
}
