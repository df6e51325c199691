/* btclient.c - render a torus in this process or on a btserver, and write it.
 *
 * main() parses (client/cli.c), opens a connection if --host was given, and
 * then works with a frame source: render_one() is the only place that knows
 * whether a frame comes from a bt_renderer in this process or from a
 * bt_conn, so timing, statistics and the image writer are the same on both
 * paths.
 */
#include <malloc.h>
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "client/cli.h"
#include "client/image.h"
#include "client/net.h"
#include "proto/token.h"
#include "worker/render.h"

static const char *prog = "btclient";

static void say(const char *fmt, const char *msg)
{
    fprintf(stderr, "%s: ", prog);
    fprintf(stderr, fmt, msg);
    fputc('\n', stderr);
}

/* ---- the frame source ----------------------------------------------------- */

/* Where frames come from.  conn == NULL: this process, with one renderer
 * for every frame of the run, which keeps its buffers and rewrites only
 * what changed (--repeat, --orbit). */
typedef struct source {
    bt_conn *conn;
    unsigned want;   /* BT_WANT_* for remote renders */
    bt_renderer rd;  /* in process */
} source;

/* What one render reports besides the frame. */
typedef struct render_info {
    double ms;            /* wall time of the call: render time, or round-trip latency */
    bt_remote_stats rs;   /* remote only, with BT_WANT_STATS */
} render_info;

/* Renders scene s, or the server's current scene when s is NULL, into *f,
 * which holds what the last call left there (or is zeroed): a frame from
 * the server is decoded over it (BT_WANT_OVER), which writes only what can
 * have changed; in process, *f shows the renderer's frame.  Either way the
 * caller lets go of f with release_frame once done.  Returns 0, or -1 with
 * err set. */
static int render_one(source *src, const bt_scene *s, bt_frame *f, render_info *info,
                      char err[BT_ERR_LEN])
{
    memset(&info->rs, 0, sizeof info->rs);
    double t0 = bt_now_ms();
    int rc;
    unsigned want = src->want | BT_WANT_OVER;
    if (!src->conn) {
        const bt_frame *rf = bt_renderer_frame(&src->rd, s, NULL, err);
        rc = rf ? 0 : -1;
        if (rf)
            *f = *rf;
        else
            memset(f, 0, sizeof *f);
    } else if (s) {
        rc = bt_conn_render(src->conn, s, want, f, &info->rs, err);
    } else {
        rc = bt_conn_render_current(src->conn, want, f, &info->rs, err);
    }
    info->ms = bt_now_ms() - t0;
    return rc;
}

/* Done with f: a remote frame's planes are f's own, an in-process frame's
 * are the renderer's. */
static void release_frame(const source *src, bt_frame *f)
{
    if (src->conn)
        bt_frame_free(f);
    else
        memset(f, 0, sizeof *f);
}

/* ---- writing -------------------------------------------------------------- */

/* Writes f to path through a temporary file in the same directory and
 * rename(): a reader (a display following --watch) sees the old file or the
 * new one, never half of one.  The temporary name keeps the extension, since
 * the writer picks the format from it.  s (NULL: unknown, the server's
 * current scene) gives the file its camera and scene metadata. */
static int write_frame(const bt_cli *cli, const char *path, const bt_frame *f, const bt_scene *s,
                       char err[BT_ERR_LEN])
{
    const char *slash = strrchr(path, '/');
    const char *base = slash ? slash + 1 : path;
    const char *dot = strrchr(base, '.');
    if (!dot || dot == base)
        dot = base + strlen(base);
    char tmp[PATH_MAX];
    int n = snprintf(tmp, sizeof tmp, "%.*s.%.*s.tmp-%ld%s", (int)(base - path), path,
                     (int)(dot - base), base, (long)getpid(), dot);
    if (n < 0 || (size_t)n >= sizeof tmp) {
        snprintf(err, BT_ERR_LEN, "%s: path too long", path);
        return -1;
    }
    char msg[BT_ERR_LEN];
    bt_image_desc d;
    memset(&d, 0, sizeof d);
    d.width = f->width;
    d.height = f->height;
    d.rgb = f->rgb;
    d.depth = f->depth;
    d.lin = f->lin;
    d.alpha = f->alpha;
    d.with_alpha = cli->alpha;
    d.srgb = cli->srgb;
    char *flags = NULL;
    size_t flags_len = 0;
    if (s) {
        bt_view v;
        if (bt_view_init(&v, s, NULL, NULL) == 0) {
            bt_view_exr_matrices(&v, d.world_to_camera, d.world_to_ndc);
            d.has_camera = 1;
        }
        FILE *mf = open_memstream(&flags, &flags_len);
        if (mf) {
            bt_cli_print_scene(mf, s);
            if (fclose(mf) == 0 && flags_len > 0 && flags[flags_len - 1] == '\n')
                flags[flags_len - 1] = '\0';
        }
        d.scene_flags = flags;
    }
    int wrc = bt_image_write_desc(tmp, &d, msg);
    free(flags);
    if (wrc != 0) {
        snprintf(err, BT_ERR_LEN, "cannot write %.100s: %.140s", path, msg);
        unlink(tmp);
        return -1;
    }
    if (rename(tmp, path) != 0) {
        /* the temporary name adds nothing a user can act on */
        snprintf(err, BT_ERR_LEN, "rename onto %.200s: %s", path, strerror(errno));
        unlink(tmp);
        return -1;
    }
    return 0;
}

/* ---- reporting ------------------------------------------------------------ */

static void print_stats(const source *src, const bt_frame *f, const render_info *info)
{
    if (!src->conn) {
        const bt_stats *st = &f->stats;
        printf("samples          %llu\n", (unsigned long long)st->samples);
        printf("written          %llu\n", (unsigned long long)st->written);
        printf("cells            %llu\n", (unsigned long long)st->cells);
        printf("covered          %llu\n", (unsigned long long)st->covered);
        printf("samples/covered  %.3f\n", st->covered ? (double)st->samples / st->covered : 0.0);
        printf("sample_ms        %.3f\n", st->sample_ms);
        printf("shade_ms         %.3f\n", st->shade_ms);
        printf("frame_ms         %.3f\n", info->ms);
    } else {
        const bt_remote_stats *rs = &info->rs;
        printf("samples          %llu\n", (unsigned long long)rs->samples);
        printf("covered          %llu\n", (unsigned long long)rs->covered);
        printf("samples/covered  %.3f\n", rs->covered ? (double)rs->samples / rs->covered : 0.0);
        printf("tiles            %u\n", rs->tiles);
        printf("workers          %u\n", rs->workers);
        printf("generation       %u\n", rs->generation);
        printf("dispatch_ms      %.3f\n", rs->dispatch_ms);
        printf("render_ms        %.3f\n", rs->render_ms);
        printf("merge_ms         %.3f\n", rs->merge_ms);
        printf("shade_ms         %.3f\n", rs->shade_ms);
        printf("server_total_ms  %.3f\n", rs->total_ms);
        printf("latency_ms       %.3f\n", info->ms);
    }
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Nearest-rank percentile of sorted t[0..n). */
static double percentile(const double *t, unsigned n, double p)
{
    double rank = p / 100.0 * n;
    unsigned k = (unsigned)rank;
    if ((double)k < rank)
        k++;
    return t[k ? k - 1 : 0];
}

static void print_repeat(const source *src, double *t, unsigned n, double wall_ms)
{
    qsort(t, n, sizeof *t, cmp_double);
    double median = n % 2 ? t[n / 2] : 0.5 * (t[n / 2 - 1] + t[n / 2]);
    printf("%s x %u: min %.3f ms, median %.3f ms, max %.3f ms\n",
           src->conn ? "remote render" : "render", n, t[0], median, t[n - 1]);
    if (src->conn)
        printf("latency p50 %.3f ms, p99 %.3f ms, %.1f frames/s\n", percentile(t, n, 50),
               percentile(t, n, 99), wall_ms > 0 ? n * 1e3 / wall_ms : 0.0);
}

/* ---- commands ------------------------------------------------------------- */

/* Validation is bt_scene_validate's: its message names the field, and we add
 * the flag that sets it. */
static int check_scene(const bt_scene *s, int remote)
{
    char err[BT_ERR_LEN];
    /* A server sets its own size caps (--max-pixels): leave those to it. */
    bt_limits open = {UINT32_MAX, UINT32_MAX, UINT64_MAX};
    if (bt_scene_validate(s, remote ? &open : NULL, err) == 0)
        return 0;
    const char *flag = bt_cli_flag_for(err);
    fprintf(stderr, "%s: invalid scene%s%s%s: %s\n", prog, flag ? " (" : "", flag ? flag : "",
            flag ? ")" : "", err);
    return -1;
}

static int cmd_render(const bt_cli *cli, source *src)
{
    char err[BT_ERR_LEN];
    const bt_scene *s = cli->current ? NULL : &cli->scene;
    if (s && check_scene(s, src->conn != NULL) != 0)
        return BT_EXIT_USAGE;

    double *times = malloc(sizeof *times * cli->repeat);
    if (!times) {
        say("%s", "out of memory");
        return BT_EXIT_RUNTIME;
    }
    int progress = cli->repeat > 1 && isatty(STDERR_FILENO);
    double last_progress = 0.0;
    bt_frame f = {0};
    render_info info;
    double t0 = bt_now_ms();
    for (unsigned i = 0; i < cli->repeat; i++) {
        if (render_one(src, s, &f, &info, err) != 0) {
            if (progress)
                fputc('\n', stderr);
            say("render failed: %s", err);
            release_frame(src, &f);
            free(times);
            return BT_EXIT_RUNTIME;
        }
        times[i] = info.ms;
        double now = bt_now_ms();
        if (progress && (now - last_progress > 100.0 || i + 1 == cli->repeat)) {
            fprintf(stderr, "\r%u/%u frames, last %.2f ms", i + 1, cli->repeat, info.ms);
            last_progress = now;
        }
    }
    double wall = bt_now_ms() - t0;
    if (progress)
        fputc('\n', stderr);

    int rc = BT_EXIT_OK;
    if (write_frame(cli, cli->out, &f, s, err) != 0) {
        say("%s", err);
        rc = BT_EXIT_RUNTIME;
    }
    if (cli->stats)
        print_stats(src, &f, &info);
    if (cli->repeat > 1)
        print_repeat(src, times, cli->repeat, wall);
    release_frame(src, &f);
    free(times);
    return rc;
}

/* ---- --orbit ---------------------------------------------------------------
 * Frame k of n has the eye turned by 2 pi k / n about the line through the
 * target along the up vector (Rodrigues' rotation); target and up stay, so
 * the camera keeps looking at the target from the same height and distance.
 * Frames are rendered one at a time (on the server with --host). */

static bt_vec3 orbit_eye(const bt_scene *s, unsigned k, unsigned n)
{
    bt_vec3 a = v3_norm(s->cam.up), p = v3_sub(s->cam.eye, s->cam.target);
    double t = 2.0 * M_PI * (double)k / (double)n, c = cos(t), sn = sin(t);
    bt_vec3 rot = v3_add(v3_lin(p, c, v3_cross(a, p), sn), v3_scale(a, v3_dot(a, p) * (1.0 - c)));
    return v3_add(s->cam.target, rot);
}

/* path "dir/x.png", frame 7 of 100 -> "dir/x_007.png" (at least 3 digits) */
static int frame_path(char *buf, size_t cap, const char *path, unsigned k, unsigned n)
{
    const char *slash = strrchr(path, '/');
    const char *base = slash ? slash + 1 : path;
    const char *dot = strrchr(base, '.');
    if (!dot || dot == base)
        dot = base + strlen(base);
    int digits = 3;
    for (unsigned m = n - 1; m >= 1000; m /= 10)
        digits++;
    int w = snprintf(buf, cap, "%.*s_%0*u%s", (int)(dot - path), path, digits, k, dot);
    return w > 0 && (size_t)w < cap ? 0 : -1;
}

static int cmd_orbit(const bt_cli *cli, source *src)
{
    char err[BT_ERR_LEN];
    if (check_scene(&cli->scene, src->conn != NULL) != 0)
        return BT_EXIT_USAGE;
    bt_anim *anim = NULL;
    if (bt_image_is_gif(cli->out)) {
        anim = bt_anim_open(cli->out, cli->scene.cam.width, cli->scene.cam.height,
                            BT_CLI_ORBIT_FPS, err);
        if (!anim) {
            say("%s", err);
            return BT_EXIT_RUNTIME;
        }
    }
    int progress = isatty(STDERR_FILENO);
    double t0 = bt_now_ms();
    int rc = BT_EXIT_OK;
    bt_frame f = {0};
    for (unsigned k = 0; k < cli->orbit && rc == BT_EXIT_OK; k++) {
        bt_scene s = cli->scene;
        s.cam.eye = orbit_eye(&cli->scene, k, cli->orbit);
        render_info info;
        if (render_one(src, &s, &f, &info, err) != 0) {
            say("orbit: render failed: %s", err);
            rc = BT_EXIT_RUNTIME;
        } else if (anim) {
            if (bt_anim_frame(anim, f.rgb, err) != 0) {
                say("%s", err);
                rc = BT_EXIT_RUNTIME;
            }
        } else {
            char path[PATH_MAX];
            if (frame_path(path, sizeof path, cli->out, k, cli->orbit) != 0) {
                say("%s: path too long", cli->out);
                rc = BT_EXIT_RUNTIME;
            } else if (write_frame(cli, path, &f, &s, err) != 0) {
                say("%s", err);
                rc = BT_EXIT_RUNTIME;
            }
        }
        if (progress)
            fprintf(stderr, "\rorbit: %u/%u frames", k + 1, cli->orbit);
    }
    release_frame(src, &f);
    if (progress)
        fputc('\n', stderr);
    if (anim && bt_anim_close(anim, err) != 0 && rc == BT_EXIT_OK) {
        say("%s", err);
        rc = BT_EXIT_RUNTIME;
    }
    if (anim && rc != BT_EXIT_OK)
        unlink(cli->out); /* no half animation left behind */
    if (rc == BT_EXIT_OK)
        printf("orbit: %u frames to %s%s in %.1f ms\n", cli->orbit, cli->out,
               anim ? "" : " (numbered)", bt_now_ms() - t0);
    return rc;
}

static volatile sig_atomic_t stop_requested;

static void on_stop(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* --watch: one render per scene generation.  The wait is held by the server
 * (no polling); it is bounded only so a signal that lands between two calls
 * is noticed within a second. */
static int cmd_watch(const bt_cli *cli, source *src)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_stop;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = 0; /* no SA_RESTART; the network client retries on EINTR anyway, which
                        is why the wait below is bounded */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    int chunk = 1000;
    if (cli->timeout_ms > 0 && cli->timeout_ms < 2 * chunk)
        chunk = cli->timeout_ms / 2 > 0 ? cli->timeout_ms / 2 : 1;

    char err[BT_ERR_LEN];
    uint32_t known = 0;
    int have = 0, rc = BT_EXIT_OK;
    bt_frame f = {0};
    while (!stop_requested) {
        if (have) {
            uint32_t gen;
            int w = bt_conn_wait_scene(src->conn, known, chunk, &gen, err);
            if (stop_requested)
                break;
            if (w < 0) {
                say("watch: %s", err);
                rc = BT_EXIT_RUNTIME;
                break;
            }
            if (w == 0)
                continue;
        }
        render_info info;
        if (render_one(src, NULL, &f, &info, err) != 0) {
            if (stop_requested)
                break;
            say("watch: render failed: %s", err);
            rc = BT_EXIT_RUNTIME;
            break;
        }
        if (write_frame(cli, cli->out, &f, NULL, err) != 0) {
            say("watch: %s", err);
            rc = BT_EXIT_RUNTIME;
            break;
        }
        /* The frame's own generation, not the one the wait reported: a change
         * that raced the render is then still waited for, not skipped. */
        known = info.rs.generation;
        have = 1;
        printf("generation %u: wrote %s (%.1f ms)\n", known, cli->out, info.ms);
        fflush(stdout);
    }
    release_frame(src, &f);
    if (rc == BT_EXIT_OK)
        fprintf(stderr, "%s: watch stopped\n", prog);
    return rc;
}

static int cmd_scene_set(const bt_cli *cli, bt_conn *c)
{
    char err[BT_ERR_LEN];
    bt_scene s;
    uint32_t gen;
    /* Only the given fields change: a panel may own the others. */
    if (bt_conn_get_scene(c, &s, &gen, err) != 0) {
        say("scene get: %s", err);
        return BT_EXIT_RUNTIME;
    }
    bt_cli_apply(&s, &cli->scene, cli->scene_mask);
    if (check_scene(&s, 1) != 0)
        return BT_EXIT_USAGE;
    if (bt_conn_set_scene(c, &s, &gen, err) != 0) {
        say("scene set: %s", err);
        return BT_EXIT_RUNTIME;
    }
    printf("scene set: generation %u\n", gen);
    return BT_EXIT_OK;
}

static int cmd_server(const bt_cli *cli, bt_conn *c)
{
    char err[BT_ERR_LEN];
    switch (cli->cmd) {
    case BT_CMD_PING: {
        double t0 = bt_now_ms();
        if (bt_conn_ping(c, err) != 0) {
            say("ping: %s", err);
            return BT_EXIT_RUNTIME;
        }
        printf("pong from %s in %.3f ms\n", cli->host, bt_now_ms() - t0);
        return BT_EXIT_OK;
    }
    case BT_CMD_STATS: {
        char text[8192];
        if (bt_conn_stats(c, text, sizeof text, err) != 0) {
            say("stats: %s", err);
            return BT_EXIT_RUNTIME;
        }
        size_t n = strlen(text);
        fputs(text, stdout);
        if (n && text[n - 1] != '\n')
            fputc('\n', stdout);
        return BT_EXIT_OK;
    }
    case BT_CMD_SCENE_GET: {
        bt_scene s;
        uint32_t gen;
        if (bt_conn_get_scene(c, &s, &gen, err) != 0) {
            say("scene get: %s", err);
            return BT_EXIT_RUNTIME;
        }
        /* stdout carries only the flags, so it can be pasted or piped back */
        fprintf(stderr, "# generation %u\n", gen);
        bt_cli_print_scene(stdout, &s);
        return BT_EXIT_OK;
    }
    case BT_CMD_SCENE_SET:
        return cmd_scene_set(cli, c);
    default:
        return BT_EXIT_USAGE;
    }
}

int main(int argc, char **argv)
{
    char err[BT_ERR_LEN];
    bt_cli cli;
    /* Frames are large (6 MB of RGB at 1080p) and come one after another:
     * keep freed blocks in the heap instead of unmapping them, so the next
     * frame does not pay for fresh pages (measured: ~14 us a page here). */
    mallopt(M_MMAP_THRESHOLD, 256 << 20);
    mallopt(M_TRIM_THRESHOLD, 512 << 20);
    if (bt_cli_parse(argc, argv, &cli, err) != 0) {
        fprintf(stderr, "%s: %s\n", prog, err);
        fprintf(stderr, "%s: try '%s --help'\n", prog, prog);
        return BT_EXIT_USAGE;
    }
    if (cli.help) {
        bt_cli_help(stdout, prog);
        return BT_EXIT_OK;
    }
    if (cli.version) {
        printf("%s %s (OpenImageIO %s)\n", prog, BT_CLIENT_VERSION, bt_image_library_version());
        return BT_EXIT_OK;
    }

    source src = {.conn = NULL};
    bt_renderer_init(&src.rd);
    /* the float planes: for EXR, alpha and the sRGB encoding (image.h) */
    if (cli.alpha || cli.srgb || (cli.out && bt_image_is_exr(cli.out)))
        src.rd.planes = BT_FRAME_LINEAR;
    if (cli.host && cli.token_file) { /* the connection takes it from BT_TOKEN */
        uint8_t tok[BT_MAX_TOKEN];
        char text[BT_MAX_TOKEN + 1];
        size_t n;
        if (bt_token_read(cli.token_file, tok, &n, NULL, err) != 0) {
            fprintf(stderr, "%s: --token-file: %s\n", prog, err);
            return BT_EXIT_USAGE;
        }
        memcpy(text, tok, n);
        text[n] = '\0';
        int set = setenv("BT_TOKEN", text, 1);
        explicit_bzero(tok, sizeof tok);
        explicit_bzero(text, sizeof text);
        if (set != 0) {
            fprintf(stderr, "%s: --token-file: setenv: %s\n", prog, strerror(errno));
            return BT_EXIT_RUNTIME;
        }
    }
    if (cli.host) {
        src.conn = bt_conn_open(cli.host, cli.timeout_ms, err);
        if (!src.conn) {
            fprintf(stderr, "%s: %s: %s\n", prog, cli.host, err);
            return BT_EXIT_RUNTIME;
        }
        if (cli.depth)
            src.want |= BT_WANT_DEPTH;
        if (cli.stats || cli.watch)
            src.want |= BT_WANT_STATS;
    }

    int rc;
    if (cli.cmd != BT_CMD_RENDER)
        rc = cmd_server(&cli, src.conn);
    else if (cli.watch)
        rc = cmd_watch(&cli, &src);
    else if (cli.orbit)
        rc = cmd_orbit(&cli, &src);
    else
        rc = cmd_render(&cli, &src);
    if (src.conn)
        bt_conn_close(src.conn);
    bt_renderer_free(&src.rd);
    return rc;
}
