/* pov.h - render a bt_scene with POV-Ray 3.7, as an independent reference.
 *
 * The scene is written as POV-Ray source with the same camera rays, objects
 * (every torus, sphere and plane), light and Lambert finish as bt_shade, `povray` is run on it in a private
 * temporary directory, and its PPM output (+FP) is read back.  Plain C, no
 * image library: tests must not depend on OpenImageIO.
 *
 * Coordinates: the project is right-handed with z up; POV-Ray is left-handed
 * with y up.  A point (x, y, z) is written as POV <x, z, y>: swapping two axes
 * is a reflection, which turns the one handedness into the other, so the
 * image is the same and not mirrored.
 */
#ifndef BT_TESTS_POV_H
#define BT_TESTS_POV_H

#include <stdint.h>
#include <stdio.h>
#include "worker/scene.h"

/* An 8-bit RGB image, row 0 on top, 3 bytes per pixel. */
typedef struct bt_image {
    uint32_t width, height;
    uint8_t *rgb; /* owned; free with bt_image_free */
} bt_image;

typedef enum bt_pov_mode {
    BT_POV_SHADED = 0, /* Lambert: colour * max(0, cos), no ambient, black background */
    BT_POV_MASK = 1,   /* flat white where an object is hit, black elsewhere */
    BT_POV_IDS = 2,    /* flat grey BT_POV_ID_LEVEL * (obj + 1) for object obj, its
                          zbuf.h index (tori, then spheres, then planes) */
} bt_pov_mode;
#define BT_POV_ID_LEVEL 7

/* The zbuf.h object index an IDS pixel shows, or -1 for background. */
static inline int bt_pov_id(const uint8_t *px)
{
    int g = px[0];
    return g == 0 ? -1 : (g + BT_POV_ID_LEVEL / 2) / BT_POV_ID_LEVEL - 1;
}

/* 1 when a `povray` binary is on PATH. */
int bt_pov_available(void);

/* Writes s as a POV-Ray 3.7 scene to f. */
void bt_pov_write_scene(const bt_scene *s, bt_pov_mode mode, FILE *f);

/* Renders s with POV-Ray into *out (s->cam.width x s->cam.height).  All files
 * live in a mkdtemp directory that is removed afterwards.  povray runs with no
 * display, stdin from /dev/null and its output in a log; it is killed after
 * timeout_s seconds.  Returns 0, or -1 with err set (with the log's last line
 * when povray failed). */
int bt_pov_render(const bt_scene *s, bt_pov_mode mode, double timeout_s, bt_image *out,
                  char err[BT_ERR_LEN]);

/* The same with POV-Ray's own options (NULL-terminated, e.g. "+A0.1",
 * "+AM2", "+R3", "+WT1") in place of the default "-A" (no
 * anti-aliasing). */
int bt_pov_render_opts(const bt_scene *s, bt_pov_mode mode, const char *const *options,
                       double timeout_s, bt_image *out, char err[BT_ERR_LEN]);

/* The same, and in *trace_ms POV-Ray's own "Trace Time" (the render
 * without parsing and start-up; NAN when its log has none). */
int bt_pov_render_timed(const bt_scene *s, bt_pov_mode mode, const char *const *options,
                        double timeout_s, bt_image *out, double *trace_ms, char err[BT_ERR_LEN]);

/* Reads a binary PPM (P6, maxval 255; comments allowed) into *out. */
int bt_ppm_read(const char *path, bt_image *out, char err[BT_ERR_LEN]);

void bt_image_free(bt_image *im);

#endif
