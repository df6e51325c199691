/* zbuf.h - the per-pixel depth buffer every method renders into.
 *
 * One uint64_t per pixel, row-major, row 0 on top:
 *     high 32 bits: the float32 square of the depth (the distance from the
 *                   eye to the sample, paper 3.1) as its IEEE bit pattern.
 *                   Squares are positive, so the bit patterns order like the
 *                   depths, and the hot loop needs no square root;
 *     low 32 bits:  which object and where on it: the object's index in
 *                   the top 5 bits (tori 0..15, then the spheres, then the
 *                   planes, scene.h), and for a torus its parameters
 *                   (theta, phi) quantised to 14 and 13 bits (bt_param_bits).
 *                   Shading derives the point and the normal from them
 *                   (paper 2.1) with table look-ups; a sphere or plane entry
 *                   has zero parameter bits, and shading rebuilds its point
 *                   from the pixel's ray and the depth.
 * Why 14 + 13: 5 bits had to come from somewhere, and the depth bits order
 * the samples.  A step of 2 pi / 8192 in phi moves the normal by 4e-4 rad at
 * most from the rounding, which changes a Lambert factor by < 4e-4, a tenth
 * of one 8-bit level; theta keeps the extra bit because it sweeps the longer
 * circle (R >= r usually) and so moves the point more.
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

/* Quantised angles: 2*pi maps to BT_THETA_STEPS (theta) or BT_PHI_STEPS
 * (phi) steps.  The entry's low 32 bits: obj << 27 | theta << 13 | phi. */
#define BT_OBJ_SHIFT 27
#define BT_THETA_SHIFT 13
#define BT_THETA_STEPS 16384u
#define BT_PHI_STEPS 8192u
#define BT_THETA_SCALE (16384.0 / (2.0 * M_PI))
#define BT_PHI_SCALE (8192.0 / (2.0 * M_PI))
/* angles may be negative or >= 2 pi: floor of the rounded step, wrapped */
static inline uint32_t bt_param_theta(double theta)
{
    return ((uint32_t)(int64_t)floor(theta * BT_THETA_SCALE + 0.5) & (BT_THETA_STEPS - 1u))
           << BT_THETA_SHIFT;
}
static inline uint32_t bt_param_phi(double phi)
{
    return (uint32_t)(int64_t)floor(phi * BT_PHI_SCALE + 0.5) & (BT_PHI_STEPS - 1u);
}
static inline uint32_t bt_param_bits(double theta, double phi)
{
    return bt_param_theta(theta) | bt_param_phi(phi);
}
/* The object-index bits of object k (OR'd into the parameter bits), and
 * the parts of an entry. */
static inline uint32_t bt_obj_bits(uint32_t k) { return k << BT_OBJ_SHIFT; }
static inline uint32_t bt_z_obj(uint64_t z) { return (uint32_t)z >> BT_OBJ_SHIFT; }
static inline uint32_t bt_z_theta(uint64_t z) { return ((uint32_t)z >> BT_THETA_SHIFT) & (BT_THETA_STEPS - 1u); }
static inline uint32_t bt_z_phi(uint64_t z) { return (uint32_t)z & (BT_PHI_STEPS - 1u); }

/* Sets every pixel of the rectangle (clipped to the buffer) to BT_Z_EMPTY. */
void bt_zbuf_clear(bt_zbuf *zb, bt_rect r);
/* dst = min(dst, src) over the rectangle; both buffers have the same size. */
void bt_zbuf_merge(bt_zbuf *dst, const bt_zbuf *src, bt_rect r);
/* Asks the caches for the rectangle's entries (clipped to the buffer), to
 * be written: for a buffer about to be sampled into after other work has
 * pushed it out.  Changes no entry.  Scattered writes into cold lines cost
 * more than one sweep that brings them in: bt_renderer's clear just before
 * sampling does the same as a side effect. */
void bt_zbuf_prefetch(const bt_zbuf *zb, bt_rect r);
static inline bt_rect bt_zbuf_full(const bt_zbuf *zb)
{
    bt_rect r = {0, 0, (int32_t)zb->width, (int32_t)zb->height};
    return r;
}

#endif
