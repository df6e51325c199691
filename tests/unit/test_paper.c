/* test_paper.c - the `paper` method: recursive sampling as section 2.5 has it.
 *
 * What is checked here: the FIFO behaves as the paper's figure 4.1 shows (the
 * queue peaks part-way, the table only grows), the image does not depend on
 * how the domain is tiled under policy depth, the three collision policies
 * keep what they say, nothing at or behind the eye is ever projected, limit
 * cases end, and bad input is refused.  Hole counts against the analytic
 * reference live with the shared comparison harness (tests/lib/refcmp.h).
 */
#include <criterion/criterion.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "worker/paper.h"

/* A run that does not end is a failure, not a stalled suite.  Criterion's
 * own .timeout would do, but under --jobs 2 its runner leaks a little per
 * timed test, which LeakSanitizer then reports; a per-test alarm (SIGALRM
 * kills the test's process, Criterion reports a crash) does the same job. */
static void watchdog(void) { alarm(120); }
TestSuite(paper, .init = watchdog);

/* ---- helpers ---------------------------------------------------------- */

static bt_scene scene(uint32_t w, uint32_t h)
{
    bt_scene s;
    bt_scene_default(&s);
    s.method = BT_METHOD_PAPER;
    s.cam.width = w;
    s.cam.height = h;
    return s;
}

static void view_of(bt_view *v, const bt_scene *s)
{
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_view_init(v, s, NULL, err), 0, "view: %s", err);
}

static bt_zbuf zb_new(const bt_view *v)
{
    bt_zbuf zb = {malloc((size_t)v->width * v->height * sizeof(uint64_t)), v->width, v->height};
    cr_assert_not_null(zb.px);
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
    return zb;
}

static bt_tile whole(const bt_view *v)
{
    bt_tile t = {0, 0, 0, 0};
    bt_paper_domain(v, &t.u1, &t.v1);
    return t;
}

static void render(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                   bt_paper_trace *tr)
{
    char err[BT_ERR_LEN] = "";
    bt_stats local;
    bt_stats_init(&local);
    cr_assert_eq(bt_paper_render_traced(v, t, zb, st ? st : &local, tr, err), 0, "render: %s",
                 err);
}

static uint64_t covered(const bt_zbuf *zb)
{
    uint64_t n = 0;
    for (size_t k = 0; k < (size_t)zb->width * zb->height; k++)
        n += zb->px[k] != BT_Z_EMPTY;
    return n;
}

/* The surface point a buffer entry names, from its (theta, phi) bits. */
static bt_vec3 entry_point(const bt_view *v, uint64_t z)
{
    double theta = (double)bt_z_theta(z) / BT_THETA_SCALE;
    double phi = (double)bt_z_phi(z) / BT_PHI_SCALE;
    bt_vec3 u = v3_lin(v->b1, cos(theta), v->b2, sin(theta));
    return v3_add(v->c, v3_lin(u, v->R + v->r * cos(phi), v->b3, v->r * sin(phi)));
}

static void project(const bt_view *v, bt_vec3 p, double *sx, double *sy)
{
    bt_vec3 d = v3_sub(p, v->eye);
    double Z = v3_dot(d, v->fwd);
    *sx = v->cx + v->focal * v3_dot(d, v->right) / Z;
    *sy = v->cy - v->focal * v3_dot(d, v->up) / Z;
}

/* Distance in pixels from where that point projects to the centre of (i, j). */
static double centre_dist(const bt_view *v, uint64_t z, uint32_t i, uint32_t j)
{
    double sx, sy;
    project(v, entry_point(v, z), &sx, &sy);
    return hypot(sx - (i + 0.5), sy - (j + 0.5));
}

/* How far (pixels) the angle quantisation can move that projection: near
 * the eye and at a wide field's edge, 4e-4 rad is more than a pixel. */
static double quant_px(const bt_view *v, uint64_t z)
{
    double sx, sy, worst = 0;
    project(v, entry_point(v, z), &sx, &sy);
    for (int k = 0; k < 4; k++) {
        /* a neighbouring quantised angle, wrapping within its bits */
        uint32_t t = bt_z_theta(z), p = bt_z_phi(z);
        if (k < 2)
            t = (t + (k ? BT_THETA_STEPS - 1u : 1u)) & (BT_THETA_STEPS - 1u);
        else
            p = (p + (k == 3 ? BT_PHI_STEPS - 1u : 1u)) & (BT_PHI_STEPS - 1u);
        double ax, ay;
        project(v, entry_point(v, (t << BT_THETA_SHIFT) | p), &ax, &ay);
        double d = hypot(ax - sx, ay - sy);
        worst = d > worst ? d : worst;
    }
    return 0.5 * worst;
}

static void assert_same(const bt_zbuf *a, const bt_zbuf *b, const char *what)
{
    size_t n = (size_t)a->width * a->height, diff = 0, first = 0;
    for (size_t k = 0; k < n; k++)
        if (a->px[k] != b->px[k] && diff++ == 0)
            first = k;
    cr_assert_eq(diff, 0, "%s: %zu pixels differ, first at (%zu, %zu)", what, diff,
                 first % a->width, first / a->width);
}

/* ---- the domain ------------------------------------------------------- */

Test(paper, domain_follows_the_circle_ratio)
{
    bt_scene s = scene(64, 48);
    bt_view v;
    uint32_t nu, nv;
    view_of(&v, &s); /* R = 3, r = 0.5: the theta circle is 7 times the tube's */
    bt_paper_domain(&v, &nu, &nv);
    cr_expect_eq(nu, 56);
    cr_expect_eq(nv, 8);
    s.torus.r = 4.0; /* spindle: never fewer than 16 around the axis */
    view_of(&v, &s);
    bt_paper_domain(&v, &nu, &nv);
    cr_expect_eq(nu, 16);
    cr_expect_eq(nv, 8);
    s.torus.r = 1e-4; /* a thread of a torus: the ratio is capped */
    view_of(&v, &s);
    bt_paper_domain(&v, &nu, &nv);
    cr_expect_eq(nu, 512);
    cr_expect_eq(nv, 8);
}

/* ---- the FIFO and its trace (figure 4.1, section 4) --------------------- */

Test(paper, fifo_grows_peaks_and_drains)
{
    bt_scene s = scene(320, 240);
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    bt_stats st;
    bt_stats_init(&st);
    static bt_paper_trace tr;
    render(&v, &t, &zb, &st, &tr);

    uint64_t cells = (uint64_t)t.u1 * t.v1;
    cr_assert_eq(tr.pops, st.cells, "iterations are queue pops");
    cr_assert_gt(tr.n, 2);
    cr_expect_eq(tr.pt[0].pop, 0);
    cr_expect_eq(tr.pt[0].queue, cells, "pop 0: the starting grid is queued");
    /* first phase: the queue multiplies; second: it drains to nothing */
    cr_expect_gt(tr.peak_queue, 16 * cells);
    cr_expect_gt(tr.peak_pop, 0);
    cr_expect_lt(tr.peak_pop, tr.pops);
    double frac = (double)tr.peak_pop / (double)tr.pops;
    cr_expect(frac > 0.05 && frac < 0.9, "queue peak at %.3f of the pops", frac);
    cr_expect_eq(tr.pt[tr.n - 1].pop, tr.pops);
    cr_expect_eq(tr.pt[tr.n - 1].queue, 0);

    /* the table only grows, and ends as the covered pixels (policy depth) */
    for (uint32_t k = 1; k < tr.n; k++) {
        cr_assert_gt(tr.pt[k].pop, tr.pt[k - 1].pop);
        cr_assert_geq(tr.pt[k].table, tr.pt[k - 1].table, "table shrank at point %u", k);
    }
    cr_expect_leq(tr.peak_table, tr.final_table);
    cr_expect_eq(tr.final_table, covered(&zb));
    cr_expect_eq(tr.pt[tr.n - 1].table, tr.final_table);
    cr_expect_gt(tr.final_table, 1000);

    /* every square ends one way; all but the starting ones came from splits */
    uint64_t ended = tr.accepted + tr.culled_back + tr.culled_off + tr.max_level;
    uint64_t split = (tr.pops - ended);
    cr_expect_eq(tr.pops, cells + 4 * split);
    cr_expect_eq(tr.max_level, 0);
    cr_expect_eq(tr.cap_drops, 0);
    cr_expect_geq(tr.deepest, BT_PAPER_MIN_LEVEL);
    /* each pop's corners were evaluated at its creation: 4 per starting
     * square, 5 per split */
    cr_expect_eq(st.samples, 4 * cells + 5 * split);
    free(zb.px);
}

Test(paper, trace_downsamples_by_doubling_the_stride)
{
    bt_scene s = scene(640, 480);
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    static bt_paper_trace tr;
    render(&v, &t, &zb, NULL, &tr);
    cr_assert_gt(tr.pops, BT_PAPER_TRACE_POINTS, "need a run longer than the trace");
    cr_assert_leq(tr.n, BT_PAPER_TRACE_POINTS);
    cr_assert_gt(tr.n, BT_PAPER_TRACE_POINTS / 4);
    cr_assert_gt(tr.stride, 1);
    cr_assert_eq(tr.stride & (tr.stride - 1), 0, "stride %lu is a power of two",
                 (unsigned long)tr.stride);
    for (uint32_t k = 0; k + 1 < tr.n; k++)
        cr_assert_eq(tr.pt[k].pop, k * tr.stride, "point %u", k);
    cr_assert_eq(tr.pt[tr.n - 1].pop, tr.pops);
    /* the peak is recorded exactly even where the trace is coarse */
    for (uint32_t k = 0; k < tr.n; k++)
        cr_assert_leq(tr.pt[k].queue, tr.peak_queue);
    free(zb.px);
}

/* ---- tiling invariance (policy depth) --------------------------------- */

static void check_tilings(const bt_scene *s)
{
    bt_view v;
    view_of(&v, s);
    bt_tile all = whole(&v);
    uint32_t nu = all.u1, nv = all.v1;
    bt_zbuf ref = zb_new(&v), acc = zb_new(&v), part = zb_new(&v), merged = zb_new(&v);
    render(&v, &all, &ref, NULL, NULL);
    cr_assert_gt(covered(&ref), 100);

    /* 2 x 3 tiles, each in its own buffer, merged as the server does */
    for (uint32_t a = 0; a < 2; a++)
        for (uint32_t b = 0; b < 3; b++) {
            bt_tile t = {a * nu / 2, (a + 1) * nu / 2, b * nv / 3, (b + 1) * nv / 3};
            bt_zbuf_clear(&part, bt_zbuf_full(&part));
            render(&v, &t, &part, NULL, NULL);
            bt_zbuf_merge(&merged, &part, bt_zbuf_full(&part));
        }
    assert_same(&ref, &merged, "2x3 tiles merged");

    /* every starting cell alone, all into one buffer, in a scrambled order */
    uint32_t n = nu * nv;
    for (uint32_t k = 0; k < n; k++) {
        uint32_t c = (k * 7919u) % n; /* 7919 is prime, n is not a multiple */
        bt_tile t = {c % nu, c % nu + 1, c / nu, c / nu + 1};
        render(&v, &t, &acc, NULL, NULL);
    }
    assert_same(&ref, &acc, "single cells");
    free(ref.px);
    free(acc.px);
    free(part.px);
    free(merged.px);
}

Test(paper, tiling_does_not_change_the_image)
{
    bt_scene s = scene(320, 240);
    check_tilings(&s);
    s.torus.axis = v3(0.3, 1.0, 0.4);
    s.torus.center = v3(0.4, -0.2, 0.1);
    check_tilings(&s);
}

Test(paper, tiling_invariance_holds_for_horn_and_spindle)
{
    bt_scene s = scene(200, 150);
    s.cam.eye = v3(0, -14, 9);
    s.torus.r = 3.0; /* horn: R = r */
    check_tilings(&s);
    s.torus.r = 3.5; /* spindle: r > R, the surface passes through itself */
    check_tilings(&s);
}

/* ---- collision policies (paper 3.1, PAPER-NOTES item 2) ----------------- */

Test(paper, policies_keep_what_they_say)
{
    bt_scene s = scene(160, 120);
    bt_view vd, vc, vf;
    s.policy = BT_POLICY_DEPTH;
    view_of(&vd, &s);
    s.policy = BT_POLICY_CENTER;
    view_of(&vc, &s);
    s.policy = BT_POLICY_FIRST;
    view_of(&vf, &s);
    bt_zbuf zd = zb_new(&vd), zc = zb_new(&vc), zf = zb_new(&vf);
    bt_tile t = whole(&vd);
    render(&vd, &t, &zd, NULL, NULL);
    render(&vc, &t, &zc, NULL, NULL);
    render(&vf, &t, &zf, NULL, NULL);

    /* The three runs see the same samples, so: the same pixels are filled;
     * depth's pick is nearest in depth; center's is nearest the pixel centre
     * (to within the 4e-4 rad quantisation of the stored angles). */
    uint64_t n = 0, center_wins = 0, first_differs = 0;
    for (uint32_t j = 0; j < vd.height; j++)
        for (uint32_t i = 0; i < vd.width; i++) {
            size_t k = (size_t)j * vd.width + i;
            int fd = zd.px[k] != BT_Z_EMPTY, fc = zc.px[k] != BT_Z_EMPTY,
                ff = zf.px[k] != BT_Z_EMPTY;
            cr_assert(fd == fc && fd == ff, "pixel (%u, %u): filled %d %d %d", i, j, fd, fc, ff);
            if (!fd)
                continue;
            n++;
            cr_assert_leq(bt_z_depth(zd.px[k]), bt_z_depth(zc.px[k]));
            cr_assert_leq(bt_z_depth(zd.px[k]), bt_z_depth(zf.px[k]));
            double dd = centre_dist(&vd, zd.px[k], i, j), dc = centre_dist(&vd, zc.px[k], i, j),
                   df = centre_dist(&vd, zf.px[k], i, j);
            cr_assert_leq(dc, dd + 0.02, "(%u, %u): center kept %.4f px, depth's is %.4f", i, j,
                          dc, dd);
            cr_assert_leq(dc, df + 0.02, "(%u, %u): center kept %.4f px, first's is %.4f", i, j,
                          dc, df);
            cr_assert_leq(dc, 0.75, "a kept sample lies in its pixel");
            center_wins += dc + 0.05 < dd;
            first_differs += zf.px[k] != zc.px[k];
        }
    cr_assert_gt(n, 1000);
    cr_expect_gt(center_wins, n / 10, "center should often beat depth's pick: %lu of %lu",
                 (unsigned long)center_wins, (unsigned long)n);
    cr_expect_gt(first_differs, n / 2, "first keeps another sample: %lu of %lu",
                 (unsigned long)first_differs, (unsigned long)n);
    free(zd.px);
    free(zc.px);
    free(zf.px);
}

Test(paper, center_and_first_only_fill_empty_pixels)
{
    bt_policy pols[2] = {BT_POLICY_CENTER, BT_POLICY_FIRST};
    for (int p = 0; p < 2; p++) {
        bt_scene s = scene(160, 120);
        s.policy = pols[p];
        bt_view v;
        view_of(&v, &s);
        bt_zbuf fresh = zb_new(&v), zb = zb_new(&v);
        bt_tile t = whole(&v);
        render(&v, &t, &fresh, NULL, NULL);
        /* a covered pixel that zb already holds, with a far depth */
        size_t k = 0;
        while (fresh.px[k] == BT_Z_EMPTY)
            k++;
        uint64_t held = bt_z_pack(1e30f, 0x12345678u);
        zb.px[k] = held;
        render(&v, &t, &zb, NULL, NULL);
        cr_expect_eq(zb.px[k], held, "%s overwrote a pixel zb held", bt_policy_name(pols[p]));
        zb.px[k] = fresh.px[k];
        assert_same(&fresh, &zb, "everything else as on an empty buffer");
        free(fresh.px);
        free(zb.px);
    }
}

Test(paper, depth_keeps_the_nearer_of_zb_and_its_samples)
{
    bt_scene s = scene(160, 120);
    bt_view v;
    view_of(&v, &s);
    bt_zbuf fresh = zb_new(&v), zb = zb_new(&v);
    bt_tile t = whole(&v);
    render(&v, &t, &fresh, NULL, NULL);
    size_t k = 0;
    while (fresh.px[k] == BT_Z_EMPTY)
        k++;
    size_t far = k + 1;
    while (fresh.px[far] == BT_Z_EMPTY)
        far++;
    zb.px[k] = bt_z_pack(1e-3f, 7); /* nearer than the torus: stays */
    zb.px[far] = bt_z_pack(1e30f, 7); /* farther: replaced */
    render(&v, &t, &zb, NULL, NULL);
    cr_expect_eq(zb.px[k], bt_z_pack(1e-3f, 7));
    cr_expect_eq(zb.px[far], fresh.px[far]);
    free(fresh.px);
    free(zb.px);
}

/* ---- the eye (PAPER-NOTES items 3 and 6) ------------------------------- */

Test(paper, nothing_behind_the_eye_is_projected)
{
    /* looking straight away from the torus: a projection of points behind
     * the eye would mirror them onto the image */
    bt_scene s = scene(160, 120);
    s.cam.target = v3(0, -16, 12);
    s.cam.fov_deg = 150;
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    bt_stats st;
    bt_stats_init(&st);
    render(&v, &t, &zb, &st, NULL);
    cr_expect_eq(covered(&zb), 0);
    cr_expect_eq(st.written, 0);
    cr_expect(bt_rect_is_empty(st.bbox));
    free(zb.px);
}

Test(paper, eye_close_to_the_tube_with_a_wide_fov)
{
    /* 0.02 from the tube, a 150 degree view straddling the eye plane */
    bt_scene s = scene(240, 180);
    s.cam.eye = v3(0, -3.52, 0);
    s.cam.target = v3(1, -3.2, 0.1);
    s.cam.fov_deg = 150;
    bt_view v;
    view_of(&v, &s);
    cr_assert(!v.inside);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    static bt_paper_trace tr;
    render(&v, &t, &zb, NULL, &tr);
    cr_expect_eq(tr.max_level, 0);
    uint64_t n = 0;
    for (uint32_t j = 0; j < v.height; j++)
        for (uint32_t i = 0; i < v.width; i++) {
            uint64_t z = zb.px[(size_t)j * v.width + i];
            if (z == BT_Z_EMPTY)
                continue;
            n++;
            bt_vec3 d = v3_sub(entry_point(&v, z), v.eye);
            float dist = bt_z_depth(z);
            cr_assert(isfinite(dist) && dist > 0.0f);
            /* 1e-3: the stored angles are quantised to 4e-4 rad */
            cr_assert_gt(v3_dot(d, v.fwd), -1e-3, "(%u, %u) holds a point behind the eye", i, j);
            cr_assert_lt(fabs(v3_len(d) - dist), 1e-3 * (1.0 + dist));
            cr_assert_lt(centre_dist(&v, z, i, j), 0.75 + quant_px(&v, z),
                         "(%u, %u) holds a sample of another pixel", i, j);
        }
    cr_expect_gt(n, (uint64_t)v.width * v.height / 4);
    free(zb.px);
}

Test(paper, eye_inside_the_solid_sees_surface_everywhere)
{
    /* from inside the tube every ray leaves through the surface */
    bt_scene s = scene(160, 120);
    s.cam.eye = v3(3.0, 0, 0.1);
    s.cam.target = v3(3, 3, 0);
    s.cam.fov_deg = 120;
    bt_view v;
    view_of(&v, &s);
    cr_assert(v.inside);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    render(&v, &t, &zb, NULL, NULL);
    cr_expect_eq(covered(&zb), (uint64_t)v.width * v.height);
    free(zb.px);
}

/* ---- limits: all of these must end, none may crash -------------------- */

Test(paper, tiny_images_end)
{
    uint32_t sizes[3][2] = {{1, 1}, {3, 2}, {1, 64}};
    for (int k = 0; k < 3; k++) {
        bt_scene s = scene(sizes[k][0], sizes[k][1]);
        bt_view v;
        view_of(&v, &s);
        bt_zbuf zb = zb_new(&v);
        bt_tile t = whole(&v);
        static bt_paper_trace tr;
        render(&v, &t, &zb, NULL, &tr);
        cr_expect_eq(tr.max_level, 0);
        cr_expect_eq(tr.final_table, covered(&zb));
        free(zb.px);
    }
}

Test(paper, huge_image_of_a_tiny_torus_ends)
{
    bt_scene s = scene(4096, 2160);
    s.torus.R = 0.01;
    s.torus.r = 0.003;
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    static bt_paper_trace tr;
    bt_stats st;
    bt_stats_init(&st);
    render(&v, &t, &zb, &st, &tr);
    uint64_t n = covered(&zb);
    cr_expect_gt(n, 0);
    cr_expect_lt(n, 200);
    cr_expect_lt(tr.pops, 200000);
    /* bbox: tight around what was written */
    cr_assert(!bt_rect_is_empty(st.bbox));
    for (uint32_t j = 0; j < v.height; j++)
        for (uint32_t i = 0; i < v.width; i++)
            if (zb.px[(size_t)j * v.width + i] != BT_Z_EMPTY)
                cr_assert((int32_t)i >= st.bbox.x0 && (int32_t)i < st.bbox.x1 &&
                          (int32_t)j >= st.bbox.y0 && (int32_t)j < st.bbox.y1);
    free(zb.px);
}

Test(paper, narrow_fov_magnifies_without_limit_hits)
{
    bt_scene s = scene(160, 120);
    s.cam.fov_deg = 0.01;
    s.cam.target = v3(0, -3.2, 0.45); /* on the near side of the tube */
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    static bt_paper_trace tr;
    render(&v, &t, &zb, NULL, &tr);
    cr_expect_eq(covered(&zb), (uint64_t)v.width * v.height);
    cr_expect_eq(tr.max_level, 0);
    cr_expect_gt(tr.culled_off, 0, "the off-screen rest of the torus is dropped early");
    free(zb.px);
}

Test(paper, eye_almost_on_the_surface_stops_at_the_max_level)
{
    /* 1e-4 from the tube, 170 degrees: the image edge would need squares
     * finer than level 20; the run must still end, and say so */
    bt_scene s = scene(120, 90);
    s.cam.eye = v3(0, -3.5001, 0);
    s.cam.target = v3(1, -3.5001, 0);
    s.cam.fov_deg = 170;
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    static bt_paper_trace tr;
    render(&v, &t, &zb, NULL, &tr);
    cr_expect_gt(tr.max_level, 0);
    cr_expect_eq(tr.deepest, BT_PAPER_MAX_LEVEL);
    cr_expect_gt(covered(&zb), 0);
    free(zb.px);
}

Test(paper, queue_cap_is_reported_not_fatal)
{
    bt_scene s = scene(320, 240);
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    bt_paper_opts opt = {.queue_cap = 1000};
    static bt_paper_trace tr;
    bt_stats st;
    bt_stats_init(&st);
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_paper_render_ex(&v, &t, &zb, &st, &opt, &tr, err), 0, "%s", err);
    cr_expect_gt(tr.cap_drops, 0);
    cr_expect_leq(tr.peak_queue, 1000);
    cr_expect_eq(tr.pops, st.cells);
    free(zb.px);
}

Test(paper, max_level_option_bounds_the_depth)
{
    bt_scene s = scene(320, 240);
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    bt_tile t = whole(&v);
    bt_paper_opts opt = {.max_level = 4};
    static bt_paper_trace tr;
    bt_stats st;
    bt_stats_init(&st);
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_paper_render_ex(&v, &t, &zb, &st, &opt, &tr, err), 0, "%s", err);
    cr_expect_leq(tr.deepest, 4);
    cr_expect_gt(tr.max_level, 0);
    free(zb.px);
}

/* ---- bad input --------------------------------------------------------- */

Test(paper, bad_tiles_and_buffers_are_refused)
{
    bt_scene s = scene(64, 48);
    bt_view v;
    view_of(&v, &s);
    bt_zbuf zb = zb_new(&v);
    uint32_t nu, nv;
    bt_paper_domain(&v, &nu, &nv);
    bt_stats st;
    bt_stats_init(&st);
    char err[BT_ERR_LEN];
    bt_tile bad[4] = {{0, nu + 1, 0, nv}, {0, nu, 0, nv + 1}, {3, 2, 0, 1}, {0, 1, 5, 4}};
    for (int k = 0; k < 4; k++) {
        err[0] = 0;
        cr_expect_eq(bt_paper_tile(&v, &bad[k], &zb, &st, err), -1, "tile %d accepted", k);
        cr_expect(strstr(err, "paper") && strstr(err, "tile"), "message: %s", err);
    }
    cr_expect_eq(bt_paper_tile(&v, &bad[0], &zb, &st, NULL), -1, "err may be NULL");
    cr_expect_eq(covered(&zb), 0);
    cr_expect_eq(st.cells, 0);

    bt_zbuf small = {zb.px, v.width - 1, v.height};
    bt_tile ok = {0, 1, 0, 1};
    cr_expect_eq(bt_paper_tile(&v, &ok, &small, &st, err), -1);
    cr_expect(strstr(err, "buffer"), "message: %s", err);

    bt_tile empty = {2, 2, 0, nv};
    cr_expect_eq(bt_paper_tile(&v, &empty, &zb, &st, err), 0, "an empty tile is no work");
    cr_expect_eq(covered(&zb), 0);
    free(zb.px);
}

Test(paper, dispatch_through_render_tile)
{
    bt_scene s = scene(80, 60);
    bt_view v;
    view_of(&v, &s);
    uint32_t nu, nv, du, dv;
    bt_paper_domain(&v, &nu, &nv);
    bt_domain(&v, &du, &dv);
    cr_assert(nu == du && nv == dv);
    bt_zbuf a = zb_new(&v), b = zb_new(&v);
    bt_tile t = {0, nu, 0, nv};
    bt_stats st;
    bt_stats_init(&st);
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_render_tile(&v, &t, &a, &st, err), 0, "%s", err);
    render(&v, &t, &b, NULL, NULL);
    assert_same(&a, &b, "bt_render_tile and bt_paper_render_traced");
    cr_expect_gt(st.samples, st.written / 2);
    cr_expect_gt(st.written, 0);
    free(a.px);
    free(b.px);
}
