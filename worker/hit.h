/* hit.h - exact ray-object intersections: the per-pixel reference (analytic.c),
 * the per-pixel objects (gsdf.c) and the exact pass (edge.c) share them. */
#ifndef BT_HIT_H
#define BT_HIT_H

#include "view.h"

/* Nearest t > 0 where the ray o + t d (torus frame: centre at the origin,
 * axis z; d unit) meets the torus surface of radii R, r; 0 and *t, or -1
 * for a miss (analytic.c states the method). */
int bt_torus_ray(bt_vec3 o, bt_vec3 d, double R, double r, double *t);
/* The same, given near (> 0), a distance where the hit probably is (a
 * neighbouring ray's): where the search starts, when the quartic's shape
 * proves that no hit comes before it; the hit found is the same. */
int bt_torus_ray_near(bt_vec3 o, bt_vec3 d, double R, double r, double near, double *t);
/* n rays o + t d[i] from one origin (d[i] = (dx[i], dy[i], dz[i]), unit),
 * near[i] as above for ray i: t[i] is where ray i first meets the torus,
 * or -1 for a miss.  The hits are bt_torus_ray_near's up to the last bits
 * of the root, and each ray's answer is its own whatever rays share its
 * vector; a vector of rays at a time (rays.c). */
void bt_torus_rays(bt_vec3 o, const double *dx, const double *dy, const double *dz,
                   const double *near, int n, double R, double r, double *t);
/* The same built for x86-64-v3 and v4 (rays_v3.c, rays_v4.c), which a
 * generic build calls where the processor runs them; and which level this
 * processor runs: 4, 3, or 2 for neither. */
void bt_torus_rays_v3(bt_vec3 o, const double *dx, const double *dy, const double *dz,
                      const double *near, int n, double R, double r, double *t);
void bt_torus_rays_v4(bt_vec3 o, const double *dx, const double *dy, const double *dz,
                      const double *near, int n, double R, double r, double *t);
int bt_rays_level(void);

/* The pixels whose centre rays may meet the torus of view v (its torus
 * fields, view.h bt_view_torus), with a pixel of margin: the image of its
 * bounding box, or the whole frame when the box reaches behind the eye. */
bt_rect bt_torus_screen_rect(const bt_view *v);

/* Nearest t > 0 of the ray eye + t d (d unit) with the sphere or plane, or
 * -1 for a miss (from inside a sphere: its far side). */
double bt_sphere_ray(const bt_sphere *sp, bt_vec3 eye, bt_vec3 d);
double bt_plane_ray(const bt_plane *pl, bt_vec3 eye, bt_vec3 d);

/* Depths beyond this square to +inf in float: such a hit is not kept. */
#define BT_MAX_HIT_DEPTH 1e18

#endif
