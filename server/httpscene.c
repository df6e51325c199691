/* httpscene.c - query parameters and JSON into btclient's scene flags
 * (httpscene.h), parsed and applied by client/cli.c. */
#include "server/httpscene.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "client/cli.h"
#include "worker/err.h"

/* ---- a flag list ------------------------------------------------------- */

#define MAX_ARGS 512
#define ARENA 16384

typedef struct flags {
    char *argv[MAX_ARGS + 1];
    int argc;
    char arena[ARENA];
    size_t used;
    int full;
} flags;

static void add(flags *f, const char *s)
{
    size_t n = strlen(s) + 1;
    if (f->argc >= MAX_ARGS || f->used + n > ARENA) {
        f->full = 1;
        return;
    }
    f->argv[f->argc++] = memcpy(f->arena + f->used, s, n);
    f->used += n;
}

static void add2(flags *f, const char *flag, const char *v)
{
    add(f, flag);
    add(f, v);
}

/* An empty list with its program name (argv[0]); NULL when out of memory. */
static flags *flags_new(void)
{
    flags *f = malloc(sizeof *f);
    if (f) {
        f->argc = 0;
        f->used = 0;
        f->full = 0;
        add(f, "http");
    }
    return f;
}

/* A message goes back to the client and into its log line: what it quotes
 * of the request (a key, a value) is cut to printable ASCII. */
static int tidy(char *err)
{
    for (char *p = err; *p; p++)
        if ((unsigned char)*p < 0x20 || (unsigned char)*p > 0x7e)
            *p = '?';
    return -1;
}


/* Parses the flags as btclient would, applies the fields they set (and
 * the whole object list when force_objects) to cur, validates. */
static int apply(flags *f, unsigned force_objects, const bt_scene *cur, const bt_limits *lim,
                 bt_scene *out, char err[BT_ERR_LEN])
{
    if (f->full)
        return bt_fail(err, "too many fields");
    f->argv[f->argc] = NULL;
    bt_cli *cli = malloc(sizeof *cli); /* a scene and more: not for the stack of a fuzzer */
    if (!cli)
        return bt_fail(err, "out of memory");
    int rc = bt_cli_parse(f->argc, f->argv, cli, err);
    if (rc == 0) {
        *out = *cur;
        bt_cli_apply(out, &cli->scene, cli->scene_mask | force_objects);
        char msg[BT_ERR_LEN];
        if (bt_scene_validate(out, lim, msg) != 0) {
            const char *flag = bt_cli_flag_for(msg);
            if (flag)
                bt_fail(err, "%.200s (%s)", msg, flag);
            else
                bt_fail(err, "%s", msg);
            rc = -1;
        }
    }
    free(cli);
    return rc;
}

/* ---- the query ----------------------------------------------------------- */

static const char *const query_keys[] = {"size",   "eye",   "target", "up",     "fov",
                                         "torus",  "center", "axis",  "sphere", "plane",
                                         "light",  "color", "method", "policy", "aa"};

int bt_hs_query(const char *const *keys, const char *const *vals, size_t n, const bt_scene *cur,
                const bt_limits *lim, bt_scene *out, char err[BT_ERR_LEN])
{
    if (n > BT_HS_MAX_KEYS)
        return bt_fail(err, "more than %d query parameters", BT_HS_MAX_KEYS);
    flags *f = flags_new();
    if (!f)
        return bt_fail(err, "out of memory");
    int rc = 0;
    for (size_t i = 0; i < n && rc == 0; i++) {
        size_t k = 0, nk = sizeof query_keys / sizeof query_keys[0];
        while (k < nk && strcmp(keys[i], query_keys[k]) != 0)
            k++;
        if (k == nk && strcmp(keys[i], "scene") == 0)
            rc = bt_fail(err, "scene: not taken over HTTP (the server reads no file a client names)");
        else if (k == nk)
            rc = bt_fail(err, "unknown parameter '%.60s' (size, eye, target, up, fov, torus, center, "
                           "axis, sphere, plane, light, color, method, policy, aa)",
                      keys[i]);
        else {
            char flag[16];
            snprintf(flag, sizeof flag, "--%s", query_keys[k]);
            add2(f, flag, vals[i] ? vals[i] : "");
        }
    }
    if (rc == 0)
        rc = apply(f, 0, cur, lim, out, err);
    free(f);
    return rc ? tidy(err) : 0;
}

/* ---- JSON ------------------------------------------------------------------ */

typedef struct jp {
    const char *p, *end;
    char *err;
    int bad;
} jp;

#define TOK 128 /* the longest value kept: three numbers of 40 characters */

static int jfail(jp *j, const char *fmt, ...)
{
    if (!j->bad) { /* the first error is the one that says why */
        va_list ap;
        va_start(ap, fmt);
        bt_failv(j->err, fmt, ap);
        va_end(ap);
    }
    j->bad = 1;
    return -1;
}

static void ws(jp *j)
{
    while (j->p < j->end && (*j->p == ' ' || *j->p == '\t' || *j->p == '\n' || *j->p == '\r'))
        j->p++;
}

/* The next non-space character is c: taken. */
static int eat(jp *j, char c)
{
    ws(j);
    if (j->p < j->end && *j->p == c) {
        j->p++;
        return 1;
    }
    return 0;
}

static int want(jp *j, char c)
{
    if (eat(j, c))
        return 0;
    return jfail(j, "JSON: expected '%c' at byte %ld", c, (long)(j->end - j->p));
}

/* A string of printable ASCII (escapes \" \\ \/ only), into out (cap). */
static int jstring(jp *j, char *out, size_t cap)
{
    if (want(j, '"') != 0)
        return -1;
    size_t n = 0;
    while (j->p < j->end && *j->p != '"') {
        char c = *j->p++;
        if (c == '\\') {
            if (j->p >= j->end || (*j->p != '"' && *j->p != '\\' && *j->p != '/'))
                return jfail(j, "JSON: only \\\" \\\\ and \\/ escapes are taken in a string");
            c = *j->p++;
        }
        if ((unsigned char)c < 0x20 || (unsigned char)c > 0x7e)
            return jfail(j, "JSON: a string holds a byte outside printable ASCII");
        if (n + 1 >= cap)
            return jfail(j, "JSON: a string longer than %zu bytes", cap - 1);
        out[n++] = c;
    }
    if (j->p >= j->end)
        return jfail(j, "JSON: unterminated string");
    j->p++;
    out[n] = '\0';
    return 0;
}

static int digits(jp *j)
{
    const char *p0 = j->p;
    while (j->p < j->end && *j->p >= '0' && *j->p <= '9')
        j->p++;
    return j->p > p0;
}

/* A number as JSON writes it, its text into out (cap). */
static int jnumber(jp *j, char *out, size_t cap, const char *field)
{
    ws(j);
    const char *p0 = j->p;
    if (j->p < j->end && *j->p == '-')
        j->p++;
    int ok = digits(j);
    if (ok && j->p < j->end && *j->p == '.') {
        j->p++;
        ok = digits(j);
    }
    if (ok && j->p < j->end && (*j->p == 'e' || *j->p == 'E')) {
        j->p++;
        if (j->p < j->end && (*j->p == '+' || *j->p == '-'))
            j->p++;
        ok = digits(j);
    }
    size_t n = (size_t)(j->p - p0);
    if (!ok)
        return jfail(j, "%s: expected a number", field);
    if (n >= cap || n > 40)
        return jfail(j, "%s: a number longer than 40 characters", field);
    memcpy(out, p0, n);
    out[n] = '\0';
    return 0;
}

/* [n1, n2, ...] of exactly count numbers, joined with commas into out. */
static int jnumbers(jp *j, char *out, size_t cap, int count, const char *field)
{
    if (!eat(j, '['))
        return jfail(j, "%s: expected a list of %d numbers", field, count);
    size_t n = 0;
    for (int i = 0; i < count; i++) {
        char num[48];
        if ((i && want(j, ',') != 0) || jnumber(j, num, sizeof num, field) != 0)
            return jfail(j, "%s: expected a list of %d numbers", field, count);
        n += (size_t)snprintf(out + n, cap - n, "%s%s", i ? "," : "", num);
    }
    if (!eat(j, ']'))
        return jfail(j, "%s: expected a list of %d numbers", field, count);
    return 0;
}

/* One entry of tori, spheres or planes, its fields as flag values. */
typedef struct jobj {
    char a[TOK], b[TOK]; /* R and r; center and radius; point and normal */
    char center[TOK], axis[TOK], color[TOK];
    int has_a, has_b, has_center, has_axis, has_color;
} jobj;

typedef enum { K_TORUS, K_SPHERE, K_PLANE } kind;

static int jentry(jp *j, kind k, const char *list, int idx, jobj *o)
{
    memset(o, 0, sizeof *o);
    char field[96];
    if (!eat(j, '{'))
        return jfail(j, "%s[%d]: expected an object", list, idx);
    if (eat(j, '}'))
        return 0;
    do {
        char key[32];
        if (jstring(j, key, sizeof key) != 0 || want(j, ':') != 0)
            return -1;
        snprintf(field, sizeof field, "%s[%d].%s", list, idx, key);
        if (k == K_TORUS && (strcmp(key, "R") == 0 || strcmp(key, "r") == 0)) {
            int big = key[0] == 'R';
            if (jnumber(j, big ? o->a : o->b, TOK, field) != 0)
                return -1;
            *(big ? &o->has_a : &o->has_b) = 1;
        } else if (k == K_SPHERE && strcmp(key, "radius") == 0) {
            if (jnumber(j, o->b, TOK, field) != 0)
                return -1;
            o->has_b = 1;
        } else if (k == K_PLANE && (strcmp(key, "point") == 0 || strcmp(key, "normal") == 0)) {
            int pt = key[1] == 'o';
            if (jnumbers(j, pt ? o->a : o->b, TOK, 3, field) != 0)
                return -1;
            *(pt ? &o->has_a : &o->has_b) = 1;
        } else if (k != K_PLANE && strcmp(key, "center") == 0) {
            char *to = k == K_SPHERE ? o->a : o->center;
            if (jnumbers(j, to, TOK, 3, field) != 0)
                return -1;
            *(k == K_SPHERE ? &o->has_a : &o->has_center) = 1;
        } else if (k == K_TORUS && strcmp(key, "axis") == 0) {
            if (jnumbers(j, o->axis, TOK, 3, field) != 0)
                return -1;
            o->has_axis = 1;
        } else if (strcmp(key, "color") == 0) {
            if (jnumbers(j, o->color, TOK, 3, field) != 0)
                return -1;
            o->has_color = 1;
        } else {
            return jfail(j, "%s: unknown field", field);
        }
    } while (eat(j, ','));
    return want(j, '}');
}

/* Emits one whole object as flags (idx 0 of tori: torus 0, only what is
 * given, its R and r from cur where missing). */
static int emit(jp *j, flags *f, kind k, const char *list, int idx, const jobj *o,
                const bt_scene *cur)
{
    char v[2 * TOK + 2], x[40], y[40];
    if (k == K_TORUS && idx == 0) {
        bt_cli_fmt_num(x, sizeof x, cur->torus.R);
        bt_cli_fmt_num(y, sizeof y, cur->torus.r);
        snprintf(v, sizeof v, "%s,%s", o->has_a ? o->a : x, o->has_b ? o->b : y);
    } else if (!o->has_a || !o->has_b) {
        return jfail(j, "%s[%d]: needs %s", list, idx,
                     k == K_TORUS ? "R and r" : k == K_SPHERE ? "center and radius"
                                                               : "point and normal");
    } else {
        snprintf(v, sizeof v, "%s,%s", o->a, o->b);
    }
    add2(f, k == K_TORUS ? "--torus" : k == K_SPHERE ? "--sphere" : "--plane", v);
    if (o->has_center)
        add2(f, "--center", o->center);
    if (o->has_axis)
        add2(f, "--axis", o->axis);
    if (o->has_color)
        add2(f, "--color", o->color);
    return 0;
}

static int jlist(jp *j, flags *f, kind k, const char *list, const bt_scene *cur)
{
    if (!eat(j, '['))
        return jfail(j, "%s: expected a list", list);
    int idx = 0;
    if (!eat(j, ']')) {
        do {
            jobj o;
            if (idx >= BT_MAX_TORI + BT_MAX_PRIMS)
                return jfail(j, "%s: too many entries", list);
            if (jentry(j, k, list, idx, &o) != 0 || emit(j, f, k, list, idx, &o, cur) != 0)
                return -1;
            idx++;
        } while (eat(j, ','));
        if (want(j, ']') != 0)
            return -1;
    }
    if (k == K_TORUS && idx == 0)
        return jfail(j, "tori: needs at least the first torus");
    return 0;
}

/* An object's flag with the value "a,b" (flag NULL: none), then its
 * colour when given. */
static void add_obj(flags *f, const char *flag, const char *a, const char *b, const uint8_t *color)
{
    char c[3 * TOK];
    if (flag) {
        snprintf(c, sizeof c, "%s,%s", a, b);
        add2(f, flag, c);
    }
    if (color) {
        snprintf(c, sizeof c, "%u,%u,%u", color[0], color[1], color[2]);
        add2(f, "--color", c);
    }
}

/* The lists of cur not given in the JSON, as flags, so that giving one
 * list leaves the others as they are. */
static void keep_lists(flags *f, const bt_scene *cur, int tori, int spheres, int planes)
{
    char a[TOK], b[TOK];
    for (uint32_t k = 0; !tori && k < bt_scene_ntori(cur); k++) {
        const bt_torus *t = &cur->tori[k];
        bt_cli_fmt_num(a, sizeof a, t->R);
        bt_cli_fmt_num(b, sizeof b, t->r);
        add_obj(f, "--torus", a, b, NULL);
        if (k == 0)
            continue; /* torus 0 is not changed here */
        bt_cli_fmt_vec(a, sizeof a, t->center);
        add2(f, "--center", a);
        bt_cli_fmt_vec(a, sizeof a, t->axis);
        add2(f, "--axis", a);
        add_obj(f, NULL, NULL, NULL, t->color);
    }
    for (uint32_t k = 0; !spheres && k < cur->nspheres; k++) {
        bt_cli_fmt_vec(a, sizeof a, cur->spheres[k].center);
        bt_cli_fmt_num(b, sizeof b, cur->spheres[k].radius);
        add_obj(f, "--sphere", a, b, cur->spheres[k].color);
    }
    for (uint32_t k = 0; !planes && k < cur->nplanes; k++) {
        bt_cli_fmt_vec(a, sizeof a, cur->planes[k].point);
        bt_cli_fmt_vec(b, sizeof b, cur->planes[k].normal);
        add_obj(f, "--plane", a, b, cur->planes[k].color);
    }
}

/* The keys of the top object, as flags into f; *lists gets a bit per list
 * given (1 tori, 2 spheres, 4 planes). */
static int jtop(jp *j, flags *f, const bt_scene *cur, unsigned *lists)
{
    static const char *const vec_keys[] = {"eye", "target", "up", "light"};
    static const char *const one_keys[] = {"fov", "aa", "method", "policy"};
    static const char *const list_keys[] = {"tori", "spheres", "planes"};
    char w[48] = "", h[48] = "", v[TOK];
    unsigned seen = 0; /* each key once: bits by the order below */
    if (want(j, '{') != 0)
        return -1;
    if (eat(j, '}'))
        return 0;
    do {
        char key[32], flag[40];
        if (jstring(j, key, sizeof key) != 0 || want(j, ':') != 0)
            return -1;
        int bit = -1;
        if (strcmp(key, "width") == 0 || strcmp(key, "height") == 0) {
            bit = key[0] == 'w';
            if (jnumber(j, bit ? w : h, sizeof w, key) != 0)
                return -1;
        }
        for (int i = 0; bit < 0 && i < 4; i++)
            if (strcmp(key, vec_keys[i]) == 0) {
                bit = 2 + i;
                snprintf(flag, sizeof flag, "--%s", key);
                if (jnumbers(j, v, sizeof v, 3, key) != 0)
                    return -1;
                add2(f, flag, v);
            }
        for (int i = 0; bit < 0 && i < 4; i++)
            if (strcmp(key, one_keys[i]) == 0) {
                bit = 6 + i;
                snprintf(flag, sizeof flag, "--%s", key);
                ws(j);
                if ((i < 2 ? jnumber(j, v, sizeof v, key) : jstring(j, v, 32)) != 0)
                    return i < 2 ? -1 : jfail(j, "%s: expected a name in quotes", key);
                add2(f, flag, v);
            }
        for (int i = 0; bit < 0 && i < 3; i++)
            if (strcmp(key, list_keys[i]) == 0) {
                bit = 10 + i;
                if (jlist(j, f, (kind)i, key, cur) != 0)
                    return -1;
                *lists |= 1u << i;
            }
        if (bit < 0)
            return jfail(j, "unknown field '%s' (the fields of GET /scene)", key);
        if (seen & (1u << bit))
            return jfail(j, "%s: given twice", key);
        seen |= 1u << bit;
    } while (eat(j, ','));
    if (want(j, '}') != 0)
        return -1;
    if (w[0] || h[0]) {
        char sz[100];
        snprintf(sz, sizeof sz, "%s%s%s", w[0] ? w : "", "x", h[0] ? h : "");
        if (!w[0])
            snprintf(sz, sizeof sz, "%ux%s", cur->cam.width, h);
        else if (!h[0])
            snprintf(sz, sizeof sz, "%sx%u", w, cur->cam.height);
        add2(f, "--size", sz);
    }
    return 0;
}

int bt_hs_json(const char *json, size_t len, const bt_scene *cur, const bt_limits *lim,
               bt_scene *out, char err[BT_ERR_LEN])
{
    if (len > BT_HS_MAX_JSON)
        return bt_fail(err, "JSON: more than %u bytes", BT_HS_MAX_JSON);
    flags *f = flags_new();
    if (!f)
        return bt_fail(err, "out of memory");
    jp j = {json, json + len, err, 0};
    unsigned lists = 0;
    int rc = jtop(&j, f, cur, &lists);
    if (rc == 0) {
        ws(&j);
        if (j.p != j.end)
            rc = jfail(&j, "JSON: bytes after the object");
    }
    if (rc == 0) {
        if (lists)
            keep_lists(f, cur, lists & 1, lists & 2, lists & 4);
        rc = apply(f, lists ? BT_SF_OBJECTS : 0, cur, lim, out, err);
    }
    free(f);
    return rc ? tidy(err) : 0;
}

char *bt_hs_scene_json(const bt_scene *s, size_t *len)
{
    char *buf = NULL;
    size_t n = 0;
    FILE *f = open_memstream(&buf, &n);
    if (!f)
        return NULL;
    bt_cli_print_scene_json(f, s);
    fputc('\n', f);
    if (fclose(f) != 0) {
        free(buf);
        return NULL;
    }
    *len = n;
    return buf;
}
