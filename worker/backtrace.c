/* backtrace.c - the default method: forward projection diced per cell.
 *
 * The torus x(theta, phi) = c + u(theta) (R + r cos phi) + b3 r sin phi, with
 * u(theta) = b1 cos theta + b2 sin theta (paper 2.1), is split into a base
 * grid of cells in (theta, phi).  For each cell we bound the screen-space
 * derivatives of the projection over the whole cell and pick dicing rates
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
 */
#include "render.h"

#include <float.h>
#include <stdio.h>
#include <stdlib.h>

#define T_EXTENT 0.98      /* T in (1): margin for rounding in float math */

static double extent_T = T_EXTENT;

void bt_backtrace_set_extent(double T) { extent_T = T > 0.0 ? T : T_EXTENT; }
#define BT_MAX_RATE 256    /* sub-cells along one side of a diced cell */
#define BT_MAX_LEVEL 12    /* recursive splits of one base cell */
#define CELL_PX 16.0       /* target base-cell size on screen, pixels */
#define BT_MAX_BASE_T 128
#define BT_MAX_BASE_P 64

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
    double planes[4][3];/* inward normals of the frustum sides, camera coords */
    double rho_theta;   /* sup |dx/dtheta| = R + r */
} bt_ctx;

static inline bt_vec3 to_cam(const bt_view *v, bt_vec3 w)
{
    return v3(v3_dot(w, v->right), v3_dot(w, v->up), v3_dot(w, v->fwd));
}

static int iclamp(int a, int lo, int hi) { return a < lo ? lo : a > hi ? hi : a; }

void bt_backtrace_domain(const bt_view *v, uint32_t *nu, uint32_t *nv)
{
    /* Cells of about CELL_PX on screen at the torus's distance, so that the
     * per-cell bounds are tight and corner sharing overhead stays small; and
     * at least 96 x 32, because the bounds loosen with a cell's angular size
     * (measured: 7.1 samples per covered pixel at 640x480 with 46 x 18 cells,
     * 5.7 with 96 x 32; unchanged at 1080p and above). */
    double dist = v3_len(v3_sub(v->c, v->eye));
    double near = fmax(dist - (v->R + v->r), 1e-3 * (v->R + v->r));
    double px_per_unit = v->focal / fmax(near, 0.5 * dist);
    double nt = 2.0 * M_PI * (v->R + v->r) * px_per_unit / CELL_PX;
    double np = 2.0 * M_PI * v->r * px_per_unit / CELL_PX;
    *nu = (uint32_t)iclamp((int)ceil(fmin(nt, 1e6)), 96, BT_MAX_BASE_T);
    *nv = (uint32_t)iclamp((int)ceil(fmin(np, 1e6)), 32, BT_MAX_BASE_P);
}

/* Interval [lo, hi] helpers for the derivative bounds. */
typedef struct { double lo, hi; } ival;
static inline ival iv(double mid, double rad) { ival r = {mid - rad, mid + rad}; return r; }
static inline ival iv_mul(ival a, ival b)
{
    double p1 = a.lo * b.lo, p2 = a.lo * b.hi, p3 = a.hi * b.lo, p4 = a.hi * b.hi;
    ival r = {fmin(fmin(p1, p2), fmin(p3, p4)), fmax(fmax(p1, p2), fmax(p3, p4))};
    return r;
}
static inline ival iv_sub(ival a, ival b) { ival r = {a.lo - b.hi, a.hi - b.lo}; return r; }
static inline double iv_abs(ival a) { return fmax(fabs(a.lo), fabs(a.hi)); }

/* sup over the cell of |d(screen x)/ds| and |d(screen y)/ds| for a direction
 * s whose derivative dx/ds is d (camera coords) at the centre and varies by
 * at most dvar; p is the centre point relative to the eye, varying by rho. */
static void deriv_bound(const bt_ctx *k, bt_vec3 p, double rho, bt_vec3 d, double dvar,
                        double zmin, double *gx, double *gy)
{
    ival a = iv(p.x, rho), b = iv(p.y, rho), z = iv(p.z, rho);
    ival da = iv(d.x, dvar), db = iv(d.y, dvar), dz = iv(d.z, dvar);
    /* d(a/z) = (da z - a dz) / z^2 */
    double nx = iv_abs(iv_sub(iv_mul(da, z), iv_mul(a, dz)));
    double ny = iv_abs(iv_sub(iv_mul(db, z), iv_mul(b, dz)));
    double s = k->v->focal / (zmin * zmin);
    *gx = nx * s;
    *gy = ny * s;
}

/* Smallest (m_t + 1)(m_p + 1) with A/m_t + B/m_p <= T and C/m_t + D/m_p <= T. */
static void choose_rates(double A, double B, double C, double D, int *mt, int *mp)
{
    const double T = extent_T;
    double lo_d = floor(fmax(A, C) / T) + 1.0;
    if (!(lo_d <= BT_MAX_RATE) || !(B >= 0.0) || !(D >= 0.0)) {
        /* more than the cap (or not a number at all): the caller splits */
        *mt = *mp = BT_MAX_RATE + 1;
        return;
    }
    int lo = lo_d < 1.0 ? 1 : (int)lo_d;
    int best_t = -1, best_p = -1;
    double best = DBL_MAX;
    /* The optimum of one constraint alone sits at m_t = 2A/T, about twice
     * the lower bound; searching to twice it (plus a little) covers both
     * (measured: a wider search changes no rate on the benchmark scenes). */
    int hi = lo * 2 + 4;
    if (hi > BT_MAX_RATE)
        hi = BT_MAX_RATE;
    for (int t = lo; t <= hi; t++) {
        double rb = T - A / t, rd = T - C / t;
        if (rb <= 0.0 || rd <= 0.0)
            continue;
        double need = fmax(B / rb, D / rd);
        double p = floor(need) + 1.0;
        if (p < 1.0)
            p = 1.0;
        double cost = (double)(t + 1) * (p + 1.0);
        if (cost < best) {
            best = cost;
            best_t = t;
            best_p = p > 1e9 ? 1000000000 : (int)p;
        }
    }
    if (best_t < 0) {
        best_t = hi;
        best_p = BT_MAX_RATE + 1;
    }
    *mt = best_t;
    *mp = best_p;
}

/* Eight lanes of the first pass; GCC and Clang lower these vector types to
 * AVX (or pairs of SSE registers) without intrinsics. */
#define VW 8
typedef float v8f __attribute__((vector_size(VW * sizeof(float))));
typedef int32_t v8i __attribute__((vector_size(VW * sizeof(int32_t))));
enum { NBLK = (BT_MAX_RATE + 1 + VW - 1) / VW };

static inline v8f vsplat(float a) { return (v8f){a, a, a, a, a, a, a, a}; }
static inline v8i isplat(int32_t a) { return (v8i){a, a, a, a, a, a, a, a}; }
static inline v8i vmin(v8i a, v8i b) { v8i m = a < b; return (a & m) | (b & ~m); }
static inline v8i vmax(v8i a, v8i b) { v8i m = a > b; return (a & m) | (b & ~m); }

/* Evaluates the (mt+1) x (mp+1) corners of the cell and z-tests them.  Each
 * theta row runs in two passes: cull, project and clip eight samples at a
 * time, then scatter the survivors into the buffer without branches. */
static void dice(bt_ctx *k, double t0, double dt, int mt, double p0, double dp, int mp, double tau)
{
    const bt_view *v = k->v;
    const v8f F = vsplat((float)v->focal), cx = vsplat((float)v->cx), cy = vsplat((float)v->cy);
    const v8f W = vsplat((float)v->width), H = vsplat((float)v->height), zero = vsplat(0.0f);
    const v8f sense = vsplat((float)k->sense), ftau = vsplat((float)tau);
    const v8i width = isplat((int32_t)v->width);
    uint64_t *px = k->zb->px;
    uint64_t written = 0;
    v8i xmin = isplat(INT32_MAX), xmax = isplat(INT32_MIN);
    v8i ymin = isplat(INT32_MAX), ymax = isplat(INT32_MIN);

    /* Per phi: P_j = q + B3 r sin phi, rho_j = R + r cos phi and the facing
     * term; a rotation recurrence replaces sin/cos per sample.  Padding
     * lanes sit behind the eye, so they are never valid. */
    v8f Px[NBLK], Py[NBLK], Pz[NBLK], rho[NBLK], cphi[NBLK], G[NBLK];
    union { v8i v[NBLK]; uint32_t u[NBLK * VW]; } slot, dsq;
    uint32_t pbits[NBLK * VW];
    const int n = mp + 1, nb = (n + VW - 1) / VW;
    {
        float *fx = (float *)Px, *fy = (float *)Py, *fz = (float *)Pz;
        float *fr = (float *)rho, *fc = (float *)cphi, *fg = (float *)G;
        double c = cos(p0), sn = sin(p0), cd = cos(dp), sd = sin(dp);
        for (int j = 0; j < nb * VW; j++) {
            if (j >= n) {
                fx[j] = fy[j] = fr[j] = fc[j] = fg[j] = 0.0f;
                fz[j] = -1.0f;
                pbits[j] = 0;
                continue;
            }
            double h = v->r * sn;
            fx[j] = (float)(k->q.x + k->B3.x * h);
            fy[j] = (float)(k->q.y + k->B3.y * h);
            fz[j] = (float)(k->q.z + k->B3.z * h);
            fr[j] = (float)(v->R + v->r * c);
            fc[j] = (float)c;
            fg[j] = (float)(sn * k->qb3 + v->r);
            pbits[j] = bt_param_phi(p0 + j * dp);
            double cn = c * cd - sn * sd;
            sn = sn * cd + c * sd;
            c = cn;
        }
    }

    double ct = cos(t0), st = sin(t0), cdt = cos(dt), sdt = sin(dt);
    for (int i = 0; i <= mt; i++) {
        const v8f Ux = vsplat((float)(k->B1.x * ct + k->B2.x * st));
        const v8f Uy = vsplat((float)(k->B1.y * ct + k->B2.y * st));
        const v8f Uz = vsplat((float)(k->B1.z * ct + k->B2.z * st));
        const v8f K = vsplat((float)(k->qb1 * ct + k->qb2 * st + v->R)); /* q.u + R */
        const uint32_t tbits = bt_param_theta(t0 + i * dt) | v->zobj;
        for (int b = 0; b < nb; b++) {
            v8f f = sense * (cphi[b] * K + G[b]);
            v8f ax = Px[b] + Ux * rho[b];
            v8f ay = Py[b] + Uy * rho[b];
            v8f az = Pz[b] + Uz * rho[b];
            v8f inv = F / az;
            v8f sx = cx + ax * inv;
            v8f sy = cy - ay * inv;
            v8i ok = (f < ftau) & (az > zero) & (sx >= zero) & (sx < W) & (sy >= zero) & (sy < H);
            /* out-of-range floats never reach the int conversion */
            v8i ix = __builtin_convertvector((v8f)((v8i)sx & ok), v8i);
            v8i iy = __builtin_convertvector((v8f)((v8i)sy & ok), v8i);
            slot.v[b] = (iy * width + ix) | ~ok;
            v8f d2 = ax * ax + ay * ay + az * az;
            dsq.v[b] = (v8i)d2;
            /* the box of every in-image sample holds every pixel written */
            xmin = vmin(xmin, ix | (~ok & isplat(INT32_MAX)));
            ymin = vmin(ymin, iy | (~ok & isplat(INT32_MAX)));
            xmax = vmax(xmax, (ix & ok) | (~ok & isplat(INT32_MIN)));
            ymax = vmax(ymax, (iy & ok) | (~ok & isplat(INT32_MIN)));
        }
        /* invalid lanes (slot all ones) hit a dummy holding 0, which nothing beats */
        uint64_t dummy = 0;
        for (int j = 0; j < n; j++) {
            uint64_t z = ((uint64_t)dsq.u[j] << 32) | tbits | pbits[j];
            uint64_t *sp = slot.u[j] == UINT32_MAX ? &dummy : px + slot.u[j];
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
        for (int l = 0; l < VW; l++) {
            bb.x0 = xmin[l] < bb.x0 ? xmin[l] : bb.x0;
            bb.y0 = ymin[l] < bb.y0 ? ymin[l] : bb.y0;
            bb.x1 = xmax[l] + 1 > bb.x1 ? xmax[l] + 1 : bb.x1;
            bb.y1 = ymax[l] + 1 > bb.y1 ? ymax[l] + 1 : bb.y1;
        }
        k->st->bbox = bt_rect_union(k->st->bbox, bb);
    }
}

static void cell(bt_ctx *k, double ta, double tb, double pa, double pb, int level)
{
    const bt_view *v = k->v;
    double ht = 0.5 * (tb - ta), hp = 0.5 * (pb - pa);
    double tm = ta + ht, pm = pa + hp;
    double ct = cos(tm), st = sin(tm), cp = cos(pm), sp = sin(pm);

    /* Centre point relative to the eye, in camera coordinates, and a ball
     * holding the whole patch: arc lengths bound the distance. */
    bt_vec3 U = v3_lin(k->B1, ct, k->B2, st);
    bt_vec3 Ut = v3_lin(k->B1, -st, k->B2, ct); /* du/dtheta */
    double rho_c = v->R + v->r * cp;
    bt_vec3 p = v3_add(k->q, v3_lin(U, rho_c, k->B3, v->r * sp));
    double rad = k->rho_theta * ht + v->r * hp;
    if (!isfinite(p.z) || !isfinite(rad))
        return; /* validation bounds the scene, so this is only a safeguard */

    /* Frustum: behind the eye, or outside a side plane (planes pass through
     * the eye, so a signed distance below -rad means the whole ball is out). */
    if (p.z + rad <= 0.0)
        return;
    for (int i = 0; i < 4; i++) {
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
        /* dx/dtheta = u'(theta) (R + r cos phi), varies by at most rad;
         * dx/dphi = r (-sin phi u + cos phi b3), varies by at most r (ht + hp). */
        bt_vec3 dxt = v3_scale(Ut, rho_c);
        bt_vec3 dxp = v3_lin(U, -v->r * sp, k->B3, v->r * cp);
        double gtx, gty, gpx, gpy;
        deriv_bound(k, p, rad, dxt, rad, zmin, &gtx, &gty);
        deriv_bound(k, p, rad, dxp, v->r * (ht + hp), zmin, &gpx, &gpy);
        choose_rates(gtx * 2.0 * ht, gpx * 2.0 * hp, gty * 2.0 * ht, gpy * 2.0 * hp, &mt, &mp);
        if (mt > BT_MAX_RATE || mp > BT_MAX_RATE)
            split = 1;
    }
    if (split && level < BT_MAX_LEVEL) {
        cell(k, ta, tm, pa, pm, level + 1);
        cell(k, tm, tb, pa, pm, level + 1);
        cell(k, ta, tm, pm, pb, level + 1);
        cell(k, tm, tb, pm, pb, level + 1);
        return;
    }
    if (split) {
        /* Out of levels (the surface touches the eye plane): dice at the cap
         * with per-sample clipping; coverage is not guaranteed here. */
        mt = mt > BT_MAX_RATE ? BT_MAX_RATE : mt;
        mp = mp > BT_MAX_RATE ? BT_MAX_RATE : mp;
    }
    double dt = 2.0 * ht / mt, dp = 2.0 * hp / mp;
    double tau = 0.5 * (k->L_theta * dt + k->L_phi * dp);
    if (f - fvar >= tau)
        return;
    dice(k, ta, dt, mt, pa, dp, mp, tau);
}

int bt_backtrace_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)err;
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
    /* Side planes through the eye with inward normals: x >= 0 is
     * a * F + (cx) z >= 0 ... written as n . (a, b, z) >= 0. */
    double F = v->focal;
    double pl[4][3] = {
        {F, 0, v->cx},                       /* sx >= 0 */
        {-F, 0, (double)v->width - v->cx},   /* sx <= W */
        {0, -F, v->cy},                      /* sy >= 0 (sy = cy - F b / z) */
        {0, F, (double)v->height - v->cy},   /* sy <= H */
    };
    for (int i = 0; i < 4; i++) {
        double l = sqrt(pl[i][0] * pl[i][0] + pl[i][1] * pl[i][1] + pl[i][2] * pl[i][2]);
        for (int c = 0; c < 3; c++)
            k.planes[i][c] = pl[i][c] / l;
    }

    uint32_t nu, nv;
    bt_backtrace_domain(v, &nu, &nv);
    double dT = 2.0 * M_PI / nu, dP = 2.0 * M_PI / nv;
    for (uint32_t iu = t->u0; iu < t->u1; iu++)
        for (uint32_t jv = t->v0; jv < t->v1; jv++)
            cell(&k, iu * dT, (iu + 1) * dT, jv * dP, (jv + 1) * dP, 0);
    return 0;
}
