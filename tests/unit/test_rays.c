/* test_rays.c - bt_torus_rays (worker/rays.c), the exact pass's bunches of
 * rays a vector at a time, against the scalar search bt_torus_ray:
 *
 *   grazing:  bunches of rays a fraction of a pixel apart aimed at contour
 *             points of random tori (ring, horn and spindle), from random
 *             distances, hinted and not: the same rays hit, and the hits
 *             lie within 1e-9 (R + r) of the scalar ones;
 *   through:  bunches through the hole, along the axis, parallel to the
 *             equator plane (the lanes the vectors hand to the scalar
 *             search), and from inside the tube;
 *   sizes:    every bunch size from 1 to 64 (short last vectors) gives the
 *             answers of the rays cast one at a time;
 *   builds:   the x86-64-v3 and v4 builds a generic binary dispatches to
 *             (rays_v3.c, rays_v4.c), where this processor runs them, give
 *             the scalar search's hits too.
 */
#include <criterion/criterion.h>
#include <math.h>
#include <stdlib.h>

#include "worker/hit.h"

static uint64_t rng = 88172645463325252ull;
static double urand(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return (double)(rng >> 11) * 0x1.0p-53;
}

typedef void rays_fn(bt_vec3 o, const double *dx, const double *dy, const double *dz,
                     const double *near, int n, double R, double r, double *t);
static rays_fn *under_test = bt_torus_rays;

typedef struct stats {
    long rays, hits, mismatched, far;
} stats;

/* The n rays (dx, dy, dz)[i] from o, hinted nr[i], cast together by
 * under_test against one at a time by bt_torus_ray, into *st. */
static void against_scalar(bt_vec3 o, const double *dx, const double *dy, const double *dz,
                           const double *nr, int n, double R, double r, stats *st)
{
    double t[64];
    under_test(o, dx, dy, dz, nr, n, R, r, t);
    for (int i = 0; i < n; i++) {
        double ts;
        int hit = bt_torus_ray(o, v3(dx[i], dy[i], dz[i]), R, r, &ts) == 0;
        st->rays++;
        if (hit != (t[i] > 0.0)) {
            st->mismatched++;
            continue;
        }
        if (hit) {
            st->hits++;
            st->far += fabs(ts - t[i]) > 1e-9 * (R + r);
        }
    }
}

/* n rays around direction d0 (spread jit) from o, batch against scalar. */
static void bunch(bt_vec3 o, bt_vec3 d0, double jit, int n, double R, double r, double near,
                  stats *st)
{
    double dx[64] = {0}, dy[64] = {0}, dz[64] = {0}, nr[64] = {0};
    for (int i = 0; i < n; i++) {
        nr[i] = near;
        bt_vec3 d = v3_norm(v3(d0.x + jit * (urand() - 0.5), d0.y + jit * (urand() - 0.5),
                               d0.z + jit * (urand() - 0.5)));
        dx[i] = d.x;
        dy[i] = d.y;
        dz[i] = d.z;
    }
    against_scalar(o, dx, dy, dz, nr, n, R, r, st);
}

static void random_torus(double *R, double *r)
{
    *R = 0.3 + 2.0 * urand();
    *r = urand() < 0.25 ? *R * (1.0 + urand()) : 0.1 + 0.9 * *R * urand();
}

static void grazing(stats *st)
{
    for (int b = 0; b < 6000; b++) {
        double R, r;
        random_torus(&R, &r);
        double th = 6.2832 * urand(), ph = 6.2832 * urand();
        bt_vec3 u = v3(cos(th), sin(th), 0.0), up = v3(0, 0, 1);
        bt_vec3 p = v3_lin(u, R + r * cos(ph), up, r * sin(ph));
        bt_vec3 nrm = v3_lin(u, cos(ph), up, sin(ph));
        /* o on the tangent plane at p, nudged off it: the ray grazes p */
        bt_vec3 a = v3_norm(v3_cross(nrm, v3(urand() - 0.5, urand() - 0.5, urand() - 0.5)));
        double D = 3.0 + 20.0 * urand(), eps = (urand() - 0.5) * pow(10.0, -6.0 * urand());
        bt_vec3 o = v3_add(p, v3_lin(a, -D, nrm, eps * D));
        double near = urand() < 0.3 ? 0.0 : D * (1.0 + 1e-3 * (urand() - 0.5));
        bunch(o, v3_norm(v3_sub(p, o)), pow(10.0, -2.0 - 5.0 * urand()), 16, R, r, near, st);
    }
}

Test(rays, grazing)
{
    stats st = {0};
    grazing(&st);
    cr_log_info("grazing: %ld rays, %ld hits, %ld hit/miss differ, %ld hits apart", st.rays,
                st.hits, st.mismatched, st.far);
    cr_expect(st.hits > st.rays / 2 && st.hits < st.rays, "a mix of hits and misses");
    cr_expect_eq(st.mismatched, 0);
    cr_expect_eq(st.far, 0);
}

Test(rays, through)
{
    stats st = {0};
    for (int b = 0; b < 2000; b++) {
        double R, r;
        random_torus(&R, &r);
        bt_vec3 o, d;
        switch (b % 4) {
        case 0: /* down the axis, and near it */
            o = v3(1e-3 * (urand() - 0.5), 1e-3 * (urand() - 0.5), 5.0 + 10.0 * urand());
            d = v3(0, 0, -1);
            break;
        case 1: /* in the equator plane: dz = 0 for the exact ones */
            o = v3(-10.0, (R + r) * (2.0 * urand() - 1.0), b % 8 == 1 ? 0.0 : r * (urand() - 0.5));
            d = v3(1, 0, 0);
            break;
        case 2: /* from inside the tube */
            o = v3(R + 0.5 * r * (urand() - 0.5), 0.0, 0.5 * r * (urand() - 0.5));
            d = v3_norm(v3(urand() - 0.5, urand() - 0.5, urand() - 0.5));
            break;
        default: /* through the hole at a slant */
            o = v3(0.2 * R * (urand() - 0.5), -8.0, 6.0 * (urand() - 0.5));
            d = v3_norm(v3_sub(v3(0.0, 0.0, 0.0), o));
            break;
        }
        bunch(o, d, b % 3 == 0 ? 0.0 : 1e-4, 8, R, r, urand() < 0.5 ? 0.0 : 5.0, &st);
    }
    cr_log_info("through: %ld rays, %ld hits", st.rays, st.hits);
    cr_expect(st.hits > 0 && st.hits < st.rays);
    cr_expect_eq(st.mismatched, 0);
    cr_expect_eq(st.far, 0);
}

Test(rays, sizes)
{
    const double R = 1.0, r = 0.4;
    const bt_vec3 o = v3(0.3, -6.0, 2.0);
    for (int n = 1; n <= 64; n++) {
        double dx[64], dy[64], dz[64], nr[64];
        for (int i = 0; i < n; i++) {
            nr[i] = i % 3 ? 6.0 : 0.0;
            /* a fan across the torus: hits, misses, both sides of the hole */
            bt_vec3 d = v3_norm(v3_sub(v3(-1.6 + 3.2 * i / 63.0, 0.0, 0.05 * (i % 5)), o));
            dx[i] = d.x;
            dy[i] = d.y;
            dz[i] = d.z;
        }
        stats st = {0};
        against_scalar(o, dx, dy, dz, nr, n, R, r, &st);
        cr_assert(st.hits > 0 || n < 8, "n %d: no hit", n);
        cr_assert_eq(st.mismatched, 0, "n %d", n);
        cr_assert_eq(st.far, 0, "n %d", n);
    }
}

Test(rays, builds)
{
    const int level = bt_rays_level(), v3 = level >= 3, v4 = level >= 4;
    struct {
        const char *name;
        rays_fn *fn;
        int runs;
    } b[] = {{"x86-64-v3", bt_torus_rays_v3, v3}, {"x86-64-v4", bt_torus_rays_v4, v4}};
    for (int k = 0; k < 2; k++) {
        if (!b[k].runs) {
            cr_log_info("%s: this processor does not run it", b[k].name);
            continue;
        }
        stats st = {0};
        under_test = b[k].fn;
        grazing(&st);
        under_test = bt_torus_rays;
        cr_log_info("%s: %ld rays, %ld hits", b[k].name, st.rays, st.hits);
        cr_expect(st.hits > st.rays / 2 && st.hits < st.rays);
        cr_expect_eq(st.mismatched, 0, "%s", b[k].name);
        cr_expect_eq(st.far, 0, "%s", b[k].name);
    }
}
