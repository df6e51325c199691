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
 * above it (close-ups, grazing views) are where the 128-step budget runs out;
 * relaxation roughly halves the steps they need.  It is used only while the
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

#include <float.h>
#include <math.h>

#define MARCH_MAX_STEPS 128 /* distance evaluations per ray, rejected ones included */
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
static void sphere_box(const bt_view *v, uint32_t *i0, uint32_t *i1, uint32_t *j0, uint32_t *j1)
{
    *i0 = 0;
    *i1 = v->width;
    *j0 = 0;
    *j1 = v->height;
    bt_vec3 q = v3_sub(v->c, v->eye);
    double Z = v3_dot(q, v->fwd), X = v3_dot(q, v->right), Y = v3_dot(q, v->up);
    double rho = v->R + v->r, xl, xh, yl, yh;
    if (disc_extent(X, Z, rho, &xl, &xh) != 0 || disc_extent(Y, Z, rho, &yl, &yh) != 0)
        return;
    /* sy grows downwards: the top of the image is the largest Y/Z */
    double a = floor(v->cx + v->focal * xl) - 1.0, b = ceil(v->cx + v->focal * xh) + 1.0;
    double c = floor(v->cy - v->focal * yh) - 1.0, d = ceil(v->cy - v->focal * yl) + 1.0;
    *i0 = a <= 0.0 ? 0 : a >= (double)v->width ? v->width : (uint32_t)a;
    *i1 = b <= 0.0 ? 0 : b >= (double)v->width ? v->width : (uint32_t)b;
    *j0 = c <= 0.0 ? 0 : c >= (double)v->height ? v->height : (uint32_t)c;
    *j1 = d <= 0.0 ? 0 : d >= (double)v->height ? v->height : (uint32_t)d;
}

static inline uint32_t umax(uint32_t a, uint32_t b) { return a > b ? a : b; }
static inline uint32_t umin(uint32_t a, uint32_t b) { return a < b ? a : b; }

/* Contract in render.h; the domain is pixels.  samples counts rays marched,
 * written the hits.  With the eye inside the solid the march follows -sdf, so
 * it finds the inside wall, as the analytic method does. */
int bt_march_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)err;
    uint32_t bi0, bi1, bj0, bj1;
    sphere_box(v, &bi0, &bi1, &bj0, &bj1);
    uint32_t i0 = umax(t->u0, bi0), i1 = umin(t->u1, bi1);
    uint32_t j0 = umax(t->v0, bj0), j1 = umin(t->v1, bj1);
    if (i0 >= i1 || j0 >= j1)
        return 0;

    const bt_vec3 b1 = v->b1, b2 = v->b2, b3 = v->b3;
#define TO_LOCAL(a) v3(v3_dot((a), b1), v3_dot((a), b2), v3_dot((a), b3))
    const bt_vec3 fwd = TO_LOCAL(v->fwd), right = TO_LOCAL(v->right), up = TO_LOCAL(v->up);
    const bt_vec3 od = TO_LOCAL(v3_sub(v->eye, v->c));
#undef TO_LOCAL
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
    int32_t bx0 = INT32_MAX, by0 = INT32_MAX, bx1 = INT32_MIN, by1 = INT32_MIN;

    for (uint32_t j = j0; j < j1; j++) {
        double py = (double)j + 0.5 - v->cy;
        bt_vec3 row = v3_lin(fwd, v->focal, up, -py);
        uint64_t *out = zb->px + (size_t)j * v->width;
        for (uint32_t i = i0; i < i1; i++) {
            double px = (double)i + 0.5 - v->cx;
            bt_vec3 dd = v3_norm(v3_lin(row, 1.0, right, px));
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
            float rho = sqrtf(x * x + y * y);
            uint32_t bits = bt_param_bits(atan2((double)y, (double)x),
                                          atan2((double)z, (double)(rho - R)));
            bt_z_put(&out[i], bt_z_pack(tm, bits));
            hits++;
            if ((int32_t)i < bx0) bx0 = (int32_t)i;
            if ((int32_t)i >= bx1) bx1 = (int32_t)i + 1;
            if ((int32_t)j < by0) by0 = (int32_t)j;
            if ((int32_t)j >= by1) by1 = (int32_t)j + 1;
        }
    }
    st->samples += rays;
    st->written += hits;
    if (hits) {
        bt_rect bb = {bx0, by0, bx1, by1};
        st->bbox = bt_rect_union(st->bbox, bb);
    }
    return 0;
}
