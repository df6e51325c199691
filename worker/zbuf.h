/* zbuf.h - the per-pixel depth buffer every method renders into.
 *
 * One uint64_t per pixel, row-major, row 0 on top:
 *     high 32 bits: the float32 square of the depth (the distance from the
 *                   eye to the sample, paper 3.1) as its IEEE bit pattern.
 *                   Squares are positive, so the bit patterns order like the
 *                   depths, and the hot loop needs no square root;
 *     low 32 bits:  where on the torus the sample is: its parameters
 *                   (theta, phi) quantised to 16 bits each (bt_param_bits),
 *                   theta in the high half.  Shading derives the point and
 *                   the normal from them (paper 2.1) with two table look-ups.
 * "Keep the nearest" is then a single unsigned min, and equal depths are
 * broken by the parameter bits: the result is the same whatever order
 * samples, tiles or workers arrive in.  BT_Z_EMPTY marks a pixel no sample
 * reached.  Per-pixel methods derive the bits from their hit point with
 * bt_local_point_bits (view.h).
 *
 * The buffer does not own its memory: the server points it at shared memory,
 * the in-process path at the heap.
 */
#ifndef BT_ZBUF_H
#define BT_ZBUF_H

#include <math.h>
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

/* depth: distance from the eye (> 0); param_bits: bt_param_bits(theta, phi) */
/* Grows r to hold pixel (x, y). */
static inline void bt_rect_add(bt_rect *r, int32_t x, int32_t y)
{
    if (x < r->x0) r->x0 = x;
    if (x >= r->x1) r->x1 = x + 1;
    if (y < r->y0) r->y0 = y;
    if (y >= r->y1) r->y1 = y + 1;
}

/* r clipped to c. */
static inline bt_rect bt_rect_clip(bt_rect r, bt_rect c)
{
    if (r.x0 < c.x0) r.x0 = c.x0;
    if (r.y0 < c.y0) r.y0 = c.y0;
    if (r.x1 > c.x1) r.x1 = c.x1;
    if (r.y1 > c.y1) r.y1 = c.y1;
    if (r.x1 < r.x0) r.x1 = r.x0;
    if (r.y1 < r.y0) r.y1 = r.y0;
    return r;
}

static inline uint64_t bt_z_pack(float depth, uint32_t param_bits)
{
    float sq = depth * depth;
    uint32_t d;
    memcpy(&d, &sq, sizeof d);
    return ((uint64_t)d << 32) | param_bits;
}

/* The depth (distance from the eye) of a non-empty entry. */
static inline float bt_z_depth(uint64_t z)
{
    uint32_t d = (uint32_t)(z >> 32);
    float sq;
    memcpy(&sq, &d, sizeof sq);
    return sqrtf(sq);
}

/* Keep the nearer of what is there and z. */
static inline void bt_z_put(uint64_t *slot, uint64_t z)
{
    if (z < *slot)
        *slot = z;
}

/* Quantised angles: 2*pi maps to 65536 steps (about 1e-4 rad each). */
#define BT_PARAM_STEPS 65536u
#define BT_PARAM_SCALE (65536.0 / (2.0 * M_PI))
static inline uint32_t bt_param_q(double angle)
{
    /* floor of the rounded step, wrapped; angles may be negative or >= 2 pi */
    return (uint32_t)(int64_t)floor(angle * BT_PARAM_SCALE + 0.5) & 0xffffu;
}
static inline uint32_t bt_param_bits(double theta, double phi)
{
    return (bt_param_q(theta) << 16) | bt_param_q(phi);
}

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
