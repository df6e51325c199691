/* analytic.c - the per-pixel reference: the ray-torus quartic, solved for
 * the centre ray of every pixel (the "GSDF" the paper compares against, 1.1).
 *
 * In the torus frame (b1, b2, b3 of paper 2.1, centre at the origin) the
 * surface is the zero set of the implicit quartic
 *     f(p) = (|p|^2 + R^2 - r^2)^2 - 4 R^2 (x^2 + y^2),
 * which is exactly the set the parameterization x(theta, phi) sweeps, for
 * every R and r: for r > R it includes the inner "lemon" that the
 * parameterization reaches where R + r cos(phi) < 0.  f > 0 far away, so the
 * first sign change along a ray is the first surface crossing.
 *
 * Per ray:
 *   1. clip the ray to the bound every torus fits in: the slab |z| <= r and the
 *      cylinder x^2 + y^2 <= (R + r)^2; most misses stop here;
 *   2. move the origin to just before the entry of that bound (as POV-Ray's
 *      torus.cpp does), so the coefficients are formed from numbers of the
 *      torus's own size rather than the eye distance, which would cancel;
 *   3. find the first root of the quartic in the clipped interval by
 *      isolating it rather than by a closed form: the inflection points (a
 *      quadratic) split the interval into pieces where q is convex or
 *      concave, and on such a piece the first root is either bracketed by a
 *      sign change (safeguarded Newton) or, on a convex piece only, lies in a
 *      dip that Newton from the piece's start climbs into monotonically
 *      (see first_root).  A resolvent cubic (Ferrari) loses or invents roots
 *      near tangency through cancellation; here only the sign of q itself,
 *      evaluated near the root, decides;
 *   4. polish the root with two Newton steps on the factored f(o + s d), which
 *      does not suffer the cancellation of the expanded coefficients.
 * The buffer gets the distance along the unit ray and the hit's (theta, phi)
 * bits; shading derives the normal from those (zbuf.h).
 */
#include "render.h"
#include "sampling.h"
#include "hit.h"
#include "pixloop.h"

#include <float.h>
#include <math.h>

/* Monic quartic q(s) = s^4 + c[3] s^3 + c[2] s^2 + c[1] s + c[0]. */
typedef struct quartic {
    double c[4];
} quartic;

static inline double q_val(const quartic *q, double s)
{
    return (((s + q->c[3]) * s + q->c[2]) * s + q->c[1]) * s + q->c[0];
}

static inline double q_d1(const quartic *q, double s)
{
    return ((4.0 * s + 3.0 * q->c[3]) * s + 2.0 * q->c[2]) * s + q->c[1];
}

/* What rounding alone can make of q(s): a few ulps of the sum of the terms'
 * magnitudes. */
static inline double q_noise(const quartic *q, double s)
{
    double a = fabs(s);
    return 16.0 * DBL_EPSILON *
           ((((a + fabs(q->c[3])) * a + fabs(q->c[2])) * a + fabs(q->c[1])) * a + fabs(q->c[0]));
}

static inline double q_d2(const quartic *q, double s)
{
    return (12.0 * s + 6.0 * q->c[3]) * s + 2.0 * q->c[2];
}

/* Root of g (q' when deriv, else q) in [a, b], where g(a) and g(b) have opposite
 * signs and g is monotone: Newton from s0, falling back to bisection whenever
 * Newton would leave the bracket, so it always converges, usually in a few
 * steps. */
static double bracketed_root(const quartic *q, int deriv, double a, double b, double ga,
                             double s0, double tol)
{
    double lo = a, hi = b;          /* g(lo) has the sign of ga */
    double s = s0;
    int neg_lo = ga < 0.0;
    for (int it = 0; it < 64; it++) {
        double g = deriv ? q_d1(q, s) : q_val(q, s);
        double dg = deriv ? q_d2(q, s) : q_d1(q, s);
        if (g == 0.0)
            return s;
        if ((g < 0.0) == neg_lo)
            lo = s;
        else
            hi = s;
        double sn = s - g / dg;
        /* Newton step outside the bracket (or dg == 0: sn not finite): bisect */
        if (!(sn > fmin(lo, hi) && sn < fmax(lo, hi)))
            sn = 0.5 * (lo + hi);
        if (fabs(sn - s) <= tol)
            return sn;
        s = sn;
    }
    return s;
}

/* On a convex piece [a, b] of g = sg q with g(a) > 0 and g(b) > 0, is there a
 * root (where g dips below zero around its minimum)?  Newton from a rises
 * monotonically to the first root if there is one, since a convex function
 * lies above its tangents; reaching the rising side, or leaving the piece,
 * proves there is none.  Returns 0 and sets *s, or -1. */
static int convex_dip(const quartic *q, double sg, double a, double b, double tol, double *s)
{
    double x = a;
    for (int it = 0; it < 40; it++) {
        double g = sg * q_val(q, x);
        /* on the root to within rounding, or touching it (a double root: the
         * spindle tips, the horn point, an exact tangent) */
        if (g <= q_noise(q, x)) {
            *s = x;
            return 0;
        }
        double dg = sg * q_d1(q, x);
        if (dg >= 0.0)
            return -1;
        double step = g / -dg;
        x += step;
        if (x > b)
            return -1;
        if (step <= tol) {
            *s = x;
            return 0;
        }
    }
    /* Slow to settle (a near-double root): find the minimum itself, the root
     * of q', which changes sign on [a, b] unless g falls all the way. */
    double da = sg * q_d1(q, a), db = sg * q_d1(q, b);
    if (!(da < 0.0 && db > 0.0))
        return -1;
    double m = bracketed_root(q, 1, a, b, sg * da, 0.5 * (a + b), tol);
    double gm = sg * q_val(q, m);
    if (gm > q_noise(q, m))
        return -1;
    *s = gm < 0.0 ? bracketed_root(q, 0, a, m, sg, a, tol) : m;
    return 0;
}

/* The first root of q in [0, L]; returns 0 and sets *s, or -1 when there is
 * none.  tol is an absolute tolerance in s.
 * Between consecutive inflection points q is convex or concave.  Written as
 * g = sg q with g > 0 at the start a of a piece [a, b]:
 *   g(b) <= 0: exactly one root in (a, b], convex or concave alike: bracket it;
 *   g(b) > 0 and g concave: g >= min(g(a), g(b)) > 0, no root;
 *   g(b) > 0 and g convex: a root only if g dips below zero (convex_dip). */
static int first_root(const quartic *q, double L, double tol, double *s)
{
    /* Inflection points of q: 12 s^2 + 6 c3 s + 2 c2 = 0, stable form.  q'' < 0
     * strictly between them and >= 0 elsewhere; with none, q is convex. */
    double A = 12.0, B = 6.0 * q->c[3], C = 2.0 * q->c[2];
    double knots[4];
    int nk = 0;
    knots[nk++] = 0.0;
    double disc = B * B - 4.0 * A * C;
    double i1 = INFINITY, i2 = INFINITY;
    if (disc > 0.0) {
        double t = -0.5 * (B + copysign(sqrt(disc), B));
        i1 = t / A;
        i2 = C / t; /* t != 0: disc > 0 */
        if (i1 > i2) {
            double tmp = i1;
            i1 = i2;
            i2 = tmp;
        }
        if (i1 > 0.0 && i1 < L)
            knots[nk++] = i1;
        if (i2 > 0.0 && i2 < L && i2 > i1)
            knots[nk++] = i2;
    }
    knots[nk++] = L;

    double q0 = q_val(q, 0.0);
    if (q0 == 0.0) {
        *s = 0.0;
        return 0;
    }
    const double sg = q0 > 0.0 ? 1.0 : -1.0;
    for (int k = 0; k + 1 < nk; k++) {
        double a = knots[k], b = knots[k + 1];
        double gb = sg * q_val(q, b);
        /* from where the piece lies, not from q'' at a point, which may be
         * zero (a fourfold root has q'' = 0 there) */
        double mid = 0.5 * (a + b);
        int q_convex = !(mid > i1 && mid < i2);
        int convex = sg > 0.0 ? q_convex : !q_convex;
        if (gb <= 0.0) {
            /* Newton converges monotonically from a on a convex piece, from b
             * on a concave one */
            *s = gb == 0.0 ? b : bracketed_root(q, 0, a, b, sg, convex ? a : b, tol);
            return 0;
        }
        if (convex && convex_dip(q, sg, a, b, tol, s) == 0)
            return 0;
    }
    return -1;
}

/* Ray (o, d) in the torus frame, d unit.  Interval of t where the ray is inside
 * the slab |z| <= r and the cylinder x^2 + y^2 <= (R + r)^2, clipped to t >= 0.
 * Returns 0 and sets [*t0, *t1], or -1 when it is empty. */
static inline int clip_bound(bt_vec3 o, bt_vec3 d, double R, double r, double *t0, double *t1)
{
    double lo = 0.0, hi = INFINITY;
    if (d.z != 0.0) {
        double inv = 1.0 / d.z;
        double ta = (-r - o.z) * inv, tb = (r - o.z) * inv;
        if (ta > tb) {
            double tmp = ta;
            ta = tb;
            tb = tmp;
        }
        lo = fmax(lo, ta);
        hi = fmin(hi, tb);
    } else if (fabs(o.z) > r) {
        return -1;
    }
    double Rb = R + r;
    double a = d.x * d.x + d.y * d.y;
    double b = o.x * d.x + o.y * d.y;
    double c = o.x * o.x + o.y * o.y - Rb * Rb;
    if (a > 0.0) {
        double disc = b * b - a * c;
        if (disc < 0.0)
            return -1;
        double sq = sqrt(disc);
        /* stable pair of roots of a t^2 + 2 b t + c */
        double qq = -(b + copysign(sq, b));
        double ta = qq / a, tb = qq != 0.0 ? c / qq : ta;
        if (ta > tb) {
            double tmp = ta;
            ta = tb;
            tb = tmp;
        }
        lo = fmax(lo, ta);
        hi = fmin(hi, tb);
    } else if (c > 0.0) {
        return -1;
    }
    if (!(lo <= hi))
        return -1;
    /* Inside the hole all along: x^2 + y^2 is convex in t, so below (R - r)^2
     * at both ends means below it in between (POV-Ray's thick cylinder). */
    if (R > r) {
        double Ri = (R - r) * (R - r);
        double ra = (a * lo + 2.0 * b) * lo + c + Rb * Rb, rb = (a * hi + 2.0 * b) * hi + c + Rb * Rb;
        if (ra < Ri && rb < Ri)
            return -1;
    }
    *t0 = lo;
    *t1 = hi;
    return 0;
}

/* f and df/ds along p = o + s d, from the factored implicit form. */
static inline void implicit_along(bt_vec3 o, bt_vec3 d, double s, double R2, double r2,
                                  double *f, double *df)
{
    bt_vec3 p = v3_lin(o, 1.0, d, s);
    double w = v3_dot(p, p) + R2 - r2;
    double rho2 = p.x * p.x + p.y * p.y;
    *f = w * w - 4.0 * R2 * rho2;
    /* grad f = 4 w p - 8 R^2 (x, y, 0) */
    *df = 4.0 * w * v3_dot(p, d) - 8.0 * R2 * (p.x * d.x + p.y * d.y);
}

/* Nearest t > 0 where the ray (o, d) in the torus frame meets the surface;
 * returns 0 and sets *t, or -1 for a miss. */
int bt_torus_ray(bt_vec3 o, bt_vec3 d, double R, double r, double *t)
{
    double t0, t1;
    if (clip_bound(o, d, R, r, &t0, &t1) != 0)
        return -1;
    /* Move the origin near the entry of the bound (step 2 of the contract),
     * but r short of it, and scan to r past its exit: the torus touches the
     * bound (outer equator, top and bottom circles), and a scan that started
     * or ended on the surface would read the sign of rounding noise there. */
    double ts = fmax(0.0, t0 - r);
    bt_vec3 os = v3_lin(o, 1.0, d, ts);
    double L = t1 + r - ts;
    double R2 = R * R, r2 = r * r;
    /* (s^2 + 2 b s + g)^2 - 4 R^2 (a2 s^2 + 2 a1 s + a0), with |d| = 1 */
    double b = v3_dot(os, d);
    double g = v3_dot(os, os) + R2 - r2;
    double a2 = d.x * d.x + d.y * d.y;
    double a1 = os.x * d.x + os.y * d.y;
    double a0 = os.x * os.x + os.y * os.y;
    quartic q = {{g * g - 4.0 * R2 * a0, 4.0 * b * g - 8.0 * R2 * a1,
                  4.0 * b * b + 2.0 * g - 4.0 * R2 * a2, 4.0 * b}};
    double scale = R + r;
    double tol = 1e-13 * scale;
    double s;
    if (first_root(&q, L, tol, &s) != 0)
        return -1;
    /* The root is isolated; polish it on the factored form where it has not
     * lost digits to the expansion, keeping only steps that stay close. */
    for (int k = 0; k < 2; k++) {
        double f, df;
        implicit_along(os, d, s, R2, r2, &f, &df);
        if (df == 0.0)
            break;
        double sn = s - f / df;
        if (!(fabs(sn - s) <= 1e-6 * scale))
            break;
        s = sn;
    }
    double th = ts + s;
    /* the eye sitting on the surface is not a hit in front of it */
    if (!(th > 0.0))
        return -1;
    *t = th;
    return 0;
}

/* Conservative range of pixel columns [*i0, *i1) and rows [*j0, *j1) whose
 * centre rays can meet the bound.  The bound is the box |x|, |y| <= R + r,
 * |z| <= r in the torus frame; when all 8 corners lie in front of the eye its
 * image is the convex hull of theirs.  Otherwise nothing is skipped. */
bt_rect bt_torus_screen_rect(const bt_view *v)
{
    bt_rect all = {0, 0, (int32_t)v->width, (int32_t)v->height};
    double Rb = v->R + v->r;
    double minx = INFINITY, maxx = -INFINITY, miny = INFINITY, maxy = -INFINITY;
    for (int k = 0; k < 8; k++) {
        bt_vec3 p = v3_add(v->c, v3_add(v3_lin(v->b1, (k & 1) ? Rb : -Rb, v->b2, (k & 2) ? Rb : -Rb),
                                        v3_scale(v->b3, (k & 4) ? v->r : -v->r)));
        bt_vec3 q = v3_sub(p, v->eye);
        double z = v3_dot(q, v->fwd);
        /* a corner near or behind the eye plane: its image is unbounded */
        if (!(z > 1e-9 * (Rb + v3_len(q))))
            return all;
        double sx = v->cx + v->focal * v3_dot(q, v->right) / z;
        double sy = v->cy - v->focal * v3_dot(q, v->up) / z;
        minx = fmin(minx, sx);
        maxx = fmax(maxx, sx);
        miny = fmin(miny, sy);
        maxy = fmax(maxy, sy);
    }
    return bt_view_screen_box(v, minx, maxx, miny, maxy);
}

/* Contract in render.h.  The work domain is pixels: u = columns, v = rows.
 * stats: samples counts the rays actually intersected (pixels outside the
 * screen box are known misses and cost no ray), written the hits. */
int bt_analytic_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)err;
    bt_pixspan sp;
    if (!bt_pixspan_init(&sp, v, t, bt_torus_screen_rect(v)))
        return 0;
    /* The camera frame in torus coordinates (sp.lc), so that a pixel's
     * direction is formed directly in the frame the quartic lives in. */
    const bt_vec3 o = sp.lc.eye;
    const double R = v->R, r = v->r;
    uint64_t rays = 0, hits = 0;
    bt_rect bb = bt_rect_empty();

    for (uint32_t j = sp.j0; j < sp.j1; j++) {
        bt_vec3 row = bt_pix_row(v, &sp.lc, j);
        uint64_t *out = zb->px + (size_t)j * v->width;
        for (uint32_t i = sp.i0; i < sp.i1; i++) {
            /* the same direction bt_view_ray gives, expressed in b1 b2 b3 */
            bt_vec3 d = bt_pix_dir(v, &sp.lc, row, i);
            rays++;
            double th;
            if (bt_torus_ray(o, d, R, r, &th) != 0)
                continue;
            bt_vec3 pl = v3_lin(o, 1.0, d, th);
            /* zbuf.h: the low bits are the hit's (theta, phi), in the local frame */
            bt_z_put(&out[i], bt_z_pack((float)th, bt_local_point_bits(pl, R, r) | v->zobj));
            hits++;
            bt_rect_add(&bb, (int32_t)i, (int32_t)j);
        }
    }
    bt_pix_report(st, rays, hits, bb);
    return 0;
}

/* One pixel of the loop above, for the hybrid's fill (sampling.h): the same
 * direction, formed the same way, and the same intersection. */
int bt_analytic_pixel(const bt_view *v, const bt_local_cam *lc, uint32_t i, uint32_t j,
                      uint64_t *z)
{
    bt_vec3 d = bt_pix_dir(v, lc, bt_pix_row(v, lc, j), i);
    double th;
    if (bt_torus_ray(lc->eye, d, v->R, v->r, &th) != 0)
        return 0;
    *z = bt_z_pack((float)th, bt_local_point_bits(v3_lin(lc->eye, 1.0, d, th), v->R, v->r) | v->zobj);
    return 1;
}
