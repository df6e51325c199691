/* aaref.h - references and the edge-error metric for anti-aliasing (issue 16).
 *
 * Three references, none of them using worker/ beyond the public scene type
 * and bt_torus_basis:
 *   exact   an exact ray caster of its own (below), n x n rays per pixel on a
 *           regular grid at (i + (a + 0.5) / n, j + (b + 0.5) / n), shaded
 *           like worker/render.c and averaged in double, then rounded.  n = 16
 *           is the reference of the issue; n = 1, 2, 4, 8 are the yardstick
 *           ("N x N supersampling of an exact intersector");
 *   pov     POV-Ray 3.7 (pov.h) at n times the width and height (same field
 *           of view, so sub-pixel (a, b) of pixel (i, j) is POV's pixel
 *           (n i + a, n j + b), whose centre is at i + (a + 0.5) / n), without
 *           POV's own anti-aliasing, box-filtered n x n in double and rounded;
 *   centre  one exact ray per pixel centre: what --aa 1 must show, with the
 *           pixels where that question is ill-conditioned marked (below).
 *
 * The exact caster.  Camera rays as worker/view.h defines them: dir = focal
 * fwd + (x - cx) right - (y - cy) up, focal = (height / 2) / tan(fov / 2),
 * fwd = target - eye normalised, right = fwd x up normalised, up = right x
 * fwd.  Nearest hit over every object along the unit ray:
 *   torus   in its own frame (b1, b2, b3 of bt_torus_basis, origin at the
 *           centre), the ray is clipped to the bounding sphere (radius R + r)
 *           and the slab |z| <= r, the origin moved to the entry point, and
 *           the quartic f(s) = ((rho - R)^2 + z^2 - r^2) ((rho + R)^2 + z^2 -
 *           r^2) split into monotone pieces at the real roots of f' (a cubic,
 *           solved in closed form and polished by Newton).  The first piece
 *           whose ends have opposite signs of f holds the first crossing, which
 *           safeguarded Newton (bisection whenever a step leaves the bracket)
 *           finds.  f is evaluated as that product of two factors (the outer
 *           sheet and, for r > R, the lemon), which keeps its sign right close
 *           to the surface.  A crossing is missed only where f touches zero
 *           without changing sign between two critical points, i.e. a ray
 *           tangent to the surface to rounding: the ill-conditioned case;
 *   sphere  closed form, the nearer positive root (the far one from inside);
 *   plane   closed form, t > 0.
 * Shading as render.c: colour * max(0, n . (light - p) / |light - p|) with n
 * turned to the side facing the eye, no ambient, black background.
 *
 * Speed: each torus and sphere gets a screen box (its bounding sphere's cube
 * projected; the whole screen when a corner is not in front of the eye);
 * only the objects whose box meets a pixel's neighbourhood are tried for its
 * rays (planes always), a pixel with none is background without any ray, and
 * a ray that misses a torus's bounding sphere costs a few multiplications.
 * Every other ray is solved in full.
 */
#ifndef BT_TESTS_AAREF_H
#define BT_TESTS_AAREF_H

#include <stdint.h>
#include "worker/scene.h"

/* A pixel is an edge pixel when its reference sub-samples span more than
 * this many levels in some channel (max - min before averaging). */
#define BT_AA_EDGE_SPAN 24.0
/* A pixel is wrong when it is more than this many levels off in a channel. */
#define BT_AA_WRONG_LEVELS 24
/* The perturbation (pixels) of the centre ray that decides whether the
 * centre-ray reference is ill-conditioned at a pixel. */
#define BT_AA_SHAKE_PX 1e-6

/* ------------------------------------------------------------ the caster */

typedef struct bt_xscene bt_xscene; /* opaque: frames, objects, screen boxes */

/* One ray's result: the object (zbuf.h index: tori 0.., spheres from
 * BT_MAX_TORI, then planes), the distance along the unit ray, the shaded
 * colour before rounding (0..255).  obj = -1 on a miss (rgb 0). */
typedef struct bt_xhit {
    int obj;
    double t;
    double rgb[3];
} bt_xhit;

/* Derives the caster from s (validated first).  NULL with err on failure. */
bt_xscene *bt_xscene_new(const bt_scene *s, char err[BT_ERR_LEN]);
void bt_xscene_free(bt_xscene *x);
/* Casts the ray through continuous screen point (sx, sy). */
void bt_xcast(const bt_xscene *x, double sx, double sy, bt_xhit *h);
/* Rays solved in full so far (statistics). */
uint64_t bt_xscene_rays(const bt_xscene *x);

/* ------------------------------------------------------------ references */

typedef struct bt_aaref {
    uint32_t width, height;
    uint8_t *rgb;  /* 3 per pixel, the box-filtered value rounded */
    float *span;   /* per pixel: largest max - min of one channel over its sub-samples */
    uint32_t n;    /* sub-samples per pixel side */
    double ms;     /* wall time to make it */
} bt_aaref;

/* The exact caster at n x n regular sub-samples per pixel (n >= 1). */
int bt_aaref_exact(const bt_scene *s, uint32_t n, bt_aaref *out, char err[BT_ERR_LEN]);
/* POV-Ray at n x the size, box-filtered (needs bt_pov_available()). */
int bt_aaref_pov(const bt_scene *s, uint32_t n, double timeout_s, bt_aaref *out,
                 char err[BT_ERR_LEN]);
void bt_aaref_free(bt_aaref *r);

/* The centre-ray frame.  shaky marks the pixels where the exact caster's
 * first-hit decision is not stable: one of the four rays moved by eps pixels
 * (+-x, +-y) hits another object, or hits/misses where the centre ray does
 * not, or hits the same object at a distance that differs by more than 1e-4
 * relative (another sheet of it: the near tube grazed, the far one behind). */
typedef struct bt_aacentre {
    uint32_t width, height;
    uint8_t *rgb;    /* 3 per pixel, rounded */
    int8_t *obj;     /* the object the centre ray meets first, -1: none */
    uint8_t *shaky;  /* 1: ill-conditioned, see above */
    uint64_t inside; /* pixels whose centre ray hits something */
    uint64_t shaky_inside;
} bt_aacentre;

int bt_aacentre_make(const bt_scene *s, double eps_px, bt_aacentre *out, char err[BT_ERR_LEN]);
void bt_aacentre_free(bt_aacentre *c);

/* ------------------------------------------------------------ the metric */

typedef struct bt_aa_score {
    uint64_t edge;  /* edge pixels of the reference (span > BT_AA_EDGE_SPAN) */
    double mean;    /* mean absolute error over them, averaged over the channels */
    uint64_t off;   /* pixels anywhere more than BT_AA_WRONG_LEVELS off in a channel */
} bt_aa_score;

/* Scores frame rgb (the reference's size) against ref. */
void bt_aa_score_frame(const uint8_t *rgb, const bt_aaref *ref, bt_aa_score *out);

typedef struct bt_aa_wrong {
    uint64_t inside;   /* pixels inside the silhouette (centre ray hits) */
    uint64_t excluded; /* of those, ill-conditioned (shaky) and not judged */
    uint64_t wrong;    /* judged and more than BT_AA_WRONG_LEVELS off */
    int32_t first_x, first_y; /* the first wrong pixel, -1 if none */
} bt_aa_wrong;

/* Counts the wrong pixels of an aa-1 frame against the centre-ray frame. */
void bt_aa_count_wrong(const uint8_t *rgb, const bt_aacentre *c, bt_aa_wrong *out);

/* Writes a binary PPM (P6) of w x h RGB8 pixels; 0, or -1 with err. */
int bt_aa_write_ppm(const char *path, uint32_t w, uint32_t h, const uint8_t *rgb,
                    char err[BT_ERR_LEN]);

/* ------------------------------------------------------------ the scenes */

typedef struct bt_aa_case {
    char name[40];
    bt_scene s;
} bt_aa_case;

#define BT_AA_MAX_CASES 32
/* The test scenes, always the same (a fixed seed): the example, random
 * poses of one torus (thin to fat, near and far, any up, fov 20..70, the
 * light sometimes at the eye), grazing views along the torus plane, and
 * scenes of 2-3 tori (interlocked or apart) with a sphere and often a floor.
 * w x h is the size of the generated ones (the keeps its 256x256).
 * Returns the count (at most max). */
uint32_t bt_aa_cases(bt_aa_case *out, uint32_t max, uint32_t w, uint32_t h);

#endif
