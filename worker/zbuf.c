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
    const int32_t per_line = 64 / (int32_t)sizeof zb->px[0];
    for (int32_t y = r.y0; y < r.y1; y++) {
        const uint64_t *row = zb->px + (size_t)y * zb->width;
        for (int32_t x = r.x0 & ~(per_line - 1); x < r.x1; x += per_line)
            __builtin_prefetch(row + x, 1, 3);
    }
}
