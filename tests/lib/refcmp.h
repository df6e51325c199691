/* refcmp.h - compare a method's frame with the analytic reference, pixel by pixel.
 *
 * Definitions (the numbers the tests and the benchmark report):
 *   hole       a pixel whose centre ray hits the torus (analytic says so) but
 *              that received no sample;
 *   extra      a pixel that received a sample where the reference is background;
 *   extra_far  an extra pixel farther than one pixel (8-neighbourhood) from
 *              every reference-covered pixel, i.e. outside the silhouette band;
 *   depth      over pixels both cover, away from the silhouette band and from
 *              occlusion edges (all 8 neighbours covered in the reference with
 *              depths within the local tolerance), the relative error
 *              |d - d_ref| / d_ref, max reported.
 */
#ifndef BT_TESTS_REFCMP_H
#define BT_TESTS_REFCMP_H

#include <stdint.h>
#include "worker/render.h"

typedef struct bt_cmp {
    uint64_t ref_covered;  /* pixels the reference covers */
    uint64_t covered;      /* pixels the method covers */
    uint64_t holes;
    uint64_t extra;
    uint64_t extra_far;
    uint64_t depth_checked;
    double depth_rel_max;  /* max relative depth error over the checked pixels */
    double depth_rel_mean;
} bt_cmp;

/* The paper's figure 4.3 scene (bt_scene_default) at w x h, rendered by m. */
bt_scene bt_cmp_fig43(uint32_t w, uint32_t h, bt_method m);

/* Compares frame f (of scene s) with the reference frame ref (same scene,
 * analytic).  Both must carry depth. */
void bt_cmp_frames(const bt_frame *f, const bt_frame *ref, bt_cmp *out);

/* Renders s with method m and with analytic, and compares.  Returns 0, or -1
 * with err set.  If ref_out is not NULL the reference frame is handed over
 * (caller frees); same for out. */
int bt_cmp_scene(const bt_scene *s, bt_method m, bt_cmp *out, bt_frame *frame_out,
                 bt_frame *ref_out, char err[BT_ERR_LEN]);

#endif
