/* vec.h - small 3-vector value type and inline helpers (double precision).
 *
 * Every room that does geometry uses these; they are header-only so the hot
 * loops in the renderers inline them.
 */
#ifndef BT_VEC_H
#define BT_VEC_H

#include <math.h>

typedef struct bt_vec3 {
    double x, y, z;
} bt_vec3;

static inline bt_vec3 v3(double x, double y, double z) { bt_vec3 v = {x, y, z}; return v; }
static inline bt_vec3 v3_add(bt_vec3 a, bt_vec3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
static inline bt_vec3 v3_sub(bt_vec3 a, bt_vec3 b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
static inline bt_vec3 v3_scale(bt_vec3 a, double s) { return v3(a.x * s, a.y * s, a.z * s); }
static inline bt_vec3 v3_neg(bt_vec3 a) { return v3(-a.x, -a.y, -a.z); }
static inline double v3_dot(bt_vec3 a, bt_vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
static inline bt_vec3 v3_cross(bt_vec3 a, bt_vec3 b)
{
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
static inline double v3_len(bt_vec3 a) { return sqrt(v3_dot(a, a)); }
/* a*s + b*t */
static inline bt_vec3 v3_lin(bt_vec3 a, double s, bt_vec3 b, double t)
{
    return v3(a.x * s + b.x * t, a.y * s + b.y * t, a.z * s + b.z * t);
}
/* Unit vector along a; a must not be zero (callers validate first). */
static inline bt_vec3 v3_norm(bt_vec3 a) { return v3_scale(a, 1.0 / v3_len(a)); }
static inline int v3_finite(bt_vec3 a) { return isfinite(a.x) && isfinite(a.y) && isfinite(a.z); }

#endif
