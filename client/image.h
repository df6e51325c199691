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

/* The OpenImageIO version the writer runs with, e.g. "2.4.7" (static storage). */
const char *bt_image_library_version(void);

#ifdef __cplusplus
}
#endif

#endif
