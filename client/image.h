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

#include <signal.h>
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
 * formats ignore it.
 *
 * The file is written whole or not at all: the pixels go to a temporary
 * ".NAME.tmp-PID.EXT" in the same directory, every write(2) checked, then
 * fsync and rename onto path.  On any failure the temporary is removed and
 * a file already at path is left as it was.  Returns 0, or -1 with err set
 * to "PATH: reason" (strerror's text for a failed system call, e.g. "No
 * space left on device"; "interrupted" when the cancel flag was raised). */
int bt_image_write(const char *path, uint32_t width, uint32_t height, const uint8_t *rgb,
                   const float *depth, char err[BT_ERR_LEN]);

/* Animations (btclient --orbit): a .gif file holds the frames as
 * subimages, written one at a time (OpenImageIO's AppendSubimage), at fps
 * frames per second, looping forever. */
int bt_image_is_gif(const char *path);

typedef struct bt_anim bt_anim;
/* Creates the animation's temporary file beside path (so a directory that
 * is not there fails now).  path itself is replaced only by bt_anim_close.
 * Returns NULL with err set if path is not a .gif, the writer cannot append
 * subimages or the temporary cannot be created. */
bt_anim *bt_anim_open(const char *path, uint32_t width, uint32_t height, unsigned fps,
                      char err[BT_ERR_LEN]);
/* Appends one frame of width x height RGB8 pixels.  0, or -1 with err set. */
int bt_anim_frame(bt_anim *a, const uint8_t *rgb, char err[BT_ERR_LEN]);
/* Finishes the file, renames it onto path and frees a; after an error (or
 * with no frame written) the temporary is removed instead and path is left
 * as it was.  0, or -1 with err set. */
int bt_anim_close(bt_anim *a, char err[BT_ERR_LEN]);
/* Drops the animation: removes its temporary, leaves path as it was, frees a. */
void bt_anim_abort(bt_anim *a);

/* Interrupting a write (btclient's SIGINT and SIGTERM).  Once *flag is
 * nonzero, a write in progress stops at its next chunk and fails with
 * "interrupted", and nothing more is renamed into place.  NULL: none. */
void bt_image_set_cancel(const volatile sig_atomic_t *flag);
/* Unlinks every temporary being written now.  Async-signal-safe: for a
 * handler that must exit at once (a second signal). */
void bt_image_drop_temps(void);

/* The OpenImageIO version the writer runs with, e.g. "2.4.7" (static storage). */
const char *bt_image_library_version(void);

#ifdef __cplusplus
}
#endif

#endif
