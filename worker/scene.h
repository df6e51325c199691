/* scene.h - what to render: camera, torus, light, and which method renders it.
 *
 * This is the one type every room shares: the client fills it from flags,
 * proto/ carries it on the wire, the server keeps a current one (the Modbus
 * registers show it), and worker/ renders it.  Nothing here allocates.
 *
 * Status convention of the whole project: functions return 0 on success and
 * -1 on failure, and write a one-line message into a caller-supplied
 * char err[BT_ERR_LEN] (err may be NULL when the caller does not care).
 */
#ifndef BT_SCENE_H
#define BT_SCENE_H

#include <stdint.h>
#include "vec.h"

#include "err.h" /* BT_ERR_LEN, bt_fail */

/* Rendering methods.  The numeric values are part of the wire protocol and
 * of the Modbus map (holding register 47): never renumber them. */
typedef enum bt_method {
    BT_METHOD_BACKTRACE = 0, /* diced forward projection, the default */
    BT_METHOD_PAPER = 1,     /* recursive sampling, literally as the paper has it (2.5) */
    BT_METHOD_ANALYTIC = 2,  /* per-pixel ray-torus quartic: the GSDF reference */
    BT_METHOD_MARCH = 3,     /* per-pixel sphere tracing of the torus SDF */
    BT_METHOD_CONSTGRID = 4, /* constant grid from the PLC (paper 2.3); only where it is solvable */
    BT_METHOD_ITERATIVE = 5, /* iterative sampling from the PLC (paper 2.4); a sector only */
    BT_METHOD_HYBRID = 6,    /* recursive sampling, then a per-pixel analytic fill (paper 4, 5) */
    BT_METHOD_COUNT
} bt_method;

/* Collision policy of the `paper` method's per-pixel table (paper 3.1).
 * The other methods always keep the nearest sample. Wire values, too. */
typedef enum bt_policy {
    BT_POLICY_DEPTH = 0,  /* nearest sample in depth wins (a z-test), the default */
    BT_POLICY_CENTER = 1, /* the sample nearest the pixel centre wins */
    BT_POLICY_FIRST = 2,  /* the first sample to land wins */
    BT_POLICY_COUNT
} bt_policy;

/* Pinhole camera.  Pixel (i, j) has its centre at (i + 0.5, j + 0.5) in
 * screen coordinates; row 0 is the top row. */
typedef struct bt_camera {
    bt_vec3 eye;     /* the focus */
    bt_vec3 target;  /* a point the camera looks at */
    bt_vec3 up;      /* any vector not parallel to target - eye */
    double fov_deg;  /* vertical field of view, degrees, in (0, 180) */
    uint32_t width;  /* pixels */
    uint32_t height; /* pixels */
} bt_camera;

/* Torus (paper 2.1): centre c, axis b3, major radius R, minor radius r.
 * b1 and b2 are derived (see bt_torus_basis).  r >= R is allowed. */
typedef struct bt_torus {
    bt_vec3 center;
    bt_vec3 axis;
    double R;
    double r;
    uint8_t color[3]; /* RGB8 */
} bt_torus;

/* Sphere and plane: the per-pixel objects (their GSDF is closed-form, paper
 * 1.1).  A plane is the points p with (p - point) . normal = 0; both sides
 * are shaded, like the tori's. */
typedef struct bt_sphere {
    bt_vec3 center;
    double radius;
    uint8_t color[3];
} bt_sphere;

typedef struct bt_plane {
    bt_vec3 point;
    bt_vec3 normal;
    uint8_t color[3];
} bt_plane;

/* Scene object counts.  Every scene has at least one torus (torus, which is
 * tori[0], the one the Modbus map addresses); more_tori more follow it.
 * Spheres and planes share one budget of BT_MAX_PRIMS: together with the
 * tori that is 32 objects, the 5-bit object index of a depth-buffer entry
 * (zbuf.h). */
#define BT_MAX_TORI 16
#define BT_MAX_PRIMS 16

typedef struct bt_scene {
    bt_camera cam;
    union {
        bt_torus torus;              /* the first torus */
        bt_torus tori[BT_MAX_TORI];  /* tori[0] is torus */
    };
    bt_vec3 light;    /* point light position; Lambert shading, no ambient */
    bt_method method; /* renders the tori; spheres and planes are per pixel */
    bt_policy policy;
    /* Anti-aliasing (render.h, edge.h): each pixel is the box-filtered image
     * over its square, from aa x aa rays in the pixels where the picture
     * changes inside the square.  1 (or 0, as in a zeroed scene): one ray per
     * pixel.  Wire value too (the scene's byte 181 from protocol version 3). */
    uint32_t aa;
    /* Zero in a zeroed scene: one torus and nothing else, as before. */
    uint32_t more_tori;  /* tori[1 .. more_tori] are in use too */
    uint32_t nspheres, nplanes;
    bt_sphere spheres[BT_MAX_PRIMS];
    bt_plane planes[BT_MAX_PRIMS];
} bt_scene;

static inline uint32_t bt_scene_ntori(const bt_scene *s) { return 1 + s->more_tori; }
/* One torus and nothing else: the fast path everywhere. */
static inline int bt_scene_single(const bt_scene *s)
{
    return s->more_tori == 0 && s->nspheres == 0 && s->nplanes == 0;
}

#define BT_MAX_AA 8
/* The scene's anti-aliasing level, 1..BT_MAX_AA (0 counts as 1). */
static inline uint32_t bt_scene_aa(const bt_scene *s) { return s->aa ? s->aa : 1; }

/* Caps on image size; a server sets its own from --max-pixels. */
typedef struct bt_limits {
    uint32_t max_width;
    uint32_t max_height;
    uint64_t max_pixels;
} bt_limits;

/* Numeric range a scene must keep so that every derived quantity stays
 * finite and normal in double and float arithmetic: coordinates within
 * +-BT_MAX_COORD, radii within [BT_MIN_RADIUS, BT_MAX_COORD] and within a
 * factor 1e6 of each other, the field of view at least BT_MIN_FOV degrees
 * from 0 and from 180. */
#define BT_MAX_COORD 1e6
#define BT_MIN_RADIUS 1e-6
#define BT_MIN_RADIUS_RATIO 1e-6
#define BT_MIN_FOV 1e-3

#define BT_DEFAULT_MAX_DIM 16384u
#define BT_DEFAULT_MAX_PIXELS (7680ull * 4320ull)

/* The paper's figure 4.3 at 1280x720. */
void bt_scene_default(bt_scene *s);
void bt_limits_default(bt_limits *l);

/* Checks every field (finite, in range, the up vector not parallel to the
 * view, the size within lim); on failure names the field in err ("fov: ...")
 * and returns -1.  lim may be NULL for the defaults.  The object counts are
 * checked first (more_tori < BT_MAX_TORI, nspheres + nplanes <= BT_MAX_PRIMS),
 * then each object; a field of any torus but the first, or of a sphere or a
 * plane, is named with its index: "torus[3].r: ...", "sphere[0].radius: ...".
 * The first torus keeps its short names ("R: ...", "center: ..."). */
int bt_scene_validate(const bt_scene *s, const bt_limits *lim, char err[BT_ERR_LEN]);

/* Orthonormal b1, b2, b3 for the torus (b3 = normalised axis).  Deterministic:
 * the same axis always gives the same basis. */
void bt_torus_basis(const bt_torus *t, bt_vec3 *b1, bt_vec3 *b2, bt_vec3 *b3);

/* Checks the object counts only (what a decoder must know before it
 * allocates or reads the objects).  0, or -1 with err naming the count. */
int bt_scene_check_counts(uint64_t ntori, uint64_t nspheres, uint64_t nplanes,
                          char err[BT_ERR_LEN]);

const char *bt_method_name(bt_method m);
const char *bt_policy_name(bt_policy p);
/* Parse a name; returns 0 and sets *out, or -1. */
int bt_method_parse(const char *name, bt_method *out);
int bt_policy_parse(const char *name, bt_policy *out);

#endif
