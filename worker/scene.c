/* scene.c - defaults, validation and naming for the shared scene type. */
#include "scene.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

static const char *const method_names[BT_METHOD_COUNT] = {"backtrace", "paper", "analytic", "march",
                                                               "constgrid", "iterative", "hybrid"};
static const char *const policy_names[BT_POLICY_COUNT] = {"depth", "center", "first"};

void bt_scene_default(bt_scene *s)
{
    memset(s, 0, sizeof *s);
    s->cam.eye = v3(0, -8, 6);
    s->cam.target = v3(0, 0, 0);
    s->cam.up = v3(0, 0, 1);
    s->cam.fov_deg = 50.0;
    s->cam.width = 1280;
    s->cam.height = 720;
    s->torus.center = v3(0, 0, 0);
    s->torus.axis = v3(0, 0, 1);
    s->torus.R = 3.0;
    s->torus.r = 0.5;
    s->torus.color[0] = 246;
    s->torus.color[1] = 217;
    s->torus.color[2] = 150;
    s->light = v3(0, 0, 10);
    s->method = BT_METHOD_BACKTRACE;
    s->policy = BT_POLICY_DEPTH;
    s->aa = 1;
}

void bt_limits_default(bt_limits *l)
{
    l->max_width = BT_DEFAULT_MAX_DIM;
    l->max_height = BT_DEFAULT_MAX_DIM;
    l->max_pixels = BT_DEFAULT_MAX_PIXELS;
}

/* Finite, within BT_MAX_COORD, and (if asked) not the zero vector. */
static int check_vec(const char *name, bt_vec3 v, int nonzero, char *err)
{
    if (!v3_finite(v))
        return bt_fail(err, "%s: every component must be a finite number", name);
    if (fabs(v.x) > BT_MAX_COORD || fabs(v.y) > BT_MAX_COORD || fabs(v.z) > BT_MAX_COORD)
        return bt_fail(err, "%s: components must lie within +-%g", name, BT_MAX_COORD);
    if (nonzero && v3_len(v) < 1e-12)
        return bt_fail(err, "%s: must not be the zero vector", name);
    return 0;
}

/* Field name with the object's prefix: "R" for the first torus, "torus[3].R"
 * for the others, "sphere[0].radius"... */
static const char *fname(char *buf, const char *pre, const char *field)
{
    if (!pre[0])
        return field;
    snprintf(buf, 64, "%s.%s", pre, field);
    return buf;
}

static int check_radius(const char *name, double v, char *err)
{
    if (!isfinite(v) || !(v > 0.0))
        return bt_fail(err, "%s: must be a finite number > 0, got %g", name, v);
    if (v > BT_MAX_COORD)
        return bt_fail(err, "%s: radii above %g are not supported", name, BT_MAX_COORD);
    if (v < BT_MIN_RADIUS)
        return bt_fail(err, "%s: radii below %g are not supported", name, BT_MIN_RADIUS);
    return 0;
}

/* pre: "" for the first torus (its historic short names), else "torus[k]". */
static int check_torus(const bt_torus *t, const char *pre, char *err)
{
    char b[64];
    if (check_vec(fname(b, pre, "center"), t->center, 0, err) ||
        check_vec(fname(b, pre, "axis"), t->axis, 1, err))
        return -1;
    if (!isfinite(t->R) || !(t->R > 0.0))
        return bt_fail(err, "%s: the major radius must be a finite number > 0, got %g",
                    fname(b, pre, "R"), t->R);
    if (!isfinite(t->r) || !(t->r > 0.0))
        return bt_fail(err, "%s: the minor radius must be a finite number > 0, got %g",
                    fname(b, pre, "r"), t->r);
    if (check_radius(fname(b, pre, "R"), t->R, err) || check_radius(fname(b, pre, "r"), t->r, err))
        return -1;
    if (t->r < BT_MIN_RADIUS_RATIO * t->R || t->R < BT_MIN_RADIUS_RATIO * t->r)
        return bt_fail(err, "%s: R / r must lie within [%g, %g]", fname(b, pre, "r"),
                    BT_MIN_RADIUS_RATIO, 1.0 / BT_MIN_RADIUS_RATIO);
    return 0;
}

int bt_scene_check_counts(uint64_t ntori, uint64_t nspheres, uint64_t nplanes,
                          char err[BT_ERR_LEN])
{
    if (ntori < 1 || ntori > BT_MAX_TORI)
        return bt_fail(err, "tori: a scene holds 1..%d tori, got %llu", BT_MAX_TORI,
                    (unsigned long long)ntori);
    if (nspheres + nplanes > BT_MAX_PRIMS) /* 64 bits: no wrap-around */
        return bt_fail(err, "spheres: a scene holds at most %d spheres and planes together, got "
                    "%llu spheres and %llu planes", BT_MAX_PRIMS, (unsigned long long)nspheres,
                    (unsigned long long)nplanes);
    return 0;
}

static int check_objects(const bt_scene *s, char *err)
{
    char pre[32], b[64];
    for (uint32_t k = 1; k < bt_scene_ntori(s); k++) {
        snprintf(pre, sizeof pre, "torus[%u]", k);
        if (check_torus(&s->tori[k], pre, err))
            return -1;
    }
    for (uint32_t k = 0; k < s->nspheres; k++) {
        snprintf(pre, sizeof pre, "sphere[%u]", k);
        if (check_vec(fname(b, pre, "center"), s->spheres[k].center, 0, err) ||
            check_radius(fname(b, pre, "radius"), s->spheres[k].radius, err))
            return -1;
    }
    for (uint32_t k = 0; k < s->nplanes; k++) {
        snprintf(pre, sizeof pre, "plane[%u]", k);
        if (check_vec(fname(b, pre, "point"), s->planes[k].point, 0, err) ||
            check_vec(fname(b, pre, "normal"), s->planes[k].normal, 1, err))
            return -1;
    }
    return 0;
}

int bt_scene_validate(const bt_scene *s, const bt_limits *lim, char err[BT_ERR_LEN])
{
    bt_limits dl;
    if (!lim) {
        bt_limits_default(&dl);
        lim = &dl;
    }
    const bt_camera *c = &s->cam;

    if (bt_scene_check_counts(1 + (uint64_t)s->more_tori, s->nspheres, s->nplanes, err))
        return -1;
    if (check_vec("eye", c->eye, 0, err) || check_vec("target", c->target, 0, err) ||
        check_vec("up", c->up, 1, err) || check_torus(&s->torus, "", err) ||
        check_vec("light", s->light, 0, err))
        return -1;

    bt_vec3 view = v3_sub(c->target, c->eye);
    double vlen = v3_len(view);
    if (vlen < 1e-12)
        return bt_fail(err, "target: must differ from eye");
    /* sin of the angle between up and the view direction */
    double s_ang = v3_len(v3_cross(view, c->up)) / (vlen * v3_len(c->up));
    if (s_ang < 1e-6)
        return bt_fail(err, "up: must not be parallel to the view direction (target - eye)");

    if (!isfinite(c->fov_deg) || !(c->fov_deg > 0.0) || !(c->fov_deg < 180.0))
        return bt_fail(err, "fov: must be a number of degrees in (0, 180), got %g", c->fov_deg);
    if (c->fov_deg < BT_MIN_FOV || c->fov_deg > 180.0 - BT_MIN_FOV)
        return bt_fail(err, "fov: must lie within [%g, %g] degrees, got %g", BT_MIN_FOV,
                    180.0 - BT_MIN_FOV, c->fov_deg);
    if (check_objects(s, err))
        return -1;

    if (c->width == 0 || c->width > lim->max_width)
        return bt_fail(err, "width: must be in 1..%u, got %u", lim->max_width, c->width);
    if (c->height == 0 || c->height > lim->max_height)
        return bt_fail(err, "height: must be in 1..%u, got %u", lim->max_height, c->height);
    if ((uint64_t)c->width * c->height > lim->max_pixels)
        return bt_fail(err, "size: %ux%u exceeds the cap of %llu pixels", c->width, c->height,
                    (unsigned long long)lim->max_pixels);

    if ((unsigned)s->method >= BT_METHOD_COUNT)
        return bt_fail(err, "method: unknown method %d", (int)s->method);
    if ((unsigned)s->policy >= BT_POLICY_COUNT)
        return bt_fail(err, "policy: unknown policy %d", (int)s->policy);
    if (s->aa > BT_MAX_AA)
        return bt_fail(err, "aa: must be in 1..%u, got %u", BT_MAX_AA, s->aa);
    if (bt_scene_aa(s) > 1 && (s->method == BT_METHOD_CONSTGRID || s->method == BT_METHOD_ITERATIVE))
        return bt_fail(err, "aa: method %s draws only what its precondition covers (paper %s) "
                            "and is not anti-aliased; use aa 1",
                       bt_method_name(s->method), s->method == BT_METHOD_CONSTGRID ? "2.3" : "2.4");
    if (bt_scene_aa(s) > 1 && s->method == BT_METHOD_PAPER && s->policy != BT_POLICY_DEPTH)
        return bt_fail(err, "aa: policy %s keeps the paper's table as written (3.1) and is not "
                            "anti-aliased; use aa 1 or policy depth",
                       bt_policy_name(s->policy));
    return 0;
}

void bt_torus_basis(const bt_torus *t, bt_vec3 *b1, bt_vec3 *b2, bt_vec3 *b3)
{
    bt_vec3 a = v3_norm(t->axis);
    /* Start b1 from the world axis least aligned with b3, so the cross
     * product is well conditioned; the choice is a pure function of axis. */
    bt_vec3 w;
    double ax = fabs(a.x), ay = fabs(a.y), az = fabs(a.z);
    if (ax <= ay && ax <= az)
        w = v3(1, 0, 0);
    else if (ay <= az)
        w = v3(0, 1, 0);
    else
        w = v3(0, 0, 1);
    bt_vec3 u = v3_norm(v3_sub(w, v3_scale(a, v3_dot(w, a))));
    *b3 = a;
    *b1 = u;
    *b2 = v3_cross(a, u);
}

const char *bt_method_name(bt_method m)
{
    return (unsigned)m < BT_METHOD_COUNT ? method_names[m] : "unknown";
}

const char *bt_policy_name(bt_policy p)
{
    return (unsigned)p < BT_POLICY_COUNT ? policy_names[p] : "unknown";
}

int bt_method_parse(const char *name, bt_method *out)
{
    for (int i = 0; i < BT_METHOD_COUNT; i++)
        if (strcmp(name, method_names[i]) == 0) {
            *out = (bt_method)i;
            return 0;
        }
    return -1;
}

int bt_policy_parse(const char *name, bt_policy *out)
{
    for (int i = 0; i < BT_POLICY_COUNT; i++)
        if (strcmp(name, policy_names[i]) == 0) {
            *out = (bt_policy)i;
            return 0;
        }
    return -1;
}
