/* pov.c - POV-Ray 3.7 as a reference renderer for the tests (see pov.h). */
#include "tests/lib/pov.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

/* Our right-handed z-up (x, y, z) is POV's left-handed y-up <x, z, y>. */
static void put_vec(FILE *f, bt_vec3 a)
{
    fprintf(f, "<%.17g, %.17g, %.17g>", a.x, a.z, a.y);
}

/* The pigment and finish of object `obj` (its zbuf.h index), and the
 * object's closing brace. */
static void put_finish(FILE *f, bt_pov_mode mode, const uint8_t *color, uint32_t obj)
{
    if (mode == BT_POV_MASK || mode == BT_POV_IDS)
        fprintf(f, "  pigment { color rgb %.17g }\n"
                   "  finish { ambient 1 diffuse 0 emission 0 specular 0 phong 0 reflection 0 }\n",
                mode == BT_POV_MASK ? 1.0 : BT_POV_ID_LEVEL * (obj + 1) / 255.0);
    else
        fprintf(f,
                "  pigment { color rgb <%.17g, %.17g, %.17g> }\n"
                "  finish { ambient 0 emission 0 diffuse 1 brilliance 1 specular 0 phong 0 "
                "reflection 0 }\n",
                color[0] / 255.0, color[1] / 255.0, color[2] / 255.0);
    fprintf(f, "}\n");
}

void bt_pov_write_scene(const bt_scene *s, bt_pov_mode mode, FILE *f)
{
    const bt_camera *c = &s->cam;
    double aspect = (double)c->width / (double)c->height;
    /* POV's angle is the horizontal field of view; ours is vertical */
    double hfov = 2.0 * atan(tan(0.5 * c->fov_deg * M_PI / 180.0) * aspect) * 180.0 / M_PI;
    fprintf(f, "#version 3.7;\n");
    /* ambient_light only matters to the mask, whose finish is pure ambient */
    fprintf(f, "global_settings { assumed_gamma 1.0 ambient_light rgb %d }\n",
            mode != BT_POV_SHADED ? 1 : 0);
    fprintf(f, "background { color rgb 0 }\n");
    /* POV's primary ray for pixel (i, j) is direction + x0 right + y0 up with
     * x0 = (i + 0.5) / width - 0.5 and y0 = 0.5 - (j + 0.5) / height.  With
     * |right| = aspect, |up| = 1 and |direction| = 0.5 / tan(vfov / 2) (what
     * `angle` sets from |right|), height times that ray is exactly our
     * focal fwd + (i + 0.5 - cx) right - (j + 0.5 - cy) up.  look_at then
     * rebuilds right = sky x direction and up = direction x right, keeping
     * the lengths and the handedness of the default right/up/direction, and
     * those are the images of our fwd x up and right x fwd under the axis
     * swap: not mirrored. */
    fprintf(f, "camera {\n  perspective\n  location ");
    put_vec(f, c->eye);
    fprintf(f, "\n  right <%.17g, 0, 0>\n  up <0, 1, 0>\n  direction <0, 0, 1>\n  sky ", aspect);
    put_vec(f, c->up);
    fprintf(f, "\n  angle %.17g\n  look_at ", hfov);
    put_vec(f, c->target);
    fprintf(f, "\n}\n");

    fprintf(f, "light_source { ");
    put_vec(f, s->light);
    fprintf(f, " color rgb 1 shadowless }\n");

    for (uint32_t k = 0; k < bt_scene_ntori(s); k++) {
        const bt_torus *t = &s->tori[k];
        bt_vec3 b1, b2, b3;
        bt_torus_basis(t, &b1, &b2, &b3);
        /* POV's torus lies in its XZ plane around the Y axis.  Its local X, Y, Z go
         * to our b1, b3, b2 (then through the axis swap); the rows of a POV matrix
         * are the images of X, Y, Z and the translation.  sturm: POV isolates
         * the roots with Sturm sequences instead of its closed-form solver, so the
         * reference does not lean on the closed form's precision (on the test
         * scenes both gave the same masks). */
        fprintf(f, "torus {\n  %.17g, %.17g\n  sturm\n  matrix <", t->R, t->r);
        bt_vec3 rows[4] = {b1, b3, b2, t->center};
        for (int q = 0; q < 4; q++)
            fprintf(f, "%s%.17g, %.17g, %.17g", q ? ",\n          " : "", rows[q].x, rows[q].z,
                    rows[q].y);
        fprintf(f, ">\n");
        put_finish(f, mode, t->color, k);
    }
    for (uint32_t k = 0; k < s->nspheres; k++) {
        fprintf(f, "sphere {\n  ");
        put_vec(f, s->spheres[k].center);
        fprintf(f, ", %.17g\n", s->spheres[k].radius);
        put_finish(f, mode, s->spheres[k].color, BT_MAX_TORI + k);
    }
    for (uint32_t k = 0; k < s->nplanes; k++) {
        /* POV: plane { normal, d } is the points with p . normal = d */
        const bt_plane *pl = &s->planes[k];
        bt_vec3 n = v3_norm(pl->normal);
        fprintf(f, "plane {\n  ");
        put_vec(f, n);
        fprintf(f, ", %.17g\n", v3_dot(n, pl->point));
        put_finish(f, mode, pl->color, BT_MAX_TORI + s->nspheres + k);
    }
}

int bt_pov_available(void)
{
    const char *path = getenv("PATH");
    if (!path)
        return 0;
    char buf[4096];
    for (const char *p = path; *p;) {
        const char *e = strchr(p, ':');
        size_t n = e ? (size_t)(e - p) : strlen(p);
        if (n > 0 && n < sizeof buf - 8) {
            memcpy(buf, p, n);
            memcpy(buf + n, "/povray", 8);
            if (access(buf, X_OK) == 0)
                return 1;
        }
        if (!e)
            break;
        p = e + 1;
    }
    return 0;
}

void bt_image_free(bt_image *im)
{
    free(im->rgb);
    im->rgb = NULL;
    im->width = im->height = 0;
}

/* Next header token of a PPM: skips whitespace and # comments. */
static int ppm_uint(FILE *f, unsigned long *out)
{
    int ch;
    for (;;) {
        ch = fgetc(f);
        if (ch == '#') {
            while (ch != '\n' && ch != EOF)
                ch = fgetc(f);
        } else if (ch != ' ' && ch != '\t' && ch != '\n' && ch != '\r') {
            break;
        }
    }
    if (ch < '0' || ch > '9')
        return -1;
    unsigned long v = 0;
    while (ch >= '0' && ch <= '9') {
        v = v * 10 + (unsigned long)(ch - '0');
        if (v > 1000000ul)
            return -1;
        ch = fgetc(f);
    }
    /* exactly one whitespace byte ends the token (it matters after maxval) */
    if (ch != ' ' && ch != '\t' && ch != '\n' && ch != '\r')
        return -1;
    *out = v;
    return 0;
}

int bt_ppm_read(const char *path, bt_image *out, char err[BT_ERR_LEN])
{
    memset(out, 0, sizeof *out);
    FILE *f = fopen(path, "rb");
    if (!f)
        return bt_fail(err, "fopen %s: %s", path, strerror(errno));
    unsigned long w, h, maxv;
    if (fgetc(f) != 'P' || fgetc(f) != '6' || ppm_uint(f, &w) || ppm_uint(f, &h) ||
        ppm_uint(f, &maxv)) {
        fclose(f);
        return bt_fail(err, "%s: not a binary PPM (P6) header", path);
    }
    if (w == 0 || h == 0 || w > 65536 || h > 65536 || maxv != 255) {
        fclose(f);
        return bt_fail(err, "%s: unsupported PPM %lux%lu maxval %lu", path, w, h, maxv);
    }
    size_t n = (size_t)w * h * 3;
    out->rgb = malloc(n);
    if (!out->rgb) {
        fclose(f);
        return bt_fail(err, "%s: out of memory", path);
    }
    size_t got = fread(out->rgb, 1, n, f);
    fclose(f);
    if (got != n) {
        bt_image_free(out);
        return bt_fail(err, "%s: %zu of %zu pixel bytes", path, got, n);
    }
    out->width = (uint32_t)w;
    out->height = (uint32_t)h;
    return 0;
}

/* Last non-empty line of a text file, for error messages. */
static void last_line(const char *path, char *buf, size_t len)
{
    buf[0] = '\0';
    FILE *f = fopen(path, "r");
    if (!f)
        return;
    char line[512];
    while (fgets(line, sizeof line, f)) {
        size_t n = strlen(line);
        while (n && (line[n - 1] == '\n' || line[n - 1] == '\r'))
            line[--n] = '\0';
        if (n) {
            if (n >= len)
                n = len - 1;
            memcpy(buf, line, n);
            buf[n] = '\0';
        }
    }
    fclose(f);
}

/* Runs povray in dir with the options `extra` (NULL-terminated; NULL: no
 * anti-aliasing); 0 when it exited 0 within the time limit. */
static int run_povray(const char *dir, uint32_t w, uint32_t h, const char *const *extra,
                      double timeout_s, char *err)
{
    enum { MAXARGS = 32 };
    static const char *const no_aa[] = {"-A", NULL};
    if (!extra)
        extra = no_aa;
    char wopt[32], hopt[32];
    snprintf(wopt, sizeof wopt, "+W%u", w);
    snprintf(hopt, sizeof hopt, "+H%u", h);
    pid_t pid = fork();
    if (pid < 0)
        return bt_fail(err, "fork: %s", strerror(errno));
    if (pid == 0) {
        /* POV-Ray's I/O restrictions allow the working directory: run there
         * with relative names.  No terminal, no display, no questions. */
        if (chdir(dir) != 0)
            _exit(126);
        int in = open("/dev/null", O_RDONLY);
        int log = open("pov.log", O_WRONLY | O_CREAT | O_TRUNC, 0600);
        if (in < 0 || log < 0)
            _exit(126);
        dup2(in, 0);
        dup2(log, 1);
        dup2(log, 2);
        const char *argv[MAXARGS] = {"povray", "+Iscene.pov", "+Oout.ppm", wopt, hopt, "+FP", "-D",
                                     "-V", "File_Gamma=1.0", "Output_Alpha=off"};
        int n = 10;
        for (int k = 0; extra[k] && n < MAXARGS - 1; k++)
            argv[n++] = extra[k];
        argv[n] = NULL;
        execvp("povray", (char *const *)argv);
        _exit(127);
    }
    double deadline = (double)time(NULL) + timeout_s;
    int st = 0;
    for (;;) {
        pid_t r = waitpid(pid, &st, WNOHANG);
        if (r == pid)
            break;
        if (r < 0 && errno != EINTR)
            return bt_fail(err, "waitpid: %s", strerror(errno));
        if ((double)time(NULL) > deadline) {
            kill(pid, SIGKILL);
            waitpid(pid, &st, 0);
            return bt_fail(err, "povray: no result after %.0f s, killed", timeout_s);
        }
        struct timespec ts = {0, 5 * 1000 * 1000};
        nanosleep(&ts, NULL);
    }
    if (WIFEXITED(st) && WEXITSTATUS(st) == 0)
        return 0;
    char logpath[4200], tail[400];
    snprintf(logpath, sizeof logpath, "%s/pov.log", dir);
    last_line(logpath, tail, sizeof tail);
    if (WIFEXITED(st))
        return bt_fail(err, "povray exited with %d: %s", WEXITSTATUS(st), tail);
    return bt_fail(err, "povray killed by signal %d: %s", WTERMSIG(st), tail);
}

int bt_pov_render(const bt_scene *s, bt_pov_mode mode, double timeout_s, bt_image *out,
                  char err[BT_ERR_LEN])
{
    return bt_pov_render_opts(s, mode, NULL, timeout_s, out, err);
}

int bt_pov_render_opts(const bt_scene *s, bt_pov_mode mode, const char *const *options,
                       double timeout_s, bt_image *out, char err[BT_ERR_LEN])
{
    memset(out, 0, sizeof *out);
    char dir[] = "/tmp/bt-pov.XXXXXX";
    if (!mkdtemp(dir))
        return bt_fail(err, "mkdtemp: %s", strerror(errno));
    char scene[64], ppm[64], log[64];
    snprintf(scene, sizeof scene, "%s/scene.pov", dir);
    snprintf(ppm, sizeof ppm, "%s/out.ppm", dir);
    snprintf(log, sizeof log, "%s/pov.log", dir);

    int rc = -1;
    FILE *f = fopen(scene, "w");
    if (!f) {
        bt_fail(err, "fopen %s: %s", scene, strerror(errno));
    } else {
        bt_pov_write_scene(s, mode, f);
        if (fclose(f) != 0)
            bt_fail(err, "write %s: %s", scene, strerror(errno));
        else if (run_povray(dir, s->cam.width, s->cam.height, options, timeout_s, err) == 0 &&
                 bt_ppm_read(ppm, out, err) == 0) {
            if (out->width == s->cam.width && out->height == s->cam.height)
                rc = 0;
            else {
                bt_fail(err, "povray wrote %ux%u, asked for %ux%u", out->width, out->height,
                     s->cam.width, s->cam.height);
                bt_image_free(out);
            }
        }
    }
    unlink(scene);
    unlink(ppm);
    unlink(log);
    rmdir(dir);
    return rc;
}
