/* view.h - a validated scene with everything the renderers derive from it.
 *
 * Camera frame: fwd points from the eye to the target, right and up span the
 * screen.  Screen coordinates: sx grows to the right, sy grows downwards, so
 * pixel (i, j) covers [i, i+1) x [j, j+1) and its centre ray is
 *     dir = focal * fwd + (i + 0.5 - cx) * right - (j + 0.5 - cy) * up.
 * A point p with depth z = (p - eye) . fwd > 0 projects to
 *     sx = cx + focal * ((p - eye) . right) / z
 *     sy = cy - focal * ((p - eye) . up) / z.
 */
#ifndef BT_VIEW_H
#define BT_VIEW_H

#include "scene.h"
#include "zbuf.h"

typedef struct bt_view {
    bt_scene s;                /* the scene, copied */
    uint32_t width, height;
    bt_vec3 eye;
    bt_vec3 fwd, right, up;    /* orthonormal camera frame */
    double focal;              /* pixels: (height / 2) / tan(fov / 2) */
    double cx, cy;             /* width / 2, height / 2 */
    bt_vec3 b1, b2, b3;        /* torus frame (paper 2.1) */
    bt_vec3 c;                 /* torus centre */
    double R, r;
    int inside;                /* the eye is inside the solid torus: the visible
                                  side of the surface faces away from the eye */
} bt_view;

/* Validates s against lim (NULL: defaults) and derives the view. */
int bt_view_init(bt_view *v, const bt_scene *s, const bt_limits *lim, char err[BT_ERR_LEN]);

/* Unit direction of the ray through the centre of pixel (i, j). */
static inline bt_vec3 bt_view_ray(const bt_view *v, uint32_t i, uint32_t j)
{
    double px = (double)i + 0.5 - v->cx, py = (double)j + 0.5 - v->cy;
    bt_vec3 d = v3_add(v3_scale(v->fwd, v->focal), v3_lin(v->right, px, v->up, -py));
    return v3_norm(d);
}

/* The (theta, phi) parameter bits (zbuf.h) of a point on the torus surface:
 * theta from its direction around the axis, phi around the tube (paper 2.1),
 * so that shading recovers the outward normal of the nearest tube circle. */
uint32_t bt_point_bits(const bt_view *v, bt_vec3 p);

/* Signed distance from p to the torus surface (negative inside the solid). */
double bt_torus_sdf(const bt_view *v, bt_vec3 p);

#endif
