/* rays.c - bt_torus_rays: the first hits of a bunch of rays from one origin
 * with one torus, a vector of rays at a time (contract in hit.h).
 *
 * The exact pass (edge.c) casts the rays of a pixel together: 4 corners,
 * 12 more at aa 4, 2 x 2 Gauss points.  One at a time, bt_torus_ray_near
 * (analytic.c) spends its time waiting: each Newton step is a chain of
 * dependent multiplies and a divide, and every loop exit is a branch the
 * predictor misses.  Lanes of a vector run W rays' chains side by side.
 *
 * The search is analytic.c's, rearranged so that every lane takes the same
 * steps.  In the frame of a ray clipped to the torus's bound, with q the
 * monic quartic along it and q(0) > 0, the inflection points k1 <= k2
 * (clamped to [0, L]) cut [0, L] into a convex piece [0, k1], a concave one
 * [k1, k2] and a convex one [k2, L] (any may be empty).  The first root
 * lies in the first piece where either
 *   - q changes sign: bracketed, found by safeguarded Newton; or
 *   - (convex pieces only) q dips below zero inside: q' is increasing
 *     there, so the piece's minimum m is the bracketed root of q'; if
 *     q(m) < 0 the root is bracketed in [a, m], started from the
 *     osculating parabola at m (the near-double roots of grazing rays,
 *     where plain Newton crawls); if q(m) is within rounding of zero the
 *     ray touches the surface at m, as analytic.c's convex_dip decides.
 * A concave piece with q > 0 at both ends holds no root.  Then two Newton
 * steps on the factored form polish the root, as analytic.c does.
 *
 * A lane whose case falls outside that (the ray parallel to the slab or to
 * the axis, q(0) <= 0: the origin inside the torus, a search that does not
 * settle in BT_RAYS_ITER steps) is handed to bt_torus_ray_near, so every
 * ray gets the scalar search's answer class; the root itself may differ from
 * the scalar one in its last bits.
 */
#include "hit.h"

#include <float.h>
#include <stdint.h>

/* A vector is one register of the machine: the search is bound by the
 * latency of its Newton steps, so the widest register is best, and a
 * vector type wider than the machine's comes out as scalar code (measured
 * at aa 4, 1080p: five times slower on AVX2). */
#if defined(__AVX512F__)
#define W 8
#elif defined(__AVX__)
#define W 4
#else
#define W 2 /* SSE2: the vectors only run with two or more lanes a register */
#endif
#define BT_RAYS_ITER 24

typedef double vd __attribute__((vector_size(W * sizeof(double))));
typedef int64_t vm __attribute__((vector_size(W * sizeof(int64_t))));

static inline vd splat(double a)
{
    vd r;
    for (int l = 0; l < W; l++)
        r[l] = a;
    return r;
}
static inline vd sel(vm m, vd a, vd b) { return (vd)(((vm)a & m) | ((vm)b & ~m)); }
static inline vd vmin(vd a, vd b) { return sel(a < b, a, b); }
static inline vd vmax(vd a, vd b) { return sel(a > b, a, b); }
static inline vd vabs(vd a) { return vmax(a, -a); }
static inline vd vsqrt(vd a)
{
    vd r;
    for (int l = 0; l < W; l++)
        r[l] = __builtin_sqrt(a[l]);
    return r;
}
static inline int any(vm m)
{
    int64_t o = 0;
    for (int l = 0; l < W; l++)
        o |= m[l];
    return o != 0;
}

/* q(s) = s^4 + c3 s^3 + c2 s^2 + c1 s + c0 per lane */
typedef struct vq {
    vd c0, c1, c2, c3;
} vq;

static inline vd q_val(const vq *q, vd s) { return (((s + q->c3) * s + q->c2) * s + q->c1) * s + q->c0; }
static inline vd q_d1(const vq *q, vd s)
{
    return ((4.0 * s + 3.0 * q->c3) * s + 2.0 * q->c2) * s + q->c1;
}
/* and of q'(s) */
static inline vd q_d1_noise(const vq *q, vd s)
{
    vd a = vabs(s);
    return 16.0 * DBL_EPSILON * (((4.0 * a + 3.0 * vabs(q->c3)) * a + 2.0 * vabs(q->c2)) * a + vabs(q->c1));
}
static inline vd q_d2(const vq *q, vd s) { return (12.0 * s + 6.0 * q->c3) * s + 2.0 * q->c2; }
/* what rounding alone can make of q(s) (analytic.c's q_noise) */
static inline vd q_noise(const vq *q, vd s)
{
    vd a = vabs(s);
    return 16.0 * DBL_EPSILON *
           ((((a + vabs(q->c3)) * a + vabs(q->c2)) * a + vabs(q->c1)) * a + vabs(q->c0));
}

/* In the lanes of `act`: the root of g in [lo, hi], g = q (deriv 0) or
 * -q' (deriv 1), with g(lo) > 0 >= g(hi): Newton from s, bisecting
 * whenever a step would leave the bracket, until a step is under tol or g
 * is within rounding of zero (where the digits left cannot place the root
 * any better, and Newton's steps would only wander).  A lane still moving
 * after BT_RAYS_ITER steps joins *fail. */
static vd root_in(const vq *q, int deriv, vd lo, vd hi, vd s, vd tol, vm act, vm *fail)
{
    vm done = ~act;
    vd res = s;
    for (int it = 0; it < BT_RAYS_ITER && any(~done); it++) {
        vd g = deriv ? -q_d1(q, s) : q_val(q, s);
        vd dg = deriv ? -q_d2(q, s) : q_d1(q, s);
        vm pos = g > 0.0;
        lo = sel(pos, s, lo);
        hi = sel(pos, hi, s);
        vd sn = s - g / dg;
        /* outside the bracket, or not finite (dg == 0): bisect */
        sn = sel((sn > lo) & (sn < hi), sn, 0.5 * (lo + hi));
        vm zero = vabs(g) <= (deriv ? q_d1_noise(q, s) : q_noise(q, s));
        vm conv = (vabs(sn - s) <= tol) | zero;
        res = sel(~done & conv, sel(zero, s, sn), res);
        done |= conv;
        s = sel(done, s, sn);
    }
    *fail |= ~done;
    return res;
}

/* A convex piece [a, b] of q with q(a) > 0 and q(b) > 0, in the lanes of
 * `act`: the lanes where q dips to zero or below get either a touching
 * root (*s, in *found) or a bracket [a, *hi] with a start (*start, in
 * *bracket). */
static void convex_dip(const vq *q, vd a, vd b, vd h, vd tol, vm act, vm *found, vm *bracket,
                       vd *s, vd *hi, vd *start, vm *fail)
{
    act &= (q_d1(q, a) < 0.0) & (q_d1(q, b) > 0.0) & (b > a);
    if (!any(act))
        return;
    vm f = {0};
    vd m = root_in(q, 1, a, b, sel((h > a) & (h < b), h, 0.5 * (a + b)), tol, act, &f);
    *fail |= f & act;
    act &= ~f;
    vd gm = q_val(q, m);
    vm dip = act & (gm <= q_noise(q, m));
    vm below = dip & (gm < 0.0);
    *found |= dip & ~below;
    *s = sel(dip & ~below, m, *s);
    /* q ~ gm + q''(m) (x - m)^2 / 2 near m: start where that parabola is 0 */
    vd st = m - vsqrt(vmax(-2.0 * gm / q_d2(q, m), splat(0.0)));
    st = sel((st > a) & (st < m), st, a);
    *bracket |= below;
    *hi = sel(below, m, *hi);
    *start = sel(below, st, *start);
}

/* A vector of rays in the frame of the search: each ray's quartic q over
 * [0, L] from its shifted origin (o + ts d), and the knots k1 <= k2. */
typedef struct vray {
    vd dx, dy, dz, ox, oy, oz, ts, L, k1, k2;
    vq q;
} vray;

/* The clip to the bound (analytic.c's clip_bound), the origin moved r
 * before the entry (as there), the quartic and its inflection points.
 * Returns the lanes that miss the bound; *fail gets those the vector
 * search cannot take. */
static vm ray_setup(bt_vec3 o, double R, double r, vray *y, vm *fail)
{
    const vd zero = splat(0.0), dx = y->dx, dy = y->dy, dz = y->dz;
    *fail = (dz == 0.0) | (dx * dx + dy * dy == 0.0);
    /* the slab |z| <= r */
    vd inv = 1.0 / dz, ta = (-r - o.z) * inv, tb = (r - o.z) * inv;
    vd lo = vmax(zero, vmin(ta, tb)), hi = vmax(ta, tb);
    /* the cylinder x^2 + y^2 <= (R + r)^2 */
    const double Rb = R + r;
    vd a = dx * dx + dy * dy, b = o.x * dx + o.y * dy;
    const double c = o.x * o.x + o.y * o.y - Rb * Rb;
    vd disc = b * b - a * c;
    vm miss = disc < 0.0;
    vd sq = vsqrt(vmax(disc, zero));
    vd qq = -(b + sel(b < 0.0, -sq, sq));
    vd c1 = qq / a, c2 = sel(qq != 0.0, c / qq, c1);
    lo = vmax(lo, vmin(c1, c2));
    hi = vmin(hi, vmax(c1, c2));
    miss |= ~(lo <= hi);
    if (R > r) { /* inside the hole all along */
        const double Ri = (R - r) * (R - r), Rb2 = Rb * Rb;
        vd ra = (a * lo + 2.0 * b) * lo + c + Rb2, rb = (a * hi + 2.0 * b) * hi + c + Rb2;
        miss |= (ra < Ri) & (rb < Ri);
    }
    vd ts = vmax(zero, lo - r);
    y->ts = ts;
    y->ox = o.x + dx * ts;
    y->oy = o.y + dy * ts;
    y->oz = o.z + dz * ts;
    y->L = hi + r - ts;
    const double R2 = R * R, r2 = r * r;
    vd bb = y->ox * dx + y->oy * dy + y->oz * dz;
    vd g = y->ox * y->ox + y->oy * y->oy + y->oz * y->oz + (R2 - r2);
    vd a1 = y->ox * dx + y->oy * dy, a0 = y->ox * y->ox + y->oy * y->oy;
    y->q = (vq){g * g - 4.0 * R2 * a0, 4.0 * bb * g - 8.0 * R2 * a1,
                4.0 * bb * bb + 2.0 * g - 4.0 * R2 * a, 4.0 * bb};
    *fail |= ~miss & ~(y->q.c0 > 0.0);
    /* the pieces: inflection points of q, 12 s^2 + 6 c3 s + 2 c2 = 0 */
    vd B = 6.0 * y->q.c3, C = 2.0 * y->q.c2, d2 = B * B - 48.0 * C;
    vm two = d2 > 0.0;
    vd sd = vsqrt(vmax(d2, zero));
    vd tt = -0.5 * (B + sel(B < 0.0, -sd, sd));
    vd i1 = tt / 12.0, i2 = C / tt;
    vd k1 = sel(two, vmin(i1, i2), splat(INFINITY)), k2 = sel(two, vmax(i1, i2), splat(INFINITY));
    y->k1 = vmin(vmax(k1, zero), y->L);
    y->k2 = vmin(vmax(k2, y->k1), y->L);
    return miss;
}

/* The search of the header for the lanes of `act`: sets *s in the lanes
 * it finds a root (returned), adds to *fail those it cannot settle. */
static vm search(const vq *q, vd k1, vd k2, vd L, vd h, vd tol, vm act, vd *s, vm *fail)
{
    const vd zero = splat(0.0);
    vd g1 = q_val(q, k1), g2 = q_val(q, k2), gL = q_val(q, L);
    vm found = {0}, brk = {0};
    vd blo = zero, bhi = zero, bst = zero;
    /* piece 1 dips only where q(k1) > 0 */
    vd dhi = zero, dst = zero;
    vm dfound = {0}, dbrk = {0};
    convex_dip(q, zero, k1, h, tol, act & (g1 > 0.0), &dfound, &dbrk, s, &dhi, &dst, fail);
    found |= dfound & act;
    brk |= dbrk & act;
    blo = sel(dbrk, zero, blo);
    bhi = sel(dbrk, dhi, bhi);
    bst = sel(dbrk, dst, bst);
    act &= ~*fail & ~found & ~brk;
    /* the first sign change: piece 1 convex (from a), 2 concave (from b), 3 convex */
    vm p1 = act & (g1 <= 0.0), p2 = act & ~p1 & (g2 <= 0.0), p3 = act & ~p1 & ~p2 & (gL <= 0.0);
    vd pa = sel(p1, zero, sel(p2, k1, k2)), pb = sel(p1, k1, sel(p2, k2, L));
    vd from = sel(p2, pb, pa);
    vm pin = p1 | p2 | p3;
    blo = sel(pin, pa, blo);
    bhi = sel(pin, pb, bhi);
    bst = sel(pin, sel((h > pa) & (h < pb), h, from), bst);
    brk |= pin;
    act &= ~pin;
    /* piece 3 dips, where nothing came before */
    dfound = dbrk = (vm){0};
    convex_dip(q, k2, L, h, tol, act, &dfound, &dbrk, s, &dhi, &dst, fail);
    found |= dfound & act;
    brk |= dbrk & act;
    blo = sel(dbrk & act, k2, blo);
    bhi = sel(dbrk & act, dhi, bhi);
    bst = sel(dbrk & act, dst, bst);
    brk &= ~*fail;
    found &= ~*fail;
    if (any(brk)) {
        vm f = {0};
        vd root = root_in(q, 0, blo, bhi, bst, tol, brk, &f);
        *fail |= f & brk;
        brk &= ~f;
        *s = sel(brk, root, *s);
        found |= brk;
    }
    return found;
}

/* One vector of rays: t < 0 is a miss; lanes the search cannot take are in
 * the returned mask. */
static vm rays_w(bt_vec3 o, vd dx, vd dy, vd dz, double R, double r, double near, vd *t)
{
    vray y = {.dx = dx, .dy = dy, .dz = dz};
    vm fail;
    vm act = ~ray_setup(o, R, r, &y, &fail) & ~fail;
    const double scale = R + r, R2 = R * R, r2 = r * r;
    const vd tol = splat(1e-13 * scale);
    vd h = near > 0.0 ? near - y.ts : splat(-1.0);
    vd s = splat(0.0);
    vm found = {0};
    if (any(act))
        found = search(&y.q, y.k1, y.k2, y.L, h, tol, act, &s, &fail);
    found &= ~fail;
    /* polish on the factored form, keeping only steps that stay close */
    vm ok = found;
    for (int k = 0; k < 2; k++) {
        vd px = y.ox + dx * s, py = y.oy + dy * s, pz = y.oz + dz * s;
        vd w = px * px + py * py + pz * pz + (R2 - r2);
        vd f = w * w - 4.0 * R2 * (px * px + py * py);
        vd df = 4.0 * w * (px * dx + py * dy + pz * dz) - 8.0 * R2 * (px * dx + py * dy);
        vd sn = s - f / df;
        ok &= (df != 0.0) & (vabs(sn - s) <= 1e-6 * scale);
        s = sel(ok, sn, s);
    }
    vd th = y.ts + s;
    /* the eye on the surface is not a hit in front of it */
    *t = sel(found & (th > 0.0), th, splat(-1.0));
    return fail;
}

void bt_torus_rays(bt_vec3 o, const double *dx, const double *dy, const double *dz, int n,
                   double R, double r, double near, double *t)
{
    /* one ray, or vectors of two: the scalar search is cheaper (measured
     * with ARCH= at aa 4, 1080p: 19.6 ms a frame scalar, 24.9 ms in
     * vectors of two) */
    if (n == 1 || W < 4) {
        for (int i = 0; i < n; i++) {
            double th;
            t[i] = bt_torus_ray_near(o, v3(dx[i], dy[i], dz[i]), R, r, near, &th) == 0 ? th : -1.0;
        }
        return;
    }
    for (int i0 = 0; i0 < n; i0 += W) {
        vd x, y, z, tv;
        double th;
        /* a short last vector repeats its first ray */
        for (int l = 0; l < W; l++) {
            int i = i0 + l < n ? i0 + l : i0;
            x[l] = dx[i];
            y[l] = dy[i];
            z[l] = dz[i];
        }
        vm fail = rays_w(o, x, y, z, R, r, near, &tv);
        for (int l = 0; l < W && i0 + l < n; l++) {
            if (fail[l])
                tv[l] = bt_torus_ray_near(o, v3(x[l], y[l], z[l]), R, r, near, &th) == 0 ? th : -1.0;
            t[i0 + l] = tv[l];
        }
    }
}
