/* march.c - per-pixel sphere tracing (Hart 1996) of the torus SDF, the
 * iterative alternative the paper sets against the GSDF (1.1):
 *     sdTorus(p) = | (rho - R, z) | - r,   rho = |(x, y)|,
 * in the torus frame b1 b2 b3 (paper 2.1).  Its zero set is the outer sheet
 * only: for r > R the spindle's inner lemon lies inside the solid, where it
 * is never the first surface seen from outside.
 *
 * Steps are over-relaxed (Keinert et al., "Enhanced sphere tracing", 2014):
 * a step of omega * dist, omega up to 1.8, is kept only if the free balls at
 * both ends overlap, so no surface can hide between them; otherwise the march
 * falls back to the plain step.  Rays running parallel to the tube a few eps
 * above it (close-ups, grazing views) need the most steps: up to 269 plain,
 * about 135 relaxed in the grazing test scene, so the budget is 256 (at 128,
 * 2 interior pixels of that scene were left empty).  It is used only while the
 * free radius shrinks slowly, which is exactly that case.
 *
 * Hit threshold: eps = t * pixel_angle / 2, half a pixel's width at the
 * distance travelled, so the error is a fraction of the footprint whatever the
 * depth.
 *
 * The march runs in float: positions then carry a relative error near 6e-8 of
 * |p|, well below eps / t for every pixel angle above about 1e-6 rad (a 1
 * degree fov at 16k pixels), and float doubles the throughput.  For narrower
 * pixels eps gets a floor at the float resolution of the scene, so the march
 * still ends (a little early) instead of stepping in rounding noise.  The eye,
 * the frame and each ray direction are formed in double, as bt_view_ray does,
 * and only then rounded.
 */
#include "render.h"
#include "pixloop.h"

#include <float.h>
#include <math.h>

#define MARCH_MAX_STEPS 256 /* distance evaluations per ray, rejected ones included */
#define MARCH_OMEGA 1.8f    /* largest over-relaxation of a step */

typedef struct fvec3 {
    float x, y, z;
} fvec3;

static inline fvec3 f3(bt_vec3 a) { fvec3 r = {(float)a.x, (float)a.y, (float)a.z}; return r; }

/* Signed distance to the torus at (x, y, z) in the torus frame. */
static inline float sd_torus(float x, float y, float z, float R, float r)
{
    float a = sqrtf(x * x + y * y) - R;
    return sqrtf(a * a + z * z) - r;
}

/* Range [*lo, *hi] of a screen coordinate covered by the disc of radius rho
 * around (X, Z) in a plane through the eye (X across, Z along fwd); returns -1
 * when the disc reaches the eye plane and so its image is unbounded. */
static int disc_extent(double X, double Z, double rho, double *lo, double *hi)
{
    double dist = sqrt(X * X + Z * Z);
    if (!(Z > rho * 1.000001) || !(dist > rho))
        return -1;
    double beta = atan2(X, Z), gamma = asin(rho / dist);
    if (beta - gamma <= -0.5 * M_PI || beta + gamma >= 0.5 * M_PI)
        return -1;
    *lo = tan(beta - gamma);
    *hi = tan(beta + gamma);
    return 0;
}

/* Pixels whose centre rays can meet the bounding sphere (centre c, radius
 * R + r).  Its orthogonal shadow on the (right, fwd) plane is a disc, and x/z
 * of a point equals that of its shadow, so the tangents from the eye to that
 * disc bound sx; likewise for sy.  With the eye near or inside the sphere,
 * nothing is skipped. */
static bt_rect sphere_box(const bt_view *v)
{
    bt_rect all = {0, 0, (int32_t)v->width, (int32_t)v->height};
    bt_vec3 q = v3_sub(v->c, v->eye);
    double Z = v3_dot(q, v->fwd), X = v3_dot(q, v->right), Y = v3_dot(q, v->up);
    double rho = v->R + v->r, xl, xh, yl, yh;
    if (disc_extent(X, Z, rho, &xl, &xh) != 0 || disc_extent(Y, Z, rho, &yl, &yh) != 0)
        return all;
    /* sy grows downwards: the top of the image is the largest Y/Z */
    return bt_view_screen_box(v, v->cx + v->focal * xl, v->cx + v->focal * xh,
                              v->cy - v->focal * yh, v->cy - v->focal * yl);
}

/* Contract in render.h; the domain is pixels.  samples counts rays marched,
 * written the hits.  With the eye inside the solid the march follows -sdf, so
 * it finds the inside wall, as the analytic method does. */
int bt_march_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)err;
    bt_pixspan sp;
    if (!bt_pixspan_init(&sp, v, t, sphere_box(v)))
        return 0;
    const bt_vec3 od = sp.lc.eye;
    const fvec3 o = f3(od);
    const float R = (float)v->R, r = (float)v->r;
    const double Rb = v->R + v->r;
    const double c_sph = v3_dot(od, od) - Rb * Rb; /* < 0: eye inside the sphere */
    /* half the angle one pixel subtends at the image centre */
    const float half_angle = (float)(0.5 / v->focal);
    /* a few ulps of the largest coordinate the march forms */
    const float eps_floor = (float)(8.0 * FLT_EPSILON * (v3_len(od) + 2.0 * Rb));
    const float sgn = v->inside ? -1.0f : 1.0f;
    uint64_t rays = 0, hits = 0;
    bt_rect bb = bt_rect_empty();

    for (uint32_t j = sp.j0; j < sp.j1; j++) {
        bt_vec3 row = bt_pix_row(v, &sp.lc, j);
        uint64_t *out = zb->px + (size_t)j * v->width;
        for (uint32_t i = sp.i0; i < sp.i1; i++) {
            bt_vec3 dd = bt_pix_dir(v, &sp.lc, row, i);
            rays++;
            /* bounding sphere: enter it, or give up when the ray misses it */
            double b = v3_dot(od, dd), disc = b * b - c_sph;
            if (disc < 0.0)
                continue;
            double sq = sqrt(disc);
            double t_out = -b + sq;
            if (t_out <= 0.0)
                continue;
            double t_in = -b - sq;
            const fvec3 d = f3(dd);
            float tm = t_in > 0.0 ? (float)t_in : 0.0f;
            const float tmax = (float)t_out;
            int hit = 0;
            float x = 0, y = 0, z = 0;
            /* tp, rp: the last accepted point and its free radius; omega: the
             * current over-relaxation */
            float tp = tm, rp = 0.0f, omega = 1.0f;
            for (int k = 0; k < MARCH_MAX_STEPS; k++) {
                x = o.x + tm * d.x;
                y = o.y + tm * d.y;
                z = o.z + tm * d.z;
                float dist = sgn * sd_torus(x, y, z, R, r);
                /* The free balls around tp and tm must overlap, or the stretch
                 * between them is unproven: go back to the plain step from tp,
                 * which its own ball covers, unrelaxed (so that point is never
                 * rejected in turn). */
                if (omega > 1.0f && (dist < 0.0f || dist + rp < tm - tp)) {
                    tm = tp + rp;
                    omega = 1.0f;
                    continue;
                }
                if (dist < tm * half_angle + eps_floor) {
                    hit = 1;
                    break;
                }
                /* Relax only while the free radius shrinks slowly, i.e. the ray
                 * runs alongside a surface; heading into one, a relaxed step
                 * would overshoot and cost a rejected evaluation. */
                omega = (k > 0 && dist > 0.5f * rp) ? fminf(MARCH_OMEGA, omega + 0.2f) : 1.0f;
                tp = tm;
                rp = dist;
                tm += omega * dist;
                /* past the exit of the bound: a miss only if proven free */
                if (tm > tmax) {
                    if (tp + rp > tmax)
                        break;
                    tm = tp + rp;
                }
            }
            if (!hit)
                continue;
            /* The (theta, phi) of the point: the normal shading derives from
             * them is the SDF's gradient, (p - ring point) / |p - ring point|. */
            uint32_t bits = bt_local_point_bits(v3(x, y, z), v->R, v->r) | v->zobj;
            bt_z_put(&out[i], bt_z_pack(tm, bits));
            hits++;
            bt_rect_add(&bb, (int32_t)i, (int32_t)j);
        }
    }
    bt_pix_report(st, rays, hits, bb);
    return 0;
}
