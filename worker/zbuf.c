/* zbuf.c - normal encoding, clearing and merging of depth buffers. */
#include "zbuf.h"

#include <math.h>

static inline double sign1(double a) { return a < 0.0 ? -1.0 : 1.0; }

static inline uint32_t quant16(double a) /* a in [-1, 1] */
{
    double q = floor((a * 0.5 + 0.5) * 65535.0 + 0.5);
    if (q < 0.0) q = 0.0;
    if (q > 65535.0) q = 65535.0;
    return (uint32_t)q;
}

uint32_t bt_oct_encode(bt_vec3 n)
{
    double l1 = fabs(n.x) + fabs(n.y) + fabs(n.z);
    if (!(l1 > 0.0))
        return 0;
    double u = n.x / l1, w = n.y / l1;
    if (n.z < 0.0) {
        double fu = (1.0 - fabs(w)) * sign1(u);
        double fw = (1.0 - fabs(u)) * sign1(w);
        u = fu;
        w = fw;
    }
    return (quant16(u) << 16) | quant16(w);
}

bt_vec3 bt_oct_decode(uint32_t bits)
{
    double u = (double)(bits >> 16) / 65535.0 * 2.0 - 1.0;
    double w = (double)(bits & 0xffffu) / 65535.0 * 2.0 - 1.0;
    double z = 1.0 - fabs(u) - fabs(w);
    if (z < 0.0) {
        double fu = (1.0 - fabs(w)) * sign1(u);
        double fw = (1.0 - fabs(u)) * sign1(w);
        u = fu;
        w = fw;
    }
    return v3_norm(v3(u, w, z));
}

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
