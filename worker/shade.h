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

/* One torus's shading constants, in float, in its own frame: coordinates
 * along b1, b2, b3 from its centre. */
typedef struct bt_tshade {
    float ex, ey, ez, lx, ly, lz, R, r; /* the eye, the light */
    float col[3];
} bt_tshade;

void bt_tshade_init(bt_tshade *T, const bt_view *v, uint32_t k);

/* The torus point at (theta, phi): its Lambert factor, and in *away
 * n . (x - eye), whose size over the distance is the cosine between the
 * view ray and the normal (0 on the silhouette).  In the torus's frame
 * (paper 2.1) the point is x = (cos theta rho, sin theta rho, r sin phi)
 * with rho = R + r cos phi, and the normal n = (cos theta cos phi,
 * sin theta cos phi, sin phi): no basis vectors, so eight constants, which
 * AVX2's sixteen registers hold beside the loop's values. */
static inline float bt_torus_lambert(const bt_tshade *T, float ct, float st, float cp, float sp,
                                     float *away_out)
{
    float rc = T->R + T->r * cp, pz = T->r * sp;
    float px = ct * rc, py = st * rc, nx = ct * cp, ny = st * cp;
    float Lx = T->lx - px, Ly = T->ly - py, Lz = T->lz - pz;
    float k = (nx * Lx + ny * Ly + sp * Lz) / sqrtf(Lx * Lx + Ly * Ly + Lz * Lz);
    /* shade the side that faces the eye */
    float away = nx * (px - T->ex) + ny * (py - T->ey) + sp * (pz - T->ez);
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
