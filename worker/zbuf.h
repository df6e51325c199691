/* zbuf.h - the per-pixel depth buffer every method renders into.
 *
 * One uint64_t per pixel, row-major, row 0 on top:
 *     high 32 bits: the float32 depth (distance from the eye to the sample,
 *                   paper 3.1), stored as its IEEE bit pattern.  Depths are
 *                   positive, so the bit patterns order like the floats;
 *     low 32 bits:  the sample's unit normal, octahedral-encoded (16+16 bits).
 * "Keep the nearest" is then a single unsigned min, and equal depths are
 * broken by the normal bits: the result is the same whatever order samples,
 * tiles or workers arrive in.  BT_Z_EMPTY marks a pixel no sample reached.
 *
 * The buffer does not own its memory: the server points it at shared memory,
 * the in-process path at the heap.
 */
#ifndef BT_ZBUF_H
#define BT_ZBUF_H

#include <stdint.h>
#include <string.h>
#include "vec.h"

#define BT_Z_EMPTY UINT64_MAX

typedef struct bt_zbuf {
    uint64_t *px;          /* width * height entries */
    uint32_t width, height;
} bt_zbuf;

/* Rectangle of pixels [x0, x1) x [y0, y1); empty when x0 >= x1 or y0 >= y1. */
typedef struct bt_rect {
    int32_t x0, y0, x1, y1;
} bt_rect;

static inline bt_rect bt_rect_empty(void) { bt_rect r = {INT32_MAX, INT32_MAX, INT32_MIN, INT32_MIN}; return r; }
static inline int bt_rect_is_empty(bt_rect r) { return r.x0 >= r.x1 || r.y0 >= r.y1; }
/* Smallest rectangle holding a and b. */
static inline bt_rect bt_rect_union(bt_rect a, bt_rect b)
{
    if (bt_rect_is_empty(a)) return b;
    if (bt_rect_is_empty(b)) return a;
    bt_rect r = {a.x0 < b.x0 ? a.x0 : b.x0, a.y0 < b.y0 ? a.y0 : b.y0,
                 a.x1 > b.x1 ? a.x1 : b.x1, a.y1 > b.y1 ? a.y1 : b.y1};
    return r;
}

static inline uint64_t bt_z_pack(float depth, uint32_t normal_bits)
{
    uint32_t d;
    memcpy(&d, &depth, sizeof d);
    return ((uint64_t)d << 32) | normal_bits;
}

static inline float bt_z_depth(uint64_t z)
{
    uint32_t d = (uint32_t)(z >> 32);
    float f;
    memcpy(&f, &d, sizeof f);
    return f;
}

/* Keep the nearer of what is there and z. */
static inline void bt_z_put(uint64_t *slot, uint64_t z)
{
    if (z < *slot)
        *slot = z;
}

/* Octahedral encoding of a unit vector into 16+16 bits (error ~1e-4 rad). */
uint32_t bt_oct_encode(bt_vec3 n);
bt_vec3 bt_oct_decode(uint32_t bits);

/* Sets every pixel of the rectangle (clipped to the buffer) to BT_Z_EMPTY. */
void bt_zbuf_clear(bt_zbuf *zb, bt_rect r);
/* dst = min(dst, src) over the rectangle; both buffers have the same size. */
void bt_zbuf_merge(bt_zbuf *dst, const bt_zbuf *src, bt_rect r);
static inline bt_rect bt_zbuf_full(const bt_zbuf *zb)
{
    bt_rect r = {0, 0, (int32_t)zb->width, (int32_t)zb->height};
    return r;
}

#endif
