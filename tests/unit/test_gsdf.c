/* test_gsdf.c - scenes of several objects (worker/gsdf.c).
 *
 *   pov:     chain links (interlocked tori) with a sphere and a plane, and a
 *            three-link chain, against POV-Ray: the object each pixel shows
 *            (POV-Ray's flat per-object grey) is the same everywhere except
 *            where two surfaces lie within two pixel footprints of each
 *            other along the ray (none in these scenes, counted anyway);
 *            colours within 2 levels there for analytic; for backtrace the
 *            same object away from the silhouette band of every object;
 *   holes:   backtrace and paper against analytic on multi-torus scenes: no
 *            pixel where analytic's nearest object is missing and something
 *            farther shows through;
 *   tiling:  any tiling of the combined domain gives identical entries, also
 *            on random scenes of up to 16 + 16 objects for every method;
 *   limits:  counts and per-object fields are refused with their names.
 */
#include <criterion/criterion.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tests/lib/chain.h"
#include "tests/lib/pov.h"
#include "tests/lib/refcmp.h"
#include "worker/render.h"

/* ---------------------------------------------------------------- scenes */

#define chain bt_test_chain

/* -------------------------------------------------------------- helpers */

typedef struct rendered {
    bt_view v;
    bt_zbuf zb;
    uint8_t *rgb;
    float *depth;
} rendered;

static rendered render(const bt_scene *s)
{
    rendered r;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_view_init(&r.v, s, NULL, err), 0, "view: %s", err);
    size_t n = (size_t)r.v.width * r.v.height;
    r.zb = (bt_zbuf){malloc(n * sizeof(uint64_t)), r.v.width, r.v.height};
    r.rgb = malloc(3 * n);
    r.depth = malloc(n * sizeof(float));
    cr_assert(r.zb.px && r.rgb && r.depth);
    bt_zbuf_clear(&r.zb, bt_zbuf_full(&r.zb));
    bt_tile t = {0, 0, 0, 0};
    bt_domain(&r.v, &t.u1, &t.v1);
    bt_stats st;
    bt_stats_init(&st);
    cr_assert_eq(bt_render_tile(&r.v, &t, &r.zb, &st, err), 0, "render: %s", err);
    bt_shade(&r.v, &r.zb, 0, r.v.height, r.rgb, r.depth);
    return r;
}

static void rendered_free(rendered *r)
{
    free(r->zb.px);
    free(r->rgb);
    free(r->depth);
}

static int obj_at(const rendered *r, size_t k)
{
    return r->zb.px[k] == BT_Z_EMPTY ? -1 : (int)bt_z_obj(r->zb.px[k]);
}

/* Depth along the centre ray of each pixel to every object (the tori from
 * single-torus analytic frames, spheres and planes in closed form here),
 * and per pixel whether the two nearest hits of different objects lie within
 * two pixel footprints of each other: there, which one is in front is not
 * a fair question at this precision. */
static uint8_t *near_ties(const bt_scene *s, uint64_t *count)
{
    bt_view v;
    cr_assert_eq(bt_view_init(&v, s, NULL, NULL), 0);
    size_t n = (size_t)v.width * v.height;
    uint32_t nobj = bt_scene_ntori(s) + s->nspheres + s->nplanes;
    float *d = malloc(n * nobj * sizeof(float));
    uint8_t *tie = calloc(n, 1);
    cr_assert(d && tie);
    for (uint32_t k = 0; k < bt_scene_ntori(s); k++) {
        bt_scene one = *s;
        one.torus = s->tori[k];
        one.more_tori = one.nspheres = one.nplanes = 0;
        one.method = BT_METHOD_ANALYTIC;
        bt_frame f;
        char err[BT_ERR_LEN];
        cr_assert_eq(bt_render_frame(&one, NULL, &f, err), 0, "%s", err);
        for (size_t p = 0; p < n; p++)
            d[p * nobj + k] = f.depth[p];
        bt_frame_free(&f);
    }
    for (uint32_t j = 0; j < v.height; j++)
        for (uint32_t i = 0; i < v.width; i++) {
            size_t p = (size_t)j * v.width + i;
            bt_vec3 dir = bt_view_ray(&v, i, j);
            for (uint32_t k = 0; k < s->nspheres + s->nplanes; k++) {
                double t = INFINITY;
                if (k < s->nspheres) {
                    const bt_sphere *sp = &s->spheres[k];
                    bt_vec3 oc = v3_sub(v.eye, sp->center);
                    double b = v3_dot(oc, dir), c = v3_dot(oc, oc) - sp->radius * sp->radius;
                    if (b * b - c >= 0)
                        t = -b - sqrt(b * b - c) > 0 ? -b - sqrt(b * b - c) : -b + sqrt(b * b - c);
                } else {
                    const bt_plane *pl = &s->planes[k - s->nspheres];
                    t = v3_dot(pl->normal, v3_sub(pl->point, v.eye)) / v3_dot(pl->normal, dir);
                }
                d[p * nobj + bt_scene_ntori(s) + k] = t > 0 ? (float)t : INFINITY;
            }
            float a = INFINITY, b = INFINITY;
            for (uint32_t k = 0; k < nobj; k++) {
                float x = d[p * nobj + k];
                if (x < a) {
                    b = a;
                    a = x;
                } else if (x < b) {
                    b = x;
                }
            }
            if (isfinite(b) && b - a < 2.0 * a / v.focal) {
                tie[p] = 1;
                (*count)++;
            }
        }
    free(d);
    return tie;
}

/* ------------------------------------------------------- against POV-Ray */

static void pov_ok(const bt_scene *s, bt_pov_mode mode, bt_image *im)
{
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_pov_render(s, mode, 120.0, im, err), 0, "POV-Ray: %s", err);
}

/* The zbuf index the object of POV id image `ids` at pixel k shows. */
static int pov_obj(const bt_scene *s, const bt_image *ids, size_t k)
{
    int id = bt_pov_id(ids->rgb + 3 * k);
    uint32_t nt = bt_scene_ntori(s);
    /* POV's grey counts spheres and planes from BT_MAX_TORI, as zbuf does */
    if (id >= 0 && (uint32_t)id >= nt && id < BT_MAX_TORI)
        return -2; /* a grey no object has */
    return id;
}

/* Whether pixel (i, j) and its 8 neighbours all show the same object in ids. */
static int interior(const bt_scene *s, const bt_image *ids, uint32_t i, uint32_t j)
{
    int o = pov_obj(s, ids, (size_t)j * ids->width + i);
    for (int dj = -1; dj <= 1; dj++)
        for (int di = -1; di <= 1; di++) {
            long x = (long)i + di, y = (long)j + dj;
            if (x < 0 || y < 0 || x >= (long)ids->width || y >= (long)ids->height)
                return 0;
            if (pov_obj(s, ids, (size_t)y * ids->width + (size_t)x) != o)
                return 0;
        }
    return 1;
}

static void compare_with_pov(const char *name, bt_scene s, bt_method m)
{
    if (!bt_pov_available())
        cr_skip_test("povray is not on PATH");
    s.method = m;
    rendered r = render(&s);
    bt_image ids, shaded;
    pov_ok(&s, BT_POV_IDS, &ids);
    pov_ok(&s, BT_POV_SHADED, &shaded);
    uint64_t ties = 0;
    uint8_t *tie = near_ties(&s, &ties);

    uint64_t judged = 0, obj_diff = 0, colour_bad = 0, objs_seen = 0;
    int max_dc = 0, seen[32] = {0};
    long first = -1;
    for (uint32_t j = 0; j < r.v.height; j++)
        for (uint32_t i = 0; i < r.v.width; i++) {
            size_t k = (size_t)j * r.v.width + i;
            int theirs = pov_obj(&s, &ids, k), ours = obj_at(&r, k);
            cr_assert_neq(theirs, -2, "%s: POV grey %d at (%u, %u) is no object", name,
                          ids.rgb[3 * k], i, j);
            if (theirs >= 0 && !seen[theirs]++)
                objs_seen++;
            /* analytic casts POV's rays: judged everywhere but at near ties;
             * backtrace's samples are not at pixel centres: judged away from
             * every silhouette and occlusion edge */
            if (tie[k] || (m != BT_METHOD_ANALYTIC && !interior(&s, &ids, i, j)))
                continue;
            judged++;
            if (ours != theirs && obj_diff++ == 0)
                first = (long)k;
            if (m != BT_METHOD_ANALYTIC)
                continue;
            int worst = 0;
            for (int ch = 0; ch < 3; ch++) {
                int dc = abs((int)r.rgb[3 * k + ch] - (int)shaded.rgb[3 * k + ch]);
                worst = dc > worst ? dc : worst;
            }
            max_dc = worst > max_dc ? worst : max_dc;
            colour_bad += worst > 2;
        }
    uint32_t nobj = bt_scene_ntori(&s) + s.nspheres + s.nplanes;
    cr_log_info("pov %-10s %-9s %ux%u: %u objects, %llu seen, %llu pixels judged, near ties "
                "%llu, object differences %llu, max colour difference %d",
                name, bt_method_name(m), r.v.width, r.v.height, nobj,
                (unsigned long long)objs_seen, (unsigned long long)judged,
                (unsigned long long)ties, (unsigned long long)obj_diff, max_dc);
    cr_assert_eq(objs_seen, nobj, "%s: POV-Ray shows %llu of the %u objects: a bad view", name,
                 (unsigned long long)objs_seen, nobj);
    cr_assert_eq(obj_diff, 0, "%s/%s: %llu pixels show another object (first at %ld,%ld)", name,
                 bt_method_name(m), (unsigned long long)obj_diff,
                 first < 0 ? -1 : first % (long)r.v.width, first < 0 ? -1 : first / (long)r.v.width);
    cr_assert_eq(colour_bad, 0, "%s: %llu pixels differ by more than 2 levels (max %d)", name,
                 (unsigned long long)colour_bad, max_dc);
    free(tie);
    bt_image_free(&ids);
    bt_image_free(&shaded);
    rendered_free(&r);
}

Test(pov, two_links_sphere_plane_analytic, .timeout = 240)
{
    compare_with_pov("2 links", chain(2, 1, 320, 200), BT_METHOD_ANALYTIC);
}
Test(pov, three_link_chain_analytic, .timeout = 240)
{
    compare_with_pov("3 links", chain(3, 0, 320, 200), BT_METHOD_ANALYTIC);
}
Test(pov, two_links_sphere_plane_backtrace, .timeout = 240)
{
    compare_with_pov("2 links", chain(2, 1, 320, 200), BT_METHOD_BACKTRACE);
}
Test(pov, three_link_chain_backtrace, .timeout = 240)
{
    compare_with_pov("3 links", chain(3, 0, 320, 200), BT_METHOD_BACKTRACE);
}

/* ------------------------------------------------------------ holes */

/* Pixels where the reference's nearest object is missing from m's entry and
 * something farther (or nothing) shows instead. */
static uint64_t object_holes(const rendered *m, const rendered *ref)
{
    uint64_t holes = 0;
    for (size_t k = 0; k < (size_t)ref->v.width * ref->v.height; k++) {
        uint64_t a = m->zb.px[k], b = ref->zb.px[k];
        if (b == BT_Z_EMPTY || (a != BT_Z_EMPTY && bt_z_obj(a) == bt_z_obj(b)))
            continue;
        /* another object nearer than the reference's (within the 4% a
         * sample's depth may differ from the centre ray's) is no hole */
        if (a != BT_Z_EMPTY && bt_z_depth(a) <= 1.04f * bt_z_depth(b))
            continue;
        holes++;
    }
    return holes;
}

static void holes_on(const char *name, bt_scene s, bt_method m)
{
    s.method = BT_METHOD_ANALYTIC;
    rendered ref = render(&s);
    s.method = m;
    rendered got = render(&s);
    uint64_t holes = object_holes(&got, &ref), cov = 0;
    for (size_t k = 0; k < (size_t)ref.v.width * ref.v.height; k++)
        cov += ref.zb.px[k] != BT_Z_EMPTY;
    cr_log_info("holes %-18s %-9s: %llu covered, %llu holes", name, bt_method_name(m),
                (unsigned long long)cov, (unsigned long long)holes);
    cr_expect_gt(cov, (uint64_t)ref.v.width * ref.v.height / 10, "%s: the scene misses the view",
                 name);
    cr_expect_eq(holes, 0, "%s/%s: %llu holes", name, bt_method_name(m), (unsigned long long)holes);
    /* coverage holes too, as test_holes counts them */
    bt_frame fm = {got.v.width, got.v.height, got.rgb, got.depth, {0}};
    bt_frame fr = {ref.v.width, ref.v.height, ref.rgb, ref.depth, {0}};
    bt_cmp c;
    bt_cmp_frames(&fm, &fr, &c);
    cr_expect_eq(c.holes, 0, "%s/%s: %llu coverage holes", name, bt_method_name(m),
                 (unsigned long long)c.holes);
    rendered_free(&got);
    rendered_free(&ref);
}

static bt_scene sixteen_tori(void)
{
    bt_scene s = chain(2, 0, 480, 320);
    s.cam.eye = v3(0, -14, 9);
    s.cam.target = v3(0, 0, 0);
    for (uint32_t k = 0; k < BT_MAX_TORI; k++) {
        double a = 2 * M_PI * k / BT_MAX_TORI;
        bt_torus t = {v3(5 * cos(a), 5 * sin(a), 0), k % 2 ? v3(-sin(a), cos(a), 0) : v3(0, 0, 1),
                      1.2, 0.3, {(uint8_t)(100 + 9 * k), 200, 150}};
        s.tori[k] = t;
    }
    s.more_tori = BT_MAX_TORI - 1;
    return s;
}

Test(holes, backtrace_multi_torus, .timeout = 240)
{
    holes_on("2 links + prims", chain(2, 1, 400, 250), BT_METHOD_BACKTRACE);
    holes_on("3 links", chain(3, 0, 640, 400), BT_METHOD_BACKTRACE);
    holes_on("16-link ring", sixteen_tori(), BT_METHOD_BACKTRACE);
}

Test(holes, paper_multi_torus, .timeout = 600)
{
    holes_on("2 links + prims", chain(2, 1, 400, 250), BT_METHOD_PAPER);
    holes_on("3 links", chain(3, 0, 320, 200), BT_METHOD_PAPER);
    holes_on("16-link ring", sixteen_tori(), BT_METHOD_PAPER);
}

/* ------------------------------------------------------------ tiling */

static void check_tiling(bt_scene s, bt_method m)
{
    s.method = m;
    rendered whole = render(&s);
    uint32_t nu, nv;
    bt_domain(&whole.v, &nu, &nv);
    uint32_t ntori = bt_scene_ntori(&s), one_nu, one_nv;
    bt_view v0;
    bt_view_torus(&whole.v, 0, &v0);
    bt_method_domain(&v0, &one_nu, &one_nv);
    if (!bt_scene_single(&s))
        cr_assert_gt(nu, one_nu, "the domain holds more than the first torus");
    size_t n = (size_t)whole.v.width * whole.v.height;
    bt_zbuf part = {malloc(n * sizeof(uint64_t)), whole.v.width, whole.v.height};
    bt_zbuf tmp = {malloc(n * sizeof(uint64_t)), whole.v.width, whole.v.height};
    cr_assert(part.px && tmp.px);
    /* awkward tile shapes, straddling the sections' borders */
    uint32_t shapes[3][2] = {{7, 5}, {nu / 3 + 1, nv / 2 + 1}, {1, nv}};
    for (int q = 0; q < 3; q++) {
        bt_zbuf_clear(&part, bt_zbuf_full(&part));
        bt_zbuf_clear(&tmp, bt_zbuf_full(&tmp));
        for (uint32_t u = 0; u < nu; u += shapes[q][0])
            for (uint32_t w = 0; w < nv; w += shapes[q][1]) {
                bt_tile t = {u, u + shapes[q][0] > nu ? nu : u + shapes[q][0], w,
                             w + shapes[q][1] > nv ? nv : w + shapes[q][1]};
                bt_stats st;
                bt_stats_init(&st);
                char err[BT_ERR_LEN];
                cr_assert_eq(bt_render_tile(&whole.v, &t, &tmp, &st, err), 0, "%s", err);
                bt_zbuf_merge(&part, &tmp, st.bbox);
                bt_zbuf_clear(&tmp, st.bbox);
            }
        cr_assert_eq(memcmp(part.px, whole.zb.px, n * sizeof(uint64_t)), 0,
                     "%s, %u tori: tiles of %ux%u differ from the whole", bt_method_name(m),
                     ntori, shapes[q][0], shapes[q][1]);
    }
    free(part.px);
    free(tmp.px);
    rendered_free(&whole);
}

Test(tiling, multi_object_bit_identical, .timeout = 240)
{
    check_tiling(chain(2, 1, 200, 130), BT_METHOD_BACKTRACE);
    check_tiling(chain(3, 1, 200, 130), BT_METHOD_PAPER);
    check_tiling(chain(3, 1, 160, 100), BT_METHOD_ANALYTIC);
    check_tiling(chain(2, 1, 160, 100), BT_METHOD_MARCH);
}

/* Every object shows, in its own colour: the shading picks the object. */
Test(shade, each_object_its_colour)
{
    bt_scene s = chain(2, 1, 200, 130);
    s.method = BT_METHOD_ANALYTIC;
    rendered r = render(&s);
    int found[4] = {0};
    const uint8_t *cols[4] = {s.tori[0].color, s.tori[1].color, s.spheres[0].color,
                              s.planes[0].color};
    for (size_t k = 0; k < (size_t)r.v.width * r.v.height; k++) {
        int o = obj_at(&r, k);
        if (o < 0)
            continue;
        int slot = o < BT_MAX_TORI ? o : 2 + (o - BT_MAX_TORI);
        cr_assert(slot < 4, "object %d", o);
        found[slot]++;
        /* each channel is the object's colour times one Lambert factor */
        const uint8_t *c = cols[slot], *p = r.rgb + 3 * k;
        double f = (double)p[0] / c[0];
        for (int ch = 1; ch < 3; ch++)
            /* both bytes rounded: half a level each, the first scaled */
            cr_assert(fabs(p[ch] - f * c[ch]) <= 0.5 + 0.5 * c[ch] / c[0] + 1e-9, "pixel %zu of object %d: colour %u %u %u",
                      k, o, p[0], p[1], p[2]);
    }
    for (int q = 0; q < 4; q++)
        cr_expect_gt(found[q], 50, "object slot %d shows in %d pixels", q, found[q]);
    rendered_free(&r);
}

/* ------------------------------------------------------------ limits */

static void expect_refused(const bt_scene *s, const char *prefix)
{
    char err[BT_ERR_LEN] = "";
    cr_expect_eq(bt_scene_validate(s, NULL, err), -1, "accepted, expected \"%s...\"", prefix);
    cr_expect(strncmp(err, prefix, strlen(prefix)) == 0, "message \"%s\" should start \"%s\"",
              err, prefix);
}

Test(limits, counts_and_fields_named)
{
    bt_scene s = sixteen_tori();
    char err[BT_ERR_LEN] = "";
    cr_expect_eq(bt_scene_validate(&s, NULL, err), 0, "16 tori: %s", err);
    s.more_tori = BT_MAX_TORI; /* 17 */
    expect_refused(&s, "tori: a scene holds 1..16 tori, got 17");
    s.more_tori = UINT32_MAX; /* no wrap-around to 0 */
    expect_refused(&s, "tori: a scene holds 1..16 tori, got 4294967296");
    s.more_tori = 0;
    s.nspheres = UINT32_MAX;
    s.nplanes = 2; /* the sum must not wrap to 1 */
    expect_refused(&s, "spheres:");

    s = chain(2, 1, 64, 64);
    s.nspheres = 9;
    s.nplanes = 8;
    for (uint32_t k = 0; k < 9; k++)
        s.spheres[k] = s.spheres[0];
    for (uint32_t k = 0; k < 8; k++)
        s.planes[k] = s.planes[0];
    expect_refused(&s, "spheres: a scene holds at most 16 spheres and planes together");
    s.nplanes = 7;
    cr_expect_eq(bt_scene_validate(&s, NULL, err), 0, "9 + 7: %s", err);

    s = chain(3, 1, 64, 64);
    s.more_tori = 3;
    s.tori[3] = s.tori[0];
    s.tori[3].r = -1;
    expect_refused(&s, "torus[3].r:");
    s.tori[3].r = 0.4;
    s.tori[3].axis = v3(0, 0, 0);
    expect_refused(&s, "torus[3].axis:");
    s.tori[3].axis = v3(0, 0, 1);
    s.tori[2].center.y = NAN;
    expect_refused(&s, "torus[2].center:");
    s.tori[2].center.y = 0;
    s.spheres[0].radius = 0;
    expect_refused(&s, "sphere[0].radius:");
    s.spheres[0].radius = 1;
    s.planes[0].normal = v3(0, 0, 0);
    expect_refused(&s, "plane[0].normal:");
    s.planes[0].normal = v3(0, 0, 1);
    s.planes[0].point.x = 1e300;
    expect_refused(&s, "plane[0].point:");
    s.planes[0].point.x = 0;
    cr_expect_eq(bt_scene_validate(&s, NULL, err), 0, "repaired: %s", err);
    /* the first torus keeps its short names */
    s.torus.R = 0;
    expect_refused(&s, "R:");
}

/* One torus alone: the domain and the entries are the method's own. */
Test(limits, single_torus_unchanged)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = 160;
    s.cam.height = 100;
    bt_view v;
    cr_assert_eq(bt_view_init(&v, &s, NULL, NULL), 0);
    uint32_t a, b, c, d;
    bt_domain(&v, &a, &b);
    bt_method_domain(&v, &c, &d);
    cr_expect(a == c && b == d);
    cr_expect_eq(v.zobj, 0u);
}

/* ------------------------------------------------------- random scenes */

static uint64_t rs_seed = 0x2545f4914f6cdd1dull;
static double rs_u(double lo, double hi)
{
    rs_seed = rs_seed * 6364136223846793005ull + 1442695040888963407ull;
    return lo + (hi - lo) * (double)(rs_seed >> 11) / 9007199254740992.0;
}
static bt_vec3 rs_vec(double a) { return v3(rs_u(-a, a), rs_u(-a, a), rs_u(-a, a)); }

/* Up to 16 tori and 16 spheres and planes anywhere within 7.5 of the origin,
 * seen from 12..20 away: every method, any tiling the same entries, and a
 * shading without NaN that bt_shade and bt_shade_region agree on. */
Test(tiling, random_scenes_every_method, .timeout = 300)
{
    int busy = 0, seen[32] = {0}; /* scenes that show something; objects shown */
    for (int q = 0; q < 24; q++) {
        bt_scene s;
        bt_scene_default(&s);
        s.cam.width = 36;
        s.cam.height = 24;
        bt_vec3 dir = rs_vec(1);
        if (v3_len(dir) < 0.1)
            dir = v3(0, -1, 0.3);
        s.cam.eye = v3_scale(v3_norm(dir), rs_u(12, 20));
        s.cam.target = rs_vec(1);
        s.cam.up = v3(0.1, 0.2, 1);
        s.cam.fov_deg = rs_u(20, 80);
        s.light = rs_vec(15);
        s.more_tori = (uint32_t)rs_u(0, BT_MAX_TORI - 0.01);
        for (uint32_t k = 0; k <= s.more_tori; k++) {
            bt_torus t = {rs_vec(4), rs_vec(1), rs_u(0.2, 2), rs_u(0.05, 1.5), {(uint8_t)(k * 15), 90, 200}};
            if (v3_len(t.axis) < 0.05)
                t.axis = v3(0, 0, 1);
            s.tori[k] = t;
        }
        s.nspheres = (uint32_t)rs_u(0, 8.99);
        s.nplanes = (uint32_t)rs_u(0, BT_MAX_PRIMS - s.nspheres + 0.99);
        for (uint32_t k = 0; k < s.nspheres; k++)
            s.spheres[k] = (bt_sphere){rs_vec(5), rs_u(0.1, 2.5), {200, (uint8_t)(k * 20), 40}};
        for (uint32_t k = 0; k < s.nplanes; k++) {
            bt_vec3 n = rs_vec(1);
            s.planes[k] = (bt_plane){rs_vec(6), v3_len(n) < 0.05 ? v3(0, 0, 1) : n, {60, 60, (uint8_t)(k * 12)}};
        }
        char err[BT_ERR_LEN] = "";
        cr_assert_eq(bt_scene_validate(&s, NULL, err), 0, "scene %d: %s", q, err);
        for (int m = 0; m < BT_METHOD_COUNT; m++) {
            /* these two render only the paper's PLC view, not a random one
             * (test_sampling.c) */
            if (m == BT_METHOD_CONSTGRID || m == BT_METHOD_ITERATIVE)
                continue;
            s.method = (bt_method)m;
            rendered r = render(&s);
            size_t n = (size_t)r.v.width * r.v.height, cov = 0;
            for (size_t k = 0; k < n && m == BT_METHOD_ANALYTIC; k++)
                if (obj_at(&r, k) >= 0) {
                    cov++;
                    seen[obj_at(&r, k)] = 1;
                }
            busy += cov > n / 10;
            for (size_t k = 0; k < n; k++)
                cr_assert(!isnan(r.depth[k]) && (isinf(r.depth[k]) || r.depth[k] > 0),
                          "scene %d/%s: depth %g", q, bt_method_name(s.method), r.depth[k]);
            uint8_t *rgb2 = malloc(3 * n);
            float *d2 = malloc(n * sizeof(float));
            cr_assert(rgb2 && d2);
            bt_rect all = bt_zbuf_full(&r.zb);
            bt_shade_region(&r.v, &r.zb, all, all, rgb2, d2);
            cr_assert_eq(memcmp(rgb2, r.rgb, 3 * n), 0, "scene %d: shade_region differs", q);
            free(rgb2);
            free(d2);
            rendered_free(&r);
            check_tiling(s, s.method);
        }
    }
    int objs = 0;
    for (int k = 0; k < 32; k++)
        objs += seen[k];
    cr_log_info("random scenes: %d of 24 cover a tenth of the frame; %d object indices seen",
                busy, objs);
    cr_expect_geq(busy, 12, "the random scenes mostly miss the view");
    cr_expect_geq(objs, 24, "few objects ever show");
}
