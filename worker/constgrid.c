/* constgrid.c - the constant grid of paper section 2.3, and its PLC.
 *
 * The PLC is found as the paper does (conditions in sampling.h); the steps
 * are the paper's Taylor steps on the tangent plane at the PLC, with h / l_f
 * = 1 / focal (pixel units: a pixel is 1 wide on a screen focal pixels in
 * front of the focus):
 *     dphi = Phi / (r focal),  dtheta = Phi / ((R + r cos phi_PLC) focal).
 * The whole torus is then sampled on that grid (rounded up to a whole number
 * of lines), every point projected and z-tested.  Points are culled by their
 * own view ray (PAPER-NOTES item 3) with the same silhouette slack as the
 * paper method: a point may face away by up to half a grid step's change of
 * the facing and still be entered, so the nearest grid point of a visible
 * point is never culled.
 */
#include "sampling.h"
#include "budget.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#define TWO_PI (2.0 * M_PI)
/* relative tolerance of conditions 1-2: the camera must look at the PLC
 * along its normal to about a micro-radian */
#define PLC_TOL 1e-6

static double step_scale = 1.0;

void bt_constgrid_set_step_scale(double k)
{
    step_scale = k > 0.0 && k <= 1.0 ? k : 1.0;
}

/* bt_plc_find's refusals: the message into err (if any), then -1 */
#define REFUSE(...)                                                                            \
    do {                                                                                       \
        if (err)                                                                               \
            snprintf(err, BT_ERR_LEN, __VA_ARGS__);                                            \
        return -1;                                                                             \
    } while (0)

int bt_plc_find(const bt_view *v, bt_plc *out, char err[BT_ERR_LEN])
{
    if (v->inside)
        REFUSE("constgrid: condition 2 fails: the focus is inside the torus, so no "
                         "surface point faces it along the screen normal");
    /* The screen normal, oriented towards the focus: the torus normal at
     * the PLC (paper 2.3, first condition) points back at the eye. */
    bt_vec3 ns = v3_neg(v->fwd);
    /* 3x3 system [b1 b2 b3] c = ns for c = (cos t cos p, sin t cos p, sin p):
     * the columns are orthonormal, so the solution is the transpose product */
    double c1 = v3_dot(v->b1, ns), c2 = v3_dot(v->b2, ns), c3 = v3_dot(v->b3, ns);
    /* 2x2 system for (theta, phi): sin phi = c3 and (cos t, sin t) cos phi =
     * (c1, c2); condition 3 picks cos phi >= 0 */
    double cp = sqrt(c1 * c1 + c2 * c2);
    if (cp < PLC_TOL)
        REFUSE("constgrid: condition 1 fails: the screen normal is parallel to the "
                         "torus axis (|cos phi| = %.2g), so the point with that normal is a "
                         "whole circle, not one PLC", cp);
    double phi = atan2(c3, cp), theta = atan2(c2, c1);
    bt_vec3 u = v3_lin(v->b1, cos(theta), v->b2, sin(theta));
    bt_vec3 p = v3_add(v->c, v3_lin(u, v->R + v->r * cos(phi), v->b3, v->r * sin(phi)));
    bt_vec3 d = v3_sub(v->eye, p);
    double dist = v3_len(d);
    double sdf = bt_torus_sdf(v, v->eye);
    /* condition 2: the eye lies on the normal line of p, in front of it, and
     * p is the nearest surface point (the SDF at the focus is |p - eye|) */
    double scale = dist + v->R + v->r;
    if (!(v3_dot(d, ns) >= dist * (1.0 - PLC_TOL) && fabs(dist - sdf) <= PLC_TOL * scale)) {
        /* which condition: is the true nearest point on the hole side? */
        bt_vec3 q = v3_sub(v->eye, v->c);
        double h = v3_dot(q, v->b3);
        double rho = sqrt(fmax(0.0, v3_dot(q, q) - h * h));
        if (rho < v->R)
            REFUSE("constgrid: condition 3 fails: the point of the torus closest to "
                             "the focus is on the hole side of the tube (the focus is %.3g from "
                             "the axis, R = %.3g)", rho, v->R);
        REFUSE("constgrid: condition 2 fails: the point whose normal is parallel to "
                         "the screen normal is %.6g from the focus, but the nearest surface "
                         "point is %.6g away; aim the camera at the nearest tube centre",
                    dist, sdf);
    }
    double k = dist / v->focal * step_scale; /* Phi h / l_f */
    double rc = v->R + v->r * cos(phi);
    double dphi = k / v->r, dtheta = k / rc;
    double nt = ceil(TWO_PI / dtheta), np = ceil(TWO_PI / dphi);
    if (nt < 4)
        nt = 4;
    if (np < 4)
        np = 4;
    /* a grid past 256 points a pixel is no use to anyone: refuse it before
     * it costs minutes */
    double cap = fmin((double)BT_CONSTGRID_MAX_POINTS,
                      fmax(1048576.0, 256.0 * (double)v->width * (double)v->height));
    if (nt * np > cap)
        REFUSE("constgrid: the grid would have %.3g points, " BT_WORK_OVER " of %.3g (256 "
               "a pixel, at least 2^20): the PLC is too close for a constant grid",
               nt * np, cap);
    out->theta = theta;
    out->phi = phi;
    out->p = p;
    out->dist = dist;
    out->dtheta = dtheta;
    out->dphi = dphi;
    out->ntheta = (uint32_t)nt;
    out->nphi = (uint32_t)np;
    return 0;
}

static bt_vec3 to_cam(const bt_view *v, bt_vec3 w)
{
    return v3(v3_dot(w, v->right), v3_dot(w, v->up), v3_dot(w, v->fwd));
}

int bt_constgrid_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    if (t->u0 >= t->u1 || t->v0 >= t->v1)
        return 0; /* the empty tile */
    bt_plc plc;
    if (bt_plc_find(v, &plc, err) != 0)
        return -1;
    const uint32_t nt = plc.ntheta, np = plc.nphi;
    double *cp = malloc(2 * (size_t)np * sizeof *cp + (size_t)np * sizeof(uint32_t));
    if (!cp) {
        if (err)
            snprintf(err, BT_ERR_LEN, "constgrid: out of memory for %u grid lines", np);
        return -1;
    }
    double *sp = cp + np;
    uint32_t *pbits = (uint32_t *)(sp + np);
    for (uint32_t j = 0; j < np; j++) {
        cp[j] = cos(TWO_PI * j / np);
        sp[j] = sin(TWO_PI * j / np);
        pbits[j] = bt_param_phi(TWO_PI * j / np);
    }
    /* camera coordinates: X right, Y up, Z along fwd, relative to the eye */
    const bt_vec3 b1 = to_cam(v, v->b1), b2 = to_cam(v, v->b2), b3 = to_cam(v, v->b3);
    const bt_vec3 q = to_cam(v, v3_sub(v->c, v->eye));
    const double R = v->R, r = v->r, qlen = v3_len(q);
    const double dth = TWO_PI / nt, dph = TWO_PI / np;
    /* facing slack, as paper.c: |df/dtheta| <= |q|, |df/dphi| <= |q| + R */
    const double tau = 0.5 * (qlen * dth + (qlen + R) * dph) + 1e-9 * (qlen + R + r);
    const double zeps = 1e-9 * (qlen + R + r);
    const double W = v->width, H = v->height;
    uint64_t written = 0;
    bt_rect bb = bt_rect_empty();
    for (uint32_t i = 0; i < nt; i++) {
        double th = TWO_PI * i / nt, ct = cos(th), sn = sin(th);
        bt_vec3 u = v3_lin(b1, ct, b2, sn);
        double qu = v3_dot(q, u), qb = v3_dot(q, b3);
        uint32_t tbits = bt_param_theta(th) | v->zobj;
        for (uint32_t j = 0; j < np; j++) {
            /* (x - e) . n = q . n + R cos phi + r (paper 2.1) */
            double f = qu * cp[j] + qb * sp[j] + R * cp[j] + r;
            if (!((v->inside ? -f : f) < tau))
                continue;
            double a = R + r * cp[j], b = r * sp[j];
            double X = q.x + u.x * a + b3.x * b, Y = q.y + u.y * a + b3.y * b;
            double Z = q.z + u.z * a + b3.z * b;
            if (!(Z > zeps))
                continue;
            double sx = v->cx + v->focal * X / Z, sy = v->cy - v->focal * Y / Z;
            if (!(sx >= 0.0 && sx < W && sy >= 0.0 && sy < H))
                continue;
            uint32_t px = (uint32_t)sx, py = (uint32_t)sy;
            float dist = (float)sqrt(X * X + Y * Y + Z * Z);
            bt_z_put(&zb->px[(size_t)py * v->width + px],
                     bt_z_pack(dist, tbits | pbits[j]));
            written++;
            bt_rect_add(&bb, (int32_t)px, (int32_t)py);
        }
    }
    free(cp);
    st->samples += (uint64_t)nt * np;
    st->cells += (uint64_t)nt * np;
    st->written += written;
    st->bbox = bt_rect_union(st->bbox, bb);
    return 0;
}
