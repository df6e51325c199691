/* scenetext.c - the plain-text scene format (docs/SCENE.md). */
#include "scenetext.h"

#include <ctype.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- strict numbers --------------------------------------------------------
 * strtod and strtoul are lenient in ways a command line must not be: they skip
 * leading blanks, accept "inf" and "nan", and strtoul silently wraps "-1". */

int bt_take_double(const char *s, double *out, const char **end)
{
    if (!*s || isspace((unsigned char)*s))
        return -1;
    char *e;
    errno = 0;
    double d = strtod(s, &e);
    if (e == s || errno == ERANGE || !isfinite(d))
        return -1;
    *out = d;
    *end = e;
    return 0;
}

int bt_take_uint(const char *s, unsigned long max, unsigned long *out, const char **end)
{
    if (!isdigit((unsigned char)*s)) /* no sign, no blank, no empty */
        return -1;
    char *e;
    errno = 0;
    unsigned long u = strtoul(s, &e, 10);
    if (e == s || errno == ERANGE || u > max)
        return -1;
    *out = u;
    *end = e;
    return 0;
}

int bt_parse_doubles(const char *s, double *out, int n)
{
    for (int i = 0; i < n; i++) {
        const char *e;
        if (bt_take_double(s, &out[i], &e) != 0)
            return -1;
        if (i + 1 < n) {
            if (*e != ',')
                return -1;
            s = e + 1;
        } else if (*e != '\0') {
            return -1;
        }
    }
    return 0;
}

int bt_parse_color(const char *s, uint8_t out[3])
{
    uint8_t c[3];
    for (int i = 0; i < 3; i++) {
        unsigned long u;
        const char *e;
        if (bt_take_uint(s, 255, &u, &e) != 0 || *e != (i < 2 ? ',' : '\0'))
            return -1;
        c[i] = (uint8_t)u;
        s = e + 1;
    }
    memcpy(out, c, 3);
    return 0;
}

int bt_parse_size(const char *s, uint32_t *w, uint32_t *h)
{
    unsigned long a, b;
    const char *e;
    if (bt_take_uint(s, UINT32_MAX, &a, &e) != 0 || *e != 'x' ||
        bt_take_uint(e + 1, UINT32_MAX, &b, &e) != 0 || *e != '\0')
        return -1;
    *w = (uint32_t)a;
    *h = (uint32_t)b;
    return 0;
}

/* ---- objects -------------------------------------------------------------- */

int bt_scene_add_torus(bt_scene *s, double R, double r, char err[BT_ERR_LEN])
{
    if (bt_scene_ntori(s) >= BT_MAX_TORI)
        return bt_fail(err, "torus: a scene holds at most %d tori", BT_MAX_TORI);
    bt_torus t = {v3(0, 0, 0), v3(0, 0, 1), R, r, {246, 217, 150}};
    s->tori[++s->more_tori] = t;
    return 0;
}

int bt_scene_add_prim(bt_scene *s, int plane, const char *value, uint8_t **color,
                      char err[BT_ERR_LEN])
{
    double d[6];
    if (bt_parse_doubles(value, d, plane ? 6 : 4) != 0)
        return bt_fail(err, "expected %s, got '%s'", plane ? BT_SYN_PLANE : BT_SYN_SPHERE, value);
    if (s->nspheres + s->nplanes >= BT_MAX_PRIMS)
        return bt_fail(err, "a scene holds at most %d spheres and planes together", BT_MAX_PRIMS);
    uint8_t *c;
    if (plane) {
        bt_plane p = {v3(d[0], d[1], d[2]), v3(d[3], d[4], d[5]), BT_PLANE_COLOR};
        s->planes[s->nplanes] = p;
        c = s->planes[s->nplanes++].color;
    } else {
        bt_sphere q = {v3(d[0], d[1], d[2]), d[3], BT_SPHERE_COLOR};
        s->spheres[s->nspheres] = q;
        c = s->spheres[s->nspheres++].color;
    }
    if (color)
        *color = c;
    return 0;
}

/* ---- the text format ------------------------------------------------------ */

#define MAX_WORDS 16

/* Where the objects came from, to put validation errors on their lines. */
typedef struct origin {
    unsigned torus[BT_MAX_TORI], sphere[BT_MAX_PRIMS], plane[BT_MAX_PRIMS];
    int tori_seen;
} origin;

/* One object line: words[0] is the kind, words[1] its value, then key
 * value pairs.  msg gets the message without the "name:LINE: " part. */
static int object_line(bt_scene *s, origin *o, unsigned line, char **w, int n, char *msg)
{
    const char *kind = w[0];
    uint8_t *color;
    bt_torus *t = NULL;
    if (n < 2)
        return bt_fail(msg, "%s: needs a value", kind);
    if (strcmp(kind, "torus") == 0) {
        double d[2];
        if (bt_parse_doubles(w[1], d, 2) != 0)
            return bt_fail(msg, "torus: expected %s, got '%s'", BT_SYN_TORUS, w[1]);
        if (!o->tori_seen) { /* the first torus line is the first torus */
            s->torus.R = d[0];
            s->torus.r = d[1];
        } else if (bt_scene_add_torus(s, d[0], d[1], msg) != 0) {
            return -1;
        }
        o->tori_seen = 1;
        t = &s->tori[s->more_tori];
        o->torus[s->more_tori] = line;
        color = t->color;
    } else {
        char why[BT_ERR_LEN];
        int plane = kind[0] == 'p';
        if (bt_scene_add_prim(s, plane, w[1], &color, why) != 0)
            return bt_fail(msg, "%s: %s", kind, why);
        if (plane)
            o->plane[s->nplanes - 1] = line;
        else
            o->sphere[s->nspheres - 1] = line;
    }
    for (int i = 2; i < n; i += 2) {
        const char *key = w[i], *val = i + 1 < n ? w[i + 1] : NULL;
        if (!val)
            return bt_fail(msg, "%s: '%s' needs a value", kind, key);
        if (strcmp(key, "color") == 0) {
            if (bt_parse_color(val, color) != 0)
                return bt_fail(msg, "%s: color: expected %s, got '%s'", kind, BT_SYN_COLOR, val);
        } else if (t && (strcmp(key, "center") == 0 || strcmp(key, "axis") == 0)) {
            double d[3];
            if (bt_parse_doubles(val, d, 3) != 0)
                return bt_fail(msg, "%s: %s: expected %s, got '%s'", kind, key, BT_SYN_VEC, val);
            *(key[0] == 'c' ? &t->center : &t->axis) = v3(d[0], d[1], d[2]);
        } else {
            return bt_fail(msg, "%s: unknown attribute '%s' (%s)", kind, key,
                        t ? "center, axis, color" : "color");
        }
    }
    return 0;
}

/* One setting line: keyword and one value. */
static int setting_line(bt_scene *s, char **w, int n, char *msg)
{
    const char *k = w[0];
    if (n != 2)
        return bt_fail(msg, "%s: expected one value, got %d", k, n - 1);
    const char *v = w[1];
    bt_vec3 *vec = strcmp(k, "eye") == 0      ? &s->cam.eye
                   : strcmp(k, "target") == 0 ? &s->cam.target
                   : strcmp(k, "up") == 0     ? &s->cam.up
                   : strcmp(k, "light") == 0  ? &s->light
                                              : NULL;
    if (vec) {
        double d[3];
        if (bt_parse_doubles(v, d, 3) != 0)
            return bt_fail(msg, "%s: expected %s, got '%s'", k, BT_SYN_VEC, v);
        *vec = v3(d[0], d[1], d[2]);
    } else if (strcmp(k, "size") == 0) {
        if (bt_parse_size(v, &s->cam.width, &s->cam.height) != 0)
            return bt_fail(msg, "size: expected %s, got '%s'", BT_SYN_SIZE, v);
    } else if (strcmp(k, "fov") == 0) {
        if (bt_parse_doubles(v, &s->cam.fov_deg, 1) != 0)
            return bt_fail(msg, "fov: expected a number of degrees, got '%s'", v);
    } else if (strcmp(k, "method") == 0) {
        if (bt_method_parse(v, &s->method) != 0)
            return bt_fail(msg, "method: unknown method '%s' (backtrace, paper, analytic, march)", v);
    } else if (strcmp(k, "policy") == 0) {
        if (bt_policy_parse(v, &s->policy) != 0)
            return bt_fail(msg, "policy: unknown policy '%s' (depth, center, first)", v);
    } else if (strcmp(k, "aa") == 0) {
        unsigned long u;
        const char *e;
        if (bt_take_uint(v, BT_MAX_AA, &u, &e) != 0 || *e || u == 0)
            return bt_fail(msg, "aa: expected an anti-aliasing level in 1..%u, got '%s'", BT_MAX_AA,
                           v);
        s->aa = (uint32_t)u;
    } else {
        return bt_fail(msg, "unknown keyword '%s' (size, eye, target, up, fov, light, method, "
                         "policy, aa, torus, sphere, plane)", k);
    }
    return 0;
}

/* The line a validation message "torus[3].r: ..." is about, or 0. */
static unsigned line_of(const origin *o, const char *msg)
{
    unsigned k;
    if (sscanf(msg, "torus[%u]", &k) == 1 && k < BT_MAX_TORI)
        return o->torus[k];
    if (sscanf(msg, "sphere[%u]", &k) == 1 && k < BT_MAX_PRIMS)
        return o->sphere[k];
    if (sscanf(msg, "plane[%u]", &k) == 1 && k < BT_MAX_PRIMS)
        return o->plane[k];
    static const char *const first[] = {"R:", "r:", "center:", "axis:"};
    for (size_t i = 0; i < sizeof first / sizeof first[0]; i++)
        if (strncmp(msg, first[i], strlen(first[i])) == 0)
            return o->torus[0];
    return 0;
}

int bt_scene_text_parse(const char *text, size_t len, const char *name, bt_scene *s,
                        char err[BT_ERR_LEN])
{
    bt_scene_default(s);
    if (len > BT_SCENE_TEXT_MAX)
        return bt_fail(err, "%s: %zu bytes, more than the %u a scene file may have", name, len,
                    BT_SCENE_TEXT_MAX);
    origin o;
    memset(&o, 0, sizeof o);
    char buf[BT_SCENE_LINE_MAX + 1], msg[BT_ERR_LEN];
    unsigned line = 0;
    for (size_t at = 0; at < len;) {
        line++;
        const char *nl = memchr(text + at, '\n', len - at);
        size_t n = nl ? (size_t)(nl - (text + at)) : len - at;
        if (n > BT_SCENE_LINE_MAX)
            return bt_fail(err, "%s:%u: line longer than %d bytes", name, line, BT_SCENE_LINE_MAX);
        memcpy(buf, text + at, n);
        buf[n] = '\0';
        at += n + 1;
        if (memchr(buf, '\0', n))
            return bt_fail(err, "%s:%u: NUL byte in the line", name, line);
        char *hash = strchr(buf, '#');
        if (hash)
            *hash = '\0';
        char *w[MAX_WORDS];
        int nw = 0;
        for (char *tok = strtok(buf, " \t\r\f\v"); tok; tok = strtok(NULL, " \t\r\f\v")) {
            if (nw == MAX_WORDS)
                return bt_fail(err, "%s:%u: more than %d words", name, line, MAX_WORDS);
            w[nw++] = tok;
        }
        if (nw == 0)
            continue;
        int rc = strcmp(w[0], "torus") == 0 || strcmp(w[0], "sphere") == 0 ||
                         strcmp(w[0], "plane") == 0
                     ? object_line(s, &o, line, w, nw, msg)
                     : setting_line(s, w, nw, msg);
        if (rc != 0)
            return bt_fail(err, "%s:%u: %s", name, line, msg);
    }
    if (!o.tori_seen)
        return bt_fail(err, "%s: no torus line (a scene holds 1..%d tori)", name, BT_MAX_TORI);
    /* sizes are the renderer's business (a server sets its own caps) */
    bt_limits open = {UINT32_MAX, UINT32_MAX, UINT64_MAX};
    if (bt_scene_validate(s, &open, msg) != 0) {
        unsigned at = line_of(&o, msg);
        if (at)
            return bt_fail(err, "%s:%u: %s", name, at, msg);
        return bt_fail(err, "%s: %s", name, msg);
    }
    return 0;
}
