/* test_aa.c - anti-aliasing and exact inner silhouettes (issue 16), measured
 * against references that share nothing with worker/ but the scene type
 * (tests/lib/aaref.h): an exact ray caster of the tests' own, supersampled
 * 16 x 16 per pixel, and POV-Ray rendered at 8x the size, both box-filtered.
 *
 *   silhouettes:  --aa 1 shows at every pixel the surface its centre ray
 *                 meets first: no pixel inside the silhouette more than 24
 *                 levels off the exact centre-ray frame, for backtrace,
 *                 paper, hybrid (where it renders the scene) and analytic;
 *   exact16, pov: --aa 4 has a mean edge error of at most 3.0 levels over
 *                 the scenes and at most 7.0 on the worst scene, for
 *                 backtrace, analytic and march (the issue's numbers); the
 *                 table of --aa 1, 2, 4, 8 and of plain N x N supersampling
 *                 of the exact caster (the yardstick) goes to stderr, lines
 *                 starting "test_aa:";
 *   issue:        the issue's own example scene and pixel.
 *
 * BT_AA_DUMP=DIR writes, per scene, the reference and the --aa 4 frames of
 * the accuracy runs as PPM files into DIR (for looking at the edges).
 *
 * Where the centre-ray reference is ill-conditioned.  The exact caster
 * decides hit or miss, and near or far sheet, by the sign of the torus
 * quartic between its critical points; the decision is only as good as
 * double rounding where the ray is tangent to a surface (the quartic
 * touches zero), on an outer silhouette or on an inner one, where the near
 * tube is grazed and the far one is behind.  A pixel is excluded when one
 * of the four rays moved by BT_AA_SHAKE_PX = 1e-6 pixel (+-x, +-y) decides
 * differently (another object, hit against miss, or the same object more
 * than 1e-4 relative farther or nearer): there a renderer working in
 * double cannot be asked to agree.  Nothing else is excluded, and the
 * count is printed; it must stay below 1 in 1000 inside pixels so the rule
 * cannot hide a systematic error.
 *
 * Not here: aa frames independent of the tiling (bt_render_tile into one
 * buffer against one tile).  The anti-aliased shading is not in render.h on
 * this branch (bt_shade is one ray per pixel), so there is nothing to tile
 * yet: left to the renderer's side of issue 16.
 */
#include <criterion/criterion.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tests/lib/aaref.h"
#include "tests/lib/pov.h"
#include "worker/render.h"

/* generated scenes: POV-Ray renders them at 8x, 1024x768 */
#define CASE_W 128
#define CASE_H 96

/* the issue's bounds for --aa 4 */
#define AA4_MEAN_MAX 3.0
#define AA4_WORST_MAX 7.0

static bt_aa_case cases[BT_AA_MAX_CASES];
static uint32_t ncases;

static void load_cases(void)
{
    ncases = bt_aa_cases(cases, BT_AA_MAX_CASES, CASE_W, CASE_H);
    cr_assert_geq(ncases, 24, "only %u scenes", ncases);
}

/* Renders case q with method m at anti-aliasing level aa; 0 or -1 with err. */
static int render(uint32_t q, bt_method m, uint32_t aa, bt_frame *f, char err[BT_ERR_LEN])
{
    bt_scene s = cases[q].s;
    s.method = m;
    s.aa = aa;
    return bt_render_frame(&s, NULL, f, err);
}

/* ------------------------------------------------------------ silhouettes */

Test(aa, silhouettes_exact_at_aa1, .timeout = 300)
{
    load_cases();
    const bt_method methods[] = {BT_METHOD_BACKTRACE, BT_METHOD_PAPER, BT_METHOD_HYBRID,
                                 BT_METHOD_ANALYTIC, BT_METHOD_MARCH};
    enum { NM = sizeof methods / sizeof methods[0] };
    uint64_t wrong[NM] = {0}, judged[NM] = {0}, failing[NM] = {0}, refused[NM] = {0};
    uint64_t inside = 0, excluded = 0;
    for (uint32_t q = 0; q < ncases; q++) {
        char err[BT_ERR_LEN] = "";
        bt_aacentre c;
        cr_assert_eq(bt_aacentre_make(&cases[q].s, BT_AA_SHAKE_PX, &c, err), 0, "%s: %s",
                     cases[q].name, err);
        /* the generator's scenes must show every object they hold */
        uint32_t nobj = bt_scene_ntori(&cases[q].s) + cases[q].s.nspheres + cases[q].s.nplanes;
        int seen[32] = {0}, nseen = 0;
        for (size_t p = 0; p < (size_t)c.width * c.height; p++)
            if (c.obj[p] >= 0 && !seen[c.obj[p]]++)
                nseen++;
        cr_expect_eq((uint32_t)nseen, nobj, "%s: %d of its %u objects in view", cases[q].name,
                     nseen, nobj);
        cr_expect_gt(c.inside, (uint64_t)c.width * c.height / 50, "%s: %llu pixels covered",
                     cases[q].name, (unsigned long long)c.inside);
        inside += c.inside;
        excluded += c.shaky_inside;
        for (int k = 0; k < NM; k++) {
            bt_frame f;
            if (render(q, methods[k], 1, &f, err) != 0) {
                /* hybrid and march may refuse a view; the others must not */
                cr_expect(methods[k] == BT_METHOD_HYBRID || methods[k] == BT_METHOD_MARCH,
                          "%s/%s: %s", cases[q].name, bt_method_name(methods[k]), err);
                fprintf(stderr, "test_aa: silhouettes %-22s %-9s refused: %s\n", cases[q].name,
                        bt_method_name(methods[k]), err);
                refused[k]++;
                continue;
            }
            bt_aa_wrong w;
            bt_aa_count_wrong(f.rgb, &c, &w);
            wrong[k] += w.wrong;
            judged[k]++;
            failing[k] += w.wrong > 0;
            fprintf(stderr,
                    "test_aa: silhouettes %-22s %-9s inside %6llu excluded %llu wrong %4llu "
                    "first (%d, %d)\n",
                    cases[q].name, bt_method_name(methods[k]), (unsigned long long)w.inside,
                    (unsigned long long)w.excluded, (unsigned long long)w.wrong, w.first_x,
                    w.first_y);
            bt_frame_free(&f);
        }
        bt_aacentre_free(&c);
    }
    fprintf(stderr, "test_aa: silhouettes: %u scenes, %llu pixels inside, %llu excluded as "
                    "ill-conditioned (a 1e-6 pixel move changes the first hit)\n",
            ncases, (unsigned long long)inside, (unsigned long long)excluded);
    cr_expect_leq(excluded * 1000, inside, "%llu of %llu inside pixels excluded",
                  (unsigned long long)excluded, (unsigned long long)inside);
    for (int k = 0; k < NM; k++) {
        fprintf(stderr, "test_aa: silhouettes %-9s: %llu wrong pixels on %llu scenes (%llu "
                        "scenes with any, %llu refused)%s\n",
                bt_method_name(methods[k]), (unsigned long long)wrong[k],
                (unsigned long long)judged[k], (unsigned long long)failing[k],
                (unsigned long long)refused[k],
                methods[k] == BT_METHOD_MARCH ? " [reported, not asserted]" : "");
        if (methods[k] == BT_METHOD_MARCH)
            continue; /* the issue asks this of the others; march stops short by design */
        cr_expect_geq(judged[k], 20, "%s rendered only %llu scenes", bt_method_name(methods[k]),
                      (unsigned long long)judged[k]);
        cr_expect_eq(wrong[k], 0,
                     "%s at aa 1: %llu pixels inside the silhouette more than %d levels off "
                     "the centre ray's colour, on %llu of %llu scenes",
                     bt_method_name(methods[k]), (unsigned long long)wrong[k], BT_AA_WRONG_LEVELS,
                     (unsigned long long)failing[k], (unsigned long long)judged[k]);
    }
}

/* ------------------------------------------------------------ accuracy */

/* Mean edge error per scene: sum and worst over the scenes. */
typedef struct tally {
    double sum, worst;
    int worst_q, n;
    uint64_t off, wrong;
    int have_wrong;
} tally;

static void tally_add(tally *t, const bt_aa_score *sc, int q)
{
    t->sum += sc->mean;
    if (t->n == 0 || sc->mean > t->worst) {
        t->worst = sc->mean;
        t->worst_q = q;
    }
    t->n++;
    t->off += sc->off;
}

static double tally_mean(const tally *t) { return t->n ? t->sum / t->n : NAN; }

static void print_row(const char *ref, const char *what, const tally *t)
{
    char wrong[32] = "-";
    if (t->have_wrong)
        snprintf(wrong, sizeof wrong, "%llu", (unsigned long long)t->wrong);
    fprintf(stderr,
            "test_aa: %-8s %-16s %2d scenes  mean %6.2f  worst %6.2f (%-22s)  off>24 %6llu  "
            "wrong@aa1 %s\n",
            ref, what, t->n, tally_mean(t), t->worst, t->n ? cases[t->worst_q].name : "-",
            (unsigned long long)t->off, wrong);
}

/* Into $BT_AA_DUMP, if set: <dir>/<ref>-<scene>-<what>.ppm */
static void dump(const char *refname, uint32_t q, const char *what, const uint8_t *rgb,
                 uint32_t w, uint32_t h)
{
    const char *dir = getenv("BT_AA_DUMP");
    if (!dir || !*dir)
        return;
    char path[4096], err[BT_ERR_LEN] = "";
    snprintf(path, sizeof path, "%s/%s-%s-%s.ppm", dir, refname, cases[q].name, what);
    if (bt_aa_write_ppm(path, w, h, rgb, err) != 0)
        fprintf(stderr, "test_aa: BT_AA_DUMP: %s\n", err);
}

enum { NLEV = 4 };
static const uint32_t levels[NLEV] = {1, 2, 4, 8};
static const bt_method acc_methods[] = {BT_METHOD_BACKTRACE, BT_METHOD_ANALYTIC, BT_METHOD_MARCH};
enum { NACC = sizeof acc_methods / sizeof acc_methods[0] };

/* The whole accuracy run against references made by `make_ref`: the
 * yardstick, then every method at every level; the table; the asserts. */
static void accuracy(const char *refname, int (*make_ref)(const bt_scene *, bt_aaref *, char *),
                     int same_grid)
{
    load_cases();
    tally yard[NLEV], meth[NACC][NLEV];
    memset(yard, 0, sizeof yard);
    memset(meth, 0, sizeof meth);
    int refused[NACC] = {0};
    double ref_ms = 0.0;
    for (uint32_t q = 0; q < ncases; q++) {
        char err[BT_ERR_LEN] = "";
        bt_aaref ref;
        cr_assert_eq(make_ref(&cases[q].s, &ref, err), 0, "%s: %s", cases[q].name, err);
        ref_ms += ref.ms;
        bt_aacentre c;
        cr_assert_eq(bt_aacentre_make(&cases[q].s, BT_AA_SHAKE_PX, &c, err), 0, "%s", err);
        bt_aa_score sc;
        bt_aa_wrong w;
        for (int l = 0; l < NLEV; l++) {
            bt_aaref y;
            cr_assert_eq(bt_aaref_exact(&cases[q].s, levels[l], &y, err), 0, "%s", err);
            bt_aa_score_frame(y.rgb, &ref, &sc);
            tally_add(&yard[l], &sc, (int)q);
            if (levels[l] == 1) {
                bt_aa_count_wrong(y.rgb, &c, &w);
                yard[l].wrong += w.wrong;
                yard[l].have_wrong = 1;
            }
            bt_aaref_free(&y);
        }
        dump(refname, q, "ref", ref.rgb, ref.width, ref.height);
        /* one line per scene, written at once: the other test's process
         * writes to the same stderr */
        char line[512];
        int len = snprintf(line, sizeof line,
                           "test_aa: %-8s %-22s %ux%u edge pixels %5llu (%.0f ms)", refname,
                           cases[q].name, ref.width, ref.height, (unsigned long long)sc.edge,
                           ref.ms);
        for (int k = 0; k < NACC; k++)
            for (int l = 0; l < NLEV; l++) {
                bt_frame f;
                if (render(q, acc_methods[k], levels[l], &f, err) != 0) {
                    cr_expect(acc_methods[k] == BT_METHOD_MARCH, "%s/%s aa %u: %s",
                              cases[q].name, bt_method_name(acc_methods[k]), levels[l], err);
                    refused[k]++;
                    continue;
                }
                bt_aa_score_frame(f.rgb, &ref, &sc);
                tally_add(&meth[k][l], &sc, (int)q);
                if (levels[l] == 4) {
                    if (len > 0 && (size_t)len < sizeof line)
                        len += snprintf(line + len, sizeof line - (size_t)len, "  %s@4 %.2f",
                                        bt_method_name(acc_methods[k]), sc.mean);
                    dump(refname, q, bt_method_name(acc_methods[k]), f.rgb, f.width, f.height);
                }
                if (levels[l] == 1) {
                    bt_aa_count_wrong(f.rgb, &c, &w);
                    meth[k][l].wrong += w.wrong;
                    meth[k][l].have_wrong = 1;
                }
                bt_frame_free(&f);
            }
        fprintf(stderr, "%s\n", line);
        bt_aacentre_free(&c);
        bt_aaref_free(&ref);
    }
    fprintf(stderr, "test_aa: %-8s references: %.1f s for %u scenes; mean edge error (levels, "
                    "channels averaged) per scene, averaged over the scenes\n",
            refname, ref_ms / 1e3, ncases);
    for (int l = 0; l < NLEV; l++) {
        char what[32];
        snprintf(what, sizeof what, "regular %ux%u", levels[l], levels[l]);
        print_row(refname, what, &yard[l]);
    }
    for (int k = 0; k < NACC; k++)
        for (int l = 0; l < NLEV; l++) {
            char what[32];
            snprintf(what, sizeof what, "%s --aa %u", bt_method_name(acc_methods[k]), levels[l]);
            print_row(refname, what, &meth[k][l]);
        }

    /* the yardstick holds the reference and the metric to what the issue
     * says of them: finer grids get closer, and 4 x 4 meets the bound */
    for (int l = 1; l < NLEV; l++)
        cr_expect_lt(tally_mean(&yard[l]), tally_mean(&yard[l - 1]),
                     "%s: regular %u x %u (%.2f) no better than %u x %u (%.2f)", refname,
                     levels[l], levels[l], tally_mean(&yard[l]), levels[l - 1], levels[l - 1],
                     tally_mean(&yard[l - 1]));
    cr_expect(tally_mean(&yard[2]) <= AA4_MEAN_MAX && yard[2].worst <= AA4_WORST_MAX,
              "%s: regular 4 x 4 supersampling misses the bound itself: mean %.2f worst %.2f",
              refname, tally_mean(&yard[2]), yard[2].worst);
    /* POV-Ray's 8 x 8 sub-pixels sit exactly where the exact caster's
     * regular 8 x 8 rays do (aaref.h): two independent renderers of the same
     * samples must agree to rounding, which is what makes either reference
     * worth trusting */
    if (same_grid) {
        const tally *t = &yard[3];
        cr_expect(tally_mean(t) <= 0.25 && t->worst <= 0.5 && t->off == 0,
                  "%s: exact 8x8 against it: mean %.3f worst %.3f, %llu pixels more than 24 off",
                  refname, tally_mean(t), t->worst, (unsigned long long)t->off);
    }
    /* --aa 4 */
    for (int k = 0; k < NACC; k++) {
        const tally *t = &meth[k][2];
        if (acc_methods[k] == BT_METHOD_MARCH && refused[k]) {
            fprintf(stderr, "test_aa: %s: march refused %d frames, not judged\n", refname,
                    refused[k]);
            continue;
        }
        cr_expect_geq(t->n, 20, "%s: %s --aa 4 on %d scenes only", refname,
                      bt_method_name(acc_methods[k]), t->n);
        cr_expect(tally_mean(t) <= AA4_MEAN_MAX,
                  "%s: %s --aa 4: mean edge error %.2f over %d scenes, more than %.1f", refname,
                  bt_method_name(acc_methods[k]), tally_mean(t), t->n, AA4_MEAN_MAX);
        cr_expect(t->worst <= AA4_WORST_MAX,
                  "%s: %s --aa 4: %.2f on the worst scene (%s), more than %.1f", refname,
                  bt_method_name(acc_methods[k]), t->worst, cases[t->worst_q].name,
                  AA4_WORST_MAX);
    }
}

static int exact16(const bt_scene *s, bt_aaref *out, char *err)
{
    return bt_aaref_exact(s, 16, out, err);
}

static int pov8(const bt_scene *s, bt_aaref *out, char *err)
{
    return bt_aaref_pov(s, 8, 120.0, out, err);
}

Test(aa, accuracy_against_exact_16x16, .timeout = 600)
{
    accuracy("exact16", exact16, 0);
}

Test(aa, accuracy_against_povray_8x, .timeout = 600)
{
    if (!bt_pov_available()) {
        fprintf(stderr, "test_aa: povray is not on PATH: the POV-Ray 8x comparison is skipped\n");
        cr_skip_test("povray is not on PATH");
    }
    accuracy("povray8", pov8, 1);
}

/* ------------------------------------------------------------ the issue's example */

/* The issue names pixel (83, 158) of its first scene (the light at the eye)
 * as 144,176,212 in analytic and POV-Ray and 0,0,0 in backtrace and paper.
 * On this tree, with the scene exactly as its flags give it (the default
 * colour 246,217,150), the pixel is 128,113,78 in the exact caster and in
 * analytic and about that in backtrace, paper and hybrid: the issue's
 * colour is not a multiple of the default colour, so it came from another
 * scene or another pixel.  What is checked: the exact centre ray, analytic
 * and every method at aa 1 agree at that pixel. */
Test(aa, issue_example_pixel)
{
    load_cases();
    cr_assert_str_eq(cases[0].name, "issue16");
    char err[BT_ERR_LEN] = "";
    bt_aacentre c;
    cr_assert_eq(bt_aacentre_make(&cases[0].s, BT_AA_SHAKE_PX, &c, err), 0, "%s", err);
    size_t p = (size_t)158 * c.width + 83;
    cr_assert_geq(c.obj[p], 0, "the centre ray of (83, 158) must hit the torus");
    cr_assert_eq(c.shaky[p], 0);
    const uint8_t *want = c.rgb + 3 * p;
    fprintf(stderr, "test_aa: issue16 pixel (83, 158): exact centre ray %u,%u,%u\n", want[0],
            want[1], want[2]);
    const bt_method ms[] = {BT_METHOD_ANALYTIC, BT_METHOD_BACKTRACE, BT_METHOD_PAPER,
                            BT_METHOD_HYBRID};
    for (size_t k = 0; k < sizeof ms / sizeof ms[0]; k++) {
        bt_frame f;
        cr_assert_eq(render(0, ms[k], 1, &f, err), 0, "%s: %s", bt_method_name(ms[k]), err);
        const uint8_t *got = f.rgb + 3 * p;
        fprintf(stderr, "test_aa: issue16 pixel (83, 158): %-9s %u,%u,%u\n",
                bt_method_name(ms[k]), got[0], got[1], got[2]);
        int tol = ms[k] == BT_METHOD_ANALYTIC ? 1 : BT_AA_WRONG_LEVELS;
        for (int ch = 0; ch < 3; ch++)
            cr_expect_leq(abs((int)got[ch] - (int)want[ch]), tol, "%s: channel %d is %u, want %u",
                          bt_method_name(ms[k]), ch, got[ch], want[ch]);
        bt_frame_free(&f);
    }
    bt_aacentre_free(&c);
}

/* ------------------------------------------------------------ the exclusion rule */

/* The rule that excludes ill-conditioned pixels must fire where the centre
 * ray is tangent to a surface, and only there: a 1x1 frame looks along +y
 * (its one centre ray is the view direction), and a sphere touches that
 * ray, or is cut by it well inside. */
Test(aa, exclusion_rule_marks_a_tangent_ray)
{
    const double offsets[] = {1.0, 0.5};
    for (int k = 0; k < 2; k++) {
        bt_scene s;
        bt_scene_default(&s);
        s.cam.width = s.cam.height = 1;
        s.cam.fov_deg = 1.0;
        s.cam.eye = v3(0, 0, 0);
        s.cam.target = v3(0, 10, 0);
        s.cam.up = v3(0, 0, 1);
        s.torus.center = v3(0, -20, 0); /* behind the eye */
        s.light = v3(0, 0, 5);
        s.nspheres = 1;
        s.spheres[0] = (bt_sphere){v3(offsets[k], 10, 0), 1.0, {200, 200, 200}};
        bt_aacentre c;
        char err[BT_ERR_LEN] = "";
        cr_assert_eq(bt_aacentre_make(&s, BT_AA_SHAKE_PX, &c, err), 0, "%s", err);
        cr_expect_eq(c.obj[0], BT_MAX_TORI, "offset %g: the centre ray meets the sphere",
                     offsets[k]);
        cr_expect_eq(c.shaky[0], k == 0, "offset %g: shaky %d", offsets[k], c.shaky[0]);
        bt_aacentre_free(&c);
    }
}

/* ---- the exact pass does not depend on how the frame is cut ----------- */

/* One frame of scene q at aa, with its domain cut into `cuts` tiles (theta
 * slices or row bands, render.h) sampled into one buffer, and shaded in
 * `bands` bands of rows, each only reading the others' rows as its
 * neighbours: the server's way, in one process. */
static void cut_frame(const bt_scene *s, uint32_t cuts, uint32_t bands, uint8_t *rgb, float *depth,
                      float *alpha, float *lin)
{
    bt_view v;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_view_init(&v, s, NULL, err), 0, "%s", err);
    size_t n = (size_t)v.width * v.height;
    bt_zbuf zb = {malloc(n * sizeof(uint64_t)), v.width, v.height};
    cr_assert(zb.px);
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
    uint32_t nu, nv;
    bt_domain(&v, &nu, &nv);
    bt_stats st;
    bt_stats_init(&st);
    for (uint32_t c = 0; c < cuts; c++) {
        bt_tile t = {nu * c / cuts, nu * (c + 1) / cuts, 0, nv};
        cr_assert_eq(bt_render_tile(&v, &t, &zb, &st, err), 0, "%s", err);
    }
    bt_shade_out o = {rgb, depth, alpha, lin};
    for (uint32_t b = 0; b < bands; b++) {
        bt_rect r = {0, (int32_t)(v.height * b / bands), (int32_t)v.width,
                     (int32_t)(v.height * (b + 1) / bands)};
        bt_shade_region_ex(&v, &zb, r, bt_rect_clip(st.bbox, r), NULL, &o);
    }
    free(zb.px);
}

Test(aa, frames_do_not_depend_on_tiles_or_bands, .timeout = 300)
{
    load_cases();
    static const uint32_t aas[] = {1, 4, 8};
    for (uint32_t q = 0; q < ncases; q += 3)
        for (size_t a = 0; a < sizeof aas / sizeof aas[0]; a++) {
            bt_scene s = cases[q].s;
            s.aa = aas[a];
            size_t n = (size_t)s.cam.width * s.cam.height;
            uint8_t *rgb1 = malloc(3 * n), *rgb2 = malloc(3 * n);
            float *d1 = malloc(n * 4), *d2 = malloc(n * 4), *a1 = malloc(n * 4), *a2 = malloc(n * 4);
            float *l1 = malloc(12 * n), *l2 = malloc(12 * n);
            cut_frame(&s, 1, 1, rgb1, d1, a1, l1);
            cut_frame(&s, 7, 5, rgb2, d2, a2, l2);
            cr_expect_eq(memcmp(rgb1, rgb2, 3 * n), 0, "%s aa %u: RGB differs", cases[q].name,
                         s.aa);
            cr_expect_eq(memcmp(d1, d2, 4 * n), 0, "%s aa %u: depth differs", cases[q].name, s.aa);
            cr_expect_eq(memcmp(a1, a2, 4 * n), 0, "%s aa %u: alpha differs", cases[q].name, s.aa);
            cr_expect_eq(memcmp(l1, l2, 12 * n), 0, "%s aa %u: linear differs", cases[q].name,
                         s.aa);
            /* the frame's own renderer agrees too */
            bt_frame f;
            char err[BT_ERR_LEN];
            cr_assert_eq(bt_render_frame(&s, NULL, &f, err), 0, "%s", err);
            cr_expect_eq(memcmp(f.rgb, rgb1, 3 * n), 0, "%s aa %u: bt_render_frame differs",
                         cases[q].name, s.aa);
            bt_frame_free(&f);
            free(rgb1), free(rgb2), free(d1), free(d2), free(a1), free(a2), free(l1), free(l2);
        }
}

/* ---- the camera matrices written into EXR files ------------------------ */

/* Every pixel centre the analytic method hits maps back to itself through
 * worldToNDC, and lies at its depth in front of the camera through
 * worldToCamera (OpenEXR's row-vector convention, view.h). */
Test(aa, exr_camera_matrices_map_hits_to_their_pixels)
{
    load_cases();
    for (uint32_t q = 0; q < ncases; q += 4) {
        bt_scene s = cases[q].s;
        s.method = BT_METHOD_ANALYTIC;
        bt_view v;
        char err[BT_ERR_LEN];
        cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "%s", err);
        float c[16], n[16];
        bt_view_exr_matrices(&v, c, n);
        bt_frame f;
        cr_assert_eq(bt_render_frame(&s, NULL, &f, err), 0, "%s", err);
        uint32_t checked = 0;
        double worst = 0;
        for (uint32_t j = 0; j < v.height; j++)
            for (uint32_t i = 0; i < v.width; i++) {
                float d = f.depth[(size_t)j * v.width + i];
                if (!isfinite(d))
                    continue;
                bt_vec3 p = v3_add(v.eye, v3_scale(bt_view_ray(&v, i, j), d));
                double h[4] = {p.x, p.y, p.z, 1.0}, cam[4] = {0}, ndc[4] = {0};
                for (int b = 0; b < 4; b++)
                    for (int a = 0; a < 4; a++) {
                        cam[b] += h[a] * c[4 * a + b];
                        ndc[b] += h[a] * n[4 * a + b];
                    }
                cr_assert_gt(cam[2], 0.0, "%s (%u,%u): behind the camera", cases[q].name, i, j);
                double len = sqrt(cam[0] * cam[0] + cam[1] * cam[1] + cam[2] * cam[2]);
                cr_assert_lt(fabs(len - d), 1e-4 * d + 1e-4, "%s (%u,%u): camera distance %g, depth %g",
                             cases[q].name, i, j, len, (double)d);
                double sx = ndc[0] / ndc[3] * v.width, sy = ndc[1] / ndc[3] * v.height;
                double e = fmax(fabs(sx - (i + 0.5)), fabs(sy - (j + 0.5)));
                worst = fmax(worst, e);
                checked++;
            }
        cr_assert_gt(checked, 100, "%s: only %u pixels hit", cases[q].name, checked);
        cr_expect_lt(worst, 1e-2, "%s: worldToNDC misses the pixel centre by %g pixels",
                     cases[q].name, worst);
        bt_frame_free(&f);
    }
}

/* ---- exact silhouettes at full sizes ----------------------------------- */

/* The same judgement as silhouettes_exact_at_aa1 on scenes of every kind
 * at 1920x1080 and one at 3840x2160: the edge rules are stated in pixels,
 * and a tube many pixels thick grazes differently from one a few wide. */
Test(aa, silhouettes_exact_at_full_size, .timeout = 600)
{
    load_cases();
    static const struct { uint32_t q; uint32_t w, h; } big[] = {
        {0, 1920, 1080}, {3, 1920, 1080}, {12, 1920, 1080}, {17, 1920, 1080}, {20, 3840, 2160},
    };
    uint64_t wrong = 0, inside = 0;
    for (size_t k = 0; k < sizeof big / sizeof big[0]; k++) {
        uint32_t q = big[k].q < ncases ? big[k].q : ncases - 1;
        bt_scene s = cases[q].s;
        s.cam.width = big[k].w;
        s.cam.height = big[k].h;
        s.method = BT_METHOD_BACKTRACE;
        char err[BT_ERR_LEN] = "";
        bt_aacentre c;
        cr_assert_eq(bt_aacentre_make(&s, BT_AA_SHAKE_PX, &c, err), 0, "%s: %s", cases[q].name,
                     err);
        bt_frame f;
        cr_assert_eq(bt_render_frame(&s, NULL, &f, err), 0, "%s: %s", cases[q].name, err);
        bt_aa_wrong w;
        bt_aa_count_wrong(f.rgb, &c, &w);
        fprintf(stderr, "test_aa: silhouettes %-22s %ux%u backtrace inside %llu excluded %llu "
                        "wrong %llu first (%d, %d)\n",
                cases[q].name, s.cam.width, s.cam.height, (unsigned long long)w.inside,
                (unsigned long long)w.excluded, (unsigned long long)w.wrong, w.first_x,
                w.first_y);
        cr_expect_leq(w.excluded * 1000, w.inside, "%s: %llu of %llu excluded", cases[q].name,
                      (unsigned long long)w.excluded, (unsigned long long)w.inside);
        wrong += w.wrong;
        inside += w.inside;
        bt_frame_free(&f);
        bt_aacentre_free(&c);
    }
    cr_expect_gt(inside, 1000000, "only %llu pixels inside", (unsigned long long)inside);
    cr_expect_eq(wrong, 0, "%llu wrong pixels at full size", (unsigned long long)wrong);
}
