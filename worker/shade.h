/* shade.h - what shading knows of one depth-buffer entry, shared by the
 * deferred shading (render.c) and the exact pass (edge.c), so both turn an
 * entry into the same colour.  Internal to worker/.
 *
 * Lambert, no ambient, black background: colour * max(0, cos incidence) on
 * the side of the surface that faces the eye (paper 4.3's "intensity is the
 * angle of incidence").  A torus entry's point and normal come from its
 * quantised (theta, phi) through tables (zbuf.h); a sphere's or plane's from
 * the ray and the depth: bt_prim_lambert for the exact pass's rays, the
 * same formula in float lanes for the deferred shading's pixels (render.c).
 */
#ifndef BT_SHADE_H
#define BT_SHADE_H

#include <stdint.h>
#include "view.h"
#include "zbuf.h"

/* cos and sin at every quantised theta; phi's steps are every other entry
 * (phi step k is entry k << BT_PHI_TAB_SHIFT).  Filled by bt_shade_tables. */
extern float bt_cos_tab[BT_THETA_STEPS], bt_sin_tab[BT_THETA_STEPS];
#define BT_PHI_TAB_SHIFT 1
void bt_shade_tables(void);

/* One torus's shading constants, in float, relative to its centre. */
typedef struct bt_tshade {
    float b1x, b1y, b1z, b2x, b2y, b2z, b3x, b3y, b3z;
    float ex, ey, ez, lx, ly, lz, R, r;
    float col[3];
} bt_tshade;

void bt_tshade_init(bt_tshade *T, const bt_view *v, uint32_t k);

/* The torus point at (theta, phi) (paper 2.1: x = u (R + r cos phi) + b3 r
 * sin phi, n = u cos phi + b3 sin phi): its Lambert factor, and in *away
 * n . (x - eye), whose size over the distance is the cosine between the
 * view ray and the normal (0 on the silhouette). */
static inline float bt_torus_lambert(const bt_tshade *T, float ct, float st, float cp, float sp,
                                     float *away_out)
{
    float ux = T->b1x * ct + T->b2x * st, uy = T->b1y * ct + T->b2y * st,
          uz = T->b1z * ct + T->b2z * st;
    float nx = ux * cp + T->b3x * sp, ny = uy * cp + T->b3y * sp, nz = uz * cp + T->b3z * sp;
    float rc = T->R + T->r * cp, rs = T->r * sp;
    float px = ux * rc + T->b3x * rs, py = uy * rc + T->b3y * rs, pz = uz * rc + T->b3z * rs;
    float Lx = T->lx - px, Ly = T->ly - py, Lz = T->lz - pz;
    float k = (nx * Lx + ny * Ly + nz * Lz) / sqrtf(Lx * Lx + Ly * Ly + Lz * Lz);
    /* shade the side that faces the eye */
    float away = nx * (px - T->ex) + ny * (py - T->ey) + nz * (pz - T->ez);
    *away_out = away;
    k = away > 0.0f ? -k : k;
    k = k > 0.0f ? k : 0.0f; /* also turns NaN (light on the point) into 0 */
    return k < 1.0f ? k : 1.0f; /* float error in huge scenes */
}

/* The Lambert factor of a sphere or plane (object index obj >= BT_MAX_TORI)
 * hit at p, seen from the eye. */
float bt_prim_lambert(const bt_view *v, uint32_t obj, bt_vec3 p);
const uint8_t *bt_prim_color(const bt_view *v, uint32_t obj);

#endif
