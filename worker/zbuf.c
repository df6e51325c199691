/* zbuf.c - clearing and merging depth buffers. */
#include "zbuf.h"

#include <math.h>

static bt_rect clip(const bt_zbuf *zb, bt_rect r)
{
    if (r.x0 < 0) r.x0 = 0;
    if (r.y0 < 0) r.y0 = 0;
    if (r.x1 > (int32_t)zb->width) r.x1 = (int32_t)zb->width;
    if (r.y1 > (int32_t)zb->height) r.y1 = (int32_t)zb->height;
    return r;
}

void bt_zbuf_clear(bt_zbuf *zb, bt_rect r)
{
    r = clip(zb, r);
    if (bt_rect_is_empty(r))
        return;
    for (int32_t y = r.y0; y < r.y1; y++) {
        uint64_t *row = zb->px + (size_t)y * zb->width;
        for (int32_t x = r.x0; x < r.x1; x++)
            row[x] = BT_Z_EMPTY;
    }
}

void bt_zbuf_merge(bt_zbuf *dst, const bt_zbuf *src, bt_rect r)
{
    r = clip(dst, r);
    if (bt_rect_is_empty(r))
        return;
    for (int32_t y = r.y0; y < r.y1; y++) {
        uint64_t *d = dst->px + (size_t)y * dst->width;
        const uint64_t *s = src->px + (size_t)y * src->width;
        for (int32_t x = r.x0; x < r.x1; x++)
            d[x] = s[x] < d[x] ? s[x] : d[x];
    }
}
