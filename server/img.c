/* img.c - JPEG and PNG encoding into memory (img.h). */
#include "server/img.h"

#include <png.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <turbojpeg.h>

#include "worker/err.h"

uint8_t *bt_img_jpeg(const uint8_t *rgb, uint32_t w, uint32_t h, int quality, size_t *len,
                     char err[BT_ERR_LEN])
{
    tjhandle tj = tjInitCompress();
    if (!tj) {
        bt_fail(err, "jpeg: %s", tjGetErrorStr());
        return NULL;
    }
    unsigned char *out = NULL;
    unsigned long n = 0;
    /* 4:2:0, as cameras stream; TJFLAG_NOREALLOC unset: TurboJPEG sizes the buffer */
    int rc = tjCompress2(tj, rgb, (int)w, 0, (int)h, TJPF_RGB, &out, &n, TJSAMP_420, quality,
                         TJFLAG_FASTDCT);
    if (rc != 0) {
        bt_fail(err, "jpeg: %s", tjGetErrorStr2(tj));
        tjFree(out);
        tjDestroy(tj);
        return NULL;
    }
    tjDestroy(tj);
    /* tjAlloc'd memory is malloc's, but copy so callers just free() */
    uint8_t *copy = malloc(n ? n : 1);
    if (copy)
        memcpy(copy, out, n);
    else
        bt_fail(err, "jpeg: out of memory");
    tjFree(out);
    *len = n;
    return copy;
}

typedef struct membuf {
    uint8_t *p;
    size_t len, cap;
    int oom;
} membuf;

static void png_put(png_structp png, png_bytep data, png_size_t n)
{
    membuf *m = png_get_io_ptr(png);
    if (m->oom)
        return;
    if (m->len + n > m->cap) {
        size_t cap = m->cap ? m->cap : 65536;
        while (cap < m->len + n)
            cap *= 2;
        uint8_t *p = realloc(m->p, cap);
        if (!p) {
            m->oom = 1;
            return;
        }
        m->p = p;
        m->cap = cap;
    }
    memcpy(m->p + m->len, data, n);
    m->len += n;
}

static void png_flush_none(png_structp png) { (void)png; }

uint8_t *bt_img_png(const uint8_t *rgb, uint32_t w, uint32_t h, size_t *len, char err[BT_ERR_LEN])
{
    membuf m = {0};
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
    png_infop info = png ? png_create_info_struct(png) : NULL;
    if (!png || !info) {
        png_destroy_write_struct(&png, NULL);
        bt_fail(err, "png: out of memory");
        return NULL;
    }
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        free(m.p);
        bt_fail(err, "png: encoding failed");
        return NULL;
    }
    png_set_write_fn(png, &m, png_put, png_flush_none);
    png_set_compression_level(png, 1);
    png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_SUB);
    png_set_IHDR(png, info, w, h, 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_write_info(png, info);
    for (uint32_t y = 0; y < h; y++)
        png_write_row(png, (png_const_bytep)(rgb + (size_t)y * w * 3));
    png_write_end(png, NULL);
    png_destroy_write_struct(&png, &info);
    if (m.oom) {
        free(m.p);
        bt_fail(err, "png: out of memory");
        return NULL;
    }
    *len = m.len;
    return m.p;
}
