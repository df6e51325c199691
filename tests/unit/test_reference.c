/* test_reference.c - the two per-pixel reference methods.
 *
 *   ray:      single rays with hits known in closed form (1x1 images, whose
 *             one centre ray is the view direction);
 *   pov:      analytic against POV-Ray 3.7 (tests/lib/pov.h): the same pixels
 *             covered, and colours within 2 levels per channel everywhere;
 *   march:    sphere tracing against analytic: no stray pixels and no holes
 *             away from the silhouette band, depth within a stated tolerance;
 *   domain:   tiling and statistics of the per-pixel work domain.
 */
#include <criterion/criterion.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "tests/lib/pov.h"
#include "worker/render.h"

/* ---------------------------------------------------------------- helpers */

static void render_ok(const bt_scene *s, bt_frame *f)
{
    char err[BT_ERR_LEN] = "";
    int rc = bt_render_frame(s, NULL, f, err);
    cr_assert_eq(rc, 0, "bt_render_frame(%s): %s", bt_method_name(s->method), err);
}

/* A 1x1 image looks along dir from eye: its only centre ray is dir itself. */
static bt_scene one_ray_scene(const bt_torus *t, bt_vec3 eye, bt_vec3 dir)
{
    bt_scene s;
    bt_scene_default(&s);
    s.torus = *t;
    s.cam.eye = eye;
    s.cam.target = v3_add(eye, dir);
    /* any up not parallel to dir */
    bt_vec3 u = fabs(dir.z) < 0.9 * v3_len(dir) ? v3(0, 0, 1) : v3(1, 0, 0);
    s.cam.up = u;
    s.cam.fov_deg = 1.0;
    s.cam.width = s.cam.height = 1;
    s.method = BT_METHOD_ANALYTIC;
    return s;
}

typedef struct ray_result {
    int hit;
    double t;      /* distance along the ray */
    uint32_t bits; /* (theta, phi) bits as stored */
    int inside;    /* the view's verdict on the eye */
} ray_result;

static ray_result cast(const bt_torus *t, bt_vec3 eye, bt_vec3 dir, bt_method m)
{
    bt_scene s = one_ray_scene(t, eye, dir);
    s.method = m;
    bt_view v;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "view: %s", err);
    uint64_t px = BT_Z_EMPTY;
    bt_zbuf zb = {&px, 1, 1};
    bt_tile tile = {0, 1, 0, 1};
    bt_stats st;
    bt_stats_init(&st);
    cr_assert_eq(bt_render_tile(&v, &tile, &zb, &st, err), 0, "tile: %s", err);
    ray_result r = {px != BT_Z_EMPTY, px != BT_Z_EMPTY ? bt_z_depth(px) : INFINITY,
                    (uint32_t)px, v.inside};
    cr_assert_eq(st.samples <= 1 && st.written == (uint64_t)r.hit, 1,
                 "stats: samples %llu written %llu for one ray", (unsigned long long)st.samples,
                 (unsigned long long)st.written);
    return r;
}

static bt_torus torus_at(bt_vec3 c, bt_vec3 axis, double R, double r)
{
    bt_torus t;
    memset(&t, 0, sizeof t);
    t.center = c;
    t.axis = axis;
    t.R = R;
    t.r = r;
    t.color[0] = 246;
    t.color[1] = 217;
    t.color[2] = 150;
    return t;
}

/* The point the stored (theta, phi) bits stand for (paper 2.1). */
static bt_vec3 bits_point(const bt_torus *t, uint32_t bits)
{
    bt_vec3 b1, b2, b3;
    bt_torus_basis(t, &b1, &b2, &b3);
    double th = (double)bt_z_theta(bits) / BT_THETA_SCALE, ph = (double)bt_z_phi(bits) / BT_PHI_SCALE;
    bt_vec3 u = v3_lin(b1, cos(th), b2, sin(th));
    return v3_add(t->center, v3_lin(u, t->R + t->r * cos(ph), b3, t->r * sin(ph)));
}

/* Depth is stored as float: allow its rounding and a little more. */
#define DEPTH_TOL(t) (4e-7 * (t) + 1e-9)

static void expect_hit(ray_result r, double t_expect, const char *what)
{
    cr_assert(r.hit, "%s: expected a hit at %.9g, got a miss", what, t_expect);
    cr_assert(fabs(r.t - t_expect) <= DEPTH_TOL(t_expect), "%s: hit at %.9g, expected %.9g", what,
              r.t, t_expect);
}

/* A general frame for the ray tests: tilted axis, centre off the origin. */
static bt_torus tilted(double R, double r)
{
    return torus_at(v3(0.7, -1.3, 0.4), v3(0.3, -0.5, 1.0), R, r);
}

/* ------------------------------------------------- single rays, analytic */

Test(ray, axis_through_the_hole_misses)
{
    bt_torus t = tilted(3.0, 0.5);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(&t, &b1, &b2, &b3);
    ray_result r = cast(&t, v3_lin(t.center, 1.0, b3, 10.0), v3_neg(b3), BT_METHOD_ANALYTIC);
    cr_assert(!r.hit, "the axis passes through the hole, got a hit at %g", r.t);
    /* from below, too, and parallel to the axis just inside the hole */
    r = cast(&t, v3_lin(t.center, 1.0, b3, -10.0), b3, BT_METHOD_ANALYTIC);
    cr_assert(!r.hit, "axis from below: hit at %g", r.t);
    bt_vec3 e = v3_add(v3_lin(t.center, 1.0, b1, 2.49), v3_scale(b3, 10.0));
    r = cast(&t, e, v3_neg(b3), BT_METHOD_ANALYTIC);
    cr_assert(!r.hit, "a ray 0.01 inside the hole's rim: hit at %g", r.t);
    e = v3_add(v3_lin(t.center, 1.0, b1, 2.51), v3_scale(b3, 10.0));
    r = cast(&t, e, v3_neg(b3), BT_METHOD_ANALYTIC);
    expect_hit(r, 10.0 - sqrt(0.25 - 0.49 * 0.49), "0.01 outside the rim");
}

Test(ray, along_b1_from_outside)
{
    bt_torus t = tilted(3.0, 0.5);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(&t, &b1, &b2, &b3);
    for (int k = 0; k < 4; k++) {
        /* along +-b1 and +-b2: every direction in the equator plane is alike */
        bt_vec3 a = k == 0 ? b1 : k == 1 ? v3_neg(b1) : k == 2 ? b2 : v3_neg(b2);
        double dist = 7.0 + k;
        ray_result r = cast(&t, v3_lin(t.center, 1.0, a, dist), v3_neg(a), BT_METHOD_ANALYTIC);
        expect_hit(r, dist - 3.5, "from outside along the equator");
        cr_assert(!r.inside);
        /* the stored point is the outermost point on that side */
        bt_vec3 p = bits_point(&t, r.bits), want = v3_lin(t.center, 1.0, a, 3.5);
        cr_assert(v3_len(v3_sub(p, want)) < 1e-3, "stored point off by %g",
                  v3_len(v3_sub(p, want)));
    }
    /* a far eye: the origin shift keeps the root precise */
    ray_result r = cast(&t, v3_lin(t.center, 1.0, b1, 1e4), v3_neg(b1), BT_METHOD_ANALYTIC);
    expect_hit(r, 1e4 - 3.5, "from 1e4 away");
}

Test(ray, eye_inside_the_tube)
{
    bt_torus t = tilted(3.0, 0.5);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(&t, &b1, &b2, &b3);
    bt_vec3 e = v3_lin(t.center, 1.0, b1, 3.0); /* on the core circle */
    /* every direction in the tube's cross-section plane meets the wall at r */
    for (int k = 0; k < 8; k++) {
        double a = k * M_PI / 4.0;
        bt_vec3 d = v3_lin(b1, cos(a), b3, sin(a));
        ray_result r = cast(&t, e, d, BT_METHOD_ANALYTIC);
        cr_assert(r.inside, "the view must know the eye is inside");
        expect_hit(r, 0.5, "from the tube centre");
    }
    /* along the tube (b2) the wall is where the core circle's chord leaves the
     * tube: |e + t b2| = distance from the ring, solve (sqrt(9 + t^2) - 3) = r */
    ray_result r = cast(&t, e, b2, BT_METHOD_ANALYTIC);
    double tw = sqrt(3.5 * 3.5 - 9.0);
    expect_hit(r, tw, "along the tube from inside");
}

Test(ray, horn_torus)
{
    bt_torus t = tilted(1.0, 1.0);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(&t, &b1, &b2, &b3);
    ray_result r = cast(&t, v3_lin(t.center, 1.0, b1, 6.0), v3_neg(b1), BT_METHOD_ANALYTIC);
    expect_hit(r, 4.0, "horn, along b1");
    /* parallel to the axis at distance delta: (delta^2 + z^2) = 2 R delta */
    const double deltas[] = {0.5, 0.1, 0.01};
    for (int k = 0; k < 3; k++) {
        double dl = deltas[k];
        bt_vec3 e = v3_add(v3_lin(t.center, 1.0, b1, dl), v3_scale(b3, 5.0));
        r = cast(&t, e, v3_neg(b3), BT_METHOD_ANALYTIC);
        expect_hit(r, 5.0 - sqrt(2.0 * dl - dl * dl), "horn, parallel to the axis");
    }
    /* The axis itself touches the surface only at the horn point, the centre,
     * where the quartic has a fourfold root, (s - 5)^4: rounding of 1e-15
     * moves such a root by 1e-15^(1/4), so only a few 1e-3 are meaningful. */
    r = cast(&t, v3_lin(t.center, 1.0, b3, 5.0), v3_neg(b3), BT_METHOD_ANALYTIC);
    cr_assert(r.hit && fabs(r.t - 5.0) < 5e-3, "horn axis: %s at %g (want 5)",
              r.hit ? "hit" : "miss", r.t);
}

Test(ray, spindle_torus)
{
    const double R = 1.0, rr = 2.0;
    bt_torus t = tilted(R, rr);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(&t, &b1, &b2, &b3);
    ray_result r = cast(&t, v3_lin(t.center, 1.0, b2, 8.0), v3_neg(b2), BT_METHOD_ANALYTIC);
    expect_hit(r, 5.0, "spindle, along b2");

    /* parallel to the axis at delta from it: the outer sheet (apple) is at
     * z = sqrt(r^2 - (R - delta)^2), the lemon at z = sqrt(r^2 - (R + delta)^2) */
    double dl = 0.4;
    double za = sqrt(rr * rr - (R - dl) * (R - dl)), zl = sqrt(rr * rr - (R + dl) * (R + dl));
    bt_vec3 e = v3_add(v3_lin(t.center, 1.0, b1, dl), v3_scale(b3, 6.0));
    r = cast(&t, e, v3_neg(b3), BT_METHOD_ANALYTIC);
    expect_hit(r, 6.0 - za, "spindle from outside: the outer sheet first");
    bt_vec3 want = v3_add(v3_lin(t.center, 1.0, b1, dl), v3_scale(b3, za));
    cr_assert(v3_len(v3_sub(bits_point(&t, r.bits), want)) < 1e-3, "apple point misplaced");

    /* an eye in the solid between the sheets sees the lemon first */
    double ze = 0.5 * (za + zl);
    e = v3_add(v3_lin(t.center, 1.0, b1, dl), v3_scale(b3, ze));
    r = cast(&t, e, v3_neg(b3), BT_METHOD_ANALYTIC);
    cr_assert(r.inside);
    expect_hit(r, ze - zl, "spindle, eye between the sheets, looking down");
    want = v3_add(v3_lin(t.center, 1.0, b1, dl), v3_scale(b3, zl));
    cr_assert(v3_len(v3_sub(bits_point(&t, r.bits), want)) < 1e-3,
              "lemon point misplaced by %g: the bits must name the lemon's tube circle",
              v3_len(v3_sub(bits_point(&t, r.bits), want)));
    /* looking up from there, the apple */
    r = cast(&t, e, b3, BT_METHOD_ANALYTIC);
    expect_hit(r, za - ze, "spindle, eye between the sheets, looking up");

    /* the axis meets both sheets at the tips, where the quartic only touches
     * zero (a double root): still a hit */
    r = cast(&t, v3_lin(t.center, 1.0, b3, 6.0), v3_neg(b3), BT_METHOD_ANALYTIC);
    expect_hit(r, 6.0 - sqrt(rr * rr - R * R), "spindle tip on the axis");
}

Test(ray, grazing_the_top)
{
    /* a ray tangent to the top of the tube: z = r exactly is the tangent plane
     * at the top circle, so just below it hits, just above misses */
    bt_torus t = tilted(3.0, 0.5);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(&t, &b1, &b2, &b3);
    double h = 0.5 - 1e-6;
    bt_vec3 e = v3_add(v3_lin(t.center, 1.0, b1, 3.0), v3_lin(b2, -10.0, b3, h));
    ray_result r = cast(&t, e, b2, BT_METHOD_ANALYTIC);
    /* first crossing at the tube: (sqrt(9 + y^2) - 3)^2 + h^2 = r^2 */
    double w = sqrt(0.25 - h * h), y = sqrt((3.0 + w) * (3.0 + w) - 9.0);
    expect_hit(r, 10.0 - y, "1e-6 below the top");
    e = v3_add(v3_lin(t.center, 1.0, b1, 3.0), v3_lin(b2, -10.0, b3, 0.5 + 1e-6));
    r = cast(&t, e, b2, BT_METHOD_ANALYTIC);
    cr_assert(!r.hit, "1e-6 above the top: hit at %g", r.t);
}

/* Random rays against an independent reference: sphere tracing in long
 * double of a distance bound to the whole zero set of the quartic, the outer
 * sheet and, for r > R, the lemon.  p is inside the lemon iff it is within r
 * of every point of the core circle, i.e. its farthest distance to it,
 * |(rho + R, z)|, is at most r; that minus r is 1-Lipschitz and zero on the
 * lemon, so min(|outer sdf|, |lemon bound|) never oversteps.  Rays whose
 * reference verdict is not clear-cut (passing within 1e-5 of the surface, or
 * crossing it at a near-tangent) are not judged; they must stay few. */
typedef long double ld;

static ld ref_dist(ld x, ld y, ld z, ld R, ld r)
{
    ld rho = sqrtl(x * x + y * y);
    ld outer = fabsl(sqrtl((rho - R) * (rho - R) + z * z) - r);
    if (r <= R)
        return outer;
    ld lemon = fabsl(sqrtl((rho + R) * (rho + R) + z * z) - r);
    return outer < lemon ? outer : lemon;
}

/* the sign of the implicit quartic f, in long double */
static int ref_sign(ld x, ld y, ld z, ld R, ld r)
{
    ld w = x * x + y * y + z * z + R * R - r * r;
    ld f = w * w - 4 * R * R * (x * x + y * y);
    return f > 0 ? 1 : f < 0 ? -1 : 0;
}

/* uniform in [0, 1), from a fixed 64-bit LCG: the same rays every run */
static double rnd(uint64_t *seed)
{
    *seed = *seed * 6364136223846793005ull + 1442695040888963407ull;
    return (double)(*seed >> 11) / 9007199254740992.0;
}

static bt_vec3 rnd_vec(uint64_t *seed)
{
    double x = rnd(seed) - 0.5, y = rnd(seed) - 0.5, z = rnd(seed) - 0.5;
    return v3(x, y, z);
}

Test(ray, random_rays_against_a_reference)
{
    uint64_t seed = 0x9e3779b97f4a7c15ull;
#define RND() rnd(&seed)
    int judged = 0, unclear = 0, hits = 0, inside = 0, bad = 0;
    const int N = 20000;
    for (int n = 0; n < N; n++) {
        double R = 0.5 + 2.5 * RND(), r = 0.1 + 2.4 * RND();
        if (n % 10 == 0)
            r = R; /* horn tori get their share */
        bt_vec3 axis = rnd_vec(&seed);
        if (v3_len(axis) < 1e-3)
            axis = v3(0, 0, 1);
        bt_torus t = torus_at(v3(0, 0, 0), axis, R, r);
        bt_vec3 b1, b2, b3;
        bt_torus_basis(&t, &b1, &b2, &b3);
        /* eyes from inside the tube out to 4 radii; aimed near the torus */
        double k = (n % 4 == 0) ? 0.3 : 4.0;
        bt_vec3 eye = v3_scale(rnd_vec(&seed), 2.0 * k * (R + r));
        if (n % 4 == 0)
            eye = v3_add(eye, v3_scale(b1, R)); /* near the core circle */
        bt_vec3 a = rnd_vec(&seed);
        bt_vec3 aim = v3_add(v3_lin(b1, a.x * 2.4 * (R + r), b2, a.y * 2.4 * (R + r)),
                             v3_scale(b3, a.z * 2.4 * r));
        bt_vec3 d = v3_sub(aim, eye);
        if (v3_len(d) < 1e-6)
            continue;
        d = v3_norm(d);
        ray_result got = cast(&t, eye, d, BT_METHOD_ANALYTIC);

        /* the reference, in the torus frame */
        ld ox = v3_dot(eye, b1), oy = v3_dot(eye, b2), oz = v3_dot(eye, b3);
        ld dx = v3_dot(d, b1), dy = v3_dot(d, b2), dz = v3_dot(d, b3);
        ld dl = sqrtl(dx * dx + dy * dy + dz * dz);
        dx /= dl, dy /= dl, dz /= dl;
        ld tt = 0, dmin = INFINITY, tmax = 4 * k * (R + r) + 4 * (R + r);
        int ref_hit = 0;
        for (int it = 0; it < 2000000 && tt < tmax; it++) {
            ld dd = ref_dist(ox + tt * dx, oy + tt * dy, oz + tt * dz, R, r);
            if (dd < 1e-13L * (R + r)) {
                ref_hit = 1;
                break;
            }
            if (dd < dmin)
                dmin = dd;
            tt += dd;
        }
        int clear;
        if (ref_hit) {
            /* clear-cut: f changes sign across the hit within 1e-5 */
            ld h = 1e-5L * (R + r);
            int sa = ref_sign(ox + (tt - h) * dx, oy + (tt - h) * dy, oz + (tt - h) * dz, R, r);
            int sb = ref_sign(ox + (tt + h) * dx, oy + (tt + h) * dy, oz + (tt + h) * dz, R, r);
            clear = sa != 0 && sb != 0 && sa != sb && tt > 2 * h;
        } else {
            clear = dmin > 1e-5L * (R + r);
        }
        if (!clear) {
            unclear++;
            continue;
        }
        judged++;
        hits += ref_hit;
        inside += got.inside;
        if (got.hit != ref_hit ||
            (ref_hit && fabs(got.t - (double)tt) > 1e-6 * (1.0 + (double)tt))) {
            if (bad++ < 5)
                cr_log_error("ray %d: R %g r %g eye (%g %g %g) d (%g %g %g): analytic %s %.9g, "
                             "reference %s %.9Lg",
                             n, R, r, eye.x, eye.y, eye.z, d.x, d.y, d.z,
                             got.hit ? "hit" : "miss", got.t, ref_hit ? "hit" : "miss", tt);
        }
    }
#undef RND
    cr_log_info("random rays: %d judged (%d hits, %d from inside), %d unclear, %d wrong", judged,
                hits, inside, unclear, bad);
    cr_assert_eq(bad, 0, "%d of %d random rays disagree with the reference", bad, judged);
    cr_assert(unclear * 50 < N, "too many unclear rays (%d) for the test to mean much", unclear);
    cr_assert(hits > judged / 4 && hits < judged * 9 / 10 && inside > 100,
              "the sample should mix hits (%d), misses and eyes inside (%d)", hits, inside);
}

/* ---------------------------------------------------- single rays, march */

Test(ray, march_known_hits)
{
    bt_torus t = tilted(3.0, 0.5);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(&t, &b1, &b2, &b3);
    /* The 1x1 view has a 1 degree fov: focal = 0.5 / tan(0.5 deg), so eps =
     * t * 0.5 / focal = 8.7e-3 t, and the march stops no more than eps / cos
     * (incidence) short of the surface, never past it. */
    const double k = 0.5 * tan(0.5 * M_PI / 180.0) / 0.5;
    /* 0.3 above the equator: the tube is at rho = 3 + 0.4, incidence cos 0.8 */
    bt_vec3 e = v3_add(v3_lin(t.center, 1.0, b1, 10.0), v3_scale(b3, 0.3));
    ray_result r = cast(&t, e, v3_neg(b1), BT_METHOD_MARCH);
    double want = 10.0 - 3.4;
    cr_assert(r.hit && r.t <= want + 1e-5 && r.t >= want - k * want / 0.8,
              "march along b1: %s at %.6g, want %.6g less at most %.3g", r.hit ? "hit" : "miss",
              r.t, want, k * want / 0.8);
    cr_assert(r.t < want - 1e-6, "%.9g: a march this coarse does not land on the surface", r.t);
    r = cast(&t, v3_lin(t.center, 1.0, b3, 10.0), v3_neg(b3), BT_METHOD_MARCH);
    cr_assert(!r.hit, "march through the hole: hit at %g", r.t);
    /* from inside the tube the march follows -sdf to the wall */
    r = cast(&t, v3_lin(t.center, 1.0, b1, 3.1), b3, BT_METHOD_MARCH);
    want = sqrt(0.25 - 0.01);
    cr_assert(r.hit && r.t <= want + 1e-5 && r.t >= want * (1.0 - 2.0 * k),
              "march from inside the tube: %s at %.6g, want %.6g", r.hit ? "hit" : "miss", r.t,
              want);
}

/* ------------------------------------------------------- against POV-Ray */

typedef struct pov_scene {
    const char *name;
    bt_vec3 eye, target, up;
    double fov;
    uint32_t w, h;
    bt_vec3 c, axis;
    double R, r;
    bt_vec3 light;
    /* holes march may leave away from the silhouette band (see march below) */
    uint64_t march_holes;
} pov_scene;

static const pov_scene pov_scenes[] = {
    /* the paper's figure 4.3 */
    {"fig4.3", {0, -8, 6}, {0, 0, 0}, {0, 0, 1}, 50, 320, 180, {0, 0, 0}, {0, 0, 1}, 3, 0.5,
     {0, 0, 10}, 0},
    /* tilted axis, centre off the origin, everything asymmetric: a mirrored
     * or flipped image could not match */
    {"tilted", {2, -7, 4}, {0.5, 0, 0}, {0, 0, 1}, 45, 240, 180, {0.8, -0.5, 0.4},
     {0.4, -0.3, 1.0}, 2.5, 0.7, {3, -2, 8}, 0},
    /* horn torus, r == R */
    {"horn", {1, -6, 4}, {0, 0, 0.2}, {0, 0, 1}, 50, 240, 180, {0, 0, 0}, {0.1, 0, 1}, 1.5, 1.5,
     {2, -3, 6}, 0},
    /* spindle torus, r > R, seen from slightly above the equator */
    {"spindle", {1.5, -6, 2}, {0, 0, 0}, {0, 0, 1}, 50, 240, 180, {0, 0.2, 0}, {0, -0.2, 1}, 1.0,
     1.6, {-2, -4, 5}, 0},
    /* close-up, grazing along the top of the tube.  Some rays here run
     * parallel to the tube about 3 eps above it for half a unit before they
     * dip in: plain sphere tracing needs up to 269 steps for them, the
     * over-relaxed march about 135; march.c's budget of 256 covers them (at
     * 128 it left 2 holes here). */
    {"grazing", {3.0, -1.2, 0.55}, {1.5, 2.6, 0.2}, {0, 0, 1}, 60, 320, 240, {0, 0, 0}, {0, 0, 1},
     3, 0.5, {0, 0, 10}, 0},
    /* the eye inside the tube, looking along it */
    {"inside", {3, 0, 0.1}, {2, 2.5, 0}, {0, 0, 1}, 70, 240, 180, {0, 0, 0}, {0, 0, 1}, 3, 0.5,
     {0, 0, 10}, 0},
};
#define N_POV_SCENES (sizeof pov_scenes / sizeof pov_scenes[0])

static bt_scene make_scene(const pov_scene *p, bt_method m)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.eye = p->eye;
    s.cam.target = p->target;
    s.cam.up = p->up;
    s.cam.fov_deg = p->fov;
    s.cam.width = p->w;
    s.cam.height = p->h;
    s.torus.center = p->c;
    s.torus.axis = p->axis;
    s.torus.R = p->R;
    s.torus.r = p->r;
    s.light = p->light;
    s.method = m;
    return s;
}

static void pov_render_ok(const bt_scene *s, bt_pov_mode mode, bt_image *im)
{
    char err[BT_ERR_LEN] = "";
    int rc = bt_pov_render(s, mode, 60.0, im, err);
    cr_assert_eq(rc, 0, "POV-Ray: %s", err);
}

static void compare_with_pov(const pov_scene *p)
{
    if (!bt_pov_available())
        cr_skip_test("povray is not on PATH");
    bt_scene s = make_scene(p, BT_METHOD_ANALYTIC);
    bt_frame f;
    render_ok(&s, &f);
    bt_image shaded, mask;
    pov_render_ok(&s, BT_POV_SHADED, &shaded);
    pov_render_ok(&s, BT_POV_MASK, &mask);

    size_t n = (size_t)p->w * p->h;
    uint64_t ours = 0, theirs = 0, mask_diff = 0, colour_bad = 0;
    int max_dc = 0;
    long first_bad = -1;
    for (size_t k = 0; k < n; k++) {
        int a = isfinite(f.depth[k]);
        int b = mask.rgb[3 * k] | mask.rgb[3 * k + 1] | mask.rgb[3 * k + 2];
        b = b != 0;
        ours += (uint64_t)a;
        theirs += (uint64_t)b;
        if (a != b) {
            mask_diff++;
            if (first_bad < 0)
                first_bad = (long)k;
        }
        int worst = 0;
        for (int ch = 0; ch < 3; ch++) {
            int d = abs((int)f.rgb[3 * k + ch] - (int)shaded.rgb[3 * k + ch]);
            if (d > worst)
                worst = d;
        }
        if (worst > max_dc)
            max_dc = worst;
        if (worst > 2)
            colour_bad++;
    }
    cr_log_info("pov %-8s %ux%u: covered ours %llu pov %llu, mask differences %llu, "
                "max colour difference %d",
                p->name, p->w, p->h, (unsigned long long)ours, (unsigned long long)theirs,
                (unsigned long long)mask_diff, max_dc);
    cr_assert(theirs > n / 50, "%s: POV-Ray covers only %llu pixels: the scene misses the view",
              p->name, (unsigned long long)theirs);
    cr_assert_eq(mask_diff, 0, "%s: %llu pixels covered by one renderer only (first at %ld,%ld)",
                 p->name, (unsigned long long)mask_diff, first_bad < 0 ? -1 : first_bad % (long)p->w,
                 first_bad < 0 ? -1 : first_bad / (long)p->w);
    cr_assert_eq(colour_bad, 0, "%s: %llu pixels differ by more than 2 levels (max %d)", p->name,
                 (unsigned long long)colour_bad, max_dc);
    bt_image_free(&shaded);
    bt_image_free(&mask);
    bt_frame_free(&f);
}

Test(pov, fig4_3) { compare_with_pov(&pov_scenes[0]); }
Test(pov, tilted_off_centre) { compare_with_pov(&pov_scenes[1]); }
Test(pov, horn) { compare_with_pov(&pov_scenes[2]); }
Test(pov, spindle) { compare_with_pov(&pov_scenes[3]); }
Test(pov, close_up_grazing) { compare_with_pov(&pov_scenes[4]); }
Test(pov, eye_inside) { compare_with_pov(&pov_scenes[5]); }

/* ------------------------------------------------- march against analytic */

/* Holes, stray pixels and depth error of march against analytic.
 *   hole:   reference-covered pixel, all 8 neighbours reference-covered too
 *           (so away from the silhouette band), that march left empty;
 *   stray:  march-covered pixel with no reference-covered pixel among itself
 *           and its 8 neighbours;
 *   depth:  relative error over pixels away from the silhouette band and
 *           from occlusion edges (all 8 neighbours within 2% in depth). */
typedef struct march_cmp {
    uint64_t interior, holes, strays, checked;
    double rel_max;
} march_cmp;

static march_cmp compare_march(const bt_scene *s)
{
    bt_scene sa = *s, sm = *s;
    sa.method = BT_METHOD_ANALYTIC;
    sm.method = BT_METHOD_MARCH;
    bt_frame a, m;
    render_ok(&sa, &a);
    render_ok(&sm, &m);
    march_cmp c = {0, 0, 0, 0, 0.0};
    int W = (int)a.width, H = (int)a.height;
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            size_t k = (size_t)y * W + x;
            int nref = 0, ncont = 0, nb = 0;
            for (int dy = -1; dy <= 1; dy++)
                for (int dx = -1; dx <= 1; dx++) {
                    int xx = x + dx, yy = y + dy;
                    if (xx < 0 || yy < 0 || xx >= W || yy >= H)
                        continue;
                    nb++;
                    float dn = a.depth[(size_t)yy * W + xx];
                    if (isfinite(dn)) {
                        nref++;
                        if (isfinite(a.depth[k]) && fabsf(dn - a.depth[k]) <= 0.02f * a.depth[k])
                            ncont++;
                    }
                }
            int ref = isfinite(a.depth[k]), got = isfinite(m.depth[k]);
            int interior = ref && nb == 9 && nref == 9;
            c.interior += (uint64_t)interior;
            if (interior && !got)
                c.holes++;
            if (got && nref == 0)
                c.strays++;
            if (interior && got && ncont == 9) {
                double e = fabs((double)m.depth[k] - a.depth[k]) / a.depth[k];
                c.checked++;
                if (e > c.rel_max)
                    c.rel_max = e;
            }
        }
    bt_frame_free(&a);
    bt_frame_free(&m);
    return c;
}

/* The march stops within eps = t * pixel_angle / 2 outside the surface; along
 * the ray that is eps / cos(incidence) too short.  Half a pixel angle is
 * 2.0e-3 to 3.9e-3 in these scenes, so 0.02 allows cos(incidence) down to
 * about 0.2 on the pixels checked (measured: at most 0.011). */
#define MARCH_REL_TOL 0.02

Test(march, against_analytic)
{
    for (size_t k = 0; k < N_POV_SCENES; k++) {
        const pov_scene *p = &pov_scenes[k];
        bt_scene s = make_scene(p, BT_METHOD_MARCH);
        march_cmp c = compare_march(&s);
        cr_log_info("march %-8s: interior %llu, holes %llu, strays %llu, depth checked %llu, "
                    "max rel error %.3g",
                    p->name, (unsigned long long)c.interior, (unsigned long long)c.holes,
                    (unsigned long long)c.strays, (unsigned long long)c.checked, c.rel_max);
        cr_expect(c.interior > 100, "%s: too few interior pixels (%llu) to mean anything",
                  p->name, (unsigned long long)c.interior);
        cr_expect(c.holes <= p->march_holes, "%s: %llu holes, at most %llu expected", p->name,
                  (unsigned long long)c.holes, (unsigned long long)p->march_holes);
        cr_expect_eq(c.strays, 0, "%s: %llu stray pixels", p->name, (unsigned long long)c.strays);
        cr_expect(c.rel_max <= MARCH_REL_TOL, "%s: depth error %.3g over %g", p->name, c.rel_max,
                  MARCH_REL_TOL);
    }
}

/* -------------------------------------------------------------- domain */

/* Tiles rendered separately into one buffer give the same buffer as the whole
 * frame, and the statistics add up: samples <= pixels, written = covered,
 * bbox = the bounding box of the covered pixels. */
static void check_tiling(bt_method m)
{
    bt_scene s = make_scene(&pov_scenes[1], m);
    bt_view v;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "%s", err);
    size_t n = (size_t)v.width * v.height;
    uint64_t *whole = malloc(n * sizeof *whole), *tiled = malloc(n * sizeof *tiled);
    cr_assert(whole && tiled);
    bt_zbuf zw = {whole, v.width, v.height}, zt = {tiled, v.width, v.height};
    bt_zbuf_clear(&zw, bt_zbuf_full(&zw));
    bt_zbuf_clear(&zt, bt_zbuf_full(&zt));
    bt_stats sw, stt;
    bt_stats_init(&sw);
    bt_stats_init(&stt);
    bt_tile all = {0, v.width, 0, v.height};
    cr_assert_eq(bt_render_tile(&v, &all, &zw, &sw, err), 0, "%s", err);
    const uint32_t us[] = {0, 37, 100, 101, v.width}, vs[] = {0, 1, 64, 150, v.height};
    for (int a = 0; a < 4; a++)
        for (int b = 0; b < 4; b++) {
            bt_tile t = {us[a], us[a + 1], vs[b], vs[b + 1]};
            cr_assert_eq(bt_render_tile(&v, &t, &zt, &stt, err), 0, "%s", err);
        }
    cr_assert_eq(memcmp(whole, tiled, n * sizeof *whole), 0, "%s: tiles differ from the frame",
                 bt_method_name(m));
    uint64_t covered = 0;
    bt_rect bb = bt_rect_empty();
    for (uint32_t j = 0; j < v.height; j++)
        for (uint32_t i = 0; i < v.width; i++)
            if (whole[(size_t)j * v.width + i] != BT_Z_EMPTY) {
                covered++;
                bt_rect px = {(int32_t)i, (int32_t)j, (int32_t)i + 1, (int32_t)j + 1};
                bb = bt_rect_union(bb, px);
            }
    cr_assert(covered > 0);
    cr_assert_eq(sw.written, covered);
    cr_assert_eq(stt.written, covered);
    cr_assert_eq(sw.samples, stt.samples, "the screen box must not depend on the tiling");
    cr_assert(sw.samples >= covered && sw.samples <= n);
    cr_assert(sw.bbox.x0 == bb.x0 && sw.bbox.y0 == bb.y0 && sw.bbox.x1 == bb.x1 &&
                  sw.bbox.y1 == bb.y1,
              "bbox [%d,%d)x[%d,%d), covered pixels span [%d,%d)x[%d,%d)", sw.bbox.x0,
              sw.bbox.x1, sw.bbox.y0, sw.bbox.y1, bb.x0, bb.x1, bb.y0, bb.y1);
    cr_assert(stt.bbox.x0 == bb.x0 && stt.bbox.y0 == bb.y0 && stt.bbox.x1 == bb.x1 &&
              stt.bbox.y1 == bb.y1);
    free(whole);
    free(tiled);
}

Test(domain, analytic_tiles_and_stats) { check_tiling(BT_METHOD_ANALYTIC); }
Test(domain, march_tiles_and_stats) { check_tiling(BT_METHOD_MARCH); }

/* The screen-box shortcut only skips pixels that cannot hit: a torus in one
 * corner of the view, and the eye inside the bound, both cover what a ray
 * test per pixel covers.  The per-pixel check uses the signed distance along
 * a fine march, independent of both methods. */
Test(domain, screen_box_skips_only_misses)
{
    const pov_scene *p = &pov_scenes[0];
    bt_scene s = make_scene(p, BT_METHOD_ANALYTIC);
    /* torus near the top-right corner, partly outside the view */
    s.torus.center = v3(3.2, 0.5, 2.6);
    s.cam.width = 160;
    s.cam.height = 90;
    bt_frame f;
    render_ok(&s, &f);
    bt_view v;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_view_init(&v, &s, NULL, err), 0, "%s", err);
    uint64_t covered = 0, missing = 0, right_half = 0, top_half = 0;
    for (uint32_t j = 0; j < v.height; j++)
        for (uint32_t i = 0; i < v.width; i++) {
            bt_vec3 d = bt_view_ray(&v, i, j);
            /* brute force: does the centre ray reach the surface and go in
             * (a ray that only grazes it does not count)? */
            int hit = 0;
            double t = 0.0;
            for (int k = 0; k < 2000 && t < 60.0; k++) {
                double dist = bt_torus_sdf(&v, v3_lin(v.eye, 1.0, d, t));
                if (dist < 1e-6) {
                    hit = bt_torus_sdf(&v, v3_lin(v.eye, 1.0, d, t + 1e-3)) < 0.0;
                    break;
                }
                t += dist;
            }
            int got = isfinite(f.depth[(size_t)j * v.width + i]);
            covered += (uint64_t)got;
            if (hit && !got)
                missing++;
            if (got && i >= v.width / 2)
                right_half++;
            if (got && j < v.height / 2)
                top_half++;
        }
    cr_assert(covered > 100, "the corner torus must be in view (covered %llu)",
              (unsigned long long)covered);
    cr_assert_eq(missing, 0, "%llu pixels the brute-force march hits are empty",
                 (unsigned long long)missing);
    /* right of and above the view centre: x right, z up, not mirrored */
    cr_assert(right_half > covered * 9 / 10 && top_half > covered * 9 / 10,
              "torus at +x, +z should be top right: %llu of %llu right, %llu top",
              (unsigned long long)right_half, (unsigned long long)covered,
              (unsigned long long)top_half);
    bt_frame_free(&f);
}
