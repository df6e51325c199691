/* image.h - the image writer: a plain C face over OpenImageIO (client/image.cc).
 *
 * Only this pair of files knows that OpenImageIO is C++; callers see C
 * functions, C types and the project's status convention (0, or -1 with a
 * one-line message in a caller-supplied err[BT_ERR_LEN]).  No C++ exception
 * ever crosses this boundary.
 *
 * The file format follows the extension of the path, case-insensitively:
 *   .png .tif/.tiff .jpg/.jpeg .ppm   RGB, 8 bits per channel, the shading's
 *                                     linear values * 255 (labelled linear:
 *                                     PNG gAMA 1.0, TIFF and JPEG an ICC
 *                                     profile; PPM has no label), or with
 *                                     srgb the sRGB encoding of them
 *                                     (labelled sRGB); with_alpha adds a
 *                                     straight 8-bit A to PNG and TIFF;
 *   .exr                              half R, G, B, A (linear, premultiplied
 *                                     by the coverage A, sRGB primaries in
 *                                     chromaticities) and, with a depth plane,
 *                                     a float Z: the distance from the eye
 *                                     along the pixel's ray, and
 *                                     BT_IMAGE_Z_BACKGROUND where nothing was
 *                                     hit; with the scene's camera, the
 *                                     standard worldToCamera and worldToNDC.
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

/* EXR Z of background pixels: farther than anything a scene holds (its
 * coordinates are within 1e6), and finite, so a compositor's arithmetic on
 * it (a blur, a difference, 1 / Z) stays finite where +inf would give NaN;
 * any min-Z merge (oiiotool --zover) puts it behind everything. */
#define BT_IMAGE_Z_BACKGROUND 1e10f

/* Everything a file may carry.  Only width, height and rgb are required. */
typedef struct bt_image_desc {
    uint32_t width, height;
    const uint8_t *rgb;        /* 3 bytes a pixel, row-major, row 0 on top */
    const float *depth;        /* 1 float a pixel, +inf for background; EXR only */
    const float *lin;          /* 3 floats a pixel, the value before rounding
                                  (bt_frame.lin); NULL: rgb / 255 */
    const float *alpha;        /* 1 float a pixel, coverage; NULL: from depth */
    int with_alpha;            /* --alpha: an A channel in PNG and TIFF too */
    int srgb;                  /* --srgb: 8-bit formats sRGB-encoded */
    int has_camera;            /* the matrices below are set (EXR) */
    float world_to_camera[16]; /* view.h bt_view_exr_matrices */
    float world_to_ndc[16];
    const char *scene_flags;   /* the scene as btclient flags, or NULL: EXR metadata */
} bt_image_desc;

/* Writes d to path, replacing any file there.  0, or -1 with err set (as
 * bt_image_write; with_alpha on a format without alpha is refused). */
int bt_image_write_desc(const char *path, const bt_image_desc *d, char err[BT_ERR_LEN]);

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
