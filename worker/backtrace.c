/* backtrace.c - the default method: forward projection diced per cell.
 *
 * The torus x(theta, phi) = c + u(theta) (R + r cos phi) + b3 r sin phi, with
 * u(theta) = b1 cos theta + b2 sin theta (paper 2.1), is split into a base
 * grid of cells in (theta, phi).  For each cell we bound the screen-space
 * derivatives of the projection over the whole cell (the largest interval
 * bound over a few sub-boxes, with per-coordinate Taylor radii: measured
 * 18-23% fewer samples than one box with norm radii) and pick dicing rates
 * m_theta x m_phi so that
 *
 *     G_theta_x / m_theta + G_phi_x / m_phi <= T   and the same in y,      (1)
 *
 * where G_theta_x bounds how far screen x moves when theta sweeps the cell,
 * and T < 1.  Every point of a sub-cell then lies within T/2 < 0.5 pixel, in
 * x and in y, of the sub-cell corner nearest to it in (theta, phi).  So a
 * pixel whose centre ray hits the torus at a visible point holds that point's
 * nearest corner: no holes (PAPER-NOTES, "adjacency").  This replaces the
 * paper's test-and-subdivide of section 2.5 by a rate computed up front: no
 * queue, no per-sample trigonometry (sin/cos by rotation recurrences), one
 * flat z-buffer instead of a hash (3.1).
 *
 * Culling per point (PAPER-NOTES item 3): with q = c - e, the facing function
 *     f(theta, phi) = (x - e) . n = cos phi (q.u + R) + sin phi (q.b3) + r
 * is negative where the surface faces the eye.  A sample is kept while
 * f < tau, tau being how much f can change over half a sub-cell, so that the
 * nearest corner of a barely visible point is never culled.  Whole cells are
 * dropped when they lie outside the view frustum or face away entirely.
 *
 * Cells the bounds cannot handle (crossing the eye plane, or needing more
 * than BT_MAX_RATE samples along a side) are split in four, recursively.
 *
 * Work is bounded: a tile may spend at most BT_BUDGET_PER_PX samples per
 * pixel of the frame (plus BT_BUDGET_BASE; a cell visited counts as
 * BT_CELL_COST samples).  A frame needs about 4 per covered pixel, so only a
 * view that hugs the surface gets there: with the eye 1.5e-5 inside a tube of
 * radius 3e-5 (found by fuzz_scene) the recursion asked for 3.6e9 samples,
 * 9 s of one core whatever the frame size.  Such a tile stops and fails
 * with a message naming the eye's distance to the surface.
 */
#include "render.h"
#include "budget.h"
#include "clones.h"

#include <float.h>
#include <stdio.h>
#include <stdlib.h>
#if defined(__x86_64__) || defined(__i386__)
#include <x86intrin.h>
#endif

/* The vector helpers below are static and inlined, so GCC's note that their
 * ABI differs without -mavx / -mavx512f (an ARCH= build) says nothing here. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"
#endif

#define T_EXTENT 0.98      /* T in (1): margin for rounding in float math */

static double extent_T = T_EXTENT;
static int dicing = 1;

void bt_backtrace_set_dicing(int on) { dicing = on != 0; }

#define BT_MAX_RATE 256    /* sub-cells along one side of a diced cell */
#define BT_MAX_LEVEL 12    /* recursive splits of one base cell */
#define BT_BUDGET_PER_PX BT_WORK_PER_PX /* samples a tile may spend per pixel of the frame ... */
#define BT_BUDGET_BASE BT_WORK_BASE /* ... plus this many (budget.h) */
#define BT_CELL_COST 8     /* what visiting one cell counts for, in samples */
#define CELL_PX 28.0       /* target base-cell size on screen, pixels */
#define BT_MIN_BASE_T 96   /* base cells around theta: at least ... */
#define BT_MAX_BASE_T 96   /* ... and at most (no fewer than BT_MIN_BASE_T) */
#define BT_MIN_BASE_P 32
#define BT_MAX_BASE_P 48
/* The derivative bounds of a cell are the maximum of interval bounds over
 * SPLIT_T x SPLIT_P sub-boxes: interval arithmetic overestimates in
 * proportion to the box, so this trades a few flops per cell for samples. */
#define SPLIT_T 2
#define SPLIT_P 3

/* The view in the camera frame, in the form the inner loop wants. */
typedef struct bt_ctx {
    const bt_view *v;
    bt_zbuf *zb;
    bt_stats *st;
    bt_vec3 q;          /* c - e in camera coordinates (right, up, fwd) */
    bt_vec3 B1, B2, B3; /* b1, b2, b3 in camera coordinates */
    double qb1, qb2, qb3; /* (c - e) . b1, b2, b3 in world coordinates */
    double L_theta, L_phi; /* Lipschitz bounds of f in theta and phi */
    double sense;       /* +1: visible where f < 0; -1 when the eye is inside */
    double planes[4][3];/* inward normals of the frustum sides, camera coords ... */
    int nplanes;        /* ... those of them that the torus is not wholly inside */
    double rho_theta;   /* sup |dx/dtheta| = R + r */
    uint64_t budget;    /* samples (and cells, at BT_CELL_COST) this tile may spend */
    uint64_t spent;
    int over;           /* spent passed budget: every further cell returns at once */
    uint64_t dice_ticks; /* time stamp counts inside dice(), for stats.bound_ms */
    /* Level-0 cells all have the same size, so the cos/sin they need come
     * from tables: offsets inside a cell, and the dicing steps dT/m, dP/m
     * (filled on first use). */
    double offT[2 * SPLIT_T + 1][2], offP[2 * SPLIT_P + 1][2];
    const struct sub_offs *off0; /* the same offsets in sub_bounds's lanes */
    double stepT[BT_MAX_RATE + 1][3], stepP[BT_MAX_RATE + 1][3]; /* h/m, its cos and sin */
    unsigned char haveT[BT_MAX_RATE + 1], haveP[BT_MAX_RATE + 1];
} bt_ctx;

static inline bt_vec3 to_cam(const bt_view *v, bt_vec3 w)
{
    return v3(v3_dot(w, v->right), v3_dot(w, v->up), v3_dot(w, v->fwd));
}

/* A cheap clock for splitting the sampling time between the per-cell work
 * and dice(): the time stamp counter where there is one (a few ns a read;
 * two reads per diced cell cost about 1% of the stage), else the monotonic
 * clock.  Only ratios of it are used. */
#if defined(__x86_64__) || defined(__i386__)
static inline uint64_t ticks(void) { return __rdtsc(); }
#else
static inline uint64_t ticks(void) { return (uint64_t)(bt_now_ms() * 1e6); }
#endif

_Static_assert(BT_MIN_BASE_T <= BT_MAX_BASE_T && BT_MIN_BASE_P <= BT_MAX_BASE_P,
              "iclamp needs lo <= hi");
static int iclamp(int a, int lo, int hi) { return a < lo ? lo : a > hi ? hi : a; }

void bt_backtrace_domain(const bt_view *v, uint32_t *nu, uint32_t *nv)
{
    /* Cells of about CELL_PX on screen at the torus's distance, so that the
     * per-cell work (bounds, rates, culling) stays a small part of the
     * sampling while the bounds, which loosen with a cell's size, stay
     * tight; and at least 96 x 32, because they loosen with its angular
     * size too (measured: 7.1 samples per covered pixel at 640x480 with
     * 46 x 18 cells, 5.7 with 96 x 32).  Around theta that floor is also
     * the cap: more cells cost more bound work than their tighter rates
     * save.  Measured against 16 px and caps 128 x 64 (Zen 5, one core):
     * 1080p 96 x 32 cells instead of 128 x 35, bound/sample 0.113 -> 0.087,
     * 3.821 -> 3.880 samples per covered pixel, frame 3.69 -> 3.49 ms; 4K
     * 96 x 40 instead of 128 x 64, frame 12.2 -> 11.3 ms, spp 3.45 -> 3.61;
     * 640x480 96 x 32 instead of 109 x 32, frame 1.54 -> 1.52 ms, spp 4.477
     * -> 4.472 (64 cells around theta gave 5.85 there, above the 5
     * allowed). */
    double dist = v3_len(v3_sub(v->c, v->eye));
    double near = fmax(dist - (v->R + v->r), 1e-3 * (v->R + v->r));
    double px_per_unit = v->focal / fmax(near, 0.5 * dist);
    double nt = 2.0 * M_PI * (v->R + v->r) * px_per_unit / CELL_PX;
    double np = 2.0 * M_PI * v->r * px_per_unit / CELL_PX;
    *nu = (uint32_t)iclamp((int)ceil(fmin(nt, 1e6)), BT_MIN_BASE_T, BT_MAX_BASE_T);
    *nv = (uint32_t)iclamp((int)ceil(fmin(np, 1e6)), BT_MIN_BASE_P, BT_MAX_BASE_P);
}

/* max of finite numbers (libm's fmax handles NaN, and is a call) */
static inline double dmax(double a, double b) { return a > b ? a : b; }

/* Eight lanes of the first pass; GCC and Clang lower these vector types to
 * AVX (or pairs of SSE registers) without intrinsics. */
#define VW 8
typedef float v8f __attribute__((vector_size(VW * sizeof(float))));
typedef int32_t v8i __attribute__((vector_size(VW * sizeof(int32_t))));
typedef uint32_t v8u __attribute__((vector_size(VW * sizeof(uint32_t))));
enum { NBLK = (BT_MAX_RATE + 1 + VW - 1) / VW };

static inline v8f vsplat(float a) { return (v8f){a, a, a, a, a, a, a, a}; }
static inline v8i isplat(int32_t a) { return (v8i){a, a, a, a, a, a, a, a}; }
#if defined(__AVX2__)
static inline v8i vmin(v8i a, v8i b) { return (v8i)_mm256_min_epi32((__m256i)a, (__m256i)b); }
#else
static inline v8i vmin(v8i a, v8i b) { v8i m = a < b; return (a & m) | (b & ~m); }
#endif
static inline __attribute__((unused)) v8i vmax(v8i a, v8i b) { v8i m = a > b; return (a & m) | (b & ~m); }
static inline v8f fsel(v8i m, v8f a, v8f b) { return (v8f)(((v8i)a & m) | ((v8i)b & ~m)); }
/* a < b ? a : b and a > b ? a : b: MINPS and MAXPS exactly (the second
 * operand on a NaN or two zeros), one instruction where gcc made three */
#if defined(__AVX__)
static inline v8f fmin8(v8f a, v8f b) { return (v8f)_mm256_min_ps((__m256)a, (__m256)b); }
static inline v8f fmax8(v8f a, v8f b) { return (v8f)_mm256_max_ps((__m256)a, (__m256)b); }
#else
static inline v8f fmin8(v8f a, v8f b) { return fsel(a < b, a, b); }
static inline v8f fmax8(v8f a, v8f b) { return fsel(a > b, a, b); }
#endif

/* (t + 1)(p + 1) for eight candidate m_t = t, p the least m_p that meets
 * both constraints; +inf where none does. */
static inline v8f rate_cost(v8f t, v8f A, v8f B, v8f C, v8f D, v8f T)
{
    v8f rb = T - A / t, rd = T - C / t;
    v8f nb = B / rb, nd = D / rd;
    v8f need = fmin8(fmax8(nb, nd), vsplat(1e9f));
    v8f p = __builtin_convertvector(__builtin_convertvector(need, v8i), v8f) + vsplat(1.0f);
    v8f cost = (t + vsplat(1.0f)) * (p + vsplat(1.0f));
    return fsel((rb > vsplat(0.0f)) & (rd > vsplat(0.0f)), cost, vsplat(INFINITY));
}

/* Index of the smallest lane (the first of equals; the costs are never
 * NaN): the minimum by halving, then the first lane equal to it.  A scalar
 * scan kept the vector in memory and took a tenth of cell(). */
static inline int argmin8(v8f c)
{
    v8f m = c;
    m = fmin8(m, __builtin_shufflevector(m, m, 4, 5, 6, 7, 0, 1, 2, 3));
    m = fmin8(m, __builtin_shufflevector(m, m, 2, 3, 0, 1, 6, 7, 4, 5));
    m = fmin8(m, __builtin_shufflevector(m, m, 1, 0, 3, 2, 5, 4, 7, 6));
    v8i eq = c == m;
    unsigned bits = 0;
    for (int l = 0; l < VW; l++)
        bits |= (unsigned)(eq[l] & 1) << l;
    return __builtin_ctz(bits);
}

/* 1/t for t = 1 .. BT_MAX_RATE + 32, at compile time (inv_t[t - 1]): the
 * exhaustive search below multiplies by these instead of dividing. */
#define INV1(n) (1.0f / (float)(n))
#define INV4(n) INV1(n), INV1((n) + 1), INV1((n) + 2), INV1((n) + 3)
#define INV16(n) INV4(n), INV4((n) + 4), INV4((n) + 8), INV4((n) + 12)
#define INV64(n) INV16(n), INV16((n) + 16), INV16((n) + 32), INV16((n) + 48)
static const float inv_t[5 * 64] = {INV64(1), INV64(65), INV64(129), INV64(193), INV64(257)};
_Static_assert(BT_MAX_RATE + 32 <= 5 * 64, "inv_t too short");
#undef INV1
#define INV1(n) (1.0 / (double)(n))
/* and in double for the pick, t = 1 .. BT_MAX_RATE (invd_t[t - 1]) */
static const double invd_t[4 * 64] = {INV64(1), INV64(65), INV64(129), INV64(193)};
#undef INV1
#undef INV4
#undef INV16
#undef INV64

/* The keys of eight candidates m_t = t0 + i, i = idx (consecutive, it
 * their reciprocals): (m_t + 1)(m_p + 1) for m_p the least that meets both
 * constraints, times 32, plus i; INT32_MAX where none does or m_t > hi.  So
 * the least key names the cheapest candidate, the first of equals, without
 * a search for the lane that holds the least cost.  Where rb, rd > 0,
 * B/rb >= D/rd exactly when B rd >= D rb, so the larger quotient takes one
 * divide.  Quotients are clamped at 2^17 (any m_p past BT_MAX_RATE is as
 * good as another: the caller splits) so that keys fit in 31 bits. */
static inline v8i rate_keys(int t0, v8i idx, int hi, v8f it, v8f A, v8f B, v8f C, v8f D, v8f T)
{
    v8f rb = T - A * it, rd = T - C * it;
    v8i bw = B * rd >= D * rb;
    v8f need = fmin8(fsel(bw, B, D) / fsel(bw, rb, rd), vsplat(131072.0f));
    v8i t1 = isplat(t0 + 1) + idx;
    /* unsigned: a lane that meets no constraint may wrap, harmlessly */
    v8u cost = (v8u)t1 * ((v8u)__builtin_convertvector(need, v8i) + 2u);
    v8i ok = (rb > vsplat(0.0f)) & (rd > vsplat(0.0f)) & (t1 <= isplat(hi + 1));
    return (((v8i)(cost << 5) | idx) & ok) | (isplat(INT32_MAX) & ~ok);
}

static double extent_invT = 1.0 / T_EXTENT;

void bt_backtrace_set_extent(double T)
{
    extent_T = T > 0.0 ? T : T_EXTENT;
    extent_invT = 1.0 / extent_T;
}

/* Smallest (m_t + 1)(m_p + 1) with A/m_t + B/m_p <= T and C/m_t + D/m_p <= T.
 * m_t is searched in float, m_p for the pick is computed in double, so float
 * rounding can cost a little optimality but never the rule.  The search runs
 * from the least feasible m_t to about twice it (the optimum of one
 * constraint alone sits at 2A/T; measured: a wider search changes no rate on
 * the benchmark scenes): when that is at most 32 values (nearly every cell
 * at 1080p), all of them at once, else eight spread candidates and then the
 * eight around the best.  The whole of it is one chain of dependent steps,
 * so it is written for latency: no divide where a product does. */
BT_CLONES static void choose_rates(double A, double B, double C, double D, int *mt, int *mp)
{
    const double T = extent_T;
    /* a product for A/T may round across an integer: that moves the search's
     * start by one, harmless since every candidate is checked */
    double lo_d = floor(dmax(A, C) * extent_invT) + 1.0;
    if (!(lo_d <= BT_MAX_RATE) || !(B >= 0.0) || !(D >= 0.0)) {
        /* more than the cap (or not a number at all): the caller splits */
        *mt = *mp = BT_MAX_RATE + 1;
        return;
    }
    int lo = lo_d < 1.0 ? 1 : (int)lo_d;
    int hi = lo * 2 + 4;
    if (hi > BT_MAX_RATE)
        hi = BT_MAX_RATE;
    const v8f vA = vsplat((float)A), vB = vsplat((float)B), vC = vsplat((float)C);
    const v8f vD = vsplat((float)D), vT = vsplat((float)T);
    const v8f lane = {0, 1, 2, 3, 4, 5, 6, 7};
    int best_t;
    if (hi - lo < 4 * VW) {
        const v8i lanei = {0, 1, 2, 3, 4, 5, 6, 7};
        v8i key[4];
        for (int b = 0; b < 4; b++) {
            v8f it;
            __builtin_memcpy(&it, &inv_t[lo + b * VW - 1], sizeof it);
            key[b] = rate_keys(lo, lanei + isplat(b * VW), hi, it, vA, vB, vC, vD, vT);
        }
        v8i m = vmin(vmin(key[0], key[1]), vmin(key[2], key[3]));
        m = vmin(m, __builtin_shufflevector(m, m, 4, 5, 6, 7, 0, 1, 2, 3));
        m = vmin(m, __builtin_shufflevector(m, m, 2, 3, 0, 1, 6, 7, 4, 5));
        m = vmin(m, __builtin_shufflevector(m, m, 1, 0, 3, 2, 5, 4, 7, 6));
        best_t = lo + (m[0] == INT32_MAX ? 0 : m[0] & 31); /* none: checked below */
    } else {
        float step = (float)(hi - lo) / (VW - 1);
        v8f t = __builtin_convertvector(
            __builtin_convertvector(vsplat((float)lo + 0.5f) + lane * vsplat(step), v8i), v8f);
        int l = argmin8(rate_cost(t, vA, vB, vC, vD, vT));
        int first = (int)t[l] - VW / 2 + 1;
        first = first < lo ? lo : first > hi - VW + 1 ? hi - VW + 1 : first;
        t = vsplat((float)first) + lane;
        v8f c = rate_cost(t, vA, vB, vC, vD, vT);
        c = fsel(t <= vsplat((float)hi), c, vsplat(INFINITY));
        best_t = first + argmin8(c);
    }
    /* The pick in double, A/t as A (1/t): within an ulp or two of the
     * quotient, so (1) may be missed by some 1e-16 of T, far inside what
     * T < 1 leaves to the half pixel; and a divide fewer in the chain. */
    for (; best_t <= BT_MAX_RATE; best_t++) {
        double rb = T - A * invd_t[best_t - 1], rd = T - C * invd_t[best_t - 1];
        if (rb > 0.0 && rd > 0.0) {
            double p = floor(dmax(B / rb, D / rd)) + 1.0;
            *mt = best_t;
            *mp = p > 1e9 ? 1000000000 : p < 1.0 ? 1 : (int)p;
            return;
        }
    }
    *mt = *mp = BT_MAX_RATE + 1;
}

/* The lanes of dice(): eight floats where the integer compares and
 * selects of eight 32-bit lanes are one AVX2 instruction, else four (one
 * SSE register; gcc turns a compare of a vector wider than the machine's
 * into one scalar compare per lane, which made an ARCH= build's sampling 8x
 * slower).  The lanes are independent samples, so the width changes no
 * result. */
#if defined(__AVX2__)
#define DV 8
#else
#define DV 4
#endif
typedef float vdf __attribute__((vector_size(DV * sizeof(float))));
typedef int32_t vdi __attribute__((vector_size(DV * sizeof(int32_t))));
enum { DBLK = (BT_MAX_RATE + 1 + DV - 1) / DV };
static inline vdf fspl(float a)
{
    vdf r;
    for (int l = 0; l < DV; l++)
        r[l] = a;
    return r;
}
static inline vdi ispl(int32_t a)
{
    vdi r;
    for (int l = 0; l < DV; l++)
        r[l] = a;
    return r;
}
static inline vdi imin(vdi a, vdi b) { vdi m = a < b; return (a & m) | (b & ~m); }
static inline vdi imax(vdi a, vdi b) { vdi m = a > b; return (a & m) | (b & ~m); }

/* Evaluates the (mt+1) x (mp+1) corners of the cell and z-tests them.  Each
 * theta row runs in two passes: cull, project and clip eight samples at a
 * time, then scatter the survivors into the buffer without branches. */
/* cos and sin of one angle */
typedef struct cs {
    double c, s;
} cs;
static inline cs cs_of(double a) { cs r = {cos(a), sin(a)}; return r; }
/* the angle of a plus the angle of b */
static inline cs cs_add(cs a, cs b) { cs r = {a.c * b.c - a.s * b.s, a.s * b.c + a.c * b.s}; return r; }

/* dice's per-phi rows, m of them (n real, the rest padding behind the eye,
 * never valid): P_j = q + B3 r sin phi, rho_j = R + r cos phi, cos phi, the
 * facing term and phi's bits, by a rotation recurrence instead of sin/cos
 * per sample. */
static inline void phi_rows(const bt_ctx *k, double p0, cs P0, double dp, cs DP, int n, int m,
                            float *fx, float *fy, float *fz, float *fr, float *fc, float *fg,
                            uint32_t *pb)
{
    const bt_view *v = k->v;
    double c = P0.c, sn = P0.s, cd = DP.c, sd = DP.s;
    for (int j = 0; j < m; j++) {
        if (j >= n) {
            fx[j] = fy[j] = fr[j] = fc[j] = fg[j] = 0.0f;
            fz[j] = -1.0f;
            pb[j] = 0;
            continue;
        }
        double h = v->r * sn;
        fx[j] = (float)(k->q.x + k->B3.x * h);
        fy[j] = (float)(k->q.y + k->B3.y * h);
        fz[j] = (float)(k->q.z + k->B3.z * h);
        fr[j] = (float)(v->R + v->r * c);
        fc[j] = (float)c;
        fg[j] = (float)(sn * k->qb3 + v->r);
        pb[j] = bt_param_phi(p0 + j * dp);
        double cn = c * cd - sn * sd;
        sn = sn * cd + c * sd;
        c = cn;
    }
}

BT_CLONES static void dice(bt_ctx *k, double t0, cs T0, double dt, cs DT, int mt, double p0, cs P0,
                 double dp, cs DP, int mp, double tau)
{
    const bt_view *v = k->v;
    const vdf F = fspl((float)v->focal), cx = fspl((float)v->cx), cy = fspl((float)v->cy);
    const vdf W = fspl((float)v->width), H = fspl((float)v->height), zero = fspl(0.0f);
    const vdf sense = fspl((float)k->sense), ftau = fspl((float)tau);
    const vdi width = ispl((int32_t)v->width);
    uint64_t *px = k->zb->px;
    uint64_t written = 0;
    vdi xmin = ispl(INT32_MAX), xmax = ispl(INT32_MIN);
    vdi ymin = ispl(INT32_MAX), ymax = ispl(INT32_MIN);

    /* per phi (phi_rows) */
    vdf Px[DBLK], Py[DBLK], Pz[DBLK], rho[DBLK], cphi[DBLK], G[DBLK];
    union { vdi v[DBLK]; uint32_t u[DBLK * DV]; } slot, pbits;
    /* the entries, built whole in the vector pass: the scatter below then
     * loads one word a sample instead of joining two halves */
    union { vdi v[2 * DBLK]; uint64_t u[DBLK * DV]; } ent;
    const int n = mp + 1, nb = (n + DV - 1) / DV;
    phi_rows(k, p0, P0, dp, DP, n, nb * DV, (float *)Px, (float *)Py, (float *)Pz, (float *)rho,
             (float *)cphi, (float *)G, pbits.u);

    double ct = T0.c, st = T0.s, cdt = DT.c, sdt = DT.s;
    for (int i = 0; i <= mt; i++) {
        const vdf Ux = fspl((float)(k->B1.x * ct + k->B2.x * st));
        const vdf Uy = fspl((float)(k->B1.y * ct + k->B2.y * st));
        const vdf Uz = fspl((float)(k->B1.z * ct + k->B2.z * st));
        const vdf K = fspl((float)(k->qb1 * ct + k->qb2 * st + v->R)); /* q.u + R */
        const vdi tbits = ispl((int32_t)(bt_param_theta(t0 + i * dt) | v->zobj));
        for (int b = 0; b < nb; b++) {
            vdf f = sense * (cphi[b] * K + G[b]);
            vdf ax = Px[b] + Ux * rho[b];
            vdf ay = Py[b] + Uy * rho[b];
            vdf az = Pz[b] + Uz * rho[b];
            vdf inv = F / az;
            vdf sx = cx + ax * inv;
            vdf sy = cy - ay * inv;
            vdi ok = (f < ftau) & (az > zero) & (sx >= zero) & (sx < W) & (sy >= zero) & (sy < H);
            /* out-of-range floats never reach the int conversion */
            vdi ix = __builtin_convertvector((vdf)((vdi)sx & ok), vdi);
            vdi iy = __builtin_convertvector((vdf)((vdi)sy & ok), vdi);
            slot.v[b] = (iy * width + ix) & ok;
            vdf d2 = ax * ax + ay * ay + az * az;
            const vdi dq = (vdi)d2 | ~ok, lw = tbits | pbits.v[b] | ~ok;
            /* each entry's two halves side by side, in memory order */
#if __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
            const vdi w0 = dq, w1 = lw;
#else
            const vdi w0 = lw, w1 = dq;
#endif
#if DV == 8
            ent.v[2 * b] = __builtin_shufflevector(w0, w1, 0, 8, 1, 9, 2, 10, 3, 11);
            ent.v[2 * b + 1] = __builtin_shufflevector(w0, w1, 4, 12, 5, 13, 6, 14, 7, 15);
#else
            ent.v[2 * b] = __builtin_shufflevector(w0, w1, 0, 4, 1, 5);
            ent.v[2 * b + 1] = __builtin_shufflevector(w0, w1, 2, 6, 3, 7);
#endif
            /* the box of every in-image sample holds every pixel written */
            xmin = imin(xmin, ix | (~ok & ispl(INT32_MAX)));
            ymin = imin(ymin, iy | (~ok & ispl(INT32_MAX)));
            xmax = imax(xmax, (ix & ok) | (~ok & ispl(INT32_MIN)));
            ymax = imax(ymax, (iy & ok) | (~ok & ispl(INT32_MIN)));
        }
        /* invalid lanes carry z = all ones at pixel 0: they never win */
        for (int j0 = 0; j0 < 2; j0++)
        for (int j = j0; j < n; j += 2) {
            uint64_t z = ent.u[j];
            uint64_t *sp = px + slot.u[j];
            uint64_t old = *sp;
            int win = z < old;
            *sp = win ? z : old;
            written += (uint64_t)win;
        }
        double cn = ct * cdt - st * sdt;
        st = st * cdt + ct * sdt;
        ct = cn;
    }
    k->st->samples += (uint64_t)(mt + 1) * (uint64_t)(mp + 1);
    k->st->written += written;
    k->st->cells++;
    if (written) {
        bt_rect bb = {INT32_MAX, INT32_MAX, INT32_MIN, INT32_MIN};
        for (int l = 0; l < DV; l++) {
            bb.x0 = xmin[l] < bb.x0 ? xmin[l] : bb.x0;
            bb.y0 = ymin[l] < bb.y0 ? ymin[l] : bb.y0;
            bb.x1 = xmax[l] + 1 > bb.x1 ? xmax[l] + 1 : bb.x1;
            bb.y1 = ymax[l] + 1 > bb.y1 ? ymax[l] + 1 : bb.y1;
        }
        k->st->bbox = bt_rect_union(k->st->bbox, bb);
    }
}

/* Interval bounds on the screen derivatives over the SPLIT_T x SPLIT_P
 * sub-boxes of a cell (half-widths sht, shp), one sub-box per lane of
 * blocks of DW doubles (spare lanes repeat sub-box 0).  In a sub-box
 * with centre p (camera coordinates, relative to the eye) and derivative
 * d = dx/ds there, each coordinate of the points and of the derivative
 * stays within a radius of its value at the centre (below), so with
 * (a, b, z) = x - e
 *     |d(screen x)/ds| = F |da z - a dz| / z^2
 * is at most F/zs^2 times a bound of the numerator (dv_absdiff), zs being no
 * more than any z in the sub-box (nor than zmin, the whole cell's bound).
 * g gets the largest over the sub-boxes: theta x, theta y, phi x, phi y.
 * TA, PA: the cell's corner; o: cos and sin of the sub-box centres'
 * offsets inside it (sub_offsets).
 *
 * Blocks of one register (eight doubles with AVX-512, four with AVX, two
 * with SSE2): without AVX-512 an eight-lane vector spilled most of the
 * bound's forty-odd live values to the stack (measured, Zen 3: this
 * function took 24% of a 1080p frame), and a compare wider than the
 * machine's becomes a scalar compare per lane.  With AVX-512's 32 registers
 * one block of eight holds them, half the instructions of two blocks of
 * four (measured, Zen 5: bound_ms 0.557 -> 0.411 at 1080p).  The width
 * changes no result: each lane computes the same, and the maximum runs
 * over the sub-boxes in the eight-lane order. */
#if defined(__AVX512F__)
#define DW 8 /* all six sub-boxes in one register: 32 of them hold the live values */
#elif defined(__AVX__)
#define DW 4
#else
#define DW 2 /* SSE2: one register, for the reason dice() has four lanes there */
#endif
typedef double v4d __attribute__((vector_size(DW * sizeof(double))));
typedef int64_t v4l __attribute__((vector_size(DW * sizeof(int64_t))));
static inline v4d dsplat(double a)
{
    v4d r;
    for (int l = 0; l < DW; l++)
        r[l] = a;
    return r;
}
static inline __attribute__((unused)) v4d dvsel(v4l m, v4d a, v4d b) { return (v4d)(((v4l)a & m) | ((v4l)b & ~m)); }
/* a < b ? a : b and a > b ? a : b, lane by lane: what MINPD and MAXPD
 * compute (the second operand on a NaN or two zeros), so on x86 one
 * instruction each; gcc wrote the selects as a compare and two xors. */
#if DW == 8 /* AVX-512 (above) */
static inline v4d dvmin(v4d a, v4d b) { return (v4d)_mm512_min_pd((__m512d)a, (__m512d)b); }
static inline v4d dvmax(v4d a, v4d b) { return (v4d)_mm512_max_pd((__m512d)a, (__m512d)b); }
#elif DW == 4 /* AVX */
static inline v4d dvmin(v4d a, v4d b) { return (v4d)_mm256_min_pd((__m256d)a, (__m256d)b); }
static inline v4d dvmax(v4d a, v4d b) { return (v4d)_mm256_max_pd((__m256d)a, (__m256d)b); }
#elif defined(__SSE2__)
static inline v4d dvmin(v4d a, v4d b) { return (v4d)_mm_min_pd((__m128d)a, (__m128d)b); }
static inline v4d dvmax(v4d a, v4d b) { return (v4d)_mm_max_pd((__m128d)a, (__m128d)b); }
#else
static inline v4d dvmin(v4d a, v4d b) { return dvsel(a < b, a, b); }
static inline v4d dvmax(v4d a, v4d b) { return dvsel(a > b, a, b); }
#endif
/* |a|: the sign bit cleared, one instruction (MAXPD of a and -a was two) */
static inline v4d dvabs(v4d a) { return (v4d)((v4l)a & ~(v4l)dsplat(-0.0)); }
/* The largest lane of a (no NaN), by halving. */
static inline double hmax(v4d a)
{
#if DW == 8
    a = dvmax(a, __builtin_shufflevector(a, a, 4, 5, 6, 7, 0, 1, 2, 3));
    a = dvmax(a, __builtin_shufflevector(a, a, 2, 3, 0, 1, 6, 7, 4, 5));
#elif DW == 4
    a = dvmax(a, __builtin_shufflevector(a, a, 2, 3, 0, 1));
#endif
    return dmax(a[0], a[1]);
}
/* A bound on |x y - u w| for x in [xm +- xr], y in [ym +- yr] and so on,
 * from |x y - xm ym| <= |xm| yr + |ym| xr + xr yr (and the same for u w):
 * looser than the interval product only by the second-order xr yr terms
 * (measured: 3.879 -> 3.880 samples per covered pixel at 1080p) in half
 * the instructions, and the |.| of a centre value is shared by the four
 * bounds that use it. */
static inline v4d dv_absdiff(v4d xm, v4d xr, v4d ym, v4d yr, v4d um, v4d ur, v4d wm, v4d wr)
{
    return dvabs(xm * ym - um * wm) + (dvabs(xm) * yr + dvabs(ym) * xr + xr * yr) +
           (dvabs(um) * wr + dvabs(wm) * ur + ur * wr);
}
#define NSUB (SPLIT_T * SPLIT_P)
#define NSUB_BLK ((NSUB + DW - 1) / DW)
/* cos and sin of the offsets of the sub-box centres inside a cell, lane by
 * lane (spare lanes repeat sub-box 0), so that sub_bounds turns them into
 * the centres' angles in vector arithmetic: filling its lanes one by one
 * from scalars went through the stack and stalled on the reload (a wide
 * load of narrower stores). */
typedef struct sub_offs {
    v4d tc[NSUB_BLK], ts[NSUB_BLK], pc[NSUB_BLK], ps[NSUB_BLK];
} sub_offs;

static void sub_offsets(const double (*ot)[2], const double (*op)[2], sub_offs *o)
{
    for (int blk = 0; blk < NSUB_BLK; blk++)
        for (int l = 0; l < DW; l++) {
            int sb = blk * DW + l, c = sb < NSUB ? sb : 0, a = c / SPLIT_P, b = c % SPLIT_P;
            o->tc[blk][l] = ot[2 * a + 1][0];
            o->ts[blk][l] = ot[2 * a + 1][1];
            o->pc[blk][l] = op[2 * b + 1][0];
            o->ps[blk][l] = op[2 * b + 1][1];
        }
}

BT_CLONES static void sub_bounds(const bt_ctx *k, cs TA, cs PA, const sub_offs *o, double sht, double shp,
                       double zmin, double g[4])
{
    const bt_view *v = k->v;
    const double srad = k->rho_theta * sht + v->r * shp, svar = v->r * (sht + shp);
    const v4d Sr = dsplat(srad), Sv = dsplat(svar);
    const double e = 0.5 * (sht + shp) * (sht + shp), eR = (v->R + v->r) * e, er = v->r * e;
    v4d G[4][NSUB_BLK];
    for (int blk = 0; blk < NSUB_BLK; blk++) {
        /* the centres' angles: cs_add(TA, offset), cs_add(PA, offset) */
        v4d tc = TA.c * o->tc[blk] - TA.s * o->ts[blk], ts = TA.s * o->tc[blk] + TA.c * o->ts[blk];
        v4d pc = PA.c * o->pc[blk] - PA.s * o->ps[blk], psn = PA.s * o->pc[blk] + PA.c * o->ps[blk];
        /* u, du/dtheta, the sub-box centre relative to the eye, the derivatives */
        v4d Ux = k->B1.x * tc + k->B2.x * ts, Uy = k->B1.y * tc + k->B2.y * ts,
            Uz = k->B1.z * tc + k->B2.z * ts;
        v4d Tx = k->B2.x * tc - k->B1.x * ts, Ty = k->B2.y * tc - k->B1.y * ts,
            Tz = k->B2.z * tc - k->B1.z * ts;
        v4d rho = v->R + v->r * pc, h = v->r * psn, hc = v->r * pc;
        v4d px = k->q.x + Ux * rho + k->B3.x * h, py = k->q.y + Uy * rho + k->B3.y * h,
            pz = k->q.z + Uz * rho + k->B3.z * h;
        v4d dtx = Tx * rho, dty = Ty * rho, dtz = Tz * rho;
        v4d dpx = k->B3.x * hc - Ux * h, dpy = k->B3.y * hc - Uy * h, dpz = k->B3.z * hc - Uz * h;
        /* How far each coordinate of x, x_theta and x_phi strays from its
         * value at the centre: Taylor, the first order from the centre's
         * derivatives and the rest at most (1/2) M (sht + shp)^2, M bounding
         * the second derivatives (R + r for x and x_theta, r for x_phi); or
         * the cruder norm bounds srad, srad and svar, whichever is smaller. */
        v4d rx = dvmin(Sr, dvabs(dtx) * sht + dvabs(dpx) * shp + eR),
            ry = dvmin(Sr, dvabs(dty) * sht + dvabs(dpy) * shp + eR),
            rz = dvmin(Sr, dvabs(dtz) * sht + dvabs(dpz) * shp + eR);
        /* d/dtheta of x_theta = -rho u, d/dphi of it = -r sin phi u' */
        v4d vtx = dvmin(Sr, dvabs(rho * Ux) * sht + dvabs(h * Tx) * shp + eR),
            vty = dvmin(Sr, dvabs(rho * Uy) * sht + dvabs(h * Ty) * shp + eR),
            vtz = dvmin(Sr, dvabs(rho * Uz) * sht + dvabs(h * Tz) * shp + eR);
        /* d/dphi of x_phi = -(r cos phi u + r sin phi b3), d/dtheta of it = -r sin phi u' */
        v4d vpx = dvmin(Sv, dvabs(hc * Ux + h * k->B3.x) * shp + dvabs(h * Tx) * sht + er),
            vpy = dvmin(Sv, dvabs(hc * Uy + h * k->B3.y) * shp + dvabs(h * Ty) * sht + er),
            vpz = dvmin(Sv, dvabs(hc * Uz + h * k->B3.z) * shp + dvabs(h * Tz) * sht + er);
        v4d zs = dvmax(pz - rz, dsplat(zmin));
        v4d sc = v->focal / (zs * zs);
        /* d(a/z) = (da z - a dz) / z^2, the same for b */
        G[0][blk] = dv_absdiff(dtx, vtx, pz, rz, px, rx, dtz, vtz) * sc;
        G[1][blk] = dv_absdiff(dty, vty, pz, rz, py, ry, dtz, vtz) * sc;
        G[2][blk] = dv_absdiff(dpx, vpx, pz, rz, px, rx, dpz, vpz) * sc;
        G[3][blk] = dv_absdiff(dpy, vpy, pz, rz, py, ry, dpz, vpz) * sc;
    }
    /* Without a NaN the largest lane, in any order: the lanes hold just the
     * eight-lane code's values.  (Equal values differ only in the sign of a
     * zero, which no rate sees.)  In vector steps: the scalar loop below
     * branched on every comparison and mispredicted. */
    v4l nan = G[0][0] != G[0][0];
    for (int q = 0; q < 4; q++)
        for (int blk = 0; blk < NSUB_BLK; blk++)
            nan |= G[q][blk] != G[q][blk];
    int any = 0;
    for (int l = 0; l < DW; l++)
        any |= nan[l] != 0;
    if (!any) {
        for (int q = 0; q < 4; q++) {
            v4d m = dsplat(0.0);
            for (int blk = 0; blk < NSUB_BLK; blk++)
                m = dvmax(m, G[q][blk]);
            g[q] = hmax(m);
        }
        return;
    }
    /* the lanes in order, as the eight-lane code took them (with a NaN the
     * order decides the result) */
    for (int q = 0; q < 4; q++) {
        double m = 0.0;
        for (int l = 0; l < 8; l++) {
            int sb = l < NSUB ? l : 0;
            m = dmax(m, G[q][sb / DW][sb % DW]);
        }
        g[q] = m;
    }
}

/* cos, sin of the step h/m: from the tile's table for level-0 cells */
static inline cs step_cs(double (*tab)[3], unsigned char *have, int level, double h, int m,
                         double *step)
{
    if (level > 0) {
        *step = h / m;
        return cs_of(*step);
    }
    if (!have[m]) {
        tab[m][0] = h / m;
        tab[m][1] = cos(tab[m][0]);
        tab[m][2] = sin(tab[m][0]);
        have[m] = 1;
    }
    *step = tab[m][0];
    cs r = {tab[m][1], tab[m][2]};
    return r;
}

/* The cell [ta, ta + 2 ht] x [pa, pa + 2 hp]; TA, PA: cos and sin of ta, pa. */
BT_CLONES static void cell(bt_ctx *k, double ta, double ht, cs TA, double pa, double hp, cs PA, int level)
{
    const bt_view *v = k->v;
    if (k->over)
        return;
    k->spent += BT_CELL_COST;
    /* cos, sin of the offsets j ht / SPLIT_T, j = 0 .. 2 SPLIT_T (and in phi) */
    double lt[2 * SPLIT_T + 1][2], lp[2 * SPLIT_P + 1][2];
    const double (*ot)[2] = k->offT, (*op)[2] = k->offP;
    sub_offs lo;
    const sub_offs *so = k->off0;
    if (level > 0) {
        for (int j = 0; j <= 2 * SPLIT_T; j++) {
            lt[j][0] = cos(j * ht / SPLIT_T);
            lt[j][1] = sin(j * ht / SPLIT_T);
        }
        for (int j = 0; j <= 2 * SPLIT_P; j++) {
            lp[j][0] = cos(j * hp / SPLIT_P);
            lp[j][1] = sin(j * hp / SPLIT_P);
        }
        ot = (const double (*)[2])lt;
        op = (const double (*)[2])lp;
        sub_offsets(ot, op, &lo);
        so = &lo;
    }
#define OFF(tab, j) ((cs){(tab)[j][0], (tab)[j][1]})
    cs TM = cs_add(TA, OFF(ot, SPLIT_T)), PM = cs_add(PA, OFF(op, SPLIT_P));
    double ct = TM.c, st = TM.s, cp = PM.c, sp = PM.s;

    /* Centre point relative to the eye, in camera coordinates, and a ball
     * holding the whole patch: arc lengths bound the distance. */
    bt_vec3 U = v3_lin(k->B1, ct, k->B2, st);
    double rho_c = v->R + v->r * cp;
    bt_vec3 p = v3_add(k->q, v3_lin(U, rho_c, k->B3, v->r * sp));
    double rad = k->rho_theta * ht + v->r * hp;
    if (!isfinite(p.z) || !isfinite(rad))
        return; /* validation bounds the scene, so this is only a safeguard */

    /* Frustum: behind the eye, or outside a side plane (planes pass through
     * the eye, so a signed distance below -rad means the whole ball is out). */
    if (p.z + rad <= 0.0)
        return;
    for (int i = 0; i < k->nplanes; i++) {
        const double *n = k->planes[i];
        if (n[0] * p.x + n[1] * p.y + n[2] * p.z < -rad)
            return;
    }

    /* Facing: the whole cell faces away if f stays above tau everywhere. */
    double f = k->sense * (cp * (k->qb1 * ct + k->qb2 * st + v->R) + sp * k->qb3 + v->r);
    double fvar = k->L_theta * ht + k->L_phi * hp;
    if (f - fvar >= fvar)
        return; /* above any sub-cell's tau (tau <= fvar) everywhere */

    double zmin = p.z - rad;
    int split = 0;
    int mt = 1, mp = 1;
    if (zmin <= 1e-9 * (fabs(p.z) + rad)) {
        split = 1; /* crosses the eye plane: no bound on the projection */
    } else {
        /* the largest of the bounds over sub-boxes of half-widths (sht, shp) */
        double sht = ht / SPLIT_T, shp = hp / SPLIT_P;
        double g[4];
        sub_bounds(k, TA, PA, so, sht, shp, zmin, g);
        double gtx = g[0], gty = g[1], gpx = g[2], gpy = g[3];
        choose_rates(gtx * 2.0 * ht, gpx * 2.0 * hp, gty * 2.0 * ht, gpy * 2.0 * hp, &mt, &mp);
        if (mt > BT_MAX_RATE || mp > BT_MAX_RATE)
            split = 1;
    }
    if (split && level < BT_MAX_LEVEL) {
        double qt = 0.5 * ht, qp = 0.5 * hp;
        cell(k, ta, qt, TA, pa, qp, PA, level + 1);
        cell(k, ta + ht, qt, TM, pa, qp, PA, level + 1);
        cell(k, ta, qt, TA, pa + hp, qp, PM, level + 1);
        cell(k, ta + ht, qt, TM, pa + hp, qp, PM, level + 1);
        return;
    }
#undef OFF
    if (split) {
        /* Out of levels (the surface touches the eye plane): dice at the cap
         * with per-sample clipping; coverage is not guaranteed here. */
        mt = mt > BT_MAX_RATE ? BT_MAX_RATE : mt;
        mp = mp > BT_MAX_RATE ? BT_MAX_RATE : mp;
    }
    /* the steps from the table at level 0: no division on the way from
     * the rates to the tau test */
    double dt, dp;
    cs DT = step_cs(k->stepT, k->haveT, level, 2.0 * ht, mt, &dt);
    cs DP = step_cs(k->stepP, k->haveP, level, 2.0 * hp, mp, &dp);
    double tau = 0.5 * (k->L_theta * dt + k->L_phi * dp);
    if (f - fvar >= tau)
        return;
    uint64_t n = (uint64_t)(mt + 1) * (uint64_t)(mp + 1);
    if (k->spent + n > k->budget) {
        k->over = 1;
        return;
    }
    k->spent += n;
    if (!dicing)
        return;
    uint64_t t0 = ticks();
    dice(k, ta, TA, dt, DT, mt, pa, PA, dp, DP, mp, tau);
    k->dice_ticks += ticks() - t0;
}

int bt_backtrace_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    bt_ctx k;
    memset(&k, 0, sizeof k);
    k.v = v;
    k.zb = zb;
    k.st = st;
    bt_vec3 qw = v3_sub(v->c, v->eye);
    k.q = to_cam(v, qw);
    k.B1 = to_cam(v, v->b1);
    k.B2 = to_cam(v, v->b2);
    k.B3 = to_cam(v, v->b3);
    k.qb1 = v3_dot(qw, v->b1);
    k.qb2 = v3_dot(qw, v->b2);
    k.qb3 = v3_dot(qw, v->b3);
    double qperp = sqrt(k.qb1 * k.qb1 + k.qb2 * k.qb2);
    k.L_theta = qperp;
    k.L_phi = sqrt((qperp + v->R) * (qperp + v->R) + k.qb3 * k.qb3);
    k.sense = v->inside ? -1.0 : 1.0;
    k.rho_theta = v->R + v->r;
    k.budget = (uint64_t)BT_BUDGET_PER_PX * v->width * v->height + BT_BUDGET_BASE;
    /* Side planes through the eye with inward normals: x >= 0 is
     * a * F + (cx) z >= 0 ... written as n . (a, b, z) >= 0. */
    double F = v->focal;
    double pl[4][3] = {
        {F, 0, v->cx},                       /* sx >= 0 */
        {-F, 0, (double)v->width - v->cx},   /* sx <= W */
        {0, -F, v->cy},                      /* sy >= 0 (sy = cy - F b / z) */
        {0, F, (double)v->height - v->cy},   /* sy <= H */
    };
    /* A side the whole torus lies inside (its centre R + r or more inside:
     * every point is within R + r of it) culls no cell, since each cell's
     * ball holds a point of the torus: so it is not tested (measured: the
     * four tests were a twentieth of cell() with the torus in view; 1080p
     * bound/sample 0.0833 -> 0.0828). */
    for (int i = 0; i < 4; i++) {
        double l = sqrt(pl[i][0] * pl[i][0] + pl[i][1] * pl[i][1] + pl[i][2] * pl[i][2]);
        double n[3] = {pl[i][0] / l, pl[i][1] / l, pl[i][2] / l};
        if (n[0] * k.q.x + n[1] * k.q.y + n[2] * k.q.z >= v->R + v->r)
            continue;
        for (int c = 0; c < 3; c++)
            k.planes[k.nplanes][c] = n[c];
        k.nplanes++;
    }

    uint32_t nu, nv;
    bt_backtrace_domain(v, &nu, &nv);
    double dT = 2.0 * M_PI / nu, dP = 2.0 * M_PI / nv;
    /* cos and sin of the tile's base-grid angles: a function of the index
     * alone, so every tiling sees the same values */
    double tb[BT_MAX_BASE_T + 1][2], pb[BT_MAX_BASE_P + 1][2];
    for (uint32_t iu = t->u0; iu <= t->u1 && t->u1 > t->u0; iu++) {
        tb[iu - t->u0][0] = cos(iu * dT);
        tb[iu - t->u0][1] = sin(iu * dT);
    }
    for (uint32_t jv = t->v0; jv <= t->v1 && t->v1 > t->v0; jv++) {
        pb[jv - t->v0][0] = cos(jv * dP);
        pb[jv - t->v0][1] = sin(jv * dP);
    }
    for (int j = 0; j <= 2 * SPLIT_T; j++) {
        k.offT[j][0] = cos(j * (0.5 * dT) / SPLIT_T);
        k.offT[j][1] = sin(j * (0.5 * dT) / SPLIT_T);
    }
    for (int j = 0; j <= 2 * SPLIT_P; j++) {
        k.offP[j][0] = cos(j * (0.5 * dP) / SPLIT_P);
        k.offP[j][1] = sin(j * (0.5 * dP) / SPLIT_P);
    }
    sub_offs off0;
    sub_offsets((const double (*)[2])k.offT, (const double (*)[2])k.offP, &off0);
    k.off0 = &off0;
    const double ms0 = bt_now_ms();
    const uint64_t t0 = ticks();
    for (uint32_t iu = t->u0; iu < t->u1; iu++)
        for (uint32_t jv = t->v0; jv < t->v1; jv++) {
            cs TA = {tb[iu - t->u0][0], tb[iu - t->u0][1]};
            cs PA = {pb[jv - t->v0][0], pb[jv - t->v0][1]};
            cell(&k, iu * dT, 0.5 * dT, TA, jv * dP, 0.5 * dP, PA, 0);
        }
    const uint64_t all = ticks() - t0;
    if (all > 0 && k.dice_ticks <= all)
        st->bound_ms += (bt_now_ms() - ms0) * (double)(all - k.dice_ticks) / (double)all;
    if (k.over) {
        /* the eye's distance to the surface: to the tube's centre circle, less r */
        double dc = hypot(qperp - v->R, k.qb3);
        if (err)
            snprintf(err, BT_ERR_LEN,
                     "backtrace: this view needs more than %llu samples in one tile (%u per "
                     "pixel), " BT_WORK_OVER ": the eye is %.3g from the surface of a tube of radius %.3g; render "
                     "it with the analytic or march method",
                     (unsigned long long)k.budget, BT_BUDGET_PER_PX, fabs(dc - v->r), v->r);
        return -1;
    }
    return 0;
}
