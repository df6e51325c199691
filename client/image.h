/* image.h - the image writer: a plain C face over OpenImageIO (client/image.cc).
 *
 * Only this pair of files knows that OpenImageIO is C++; callers see C
 * functions, C types and the project's status convention (0, or -1 with a
 * one-line message in a caller-supplied err[BT_ERR_LEN]).  No C++ exception
 * ever crosses this boundary.
 *
 * The file format follows the extension of the path, case-insensitively:
 *   .png .tif/.tiff .jpg/.jpeg .ppm   RGB, 8 bits per channel;
 *   .exr                              float R, G, B (linear: value / 255) and,
 *                                     when a depth plane is given, a float Z
 *                                     channel (distance from the eye, +inf
 *                                     where nothing was hit).
 * Any other extension is refused before anything is written.
 */
#ifndef BT_CLIENT_IMAGE_H
#define BT_CLIENT_IMAGE_H

#include <stdint.h>
#include "worker/scene.h" /* BT_ERR_LEN */

#ifdef __cplusplus
extern "C" {
#endif

/* The extensions bt_image_write accepts, for help texts and messages. */
#define BT_IMAGE_EXTENSIONS ".png .tif .jpg .ppm .exr"

/* 0 if path ends in an extension bt_image_write can handle, else -1 with err
 * naming the extension.  Touches no file: usable while parsing flags. */
int bt_image_check_path(const char *path, char err[BT_ERR_LEN]);

/* 1 if path names an OpenEXR file (the one format that can carry depth). */
int bt_image_is_exr(const char *path);

/* Writes width x height pixels to path, replacing any file there.  rgb holds
 * 3 bytes per pixel, row-major, row 0 on top.  depth (may be NULL) holds one
 * float per pixel and is written only to .exr files (as channel Z); other
 * formats ignore it.  Returns 0, or -1 with err set (the file may then be
 * partly written: callers wanting atomicity write elsewhere and rename). */
int bt_image_write(const char *path, uint32_t width, uint32_t height, const uint8_t *rgb,
                   const float *depth, char err[BT_ERR_LEN]);

/* Animations (btclient --orbit): a .gif file holds the frames as
 * subimages, written one at a time (OpenImageIO's AppendSubimage), at fps
 * frames per second, looping forever. */
int bt_image_is_gif(const char *path);

typedef struct bt_anim bt_anim;
/* Opens nothing yet: the file is created with the first frame.  Returns
 * NULL with err set if path is not a .gif or the writer cannot append
 * subimages. */
bt_anim *bt_anim_open(const char *path, uint32_t width, uint32_t height, unsigned fps,
                      char err[BT_ERR_LEN]);
/* Appends one frame of width x height RGB8 pixels.  0, or -1 with err set. */
int bt_anim_frame(bt_anim *a, const uint8_t *rgb, char err[BT_ERR_LEN]);
/* Finishes the file and frees a (also after an error).  0, or -1 with err set. */
int bt_anim_close(bt_anim *a, char err[BT_ERR_LEN]);

/* The OpenImageIO version the writer runs with, e.g. "2.4.7" (static storage). */
const char *bt_image_library_version(void);

#ifdef __cplusplus
}
#endif

#endif
