/* refcmp.c - pixel-by-pixel comparison with the analytic reference. */
#include "tests/lib/refcmp.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

static int hit(const bt_frame *f, int64_t i, int64_t j)
{
    if (i < 0 || j < 0 || i >= (int64_t)f->width || j >= (int64_t)f->height)
        return 0;
    return isfinite(f->depth[(size_t)j * f->width + (size_t)i]);
}

/* Relative depth step between a pixel and its neighbours in the reference
 * above which we call it an occlusion edge, not a smooth surface. */
#define EDGE_STEP 0.05

void bt_cmp_frames(const bt_frame *f, const bt_frame *ref, bt_cmp *out)
{
    memset(out, 0, sizeof *out);
    double sum = 0.0;
    for (int64_t j = 0; j < (int64_t)ref->height; j++) {
        for (int64_t i = 0; i < (int64_t)ref->width; i++) {
            size_t at = (size_t)j * ref->width + (size_t)i;
            int r = hit(ref, i, j), m = hit(f, i, j);
            out->ref_covered += (uint64_t)r;
            out->covered += (uint64_t)m;
            if (r && !m)
                out->holes++;
            if (m && !r) {
                out->extra++;
                int near = 0;
                for (int dj = -1; dj <= 1 && !near; dj++)
                    for (int di = -1; di <= 1 && !near; di++)
                        near = hit(ref, i + di, j + dj);
                if (!near)
                    out->extra_far++;
            }
            if (!(r && m))
                continue;
            /* interior of a smooth region of the reference only */
            double d0 = ref->depth[at];
            int smooth = 1;
            for (int dj = -1; dj <= 1 && smooth; dj++)
                for (int di = -1; di <= 1 && smooth; di++) {
                    if (!hit(ref, i + di, j + dj)) {
                        smooth = 0;
                        break;
                    }
                    double dn = ref->depth[(size_t)(j + dj) * ref->width + (size_t)(i + di)];
                    if (fabs(dn - d0) > EDGE_STEP * d0)
                        smooth = 0;
                }
            if (!smooth)
                continue;
            double e = fabs((double)f->depth[at] - d0) / d0;
            out->depth_checked++;
            sum += e;
            if (e > out->depth_rel_max)
                out->depth_rel_max = e;
        }
    }
    out->depth_rel_mean = out->depth_checked ? sum / (double)out->depth_checked : 0.0;
}

bt_scene bt_cmp_fig43(uint32_t w, uint32_t h, bt_method m)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = w;
    s.cam.height = h;
    s.method = m;
    return s;
}

int bt_cmp_scene(const bt_scene *s, bt_method m, bt_cmp *out, bt_frame *frame_out,
                 bt_frame *ref_out, char err[BT_ERR_LEN])
{
    bt_scene a = *s, b = *s;
    a.method = m;
    b.method = BT_METHOD_ANALYTIC;
    bt_frame fa, fb;
    if (bt_render_frame(&a, NULL, &fa, err) != 0)
        return -1;
    if (bt_render_frame(&b, NULL, &fb, err) != 0) {
        bt_frame_free(&fa);
        return -1;
    }
    bt_cmp_frames(&fa, &fb, out);
    if (frame_out)
        *frame_out = fa;
    else
        bt_frame_free(&fa);
    if (ref_out)
        *ref_out = fb;
    else
        bt_frame_free(&fb);
    return 0;
}
