/* image_none.c - client/image.h without an image writer, for a btclient that
 * needs no OpenImageIO (bin/btclient-noimage: the Docker image's health
 * check and server commands).  Every output is refused, with a message that
 * says why; the rest of btclient (ping, stats, scene get/set, timing runs
 * that write nothing) works as in the full build.
 */
#include "client/image.h"

#include <stdio.h>
#include <string.h>
#include <strings.h>

#define NO_WRITER "this btclient is built without image output (no OpenImageIO)"

static int has_ext(const char *path, const char *ext)
{
    const char *slash = path ? strrchr(path, '/') : NULL;
    const char *base = slash ? slash + 1 : path;
    const char *dot = base ? strrchr(base, '.') : NULL;
    return dot && dot != base && strcasecmp(dot, ext) == 0;
}

int bt_image_check_path(const char *path, char err[BT_ERR_LEN])
{
    bt_fail(err, "%s: %s", path ? path : "", NO_WRITER);
    return -1;
}

int bt_image_is_exr(const char *path)
{
    return has_ext(path, ".exr");
}

int bt_image_write(const char *path, uint32_t width, uint32_t height, const uint8_t *rgb,
                   const float *depth, char err[BT_ERR_LEN])
{
    (void)width, (void)height, (void)rgb, (void)depth;
    return bt_image_check_path(path, err);
}

int bt_image_write_desc(const char *path, const bt_image_desc *d, char err[BT_ERR_LEN])
{
    (void)d;
    return bt_image_check_path(path, err);
}

int bt_image_is_gif(const char *path)
{
    return has_ext(path, ".gif");
}

bt_anim *bt_anim_open(const char *path, uint32_t width, uint32_t height, unsigned fps,
                      char err[BT_ERR_LEN])
{
    (void)width, (void)height, (void)fps;
    bt_image_check_path(path, err);
    return NULL;
}

int bt_anim_frame(bt_anim *a, const uint8_t *rgb, char err[BT_ERR_LEN])
{
    (void)a, (void)rgb;
    bt_fail(err, "%s", NO_WRITER);
    return -1;
}

int bt_anim_close(bt_anim *a, char err[BT_ERR_LEN])
{
    (void)err;
    return a ? -1 : 0;
}

void bt_anim_abort(bt_anim *a)
{
    (void)a;
}

void bt_image_set_cancel(const volatile sig_atomic_t *flag)
{
    (void)flag;
}

void bt_image_drop_temps(void)
{
}

const char *bt_image_library_version(void)
{
    return "none";
}
