/* aaref.c - exact and POV-Ray references for anti-aliasing (see aaref.h). */
#include "tests/lib/aaref.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "tests/lib/pov.h"

static double now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

/* ------------------------------------------------------------ the caster */

/* A torus in its own frame: everything the per-ray work needs. */
typedef struct xtorus {
    bt_vec3 eye, fwd, right, up, light; /* local (b1, b2, b3, origin at the centre) */
    double R, r, rb;                    /* rb = R + r, the bounding sphere */
    double col[3];
} xtorus;

typedef struct xsphere {
    bt_vec3 c;
    double rad;
    double col[3];
} xsphere;

typedef struct xplane {
    bt_vec3 p, n; /* n unit */
    double col[3];
} xplane;

/* A screen box [x0, x1] x [y0, y1] in continuous coordinates. */
typedef struct xbox {
    double x0, x1, y0, y1;
} xbox;

struct bt_xscene {
    uint32_t width, height;
    bt_vec3 eye, fwd, right, up, light;
    double focal, cx, cy;
    uint32_t ntori, nspheres, nplanes;
    xtorus tori[BT_MAX_TORI];
    xsphere spheres[BT_MAX_PRIMS];
    xplane planes[BT_MAX_PRIMS];
    xbox tbox[BT_MAX_TORI], sbox[BT_MAX_PRIMS];
    /* the objects tried for the current pixel (set by xscene_pick) */
    uint32_t pick_t[BT_MAX_TORI], pick_s[BT_MAX_PRIMS], npick_t, npick_s;
    uint64_t rays;
};

static bt_vec3 to_local(bt_vec3 a, bt_vec3 b1, bt_vec3 b2, bt_vec3 b3)
{
    return v3(v3_dot(a, b1), v3_dot(a, b2), v3_dot(a, b3));
}

/* The screen box of the sphere (c, rad): its bounding cube's corners
 * projected, or the whole screen when a corner is not well in front. */
static xbox sphere_box(const bt_xscene *x, bt_vec3 c, double rad)
{
    xbox b = {INFINITY, -INFINITY, INFINITY, -INFINITY};
    for (int q = 0; q < 8; q++) {
        bt_vec3 p = v3(c.x + (q & 1 ? rad : -rad), c.y + (q & 2 ? rad : -rad),
                       c.z + (q & 4 ? rad : -rad));
        bt_vec3 e = v3_sub(p, x->eye);
        double z = v3_dot(e, x->fwd);
        if (z < 1e-6 * (v3_len(e) + rad)) {
            b = (xbox){-INFINITY, INFINITY, -INFINITY, INFINITY};
            return b;
        }
        double sx = x->cx + x->focal * v3_dot(e, x->right) / z;
        double sy = x->cy - x->focal * v3_dot(e, x->up) / z;
        b.x0 = fmin(b.x0, sx);
        b.x1 = fmax(b.x1, sx);
        b.y0 = fmin(b.y0, sy);
        b.y1 = fmax(b.y1, sy);
    }
    return b;
}

static void col_of(const uint8_t *c, double out[3])
{
    for (int k = 0; k < 3; k++)
        out[k] = c[k];
}

bt_xscene *bt_xscene_new(const bt_scene *s, char err[BT_ERR_LEN])
{
    if (bt_scene_validate(s, NULL, err) != 0)
        return NULL;
    bt_xscene *x = calloc(1, sizeof *x);
    if (!x) {
        if (err)
            snprintf(err, BT_ERR_LEN, "out of memory");
        return NULL;
    }
    x->width = s->cam.width;
    x->height = s->cam.height;
    x->eye = s->cam.eye;
    x->fwd = v3_norm(v3_sub(s->cam.target, s->cam.eye));
    x->right = v3_norm(v3_cross(x->fwd, s->cam.up));
    x->up = v3_cross(x->right, x->fwd);
    x->cx = 0.5 * (double)x->width;
    x->cy = 0.5 * (double)x->height;
    x->focal = x->cy / tan(0.5 * s->cam.fov_deg * M_PI / 180.0);
    x->light = s->light;
    x->ntori = bt_scene_ntori(s);
    x->nspheres = s->nspheres;
    x->nplanes = s->nplanes;
    for (uint32_t k = 0; k < x->ntori; k++) {
        const bt_torus *t = &s->tori[k];
        bt_vec3 b1, b2, b3;
        bt_torus_basis(t, &b1, &b2, &b3);
        xtorus *T = &x->tori[k];
        T->eye = to_local(v3_sub(x->eye, t->center), b1, b2, b3);
        T->light = to_local(v3_sub(s->light, t->center), b1, b2, b3);
        T->fwd = to_local(x->fwd, b1, b2, b3);
        T->right = to_local(x->right, b1, b2, b3);
        T->up = to_local(x->up, b1, b2, b3);
        T->R = t->R;
        T->r = t->r;
        T->rb = t->R + t->r;
        col_of(t->color, T->col);
        x->tbox[k] = sphere_box(x, t->center, T->rb);
    }
    for (uint32_t k = 0; k < x->nspheres; k++) {
        x->spheres[k] = (xsphere){s->spheres[k].center, s->spheres[k].radius, {0, 0, 0}};
        col_of(s->spheres[k].color, x->spheres[k].col);
        x->sbox[k] = sphere_box(x, s->spheres[k].center, s->spheres[k].radius);
    }
    for (uint32_t k = 0; k < x->nplanes; k++) {
        x->planes[k] = (xplane){s->planes[k].point, v3_norm(s->planes[k].normal), {0, 0, 0}};
        col_of(s->planes[k].color, x->planes[k].col);
    }
    /* by default every object is tried */
    x->npick_t = x->ntori;
    x->npick_s = x->nspheres;
    for (uint32_t k = 0; k < x->ntori; k++)
        x->pick_t[k] = k;
    for (uint32_t k = 0; k < x->nspheres; k++)
        x->pick_s[k] = k;
    return x;
}

void bt_xscene_free(bt_xscene *x) { free(x); }
uint64_t bt_xscene_rays(const bt_xscene *x) { return x->rays; }

static int box_meets(const xbox *b, double x0, double x1, double y0, double y1)
{
    return b->x0 <= x1 && b->x1 >= x0 && b->y0 <= y1 && b->y1 >= y0;
}

/* Picks the objects whose boxes meet pixel (i, j) with a pixel of margin;
 * returns whether anything at all can be hit there. */
static int xscene_pick(bt_xscene *x, uint32_t i, uint32_t j)
{
    double x0 = (double)i - 1.0, x1 = (double)i + 2.0, y0 = (double)j - 1.0, y1 = (double)j + 2.0;
    x->npick_t = x->npick_s = 0;
    for (uint32_t k = 0; k < x->ntori; k++)
        if (box_meets(&x->tbox[k], x0, x1, y0, y1))
            x->pick_t[x->npick_t++] = k;
    for (uint32_t k = 0; k < x->nspheres; k++)
        if (box_meets(&x->sbox[k], x0, x1, y0, y1))
            x->pick_s[x->npick_s++] = k;
    return x->npick_t + x->npick_s + x->nplanes > 0;
}

static void xscene_pick_all(bt_xscene *x)
{
    x->npick_t = x->ntori;
    x->npick_s = x->nspheres;
    for (uint32_t k = 0; k < x->ntori; k++)
        x->pick_t[k] = k;
    for (uint32_t k = 0; k < x->nspheres; k++)
        x->pick_s[k] = k;
}

/* f of the torus at local p: the outer sheet's factor times the lemon's.
 * *which (may be NULL) is 0 when the outer factor is the smaller in size. */
static inline double torus_f(double R, double r, bt_vec3 p, int *which)
{
    double rho = sqrt(p.x * p.x + p.y * p.y), zz = p.z * p.z - r * r;
    double a = rho - R, b = rho + R;
    double g1 = a * a + zz, g2 = b * b + zz;
    if (which)
        *which = fabs(g1) <= fabs(g2) ? 0 : 1;
    return g1 * g2;
}

/* Real roots of s^3 + a2 s^2 + a1 s + a0, ascending; returns the count. */
static int cubic_roots(double a2, double a1, double a0, double out[3])
{
    double sh = a2 / 3.0;
    double P = a1 - a2 * sh, Q = 2.0 * sh * sh * sh - sh * a1 + a0;
    double D = 0.25 * Q * Q + P * P * P / 27.0;
    int n;
    if (D > 0.0) {
        double u = cbrt(-0.5 * Q - copysign(sqrt(D), Q));
        out[0] = (u != 0.0 ? u - P / (3.0 * u) : 0.0) - sh;
        n = 1;
    } else if (P < 0.0) {
        double m = 2.0 * sqrt(-P / 3.0);
        double c = 3.0 * Q / (P * m);
        c = c > 1.0 ? 1.0 : c < -1.0 ? -1.0 : c;
        double th = acos(c) / 3.0;
        out[0] = m * cos(th) - sh;
        out[1] = m * cos(th - 2.0 * M_PI / 3.0) - sh;
        out[2] = m * cos(th - 4.0 * M_PI / 3.0) - sh;
        n = 3;
    } else {
        out[0] = -sh; /* P = Q = 0: a triple root */
        n = 1;
    }
    /* one Newton step each on the cubic itself */
    for (int k = 0; k < n; k++) {
        double s = out[k];
        double f = ((s + a2) * s + a1) * s + a0, d = (3.0 * s + 2.0 * a2) * s + a1;
        if (d != 0.0 && isfinite(f / d))
            out[k] = s - f / d;
    }
    for (int a = 0; a < n; a++)
        for (int b = a + 1; b < n; b++)
            if (out[b] < out[a]) {
                double t = out[a];
                out[a] = out[b];
                out[b] = t;
            }
    return n;
}

/* The first crossing of the torus along o + t d (local, d unit) with
 * 0 <= t < tmax.  Returns 1 and *t_out, *sheet (0 outer, 1 lemon). */
static int torus_hit(const xtorus *T, bt_vec3 o, bt_vec3 d, double tmax, double *t_out,
                     int *sheet)
{
    /* bounding sphere */
    double b = v3_dot(o, d), c = v3_dot(o, o) - T->rb * T->rb;
    double disc = b * b - c;
    if (disc <= 0.0)
        return 0;
    double sq = sqrt(disc);
    double t0 = -b - sq, t1 = -b + sq;
    if (t1 <= 0.0)
        return 0;
    /* slab |z| <= r */
    if (d.z != 0.0) {
        double za = (-T->r - o.z) / d.z, zb = (T->r - o.z) / d.z;
        if (za > zb) {
            double tmp = za;
            za = zb;
            zb = tmp;
        }
        t0 = fmax(t0, za);
        t1 = fmin(t1, zb);
    } else if (fabs(o.z) > T->r) {
        return 0;
    }
    /* a little slack at both ends: the clipping is only a bound */
    double slack = 1e-9 * (T->rb + fabs(t1));
    t0 = fmax(t0 - slack, 0.0);
    t1 += slack;
    if (t0 >= t1 || t0 >= tmax)
        return 0;
    double S = t1 - t0;
    bt_vec3 p0 = v3_add(o, v3_scale(d, t0));
    const double R = T->R, r = T->r;
    /* f(s) = s^4 + c3 s^3 + c2 s^2 + c1 s + c0 along p0 + s d (|d| = 1) */
    double bb = v3_dot(p0, d), cc = v3_dot(p0, p0) + R * R - r * r;
    double A = d.x * d.x + d.y * d.y, B = p0.x * d.x + p0.y * d.y;
    double c3 = 4.0 * bb, c2 = 4.0 * bb * bb + 2.0 * cc - 4.0 * R * R * A;
    double c1 = 4.0 * bb * cc - 8.0 * R * R * B;
    double crit[3];
    int nc = cubic_roots(0.75 * c3, 0.5 * c2, 0.25 * c1, crit);
    double ends[4];
    int ne = 0;
    for (int k = 0; k < nc; k++)
        if (crit[k] > 0.0 && crit[k] < S)
            ends[ne++] = crit[k];
    ends[ne++] = S;
    double lo = 0.0, flo = torus_f(R, r, p0, NULL);
    for (int e = 0; e < ne; e++) {
        double hi = ends[e], fhi = torus_f(R, r, v3_add(p0, v3_scale(d, hi)), NULL);
        if (flo == 0.0 || (flo < 0.0) != (fhi < 0.0)) {
            /* a crossing in [lo, hi]: safeguarded Newton */
            double a = lo, fa = flo, z = hi;
            double s = flo == 0.0 ? lo : 0.5 * (lo + hi);
            for (int it = 0; it < 100 && flo != 0.0; it++) {
                double fs = torus_f(R, r, v3_add(p0, v3_scale(d, s)), NULL);
                if (fs == 0.0)
                    break;
                if ((fs < 0.0) == (fa < 0.0)) {
                    a = s;
                    fa = fs;
                } else {
                    z = s;
                }
                double df = (((4.0 * s + 3.0 * c3) * s + 2.0 * c2) * s + c1);
                double ns = df != 0.0 ? s - fs / df : 0.5 * (a + z);
                if (!(ns > fmin(a, z) && ns < fmax(a, z)))
                    ns = 0.5 * (a + z);
                double step = fabs(ns - s);
                s = ns;
                if (step <= 1e-14 * (T->rb + s) || fabs(z - a) <= 1e-14 * (T->rb + s))
                    break;
            }
            double t = t0 + s;
            if (t >= tmax)
                return 0;
            torus_f(R, r, v3_add(p0, v3_scale(d, s)), sheet);
            if (r <= R)
                *sheet = 0;
            *t_out = t;
            return 1;
        }
        lo = hi;
        flo = fhi;
    }
    return 0;
}

/* The Lambert factor at p with normal n, light L, eye E (one frame). */
static double lambert(bt_vec3 p, bt_vec3 n, bt_vec3 L, bt_vec3 E)
{
    bt_vec3 l = v3_sub(L, p);
    double ll = v3_len(l);
    if (!(ll > 0.0))
        return 0.0;
    double k = v3_dot(n, l) / ll;
    if (v3_dot(n, v3_sub(p, E)) > 0.0)
        k = -k;
    return k > 0.0 ? (k < 1.0 ? k : 1.0) : 0.0;
}

/* The ray through screen (sx, sy) with the objects of the last pick. */
static void cast_picked(const bt_xscene *x, double sx, double sy, bt_xhit *h, uint64_t *rays)
{
    double px = sx - x->cx, py = sy - x->cy;
    bt_vec3 dw = v3_add(v3_scale(x->fwd, x->focal), v3_lin(x->right, px, x->up, -py));
    double inv = 1.0 / v3_len(dw);
    dw = v3_scale(dw, inv);
    double best = INFINITY;
    int obj = -1, sheet = 0;
    for (uint32_t k = 0; k < x->nplanes; k++) {
        const xplane *P = &x->planes[k];
        double den = v3_dot(P->n, dw);
        if (den == 0.0)
            continue;
        double t = v3_dot(P->n, v3_sub(P->p, x->eye)) / den;
        if (t > 0.0 && t < best) {
            best = t;
            obj = (int)(BT_MAX_TORI + x->nspheres + k);
        }
    }
    for (uint32_t q = 0; q < x->npick_s; q++) {
        uint32_t k = x->pick_s[q];
        const xsphere *S = &x->spheres[k];
        bt_vec3 oc = v3_sub(x->eye, S->c);
        double b = v3_dot(oc, dw), c = v3_dot(oc, oc) - S->rad * S->rad;
        double disc = b * b - c;
        if (disc < 0.0)
            continue;
        double sq = sqrt(disc);
        /* the two roots without cancellation */
        double qq = -(b + copysign(sq, b));
        double ta = qq, tb = qq != 0.0 ? c / qq : 0.0;
        if (ta > tb) {
            double tmp = ta;
            ta = tb;
            tb = tmp;
        }
        double t = ta > 0.0 ? ta : tb;
        if (t > 0.0 && t < best) {
            best = t;
            obj = (int)(BT_MAX_TORI + k);
        }
    }
    for (uint32_t q = 0; q < x->npick_t; q++) {
        uint32_t k = x->pick_t[q];
        const xtorus *T = &x->tori[k];
        bt_vec3 dl = v3_scale(v3_add(v3_scale(T->fwd, x->focal), v3_lin(T->right, px, T->up, -py)),
                              inv);
        double t;
        int sh;
        (*rays)++;
        if (torus_hit(T, T->eye, dl, best, &t, &sh) && t < best) {
            best = t;
            obj = (int)k;
            sheet = sh;
        }
    }
    h->obj = obj;
    h->t = best;
    h->rgb[0] = h->rgb[1] = h->rgb[2] = 0.0;
    if (obj < 0)
        return;
    double k;
    const double *col;
    if (obj < BT_MAX_TORI) {
        const xtorus *T = &x->tori[obj];
        bt_vec3 dl = v3_scale(v3_add(v3_scale(T->fwd, x->focal), v3_lin(T->right, px, T->up, -py)),
                              inv);
        bt_vec3 p = v3_add(T->eye, v3_scale(dl, best));
        double rho = sqrt(p.x * p.x + p.y * p.y);
        bt_vec3 n;
        if (rho > 0.0) {
            /* outer sheet: from the tube centre at R; lemon: from the one at -R */
            double f = sheet ? 1.0 + T->R / rho : 1.0 - T->R / rho;
            n = v3(p.x * f, p.y * f, p.z);
        } else {
            n = v3(0, 0, p.z >= 0.0 ? 1.0 : -1.0);
        }
        double nl = v3_len(n);
        n = nl > 0.0 ? v3_scale(n, 1.0 / nl) : v3(0, 0, 1);
        k = lambert(p, n, T->light, T->eye);
        col = T->col;
    } else if ((uint32_t)obj < BT_MAX_TORI + x->nspheres) {
        const xsphere *S = &x->spheres[obj - BT_MAX_TORI];
        bt_vec3 p = v3_add(x->eye, v3_scale(dw, best));
        k = lambert(p, v3_scale(v3_sub(p, S->c), 1.0 / S->rad), x->light, x->eye);
        col = S->col;
    } else {
        const xplane *P = &x->planes[obj - BT_MAX_TORI - x->nspheres];
        bt_vec3 p = v3_add(x->eye, v3_scale(dw, best));
        k = lambert(p, P->n, x->light, x->eye);
        col = P->col;
    }
    for (int ch = 0; ch < 3; ch++)
        h->rgb[ch] = col[ch] * k;
}

void bt_xcast(const bt_xscene *x, double sx, double sy, bt_xhit *h)
{
    /* every object: no pick state is touched */
    bt_xscene tmp;
    memcpy(&tmp, x, sizeof tmp);
    xscene_pick_all(&tmp);
    uint64_t rays = 0;
    cast_picked(&tmp, sx, sy, h, &rays);
}

/* ------------------------------------------------------------ references */

static uint8_t round8(double v)
{
    v = floor(v + 0.5);
    return (uint8_t)(v < 0.0 ? 0.0 : v > 255.0 ? 255.0 : v);
}

static int ref_alloc(bt_aaref *r, uint32_t w, uint32_t h, uint32_t n, char *err)
{
    memset(r, 0, sizeof *r);
    r->width = w;
    r->height = h;
    r->n = n;
    r->rgb = calloc((size_t)w * h, 3);
    r->span = calloc((size_t)w * h, sizeof(float));
    if (!r->rgb || !r->span) {
        free(r->rgb);
        free(r->span);
        memset(r, 0, sizeof *r);
        if (err)
            snprintf(err, BT_ERR_LEN, "out of memory for a %ux%u reference", w, h);
        return -1;
    }
    return 0;
}

void bt_aaref_free(bt_aaref *r)
{
    free(r->rgb);
    free(r->span);
    memset(r, 0, sizeof *r);
}

int bt_aaref_exact(const bt_scene *s, uint32_t n, bt_aaref *out, char err[BT_ERR_LEN])
{
    double t0 = now_ms();
    if (n < 1 || n > 64) {
        if (err)
            snprintf(err, BT_ERR_LEN, "n = %u sub-samples per side: 1..64", n);
        return -1;
    }
    bt_xscene *x = bt_xscene_new(s, err);
    if (!x)
        return -1;
    if (ref_alloc(out, x->width, x->height, n, err) != 0) {
        bt_xscene_free(x);
        return -1;
    }
    for (uint32_t j = 0; j < x->height; j++)
        for (uint32_t i = 0; i < x->width; i++) {
            size_t p = (size_t)j * x->width + i;
            if (!xscene_pick(x, i, j))
                continue; /* nothing can be hit in or near this pixel: black */
            double sum[3] = {0, 0, 0}, mn[3] = {INFINITY, INFINITY, INFINITY},
                   mx[3] = {-INFINITY, -INFINITY, -INFINITY};
            for (uint32_t b = 0; b < n; b++)
                for (uint32_t a = 0; a < n; a++) {
                    bt_xhit h;
                    cast_picked(x, (double)i + (a + 0.5) / n, (double)j + (b + 0.5) / n, &h,
                                &x->rays);
                    for (int ch = 0; ch < 3; ch++) {
                        sum[ch] += h.rgb[ch];
                        mn[ch] = fmin(mn[ch], h.rgb[ch]);
                        mx[ch] = fmax(mx[ch], h.rgb[ch]);
                    }
                }
            float span = 0.0f;
            for (int ch = 0; ch < 3; ch++) {
                out->rgb[3 * p + ch] = round8(sum[ch] / ((double)n * n));
                span = fmaxf(span, (float)(mx[ch] - mn[ch]));
            }
            out->span[p] = span;
        }
    bt_xscene_free(x);
    out->ms = now_ms() - t0;
    return 0;
}

int bt_aaref_pov(const bt_scene *s, uint32_t n, double timeout_s, bt_aaref *out,
                 char err[BT_ERR_LEN])
{
    double t0 = now_ms();
    if (bt_scene_validate(s, NULL, err) != 0)
        return -1;
    uint32_t w = s->cam.width, h = s->cam.height;
    bt_scene big = *s;
    big.cam.width = w * n;
    big.cam.height = h * n;
    bt_image im;
    if (bt_pov_render(&big, BT_POV_SHADED, timeout_s, &im, err) != 0)
        return -1;
    if (ref_alloc(out, w, h, n, err) != 0) {
        bt_image_free(&im);
        return -1;
    }
    for (uint32_t j = 0; j < h; j++)
        for (uint32_t i = 0; i < w; i++) {
            double sum[3] = {0, 0, 0};
            int mn[3] = {255, 255, 255}, mx[3] = {0, 0, 0};
            for (uint32_t b = 0; b < n; b++)
                for (uint32_t a = 0; a < n; a++) {
                    const uint8_t *q = im.rgb + 3 * ((size_t)(j * n + b) * im.width + i * n + a);
                    for (int ch = 0; ch < 3; ch++) {
                        sum[ch] += q[ch];
                        mn[ch] = q[ch] < mn[ch] ? q[ch] : mn[ch];
                        mx[ch] = q[ch] > mx[ch] ? q[ch] : mx[ch];
                    }
                }
            size_t p = (size_t)j * w + i;
            float span = 0.0f;
            for (int ch = 0; ch < 3; ch++) {
                out->rgb[3 * p + ch] = round8(sum[ch] / ((double)n * n));
                span = fmaxf(span, (float)(mx[ch] - mn[ch]));
            }
            out->span[p] = span;
        }
    bt_image_free(&im);
    out->ms = now_ms() - t0;
    return 0;
}

/* Whether ray results a and b make different first-hit decisions. */
static int decision_differs(const bt_xhit *a, const bt_xhit *b)
{
    if (a->obj != b->obj)
        return 1;
    if (a->obj < 0)
        return 0;
    return fabs(a->t - b->t) > 1e-4 * a->t;
}

int bt_aacentre_make(const bt_scene *s, double eps_px, bt_aacentre *out, char err[BT_ERR_LEN])
{
    memset(out, 0, sizeof *out);
    bt_xscene *x = bt_xscene_new(s, err);
    if (!x)
        return -1;
    size_t np = (size_t)x->width * x->height;
    out->width = x->width;
    out->height = x->height;
    out->rgb = calloc(np, 3);
    out->obj = malloc(np);
    out->shaky = calloc(np, 1);
    if (!out->rgb || !out->obj || !out->shaky) {
        bt_aacentre_free(out);
        bt_xscene_free(x);
        if (err)
            snprintf(err, BT_ERR_LEN, "out of memory");
        return -1;
    }
    memset(out->obj, -1, np);
    for (uint32_t j = 0; j < x->height; j++)
        for (uint32_t i = 0; i < x->width; i++) {
            size_t p = (size_t)j * x->width + i;
            if (!xscene_pick(x, i, j))
                continue;
            double sx = i + 0.5, sy = j + 0.5;
            bt_xhit h, hp;
            cast_picked(x, sx, sy, &h, &x->rays);
            for (int ch = 0; ch < 3; ch++)
                out->rgb[3 * p + ch] = round8(h.rgb[ch]);
            out->obj[p] = (int8_t)h.obj;
            const double dx[4] = {eps_px, -eps_px, 0, 0}, dy[4] = {0, 0, eps_px, -eps_px};
            int shaky = 0;
            for (int q = 0; q < 4 && !shaky; q++) {
                cast_picked(x, sx + dx[q], sy + dy[q], &hp, &x->rays);
                shaky = decision_differs(&h, &hp);
            }
            out->shaky[p] = (uint8_t)shaky;
            if (h.obj >= 0) {
                out->inside++;
                out->shaky_inside += (uint64_t)shaky;
            }
        }
    bt_xscene_free(x);
    return 0;
}

void bt_aacentre_free(bt_aacentre *c)
{
    free(c->rgb);
    free(c->obj);
    free(c->shaky);
    memset(c, 0, sizeof *c);
}

/* ------------------------------------------------------------ the metric */

void bt_aa_score_frame(const uint8_t *rgb, const bt_aaref *ref, bt_aa_score *out)
{
    memset(out, 0, sizeof *out);
    double sum = 0.0;
    size_t np = (size_t)ref->width * ref->height;
    for (size_t p = 0; p < np; p++) {
        int worst = 0, tot = 0;
        for (int ch = 0; ch < 3; ch++) {
            int d = abs((int)rgb[3 * p + ch] - (int)ref->rgb[3 * p + ch]);
            worst = d > worst ? d : worst;
            tot += d;
        }
        out->off += worst > BT_AA_WRONG_LEVELS;
        if (ref->span[p] > BT_AA_EDGE_SPAN) {
            out->edge++;
            sum += tot / 3.0;
        }
    }
    out->mean = out->edge ? sum / (double)out->edge : 0.0;
}

void bt_aa_count_wrong(const uint8_t *rgb, const bt_aacentre *c, bt_aa_wrong *out)
{
    memset(out, 0, sizeof *out);
    out->first_x = out->first_y = -1;
    for (uint32_t j = 0; j < c->height; j++)
        for (uint32_t i = 0; i < c->width; i++) {
            size_t p = (size_t)j * c->width + i;
            if (c->obj[p] < 0)
                continue;
            out->inside++;
            if (c->shaky[p]) {
                out->excluded++;
                continue;
            }
            int worst = 0;
            for (int ch = 0; ch < 3; ch++) {
                int d = abs((int)rgb[3 * p + ch] - (int)c->rgb[3 * p + ch]);
                worst = d > worst ? d : worst;
            }
            if (worst > BT_AA_WRONG_LEVELS && out->wrong++ == 0) {
                out->first_x = (int32_t)i;
                out->first_y = (int32_t)j;
            }
        }
}

int bt_aa_write_ppm(const char *path, uint32_t w, uint32_t h, const uint8_t *rgb,
                    char err[BT_ERR_LEN])
{
    FILE *f = fopen(path, "wb");
    if (!f) {
        if (err)
            snprintf(err, BT_ERR_LEN, "fopen %s failed", path);
        return -1;
    }
    fprintf(f, "P6\n%u %u\n255\n", w, h);
    size_t n = (size_t)w * h * 3;
    int ok = fwrite(rgb, 1, n, f) == n;
    ok &= fclose(f) == 0;
    if (!ok && err)
        snprintf(err, BT_ERR_LEN, "write %s failed", path);
    return ok ? 0 : -1;
}

/* ------------------------------------------------------------ the scenes */

/* splitmix64: small, fixed, ours */
typedef struct rng {
    uint64_t s;
} rng;

static uint64_t rng_next(rng *g)
{
    uint64_t z = (g->s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

static double U(rng *g, double lo, double hi)
{
    return lo + (hi - lo) * (double)(rng_next(g) >> 11) / 9007199254740992.0;
}

/* A uniform unit vector. */
static bt_vec3 unit(rng *g)
{
    for (;;) {
        bt_vec3 v = v3(U(g, -1, 1), U(g, -1, 1), U(g, -1, 1));
        double l = v3_len(v);
        if (l > 0.1 && l <= 1.0)
            return v3_scale(v, 1.0 / l);
    }
}

/* A unit vector at least ~25 degrees from a. */
static bt_vec3 unit_away(rng *g, bt_vec3 a)
{
    for (;;) {
        bt_vec3 v = unit(g);
        if (v3_len(v3_cross(v, a)) > 0.4)
            return v;
    }
}

static void colour(rng *g, uint8_t c[3])
{
    for (int k = 0; k < 3; k++)
        c[k] = (uint8_t)U(g, 90, 255.99);
}

/* The distance at which a ball of radius rad fills `fill` of the vertical
 * field of view. */
static double dist_for(double rad, double fov_deg, double fill)
{
    return rad / (fill * tan(0.5 * fov_deg * M_PI / 180.0));
}

/* A light d0..d1 from c, on the side of the eye (whose direction from c is
 * the unit eye_dir) but up to about 60 degrees off it: lit faces, and shading
 * that differs from the light-at-the-eye scenes. */
static bt_vec3 light_near(rng *g, bt_vec3 c, bt_vec3 eye_dir, double d0, double d1)
{
    bt_vec3 l = v3_norm(v3_add(eye_dir, v3_scale(unit(g), 0.9)));
    return v3_add(c, v3_scale(l, U(g, d0, d1)));
}

static void base_scene(bt_scene *s, uint32_t w, uint32_t h)
{
    bt_scene_default(s);
    s->cam.width = w;
    s->cam.height = h;
    s->method = BT_METHOD_BACKTRACE;
}

/* One torus at a random pose; grazing: the eye within +-6 degrees of the
 * torus plane. */
static void one_torus(rng *g, bt_scene *s, int grazing, int fat)
{
    bt_torus *t = &s->torus;
    t->center = v3(U(g, -2, 2), U(g, -2, 2), U(g, -2, 2));
    t->axis = unit(g);
    t->R = U(g, 1.0, 3.0);
    t->r = fat ? t->R * U(g, 0.75, 0.98) : t->R * U(g, 0.12, 0.6);
    colour(g, t->color);
    bt_vec3 b1, b2, b3;
    bt_torus_basis(t, &b1, &b2, &b3);
    double fov = U(g, 20, 70);
    bt_vec3 dir;
    if (grazing) {
        double el = U(g, -6, 6) * M_PI / 180.0, az = U(g, 0, 2 * M_PI);
        dir = v3_add(v3_lin(b1, cos(el) * cos(az), b2, cos(el) * sin(az)), v3_scale(b3, sin(el)));
    } else {
        dir = unit(g);
    }
    double rb = t->R + t->r;
    /* from filling most of the frame to a small torus (a fat one less, so
     * that its silhouette stays in the frame); never inside the bounding
     * sphere */
    double dist = fmax(dist_for(rb, fov, fat ? U(g, 0.4, 0.75) : U(g, 0.45, 1.1)), 1.3 * rb);
    s->cam.eye = v3_add(t->center, v3_scale(dir, dist));
    s->cam.target = v3_add(t->center, v3_scale(unit(g), U(g, 0, 0.3) * rb));
    s->cam.up = unit_away(g, v3_norm(v3_sub(s->cam.target, s->cam.eye)));
    s->cam.fov_deg = fov;
    /* the light at the eye leaves a fat torus without contrast at its
     * silhouette (and without an inner one): only the thinner ones get it */
    double at_eye = U(g, 0, 1);
    s->light = at_eye < 0.35 && !fat ? s->cam.eye : light_near(g, t->center, dir, 6, 20);
}

/* 2-3 tori, interlocked as chain links or apart, a sphere, and a floor if
 * floor_too, all in a random frame. */
static void several(rng *g, bt_scene *s, int interlocked, int floor_too)
{
    bt_vec3 e1 = unit(g), e2 = v3_norm(v3_cross(e1, unit_away(g, e1))), e3 = v3_cross(e1, e2);
    bt_vec3 o = v3(U(g, -1, 1), U(g, -1, 1), U(g, -1, 1));
    uint32_t nt = U(g, 0, 1) < 0.5 ? 2 : 3;
    double R = U(g, 1.0, 2.0), r = R * U(g, 0.15, 0.3);
    /* links: rings alternately in the (e1, e2) and (e1, e3) planes, centres
     * d apart along e1 with 2r < d < 2R - 2r so that each passes through the
     * other's hole without touching */
    double d = interlocked ? U(g, 2.2 * r, 2.0 * R - 2.2 * r) : 2.0 * (R + r) + U(g, 0.3, 1.5);
    for (uint32_t k = 0; k < nt; k++) {
        bt_torus *t = &s->tori[k];
        t->center = v3_add(o, v3_scale(e1, d * k));
        if (!interlocked)
            t->center = v3_add(t->center, v3_scale(e2, U(g, -1, 1)));
        t->axis = k % 2 ? e2 : e3;
        if (!interlocked)
            t->axis = unit(g);
        t->R = R * (interlocked ? 1.0 : U(g, 0.7, 1.2));
        t->r = r * (interlocked ? 1.0 : U(g, 0.7, 1.5));
        colour(g, t->color);
    }
    s->more_tori = nt - 1;
    bt_vec3 mid = v3_add(o, v3_scale(e1, 0.5 * d * (nt - 1)));
    double ext = 0.5 * d * (nt - 1) + R + r; /* half the chain's length */
    /* the sphere, in front of or beside the chain, clear of it */
    s->nspheres = 1;
    s->spheres[0].radius = U(g, 0.4, 1.0) * R;
    s->spheres[0].center = v3_add(mid, v3_lin(e3, U(g, 1.2, 2.0) * (R + r) + s->spheres[0].radius,
                                              e1, U(g, -0.5, 0.5) * ext));
    colour(g, s->spheres[0].color);
    /* the camera */
    double fov = U(g, 25, 65);
    bt_vec3 dir = unit(g);
    double dist = fmax(dist_for(ext, fov, U(g, 0.6, 1.0)), 1.5 * (ext + 2.0 * R));
    s->cam.eye = v3_add(mid, v3_scale(dir, dist));
    s->cam.target = v3_add(mid, v3_scale(unit(g), U(g, 0, 0.5) * R));
    s->cam.up = unit_away(g, v3_norm(v3_sub(s->cam.target, s->cam.eye)));
    s->cam.fov_deg = fov;
    s->light = U(g, 0, 1) < 0.3 ? s->cam.eye : light_near(g, mid, dir, 8, 20);
    /* a floor below everything, seen from its upper side */
    if (floor_too) {
        bt_vec3 n = v3_norm(v3_add(dir, v3_scale(unit(g), 0.6)));
        double lowest = INFINITY;
        for (uint32_t k = 0; k < nt; k++)
            lowest = fmin(lowest, v3_dot(v3_sub(s->tori[k].center, mid), n) - s->tori[k].R -
                                      s->tori[k].r);
        lowest = fmin(lowest, v3_dot(v3_sub(s->spheres[0].center, mid), n) - s->spheres[0].radius);
        s->nplanes = 1;
        s->planes[0].normal = n;
        s->planes[0].point = v3_add(mid, v3_scale(n, lowest - U(g, 0.2, 1.0)));
        colour(g, s->planes[0].color);
    }
}

uint32_t bt_aa_cases(bt_aa_case *out, uint32_t max, uint32_t w, uint32_t h)
{
    rng g = {0x16a4a11aull};
    uint32_t n = 0;
    if (n < max) {
        /* the issue's own example, at its own size */
        bt_aa_case *c = &out[n++];
        memset(c, 0, sizeof *c);
        snprintf(c->name, sizeof c->name, "issue16");
        base_scene(&c->s, 256, 256);
        c->s.cam.eye = v3(-14.4118, 5.2552, 8.7007);
        c->s.cam.target = v3(-0.2547, -0.0797, -1.5021);
        c->s.cam.up = v3(0.2506, 0.4353, 0.8647);
        c->s.cam.fov_deg = 47.978;
        c->s.torus.R = 2.6063;
        c->s.torus.r = 1.5114;
        c->s.torus.center = v3(-0.0277, 0.1518, -0.9550);
        c->s.torus.axis = v3(-0.0251, 0.7509, 0.6600);
        c->s.light = c->s.cam.eye;
    }
    for (int k = 0; k < 11 && n < max; k++) {
        bt_aa_case *c = &out[n++];
        memset(c, 0, sizeof *c);
        snprintf(c->name, sizeof c->name, "pose%02d%s", k, k % 4 == 3 ? "-fat" : "");
        base_scene(&c->s, w, h);
        one_torus(&g, &c->s, 0, k % 4 == 3);
    }
    for (int k = 0; k < 5 && n < max; k++) {
        bt_aa_case *c = &out[n++];
        memset(c, 0, sizeof *c);
        snprintf(c->name, sizeof c->name, "grazing%d%s", k, k == 2 ? "-fat" : "");
        base_scene(&c->s, w, h);
        one_torus(&g, &c->s, 1, k == 2);
    }
    for (int k = 0; k < 9 && n < max; k++) {
        bt_aa_case *c = &out[n++];
        memset(c, 0, sizeof *c);
        int inter = k % 3 != 2;
        base_scene(&c->s, w, h);
        several(&g, &c->s, inter, k % 3 != 1);
        snprintf(c->name, sizeof c->name, "multi%d-%ut%s%s", k, bt_scene_ntori(&c->s),
                 inter ? "-links" : "", c->s.nplanes ? "-floor" : "");
    }
    return n;
}
