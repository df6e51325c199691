/* zbuf.c - clearing and merging depth buffers. */
#include "zbuf.h"

#include <math.h>

void bt_zbuf_clear(bt_zbuf *zb, bt_rect r)
{
    r = bt_rect_clip(r, bt_zbuf_full(zb));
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
    r = bt_rect_clip(r, bt_zbuf_full(dst));
    if (bt_rect_is_empty(r))
        return;
    for (int32_t y = r.y0; y < r.y1; y++) {
        uint64_t *d = dst->px + (size_t)y * dst->width;
        const uint64_t *s = src->px + (size_t)y * src->width;
        for (int32_t x = r.x0; x < r.x1; x++)
            d[x] = s[x] < d[x] ? s[x] : d[x];
    }
}

void bt_zbuf_prefetch(const bt_zbuf *zb, bt_rect r)
{
    r = bt_rect_clip(r, bt_zbuf_full(zb));
    if (bt_rect_is_empty(r))
        return;
    for (int32_t y = r.y0; y < r.y1; y++) {
        const uint64_t *row = zb->px + (size_t)y * zb->width;
        /* every 64-byte line the span touches, wherever the row starts */
        uintptr_t a = (uintptr_t)(row + r.x0) & ~(uintptr_t)63, e = (uintptr_t)(row + r.x1);
        for (; a < e; a += 64)
            __builtin_prefetch((const void *)a, 1, 3);
    }
}
