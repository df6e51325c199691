/* iterative.c - iterative sampling, paper section 2.4.
 *
 * From the PLC (constgrid.c, same conditions) one walk goes along phi in
 * both directions; from each point of it a walk goes along theta in both
 * directions.  A step from p moves along the tangent t (unit, along the
 * walk) by the distance D that turns the ray from the focus by one pixel:
 * in the triangle (p, focus, new point) the angle at the focus is alpha =
 * atan(h / l) (l: distance from the focus to p's screen point, h one pixel)
 * and the angle at p is beta = acos(t . v) (v: unit vector from p to the
 * focus), so by the law of sines
 *     D = Phi sin(alpha) / sin(alpha + beta) = Phi B / (B A + sqrt(1 - A^2)),
 * with A = t . v, B = h / l and Phi = |focus - p|.  The paper's printed
 * version pairs Phi with sin(beta), which gives D = -Phi sin(alpha) where the
 * tangent is parallel to the screen, where it should be Phi tan(alpha) (the
 * constant grid's step); we use the law of sines as derived here.  D is then
 * r dphi or (R + r cos phi) dtheta.
 * A walk ends where the point faces away from the eye (the point is still
 * entered, for the silhouette's pixels), or where the paper's condition
 * fails: the tangent at the new point must be less parallel to the screen
 * than the last one (|t . n_screen| must not decrease).  The sector so
 * reached is what this method draws; the rest of the torus (the far side of
 * the ring, the inside of the hole) is not, which is the paper's point: the
 * method does not apply to the whole torus.
 */
#include "sampling.h"
#include "budget.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_STEP 0.1            /* radians: a step never exceeds this */
#define MAX_STEPS (1u << 18)    /* per walk: a step moves about a pixel, and no image is 2^18 wide */

typedef struct walker {
    const bt_view *v;
    bt_zbuf *zb;
    bt_stats *st;
    bt_iter_info *info;
    bt_rect bb;
    uint64_t left;      /* points the work budget still allows (budget.h) */
    int over;           /* it ran out: every walk stops, the scene is refused */
} walker;

/* x(theta, phi), its normal and the unit tangent along the walk. */
static void geom(const bt_view *v, double th, double ph, int along_theta, bt_vec3 *x, bt_vec3 *n,
                 bt_vec3 *t)
{
    double ct = cos(th), st = sin(th), cp = cos(ph), sp = sin(ph);
    bt_vec3 u = v3_lin(v->b1, ct, v->b2, st);
    *x = v3_add(v->c, v3_lin(u, v->R + v->r * cp, v->b3, v->r * sp));
    *n = v3_lin(u, cp, v->b3, sp);
    *t = along_theta ? v3_lin(v->b1, -st, v->b2, ct) : v3_lin(u, -sp, v->b3, cp);
}

/* Projects and z-tests x; returns the distance l from the focus to its
 * screen point in pixels (0 when x is not in front of the eye). */
static double enter(walker *w, bt_vec3 x, double th, double ph)
{
    const bt_view *v = w->v;
    bt_vec3 d = v3_sub(x, v->eye);
    double Z = v3_dot(d, v->fwd);
    w->st->samples++;
    if (!(Z > 1e-9 * (v3_len(d) + v->R + v->r)))
        return 0.0;
    double X = v->focal * v3_dot(d, v->right) / Z, Y = v->focal * v3_dot(d, v->up) / Z;
    double sx = v->cx + X, sy = v->cy - Y;
    if (w->zb && sx >= 0.0 && sx < (double)v->width && sy >= 0.0 && sy < (double)v->height) {
        uint32_t px = (uint32_t)sx, py = (uint32_t)sy;
        bt_z_put(&w->zb->px[(size_t)py * v->width + px],
                 bt_z_pack((float)v3_len(d), bt_param_bits(th, ph) | v->zobj));
        w->st->written++;
        bt_rect_add(&w->bb, (int32_t)px, (int32_t)py);
    }
    return sqrt(v->focal * v->focal + X * X + Y * Y);
}

/* Walks from (th, ph) in direction dir (+1, -1) along theta or phi, entering
 * every point after the start.  Calls back with each new point's parameter
 * when `out` is given (the phi walk collects its rows).  Returns the last
 * parameter value entered. */
static double walk(walker *w, double th, double ph, int along_theta, int dir, double *out,
                   uint32_t *nout, uint32_t cap)
{
    const bt_view *v = w->v;
    bt_vec3 x, n, t;
    geom(v, th, ph, along_theta, &x, &n, &t);
    double last_par = fabs(v3_dot(t, v->fwd));
    double l = sqrt(v->focal * v->focal); /* the start is entered by the caller */
    {
        bt_vec3 d = v3_sub(x, v->eye);
        double Z = v3_dot(d, v->fwd);
        if (Z > 0)
            l = sqrt(v->focal * v->focal + pow(v->focal * v3_dot(d, v->right) / Z, 2) +
                     pow(v->focal * v3_dot(d, v->up) / Z, 2));
    }
    double par = along_theta ? th : ph;
    for (uint32_t k = 0; k < MAX_STEPS; k++) {
        if (w->left == 0) {
            w->over = 1;
            return par;
        }
        w->left--;
        bt_vec3 tv = v3_scale(t, (double)dir);
        bt_vec3 f = v3_sub(v->eye, x);
        double Phi = v3_len(f);
        double A = v3_dot(tv, v3_scale(f, 1.0 / Phi)), B = 1.0 / l;
        double den = B * A + sqrt(fmax(0.0, 1.0 - A * A));
        double radius = along_theta ? v->R + v->r * cos(ph) : v->r;
        double step = den > 0.0 && radius > 0.0 ? Phi * B / den / radius : MAX_STEP;
        if (!(step < MAX_STEP))
            step = MAX_STEP;
        par += dir * step;
        if (along_theta)
            th = par;
        else
            ph = par;
        geom(v, th, ph, along_theta, &x, &n, &t);
        l = enter(w, x, th, ph);
        if (out && *nout < cap)
            out[(*nout)++] = par;
        double facing = v3_dot(v3_sub(x, v->eye), n) * (v->inside ? -1.0 : 1.0);
        if (facing >= 0.0 || l == 0.0) {
            if (w->info)
                w->info->stops_back++;
            return par;
        }
        double now_par = fabs(v3_dot(t, v->fwd));
        if (now_par < last_par) {
            if (w->info)
                w->info->stops_condition++;
            return par;
        }
        last_par = now_par;
    }
    if (w->info)
        w->info->stops_cap++;
    return par;
}

int bt_iterative_render(const bt_view *v, bt_zbuf *zb, bt_stats *st, bt_iter_info *info,
                        char err[BT_ERR_LEN])
{
    bt_plc plc;
    char why[BT_ERR_LEN] = "";
    if (info)
        memset(info, 0, sizeof *info);
    if (bt_plc_find(v, &plc, why) != 0) /* the same conditions, under this method's name */
        return bt_fail(err, "iterative: %s", strncmp(why, "constgrid: ", 11) == 0 ? why + 11 : why);
    walker w = {v, zb, st, info, bt_rect_empty(), bt_work_budget(v) - 1, 0};
    /* (the PLC itself is the first point) */
    /* the phi walk: rows below the PLC (descending), the PLC, rows above */
    double *lo = malloc(2 * (size_t)MAX_STEPS * sizeof *lo);
    if (!lo) {
        if (err)
            snprintf(err, BT_ERR_LEN, "iterative: out of memory for the walk");
        return -1;
    }
    double *hi = lo + MAX_STEPS;
    uint32_t nlo = 0, nhi = 0;
    enter(&w, plc.p, plc.theta, plc.phi);
    walk(&w, plc.theta, plc.phi, 0, -1, lo, &nlo, MAX_STEPS);
    walk(&w, plc.theta, plc.phi, 0, +1, hi, &nhi, MAX_STEPS);
    uint32_t nrows = nlo + 1 + nhi;
    bt_iter_row *rows = info ? malloc(nrows * sizeof *rows) : NULL;
    if (info && !rows) {
        free(lo);
        if (err)
            snprintf(err, BT_ERR_LEN, "iterative: out of memory for %u rows", nrows);
        return -1;
    }
    for (uint32_t k = 0; k < nrows && !w.over; k++) {
        double ph = k < nlo ? lo[nlo - 1 - k] : k == nlo ? plc.phi : hi[k - nlo - 1];
        /* each row: theta both ways from the PLC's theta (the row's start is
         * a point of the phi walk, already entered) */
        double a = walk(&w, plc.theta, ph, 1, -1, NULL, NULL, 0);
        double b = walk(&w, plc.theta, ph, 1, +1, NULL, NULL, 0);
        if (rows) {
            rows[k].phi = ph;
            rows[k].theta_lo = a;
            rows[k].theta_hi = b;
        }
    }
    free(lo);
    if (w.over) {
        free(rows);
        if (err)
            snprintf(err, BT_ERR_LEN,
                     "iterative: this view is %s of %llu points (%u per pixel and %u): the "
                     "walks from the PLC, %.3g from the eye, step about a pixel at a time",
                     BT_WORK_OVER, (unsigned long long)bt_work_budget(v), BT_WORK_PER_PX,
                     BT_WORK_BASE, plc.dist);
        return -1;
    }
    if (info) {
        info->nrows = nrows;
        info->rows = rows;
    }
    st->cells += nrows;
    st->bbox = bt_rect_union(st->bbox, w.bb);
    return 0;
}

void bt_iter_info_free(bt_iter_info *info)
{
    free(info->rows);
    info->rows = NULL;
    info->nrows = 0;
}

int bt_iterative_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    if (t->u0 >= t->u1 || t->v0 >= t->v1)
        return 0;
    return bt_iterative_render(v, zb, st, NULL, err);
}
