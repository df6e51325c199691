/* img.h - a frame's RGB plane as a JPEG (libjpeg-turbo's TurboJPEG) or a
 * PNG (libpng) in memory, for the HTTP door.
 *
 * The bytes are the frame's as the workers shaded them (the linear
 * shading * 255, what btclient writes by default), with no colour chunk or
 * profile: a PNG decodes to exactly the frame's RGB plane.  PNGs are
 * written with zlib's fastest level (the encoder runs on the server's one
 * loop).  Both return a malloc'd buffer (*len bytes) or NULL with err.
 */
#ifndef BT_SRV_IMG_H
#define BT_SRV_IMG_H

#include <stddef.h>
#include <stdint.h>
#include "proto/proto.h"

#define BT_IMG_JPEG_QUALITY 90

uint8_t *bt_img_jpeg(const uint8_t *rgb, uint32_t w, uint32_t h, int quality, size_t *len,
                     char err[BT_ERR_LEN]);
uint8_t *bt_img_png(const uint8_t *rgb, uint32_t w, uint32_t h, size_t *len, char err[BT_ERR_LEN]);

#endif
