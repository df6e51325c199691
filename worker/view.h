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
    uint32_t zobj;             /* bt_obj_bits of the torus above (0: the first) */
} bt_view;

/* Validates s against lim (NULL: defaults) and derives the view. */
int bt_view_init(bt_view *v, const bt_scene *s, const bt_limits *lim, char err[BT_ERR_LEN]);

/* *out = v with the torus fields (b1..b3, c, R, r, inside, zobj) of torus k
 * of the scene (k < bt_scene_ntori): what a method renders torus k from. */
void bt_view_torus(const bt_view *v, uint32_t k, bt_view *out);

/* Unit direction of the ray through the centre of pixel (i, j). */
static inline bt_vec3 bt_view_ray(const bt_view *v, uint32_t i, uint32_t j)
{
    double px = (double)i + 0.5 - v->cx, py = (double)j + 0.5 - v->cy;
    bt_vec3 d = v3_add(v3_scale(v->fwd, v->focal), v3_lin(v->right, px, v->up, -py));
    return v3_norm(d);
}

/* The centre rays of row j, not normalised, in float, for loops along a
 * row: pixel i's is D(i) = a + i * right, bt_view_ray's vector before
 * normalising.  A pixel's floats depend on (i, j) alone, never on where a
 * run or a tile starts, so tilings give the same bits. */
typedef struct bt_row_rays {
    float ax, ay, az, rx, ry, rz;
} bt_row_rays;

static inline bt_row_rays bt_view_row(const bt_view *v, uint32_t j)
{
    double py = (double)j + 0.5 - v->cy;
    bt_vec3 a = v3_add(v3_scale(v->fwd, v->focal), v3_lin(v->right, 0.5 - v->cx, v->up, -py));
    return (bt_row_rays){(float)a.x, (float)a.y, (float)a.z,
                         (float)v->right.x, (float)v->right.y, (float)v->right.z};
}

/* The camera frame and the eye expressed in the torus frame (b1, b2, b3,
 * origin c): where the per-pixel methods solve for the surface. */
typedef struct bt_local_cam {
    bt_vec3 fwd, right, up, eye;
} bt_local_cam;
void bt_view_local_cam(const bt_view *v, bt_local_cam *lc);

/* The (theta, phi) bits (zbuf.h) of a surface point p given in the torus
 * frame, from which shading rebuilds the point and normal (paper 2.1).  On
 * the outer sheet theta is p's own direction around the axis.  On the lemon
 * of a spindle torus (swept where R + r cos(phi) < 0) the tube circle through
 * p has its centre on the far side of the axis, so theta turns by pi and phi
 * is measured from that centre: then R + r cos(phi) = -rho. */
uint32_t bt_local_point_bits(bt_vec3 p, double R, double r);

/* The pixels whose centres may lie in the screen box [x0, x1] x [y0, y1]
 * (continuous screen coordinates), with a pixel of margin, clipped to the
 * image. */
bt_rect bt_view_screen_box(const bt_view *v, double x0, double x1, double y0, double y1);

/* The camera as OpenEXR's standard attributes state it (and RenderMan):
 * 4 x 4 matrices, row-major, applied to row vectors (p' = [p 1] M, then
 * divided by its w).  worldToCamera maps a world point into the camera
 * frame (x right, y up, z along the view: a left-handed frame, objects in
 * front at z > 0); worldToNDC into the image, (0, 0) the top left corner
 * and (1, 1) the bottom right, z to be discarded. */
void bt_view_exr_matrices(const bt_view *v, float world_to_camera[16], float world_to_ndc[16]);

/* Signed distance from p to the torus surface (negative inside the solid). */
double bt_torus_sdf(const bt_view *v, bt_vec3 p);

#endif
