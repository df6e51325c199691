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
 *
 * A generic build (ARCH= empty: SSE2, where vectors of two lose to the
 * scalar search) also holds this file built for x86-64-v3 and v4
 * (rays_v3.c, rays_v4.c, with their flags in the Makefile), and
 * bt_torus_rays calls the widest the processor runs.
 */
#include "hit.h"

#include <float.h>
#include <stdint.h>
#include <string.h>

#ifndef BT_RAYS_FN
#define BT_RAYS_FN bt_torus_rays
#define BT_RAYS_MAIN 1
#include <stdatomic.h>
#if !defined(__AVX__)
#define BT_RAYS_DISPATCH 1
#endif
#endif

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
#define BT_RAYS_TOL 1e-8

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
static inline vd q_d2(const vq *q, vd s) { return (12.0 * s + 6.0 * q->c3) * s + 2.0 * q->c2; }
/* what rounding alone can make of q(s) (analytic.c's q_noise) */
static inline vd q_noise(const vq *q, vd s)
{
    vd a = vabs(s);
    return 16.0 * DBL_EPSILON *
           ((((a + vabs(q->c3)) * a + vabs(q->c2)) * a + vabs(q->c1)) * a + vabs(q->c0));
}
/* and of q'(s) */
static inline vd q_d1_noise(const vq *q, vd s)
{
    vd a = vabs(s);
    return 16.0 * DBL_EPSILON * (((4.0 * a + 3.0 * vabs(q->c3)) * a + 2.0 * vabs(q->c2)) * a + vabs(q->c1));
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

/* Groups of W rays searched side by side: each Newton step is a chain of
 * dependent operations, and the processor overlaps the chains of
 * different groups (a vector type wider than the machine's would not do
 * it: it comes out as scalar code, measured 3x slower at aa 4). */
#define NG 8

/* One vector of rays in the search. */
typedef struct grp {
    vray y;
    vm act;             /* lanes still searching */
    vm fail;            /* lanes for bt_torus_ray_near */
    vm found;           /* lanes with their root in s */
    vd h, s, g1, g2, gL; /* the hint; the root; q at k1, k2, L */
    vm brk;             /* lanes with the root bracketed in [blo, bhi], from bst */
    vd blo, bhi, bst;
} grp;

/* For every group g < ng, in the lanes of want[g]: the root of f = q
 * (deriv 0) or -q' (deriv 1) in [lo, hi] where f(lo) > 0 >= f(hi), into
 * res[g]: Newton from start, bisecting whenever a step would leave the
 * bracket, until a step is under tol or f is within rounding of zero
 * (where the digits left cannot place the root any better, and Newton's
 * steps would only wander).  A lane still moving after BT_RAYS_ITER steps
 * joins its group's fail. */
static void roots_in(grp *G, int ng, int deriv, const vm *want, vd *lo, vd *hi, const vd *start,
                     vd tol, vd *res)
{
    vm done[NG];
    vd s[NG];
    for (int g = 0; g < ng; g++) {
        done[g] = ~want[g];
        s[g] = res[g] = start[g];
    }
    for (int it = 0; it < BT_RAYS_ITER; it++) {
        int live = 0;
        for (int g = 0; g < ng; g++) {
            if (!any(~done[g]))
                continue;
            live = 1;
            const vq *q = &G[g].y.q;
            vd x = s[g];
            vd f = deriv ? -q_d1(q, x) : q_val(q, x);
            vd df = deriv ? -q_d2(q, x) : q_d1(q, x);
            vm pos = f > 0.0;
            lo[g] = sel(pos, x, lo[g]);
            hi[g] = sel(pos, hi[g], x);
            vd xn = x - f / df;
            /* outside the bracket, or not finite (df == 0): bisect */
            xn = sel((xn > lo[g]) & (xn < hi[g]), xn, 0.5 * (lo[g] + hi[g]));
            vm zero = vabs(f) <= (deriv ? q_d1_noise(q, x) : q_noise(q, x));
            vm conv = (vabs(xn - x) <= tol) | zero;
            res[g] = sel(~done[g] & conv, sel(zero, x, xn), res[g]);
            done[g] |= conv;
            s[g] = sel(done[g], x, xn);
        }
        if (!live)
            break;
    }
    for (int g = 0; g < ng; g++)
        G[g].fail |= ~done[g];
}

/* A dip search on the convex piece [a, b] of p's q, where q(a) > 0 and
 * q(b) > 0, for the lanes of act: the lanes where the minimum lies inside
 * (q' < 0 at a, > 0 at b) and q may reach zero, as a root of -q' to find
 * (*want, *lo, *hi, *st). */
static void dip_setup(const grp *p, vd a, vd b, vm act, vm *want, vd *lo, vd *hi, vd *st)
{
    const vq *q = &p->y.q;
    vd da = q_d1(q, a), db = q_d1(q, b);
    act &= (da < 0.0) & (db > 0.0) & (b > a);
    /* q lies above its tangents at a and b; where they cross, x, is the
     * least of the two, so q stays above their value there: over the noise
     * (which grows with s), no dip.  The search for the minimum starts at x. */
    vd ga = q_val(q, a), gb = q_val(q, b);
    vd x = (gb - ga + da * a - db * b) / (da - db);
    act &= ~(ga + da * (x - a) > q_noise(q, b));
    *want = act;
    *lo = a;
    *hi = b;
    *st = sel((x > a) & (x < b), x, 0.5 * (a + b));
}

/* The dip search's minimum m found (lanes of want that did not fail): a
 * touching root at m where q(m) is within rounding of zero, a bracket
 * [a, m] where it is below. */
static void dip_done(grp *p, vm want, vd a, vd m)
{
    const vq *q = &p->y.q;
    vm ok = want & ~p->fail;
    vd gm = q_val(q, m);
    vm dip = ok & (gm <= q_noise(q, m));
    vm below = dip & (gm < 0.0);
    p->found |= dip & ~below;
    p->s = sel(dip & ~below, m, p->s);
    /* q ~ gm + q''(m) (x - m)^2 / 2 near m: start where that parabola is 0 */
    vd st = m - vsqrt(vmax(-2.0 * gm / q_d2(q, m), splat(0.0)));
    st = sel((st > a) & (st < m), st, a);
    p->brk |= below;
    p->blo = sel(below, a, p->blo);
    p->bhi = sel(below, m, p->bhi);
    p->bst = sel(below, st, p->bst);
}

/* After piece 1's dip: the first sign change, piece 1 convex (searched
 * from a), 2 concave (from b), 3 convex (from a), or the hint inside. */
static void sign_change(grp *p)
{
    const vd zero = splat(0.0), k1 = p->y.k1, k2 = p->y.k2, L = p->y.L, h = p->h;
    vm act = p->act & ~p->fail & ~p->found & ~p->brk;
    vm p1 = act & (p->g1 <= 0.0), p2 = act & ~p1 & (p->g2 <= 0.0),
       p3 = act & ~p1 & ~p2 & (p->gL <= 0.0);
    vd pa = sel(p1, zero, sel(p2, k1, k2)), pb = sel(p1, k1, sel(p2, k2, L));
    vd from = sel(p2, pb, pa);
    vm pin = p1 | p2 | p3;
    p->blo = sel(pin, pa, p->blo);
    p->bhi = sel(pin, pb, p->bhi);
    p->bst = sel(pin, sel((h > pa) & (h < pb), h, from), p->bst);
    p->brk |= pin;
    p->act = act & ~pin;
}

/* The search of the header over groups G[0..ng), each step for all groups
 * at once. */
static void search(grp *G, int ng, vd tol, vd tmin)
{
    vm want[NG];
    vd lo[NG], hi[NG], st[NG], m[NG];
    const vd zero = splat(0.0);
    for (int g = 0; g < ng; g++) {
        grp *p = &G[g];
        p->g1 = q_val(&p->y.q, p->y.k1);
        p->g2 = q_val(&p->y.q, p->y.k2);
        p->gL = q_val(&p->y.q, p->y.L);
        /* piece 1 dips only where q(k1) > 0 */
        dip_setup(p, zero, p->y.k1, p->act & (p->g1 > 0.0), &want[g], &lo[g], &hi[g], &st[g]);
    }
    roots_in(G, ng, 1, want, lo, hi, st, tmin, m);
    for (int g = 0; g < ng; g++) {
        grp *p = &G[g];
        dip_done(p, want[g], zero, m[g]);
        sign_change(p);
        /* piece 3 dips, where nothing came before */
        dip_setup(p, p->y.k2, p->y.L, p->act, &want[g], &lo[g], &hi[g], &st[g]);
    }
    roots_in(G, ng, 1, want, lo, hi, st, tmin, m);
    for (int g = 0; g < ng; g++) {
        grp *p = &G[g];
        dip_done(p, want[g], p->y.k2, m[g]);
        p->brk &= ~p->fail;
        p->found &= ~p->fail;
        want[g] = p->brk;
        lo[g] = p->blo;
        hi[g] = p->bhi;
        st[g] = p->bst;
    }
    roots_in(G, ng, 0, want, lo, hi, st, tol, m);
    for (int g = 0; g < ng; g++) {
        grp *p = &G[g];
        vm ok = want[g] & ~p->fail;
        p->s = sel(ok, m[g], p->s);
        p->found = (p->found | ok) & ~p->fail;
    }
}

/* p's root polished on the factored form, keeping only steps that stay
 * close: t < 0 is a miss. */
static vd polish(const grp *p, double R, double r)
{
    const vray *y = &p->y;
    const double scale = R + r, R2 = R * R, r2 = r * r;
    vm ok = p->found;
    vd s = p->s;
    for (int k = 0; k < 2; k++) {
        vd px = y->ox + y->dx * s, py = y->oy + y->dy * s, pz = y->oz + y->dz * s;
        vd w = px * px + py * py + pz * pz + (R2 - r2);
        vd f = w * w - 4.0 * R2 * (px * px + py * py);
        vd df = 4.0 * w * (px * y->dx + py * y->dy + pz * y->dz) - 8.0 * R2 * (px * y->dx + py * y->dy);
        vd sn = s - f / df;
        ok &= (df != 0.0) & (vabs(sn - s) <= 1e-6 * scale);
        s = sel(ok, sn, s);
    }
    vd th = y->ts + s;
    /* the eye on the surface is not a hit in front of it */
    return sel(p->found & (th > 0.0), th, splat(-1.0));
}

#ifdef BT_RAYS_MAIN
int bt_rays_level(void)
{
    /* 0: not asked yet */
    static _Atomic int level;
    int l = atomic_load_explicit(&level, memory_order_relaxed);
    if (l == 0) {
        __builtin_cpu_init();
        int v3 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                 __builtin_cpu_supports("bmi") && __builtin_cpu_supports("bmi2");
        int v4 = v3 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
                 __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw") &&
                 __builtin_cpu_supports("avx512cd");
        l = v4 ? 4 : v3 ? 3 : 2;
        atomic_store_explicit(&level, l, memory_order_relaxed);
    }
    return l;
}
#endif

void BT_RAYS_FN(bt_vec3 o, const double *dx, const double *dy, const double *dz, const double *near,
                int n, double R, double r, double *t)
{
#ifdef BT_RAYS_DISPATCH
    if (n > 1) {
        int l = bt_rays_level();
        if (l == 4) {
            bt_torus_rays_v4(o, dx, dy, dz, near, n, R, r, t);
            return;
        }
        if (l == 3) {
            bt_torus_rays_v3(o, dx, dy, dz, near, n, R, r, t);
            return;
        }
    }
#endif
    /* one ray, or vectors of two: the scalar search is cheaper (measured
     * with ARCH= at aa 4, 1080p: 17.8 ms a frame scalar, 20.0 ms in
     * vectors of two) */
    if (n == 1 || W < 4) {
        for (int i = 0; i < n; i++) {
            double th;
            t[i] = bt_torus_ray_near(o, v3(dx[i], dy[i], dz[i]), R, r, near[i], &th) == 0 ? th
                                                                                          : -1.0;
        }
        return;
    }
    /* The root need not be sharp before the polish, whose two Newton steps
     * square its error twice; the minimum of a dip only decides whether q
     * reaches zero there, and q is flat at it: an error e in its place
     * moves q(m) by q'' e^2 / 2, far under q_noise for e = 1e-10 scale. */
    const vd tol = splat(BT_RAYS_TOL * (R + r)), tmin = splat(1e-10 * (R + r));
    grp G[NG];
    for (int c0 = 0; c0 < n; c0 += NG * W) {
        const int left = n - c0, ng = left >= NG * W ? NG : (left + W - 1) / W;
        for (int g = 0; g < ng; g++) {
            grp *p = &G[g];
            const int i0 = c0 + g * W;
            vd hv;
            if (i0 + W <= n) { /* whole loads: lane by lane, the stores stall the loads */
                memcpy(&p->y.dx, dx + i0, sizeof p->y.dx);
                memcpy(&p->y.dy, dy + i0, sizeof p->y.dy);
                memcpy(&p->y.dz, dz + i0, sizeof p->y.dz);
                memcpy(&hv, near + i0, sizeof hv);
            } else { /* a short last vector repeats its first ray */
                for (int l = 0; l < W; l++) {
                    int i = i0 + l < n ? i0 + l : i0;
                    p->y.dx[l] = dx[i];
                    p->y.dy[l] = dy[i];
                    p->y.dz[l] = dz[i];
                    hv[l] = near[i];
                }
            }
            p->act = ~ray_setup(o, R, r, &p->y, &p->fail) & ~p->fail;
            p->h = sel(hv > 0.0, hv - p->y.ts, splat(-1.0));
            p->s = p->blo = p->bhi = p->bst = splat(0.0);
            p->found = p->brk = (vm){0};
        }
        search(G, ng, tol, tmin);
        for (int g = 0; g < ng; g++) {
            const int i0 = c0 + g * W;
            vd tv = polish(&G[g], R, r);
            for (int l = 0; l < W && i0 + l < n; l++) {
                double th;
                if (G[g].fail[l])
                    tv[l] = bt_torus_ray_near(o, v3(dx[i0 + l], dy[i0 + l], dz[i0 + l]), R, r,
                                              near[i0 + l], &th) == 0
                                ? th
                                : -1.0;
                t[i0 + l] = tv[l];
            }
        }
    }
}
