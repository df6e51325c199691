/* test_sampling.c - the constant grid (paper 2.3), iterative sampling (2.4)
 * and the hybrid (4, 5) against the analytic reference (tests/lib/refcmp.h).
 *
 * The numbers asserted are the ones measured on this code (docs/RESULTS.md
 * lists them): the constant grid's holes on the scenes where it applies and
 * its clustering overhead against backtrace, iterative's holes on the whole
 * torus (it draws one sector only) and inside that sector, and the hybrid's
 * zero holes.
 */
#include <criterion/criterion.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tests/lib/refcmp.h"
#include "worker/paper.h"
#include "worker/sampling.h"
#include "worker/view.h"

/* the figure 4.3 scene at w x h, method m */
#define scene bt_cmp_fig43

/* Figure 4.3's torus and eye, the camera aimed at the near tube's centre:
 * the PLC conditions hold (sampling.h). */
static bt_scene plc_scene(uint32_t w, uint32_t h, bt_method m)
{
    bt_scene s = scene(w, h, m);
    s.cam.target = v3(0, -3, 0);
    return s;
}

/* Hard grazing view that still meets the PLC conditions: the eye just above
 * the torus plane, looking at the near tube's centre. */
static bt_scene grazing_plc(bt_method m)
{
    bt_scene s = scene(640, 360, m);
    s.cam.eye = v3(0, -9, 0.35);
    s.cam.target = v3(0, -3, 0);
    return s;
}

static bt_cmp compare(const bt_scene *s, bt_stats *st)
{
    bt_cmp c;
    bt_frame f;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_cmp_scene(s, s->method, &c, &f, NULL, err), 0, "%s: %s",
                 bt_method_name(s->method), err);
    if (st)
        *st = f.stats;
    bt_frame_free(&f);
    return c;
}

static void refused(const bt_scene *s, const char *needle)
{
    bt_frame f;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_render_frame(s, NULL, &f, err), -1, "%s renders a scene it cannot",
                 bt_method_name(s->method));
    cr_expect(strstr(err, needle) != NULL, "error '%s' should name '%s'", err, needle);
}

/* ---- constant grid ------------------------------------------------------- */

Test(constgrid, refuses_outside_the_papers_case)
{
    bt_scene s = scene(320, 240, BT_METHOD_CONSTGRID); /* figure 4.3: aimed at the hole */
    refused(&s, "condition 2");
    s.cam.eye = v3(0, 0, 9); /* down the axis */
    s.cam.up = v3(0, 1, 0);
    refused(&s, "condition 1");
    s = scene(320, 240, BT_METHOD_CONSTGRID); /* in the hole, looking at the inner side */
    s.cam.eye = v3(0.5, 0, 0);
    s.cam.target = v3(3, 0, 0);
    refused(&s, "condition 3");
    s = scene(320, 240, BT_METHOD_CONSTGRID); /* inside the tube */
    s.cam.eye = v3(0, -3, 0.1);
    s.cam.target = v3(1, -3, 0.1);
    refused(&s, "inside the torus");
}

/* The PLC and steps of the figure 4.3 torus seen from (0,-8,6): the PLC is
 * where the line from the eye to the tube centre (0,-3,0) meets the tube. */
Test(constgrid, plc_and_taylor_steps)
{
    bt_scene s = plc_scene(1920, 1080, BT_METHOD_CONSTGRID);
    bt_view v;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "%s", err);
    bt_plc p;
    cr_assert_eq(bt_plc_find(&v, &p, err), 0, "%s", err);
    double L = sqrt(25.0 + 36.0);
    cr_expect_float_eq(p.p.x, 0.0, 1e-9);
    cr_expect_float_eq(p.p.y, -3.0 - 0.5 * 5.0 / L, 1e-9);
    cr_expect_float_eq(p.p.z, 0.5 * 6.0 / L, 1e-9);
    cr_expect_float_eq(p.dist, L - 0.5, 1e-9);
    cr_expect_float_eq(p.dphi, p.dist / (0.5 * v.focal), 1e-12);
    cr_expect_float_eq(p.dtheta, p.dist / ((3.0 + 0.5 * cos(p.phi)) * v.focal), 1e-12);
    /* The paper's Taylor step walks the tangent plane, which at the PLC is
     * parallel to the screen: exactly one pixel.  The walk on the torus
     * curves away from the eye, so its projection is shorter: an
     * under-approximation of the step, as the paper says. */
    double gap[2];
    for (int k = 0; k < 2; k++) {
        double th = p.theta + (k == 0 ? p.dtheta : 0), ph = p.phi + (k == 1 ? p.dphi : 0);
        bt_vec3 u = v3_lin(v.b1, cos(th), v.b2, sin(th));
        bt_vec3 x = v3_add(v.c, v3_lin(u, 3.0 + 0.5 * cos(ph), v.b3, 0.5 * sin(ph)));
        bt_vec3 a = v3_sub(x, v.eye), b = v3_sub(p.p, v.eye);
        double ax = v.focal * v3_dot(a, v.right) / v3_dot(a, v.fwd);
        double ay = v.focal * v3_dot(a, v.up) / v3_dot(a, v.fwd);
        double bx = v.focal * v3_dot(b, v.right) / v3_dot(b, v.fwd);
        double by = v.focal * v3_dot(b, v.up) / v3_dot(b, v.fwd);
        gap[k] = hypot(ax - bx, ay - by);
    }
    cr_log_info("constgrid PLC gaps: theta step %.6f px, phi step %.6f px\n", gap[0], gap[1]);
    cr_expect_lt(gap[0], 1.0);
    cr_expect_lt(gap[1], 1.0);
    cr_expect_gt(gap[0], 0.99, "the Taylor step is close at the PLC: %.6f", gap[0]);
    cr_expect_gt(gap[1], 0.99, "the Taylor step is close at the PLC: %.6f", gap[1]);
}

/* Holes and clustering measured on the scenes where the grid applies.  With
 * the paper's steps the grid leaves holes: one pixel between neighbours along
 * each direction is not enough (a cell whose sides project to one pixel can
 * be wider than a pixel in x or y), and points off the optical axis and on
 * the outer equator (R + r > R + r cos phi_PLC) project farther apart than
 * the PLC's.  Steps scaled by 0.8 close them on these scenes.  Clustering:
 * constgrid's own samples per covered pixel (a property of the grid alone,
 * so bounded absolutely), and the overhead against backtrace, which must be
 * above 1 (backtrace's count moves as its bounds improve; it is printed). */
Test(constgrid, holes_and_clustering, .timeout = 120)
{
    struct {
        const char *name;
        bt_scene s;
        uint64_t holes_lo, holes_hi; /* with the paper's steps */
        double spp_lo, spp_hi;       /* constgrid's samples per covered pixel */
    } sc[3] = {
        {"figure 4.3 re-aimed, 1920x1080", plc_scene(1920, 1080, BT_METHOD_CONSTGRID), 500, 2000,
         6.0, 7.4},
        {"figure 4.3 re-aimed, 640x360", plc_scene(640, 360, BT_METHOD_CONSTGRID), 50, 250, 6.0,
         7.3},
        {"grazing, 640x360", grazing_plc(BT_METHOD_CONSTGRID), 0, 0, 16.0, 19.5},
    };
    for (int k = 0; k < 3; k++) {
        bt_stats sg, sb;
        bt_cmp c = compare(&sc[k].s, &sg);
        bt_scene b = sc[k].s;
        b.method = BT_METHOD_BACKTRACE;
        bt_cmp cb = compare(&b, &sb);
        double spp = (double)sg.samples / sg.covered, sppb = (double)sb.samples / sb.covered;
        bt_constgrid_set_step_scale(0.8);
        bt_cmp c8 = compare(&sc[k].s, NULL);
        bt_constgrid_set_step_scale(1.0);
        cr_log_info("constgrid %-32s ref %llu holes %llu (steps x0.8: %llu) extra %llu (far %llu) "
                    "depth %.4f | spp %.2f, backtrace %.2f (%.2fx)\n", sc[k].name,
                    (unsigned long long)c.ref_covered, (unsigned long long)c.holes,
                    (unsigned long long)c8.holes, (unsigned long long)c.extra,
                    (unsigned long long)c.extra_far, c.depth_rel_max, spp, sppb, spp / sppb);
        cr_expect(c.holes >= sc[k].holes_lo && c.holes <= sc[k].holes_hi,
                  "%s: %llu holes, measured in [%llu, %llu]", sc[k].name,
                  (unsigned long long)c.holes, (unsigned long long)sc[k].holes_lo,
                  (unsigned long long)sc[k].holes_hi);
        cr_expect_eq(c8.holes, 0, "%s: steps x0.8 leave %llu holes", sc[k].name,
                     (unsigned long long)c8.holes);
        cr_expect_eq(cb.holes, 0);
        cr_expect_eq(c.extra_far, 0, "%s: filled pixels away from the silhouette", sc[k].name);
        cr_expect(spp >= sc[k].spp_lo && spp <= sc[k].spp_hi,
                  "%s: %.2f samples per covered pixel, measured in [%.2f, %.2f]", sc[k].name, spp,
                  sc[k].spp_lo, sc[k].spp_hi);
        cr_expect_gt(spp / sppb, 1.0, "%s: constgrid clusters more than backtrace (%.2fx)",
                     sc[k].name, spp / sppb);
    }
}

/* ---- hybrid -------------------------------------------------------------- */

/* No hole against analytic, on the scenes of test_holes.c that stress the
 * paper method most, at the default switch and at the extremes. */
Test(hybrid, hole_free_against_analytic, .timeout = 240)
{
    bt_scene sc[6];
    sc[0] = scene(1920, 1080, BT_METHOD_HYBRID);
    sc[1] = scene(640, 360, BT_METHOD_HYBRID); /* grazing */
    sc[1].cam.eye = v3(0, -9, 0.35);
    sc[2] = scene(480, 360, BT_METHOD_HYBRID); /* eye in the hole, wide fov */
    sc[2].cam.eye = v3(0.5, 0.3, 0.2);
    sc[2].cam.target = v3(3, 0, 0);
    sc[2].cam.fov_deg = 120;
    sc[3] = scene(480, 360, BT_METHOD_HYBRID); /* eye close to the tube */
    sc[3].cam.eye = v3(0, -3.65, 0.3);
    sc[3].cam.target = v3(1.5, 0, 0);
    sc[3].cam.fov_deg = 90;
    sc[4] = scene(512, 512, BT_METHOD_HYBRID); /* tilted fat torus */
    sc[4].torus.axis = v3(1, 0, 1);
    sc[4].torus.r = 1.4;
    sc[5] = scene(480, 360, BT_METHOD_HYBRID); /* spindle */
    sc[5].torus.R = 1.0;
    sc[5].torus.r = 1.8;
    sc[5].torus.axis = v3(0.2, 0.3, 1.0);
    for (int k = 0; k < 6; k++) {
        bt_stats st;
        bt_cmp c = compare(&sc[k], &st);
        cr_log_info("hybrid scene %d: ref %llu holes %llu extra %llu (far %llu) depth max %.4f, "
                    "spp %.2f\n", k, (unsigned long long)c.ref_covered,
                    (unsigned long long)c.holes, (unsigned long long)c.extra,
                    (unsigned long long)c.extra_far, c.depth_rel_max,
                    (double)st.samples / st.covered);
        cr_expect_gt(c.ref_covered, 0);
        cr_expect_eq(c.holes, 0, "scene %d: %llu holes", k, (unsigned long long)c.holes);
        cr_expect_eq(c.extra_far, 0, "scene %d", k);
        cr_expect_leq(c.depth_rel_max, 0.04, "scene %d: depth error %.4f", k, c.depth_rel_max);
    }
}

/* The fill is what closes the gaps: stopped at the same point without it,
 * the paper phase leaves many holes; and every stopping rule gives zero. */
Test(hybrid, the_fill_closes_what_the_stop_leaves, .timeout = 120)
{
    bt_scene s = scene(640, 480, BT_METHOD_ANALYTIC);
    bt_frame ref;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_render_frame(&s, NULL, &ref, err), 0, "%s", err);
    bt_view v;
    s.method = BT_METHOD_HYBRID;
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "%s", err);
    size_t n = (size_t)v.width * v.height;
    bt_zbuf zb = {malloc(n * sizeof(uint64_t)), v.width, v.height};
    uint8_t *pending = calloc(n, 1);
    cr_assert(zb.px && pending);
    /* the paper phase alone, stopped after level 3 */
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
    bt_paper_opts opt = {0};
    opt.stop_level = 3;
    opt.pending = pending;
    bt_stats st;
    bt_stats_init(&st);
    bt_view pv = v;
    pv.s.method = BT_METHOD_PAPER;
    bt_tile t = {0, 0, 0, 0};
    bt_paper_domain(&pv, &t.u1, &t.v1);
    cr_assert_eq(bt_paper_render_ex(&pv, &t, &zb, &st, &opt, NULL, err), 0, "%s", err);
    uint64_t open_px = 0, marked = 0;
    for (size_t k = 0; k < n; k++) {
        open_px += isfinite(ref.depth[k]) && zb.px[k] == BT_Z_EMPTY;
        marked += pending[k];
        /* every pixel left open is one the queue still reaches */
        if (isfinite(ref.depth[k]) && zb.px[k] == BT_Z_EMPTY)
            cr_expect(pending[k], "pixel %zu is open but no queued square reaches it", k);
    }
    cr_log_info("hybrid: stopped at level 3: %llu reference pixels open, %llu marked\n",
                (unsigned long long)open_px, (unsigned long long)marked);
    cr_expect_gt(open_px, 1000, "the stop leaves work to the fill");
    const struct { uint32_t level; double drop; } rules[] = {{1, 0}, {3, 0}, {6, 0}, {0, 1.0},
                                                            {0, 0.5}, {0, 0.1}};
    for (size_t k = 0; k < sizeof rules / sizeof rules[0]; k++) {
        bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
        bt_stats_init(&st);
        cr_assert_eq(bt_hybrid_render(&v, &zb, &st, rules[k].level, rules[k].drop, err), 0, "%s",
                     err);
        uint64_t holes = 0;
        for (size_t q = 0; q < n; q++)
            holes += isfinite(ref.depth[q]) && zb.px[q] == BT_Z_EMPTY;
        cr_expect_eq(holes, 0, "level %u drop %.2f: %llu holes", rules[k].level, rules[k].drop,
                     (unsigned long long)holes);
    }
    free(pending);
    free(zb.px);
    bt_frame_free(&ref);
}

/* ---- iterative sampling ---------------------------------------------------- */

Test(iterative, refuses_where_the_plc_is_unknown)
{
    bt_scene s = scene(320, 240, BT_METHOD_ITERATIVE);
    refused(&s, "iterative: condition 2");
}

/* Where it breaks (paper 2.4): on the whole torus the walks from the PLC
 * stop at the first back-facing point or where the tangent turns back
 * towards the screen plane, so the far side of the ring is never drawn; and
 * rows spaced for the PLC's column drift apart away from it, so even the
 * sector it draws has holes.  Nothing is drawn where the torus is not. */
Test(iterative, breaks_on_the_whole_torus, .timeout = 60)
{
    bt_scene sc[2] = {plc_scene(1280, 720, BT_METHOD_ITERATIVE), grazing_plc(BT_METHOD_ITERATIVE)};
    for (int k = 0; k < 2; k++) {
        bt_stats st;
        bt_cmp c = compare(&sc[k], &st);
        bt_view v;
        char err[BT_ERR_LEN] = "";
        cr_assert_eq(bt_view_init(&v, &sc[k], NULL, err), 0, "%s", err);
        bt_iter_info info;
        bt_stats st2;
        bt_stats_init(&st2);
        cr_assert_eq(bt_iterative_render(&v, NULL, &st2, &info, err), 0, "%s", err);
        cr_log_info("iterative scene %d: ref %llu covered %llu holes %llu (%.1f%%) extra_far %llu; "
                    "%u rows, walks stopped: %llu facing away, %llu condition, %llu cap\n", k,
                    (unsigned long long)c.ref_covered, (unsigned long long)c.covered,
                    (unsigned long long)c.holes, 100.0 * c.holes / c.ref_covered,
                    (unsigned long long)c.extra_far, info.nrows,
                    (unsigned long long)info.stops_back, (unsigned long long)info.stops_condition,
                    (unsigned long long)info.stops_cap);
        /* measured: 43.8% of the reference pixels at 1280x720, 2.1% grazing */
        uint64_t min_holes = k == 0 ? c.ref_covered / 4 : c.ref_covered / 100;
        cr_expect_gt(c.holes, min_holes, "scene %d: %llu holes, iterative misses part of the torus",
                     k, (unsigned long long)c.holes);
        cr_expect_gt(c.covered, c.ref_covered / 10, "scene %d: but draws its sector", k);
        cr_expect_eq(c.extra_far, 0, "scene %d: nothing away from the torus", k);
        cr_expect_gt(info.nrows, 2);
        cr_expect_eq(info.stops_cap, 0);
        cr_expect_gt(info.stops_back + info.stops_condition, 0);
        bt_iter_info_free(&info);
    }
}

/* Inside the sector its walks cover (a row of margin each side in phi, 0.02
 * rad in theta), measured against analytic: the rows are spaced for the
 * PLC's column only, so away from it they drift apart and leave holes even
 * where the method's condition holds. */
Test(iterative, holes_inside_its_own_sector, .timeout = 60)
{
    bt_scene s = plc_scene(1280, 720, BT_METHOD_ITERATIVE);
    bt_view v, va;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "%s", err);
    bt_scene a = s;
    a.method = BT_METHOD_ANALYTIC;
    cr_assert_eq(bt_view_init(&va, &a, NULL, err), 0, "%s", err);
    size_t n = (size_t)v.width * v.height;
    bt_zbuf zi = {malloc(n * 8), v.width, v.height}, zr = {malloc(n * 8), v.width, v.height};
    cr_assert(zi.px && zr.px);
    bt_zbuf_clear(&zi, bt_zbuf_full(&zi));
    bt_zbuf_clear(&zr, bt_zbuf_full(&zr));
    bt_stats st;
    bt_stats_init(&st);
    bt_iter_info info;
    cr_assert_eq(bt_iterative_render(&v, &zi, &st, &info, err), 0, "%s", err);
    bt_tile t = {0, v.width, 0, v.height};
    cr_assert_eq(bt_render_tile(&va, &t, &zr, &st, err), 0, "%s", err);
    bt_plc p;
    cr_assert_eq(bt_plc_find(&v, &p, err), 0, "%s", err);
    const double m = 0.02;
    uint64_t inside = 0, holes = 0;
    for (size_t k = 0; k < n; k++) {
        if (zr.px[k] == BT_Z_EMPTY)
            continue;
        double th = (double)bt_z_theta(zr.px[k]) / BT_THETA_SCALE;
        double ph = (double)bt_z_phi(zr.px[k]) / BT_PHI_SCALE;
        double dth = remainder(th - p.theta, 2 * M_PI), dph = remainder(ph - p.phi, 2 * M_PI);
        for (uint32_t q = 1; q + 2 < info.nrows; q++) {
            const bt_iter_row *r0 = &info.rows[q], *r1 = &info.rows[q + 1];
            if (!(dph >= r0->phi - p.phi && dph < r1->phi - p.phi))
                continue;
            double lo = fmax(r0->theta_lo, r1->theta_lo) - p.theta + m;
            double hi = fmin(r0->theta_hi, r1->theta_hi) - p.theta - m;
            if (dth >= lo && dth <= hi) {
                inside++;
                holes += zi.px[k] == BT_Z_EMPTY;
            }
            break;
        }
    }
    cr_log_info("iterative: %llu reference pixels inside its sector, %llu holes there (%.2f%%)\n",
                (unsigned long long)inside, (unsigned long long)holes,
                100.0 * holes / (double)inside);
    cr_expect_gt(inside, 20000, "the sector is a good part of the image");
    /* measured: 5976 of 66256 (9.0%) */
    cr_expect_gt(holes, inside / 50, "rows drift apart away from the PLC's column: %llu holes",
                 (unsigned long long)holes);
    bt_iter_info_free(&info);
    free(zi.px);
    free(zr.px);
}
