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
#include <fcntl.h>
#include <limits.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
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

/* ---- stopping ----------------------------------------------------------------
 * SIGINT and SIGTERM set stop_sig.  The image writer and the network wait
 * look at it (bt_image_set_cancel, bt_net_set_cancel), so a write in
 * progress fails, its temporary is removed and nothing is renamed into
 * place; the loops stop before the next frame, print what they have and
 * exit with 128 + the signal.  A second signal does not wait for a frame
 * to finish: the temporaries go and the process exits at once. */

static volatile sig_atomic_t stop_sig;

static void on_stop(int sig)
{
    if (stop_sig) {
        bt_image_drop_temps();
        _exit(128 + sig);
    }
    stop_sig = sig;
}

static void catch_stops(void)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_stop;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = 0; /* no SA_RESTART: a blocked wait returns, and looks at stop_sig */
    static const int sigs[] = {SIGINT, SIGTERM};
    for (size_t k = 0; k < sizeof sigs / sizeof sigs[0]; k++) {
        /* a signal ignored from the start stays ignored (a shell's "cmd &"
         * ignores SIGINT so Ctrl-C is for the foreground job) */
        struct sigaction old;
        if (sigaction(sigs[k], NULL, &old) == 0 && old.sa_handler == SIG_IGN)
            continue;
        sigaction(sigs[k], &sa, NULL);
    }
    bt_image_set_cancel(&stop_sig);
    bt_net_set_cancel(&stop_sig);
}

static int stop_status(void)
{
    return 128 + stop_sig;
}

/* ---- progress ----------------------------------------------------------------
 * One line on stderr, rewritten in place ("\r", erase to the end): frame k
 * of N, frames per second, time left.  Only on a terminal, and not with
 * --quiet: a log or a pipe gets nothing extra. */

typedef struct progress {
    int on;
    const char *what;
    unsigned n;
    double t0, last; /* start, last line printed (ms) */
    int shown;
} progress;

static void progress_start(progress *p, const bt_cli *cli, const char *what, unsigned n)
{
    memset(p, 0, sizeof *p);
    p->on = !cli->quiet && n > 1 && isatty(STDERR_FILENO);
    p->what = what;
    p->n = n;
    p->t0 = bt_now_ms();
}

static void fmt_duration(char *buf, size_t cap, double s)
{
    unsigned long t = s > 0 ? (unsigned long)(s + 0.5) : 0;
    if (t >= 3600)
        snprintf(buf, cap, "%lu:%02lu:%02lu", t / 3600, t / 60 % 60, t % 60);
    else
        snprintf(buf, cap, "%lu:%02lu", t / 60, t % 60);
}

/* done frames of n are finished; redraws at most ten times a second, and
 * always for the last frame. */
static void progress_step(progress *p, unsigned done)
{
    if (!p->on)
        return;
    double now = bt_now_ms();
    if (done < p->n && p->shown && now - p->last < 100.0)
        return;
    double secs = (now - p->t0) / 1e3;
    double fps = secs > 0 ? done / secs : 0.0;
    char eta[32];
    fmt_duration(eta, sizeof eta, fps > 0 ? (p->n - done) / fps : 0.0);
    fprintf(stderr, "\r\033[K%s: frame %u/%u, %.1f fps, ETA %s", p->what, done, p->n, fps, eta);
    p->last = now;
    p->shown = 1;
}

/* Ends the line, so what follows starts on its own. */
static void progress_end(progress *p)
{
    if (p->on && p->shown)
        fputc('\n', stderr);
    p->shown = 0;
}

/* ---- the frame source ----------------------------------------------------- */

/* Where frames come from.  conn == NULL: this process, with one renderer
 * for every frame of the run, which keeps its buffers and rewrites only
 * what changed (--repeat, --orbit). */
typedef struct source {
    bt_conn *conn;
    uint8_t token[BT_MAX_TOKEN];  /* --token-file's, or $BT_TOKEN's: each connection's HELLO */
    size_t token_len;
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

/* The writer (client/image.cc) puts f in a temporary beside path and renames
 * it into place once every byte is written, so a reader (a display
 * following --watch) sees the old file or the new one, never half of one;
 * on a failure the old file stays.  err: "cannot write PATH: reason".  s
 * (NULL: unknown, the server's current scene) gives the file its camera
 * and scene metadata. */
static int write_frame(const bt_cli *cli, const char *path, const bt_frame *f, const bt_scene *s,
                       char err[BT_ERR_LEN])
{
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
    int wrc = bt_image_write_desc(path, &d, msg);
    free(flags);
    if (wrc != 0) {
        bt_fail(err, "cannot write %.240s", msg);
        return -1;
    }
    return 0;
}

/* ---- reporting ------------------------------------------------------------ */

/* One statistic of a frame: its name in the text output (the JSON key is the
 * same with "/" spelt "_per_"), and an integer or a value in ms/ratio. */
typedef struct stat_line {
    const char *name;
    int is_int;
    unsigned long long u;
    double d;
} stat_line;

#define ST_U(n, v) {n, 1, (unsigned long long)(v), 0.0}
#define ST_D(n, v) {n, 0, 0, (double)(v)}

/* The (last) frame's statistics, in the order they print.  Returns how many. */
static size_t frame_stats(const source *src, const bt_frame *f, const render_info *info,
                          stat_line out[16])
{
    size_t n = 0;
    if (!src->conn) {
        const bt_stats *st = &f->stats;
        stat_line l[] = {
            ST_U("samples", st->samples), ST_U("written", st->written), ST_U("cells", st->cells),
            ST_U("covered", st->covered),
            ST_D("samples/covered", st->covered ? (double)st->samples / st->covered : 0.0),
            ST_D("sample_ms", st->sample_ms), ST_D("shade_ms", st->shade_ms),
            ST_D("frame_ms", info->ms),
        };
        n = sizeof l / sizeof l[0];
        memcpy(out, l, sizeof l);
    } else {
        const bt_remote_stats *rs = &info->rs;
        stat_line l[] = {
            ST_U("samples", rs->samples), ST_U("covered", rs->covered),
            ST_D("samples/covered", rs->covered ? (double)rs->samples / rs->covered : 0.0),
            ST_U("tiles", rs->tiles), ST_U("workers", rs->workers),
            ST_U("generation", rs->generation), ST_D("dispatch_ms", rs->dispatch_ms),
            ST_D("render_ms", rs->render_ms), ST_D("merge_ms", rs->merge_ms),
            ST_D("shade_ms", rs->shade_ms), ST_D("server_total_ms", rs->total_ms),
            ST_D("latency_ms", info->ms),
        };
        n = sizeof l / sizeof l[0];
        memcpy(out, l, sizeof l);
    }
    return n;
}

static void print_stats(const source *src, const bt_frame *f, const render_info *info)
{
    stat_line l[16];
    size_t n = frame_stats(src, f, info, l);
    for (size_t k = 0; k < n; k++) {
        if (l[k].is_int)
            printf("%-16s %llu\n", l[k].name, l[k].u);
        else
            printf("%-16s %.3f\n", l[k].name, l[k].d);
    }
}

static void json_stats(const source *src, const bt_frame *f, const render_info *info)
{
    stat_line l[16];
    size_t n = frame_stats(src, f, info, l);
    fputs("{", stdout);
    for (size_t k = 0; k < n; k++) {
        const char *slash = strchr(l[k].name, '/');
        if (slash)
            printf("%s\"%.*s_per_%s\": ", k ? ", " : "", (int)(slash - l[k].name), l[k].name,
                   slash + 1);
        else
            printf("%s\"%s\": ", k ? ", " : "", l[k].name);
        if (l[k].is_int)
            printf("%llu", l[k].u);
        else
            printf("%.3f", l[k].d);
    }
    fputs("}", stdout);
}

/* A JSON string (names given by the user: file paths). */
static void json_string(FILE *f, const char *s)
{
    fputc('"', f);
    for (const unsigned char *p = (const unsigned char *)s; *p; p++) {
        if (*p == '"' || *p == '\\')
            fprintf(f, "\\%c", *p);
        else if (*p < 0x20)
            fprintf(f, "\\u%04x", *p);
        else
            fputc(*p, f);
    }
    fputc('"', f);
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

/* What a run of n frames (of asked, fewer when interrupted) measured. */
typedef struct summary {
    unsigned n, asked;
    double min, median, max, p90, p99, fps, wall_ms;
} summary;

static void summarise(summary *sm, double *t, unsigned n, unsigned asked, double wall_ms)
{
    qsort(t, n, sizeof *t, cmp_double);
    sm->n = n;
    sm->asked = asked;
    sm->min = t[0];
    sm->max = t[n - 1];
    sm->median = n % 2 ? t[n / 2] : 0.5 * (t[n / 2 - 1] + t[n / 2]);
    sm->p90 = percentile(t, n, 90);
    sm->p99 = percentile(t, n, 99);
    sm->wall_ms = wall_ms;
    sm->fps = wall_ms > 0 ? n * 1e3 / wall_ms : 0.0;
}

static void print_repeat(const source *src, const summary *sm)
{
    printf("%s x %u: min %.3f ms, median %.3f ms, max %.3f ms", src->conn ? "remote render" : "render",
           sm->n, sm->min, sm->median, sm->max);
    if (sm->n < sm->asked)
        printf(" (interrupted after %u of %u)", sm->n, sm->asked);
    putchar('\n');
    if (src->conn) /* the median is the p50: not printed twice */
        printf("latency p90 %.3f ms, p99 %.3f ms, %.1f frames/s\n", sm->p90, sm->p99, sm->fps);
}

/* --json for a render: one object, keys in docs/btclient.1. */
static void json_render(const bt_cli *cli, const source *src, const summary *sm, const bt_frame *f,
                        const render_info *info, const char *wrote)
{
    printf("{\"remote\": %s, \"frames\": %u, \"asked\": %u, \"interrupted\": %s, "
           "\"width\": %u, \"height\": %u, \"min_ms\": %.3f, \"median_ms\": %.3f, "
           "\"max_ms\": %.3f, \"p90_ms\": %.3f, \"p99_ms\": %.3f, \"fps\": %.3f, "
           "\"wall_ms\": %.3f, \"out\": ",
           src->conn ? "true" : "false", sm->n, sm->asked, sm->n < sm->asked ? "true" : "false",
           f->width, f->height, sm->min, sm->median, sm->max, sm->p90, sm->p99, sm->fps,
           sm->wall_ms);
    if (wrote)
        json_string(stdout, wrote);
    else
        fputs("null", stdout);
    if (cli->stats) {
        fputs(", \"stats\": ", stdout);
        json_stats(src, f, info);
    }
    fputs("}\n", stdout);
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

/* A run that measures (--repeat, --stats, --json) writes a file only when
 * -o says where: timing the README's examples must not replace ./torus.png. */
static int writes_file(const bt_cli *cli)
{
    return cli->out_given || !(cli->repeat_given || cli->stats || cli->json);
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
    progress pg;
    progress_start(&pg, cli, src->conn ? "remote render" : "render", cli->repeat);
    bt_frame f = {0};
    render_info info = {0};
    double t0 = bt_now_ms();
    unsigned done = 0;
    while (done < cli->repeat && !stop_sig) {
        if (render_one(src, s, &f, &info, err) != 0) {
            progress_end(&pg);
            if (stop_sig)
                break; /* the wait was interrupted: not a failure of the server */
            say("render failed: %s", err);
            release_frame(src, &f);
            free(times);
            return BT_EXIT_RUNTIME;
        }
        times[done++] = info.ms;
        progress_step(&pg, done);
    }
    double wall = bt_now_ms() - t0;
    progress_end(&pg);

    int rc = BT_EXIT_OK;
    const char *wrote = NULL;
    if (done == 0) {
        rc = stop_status(); /* nothing rendered, nothing to say */
    } else {
        if (!stop_sig && writes_file(cli)) {
            if (write_frame(cli, cli->out, &f, s, err) != 0) {
                if (!stop_sig)
                    say("%s", err);
                rc = BT_EXIT_RUNTIME;
            } else {
                wrote = cli->out;
            }
        }
        summary sm;
        summarise(&sm, times, done, cli->repeat, wall);
        if (cli->json) {
            json_render(cli, src, &sm, &f, &info, wrote);
        } else {
            if (cli->stats)
                print_stats(src, &f, &info);
            if (cli->repeat > 1)
                print_repeat(src, &sm);
        }
        if (stop_sig)
            rc = stop_status();
    }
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

/* A frame of an orbit failed: says why and gives the exit status, unless a
 * signal made it fail (the loop then stops on stop_sig, quietly). */
static int frame_failed(progress *pg, const char *fmt, const char *msg)
{
    if (stop_sig)
        return BT_EXIT_OK;
    progress_end(pg);
    say(fmt, msg);
    return BT_EXIT_RUNTIME;
}

static int cmd_orbit(const bt_cli *cli, source *src)
{
    char err[BT_ERR_LEN];
    if (check_scene(&cli->scene, src->conn != NULL) != 0)
        return BT_EXIT_USAGE;
    /* A .gif grows in a temporary and replaces the old file only when it is
     * whole; a sequence is a file per frame, each written whole, so the
     * frames written before an error or a signal stay. */
    bt_anim *anim = NULL;
    if (bt_image_is_gif(cli->out)) {
        anim = bt_anim_open(cli->out, cli->scene.cam.width, cli->scene.cam.height,
                            BT_CLI_ORBIT_FPS, err);
        if (!anim) {
            say("cannot write %s", err);
            return BT_EXIT_RUNTIME;
        }
    }
    progress pg;
    progress_start(&pg, cli, "orbit", cli->orbit);
    double t0 = bt_now_ms();
    int rc = BT_EXIT_OK;
    unsigned done = 0;
    bt_frame f = {0};
    char first[PATH_MAX] = "", last[PATH_MAX] = "";
    for (unsigned k = 0; k < cli->orbit && rc == BT_EXIT_OK && !stop_sig; k++) {
        bt_scene s = cli->scene;
        s.cam.eye = orbit_eye(&cli->scene, k, cli->orbit);
        render_info info;
        if (render_one(src, &s, &f, &info, err) != 0) {
            rc = frame_failed(&pg, "orbit: render failed: %s", err);
        } else if (anim) {
            if (bt_anim_frame(anim, f.rgb, err) != 0)
                rc = frame_failed(&pg, "cannot write %s", err);
            else
                done++;
        } else {
            char path[PATH_MAX];
            if (frame_path(path, sizeof path, cli->out, k, cli->orbit) != 0) {
                rc = frame_failed(&pg, "cannot write %s: path too long", cli->out);
            } else if (write_frame(cli, path, &f, &s, err) != 0) {
                rc = frame_failed(&pg, "%s", err);
            } else {
                done++;
                if (!first[0])
                    snprintf(first, sizeof first, "%s", path);
                snprintf(last, sizeof last, "%s", path);
            }
        }
        progress_step(&pg, done);
    }
    release_frame(src, &f);
    progress_end(&pg);
    if (anim) {
        if (rc == BT_EXIT_OK && !stop_sig) {
            if (bt_anim_close(anim, err) != 0) {
                if (!stop_sig)
                    say("cannot write %s", err);
                rc = BT_EXIT_RUNTIME;
            }
        } else {
            bt_anim_abort(anim); /* the old file, if any, stays as it was */
        }
    }
    if (stop_sig) {
        if (anim)
            fprintf(stderr, "%s: orbit interrupted after %u of %u frames: %s not written%s\n",
                    prog, done, cli->orbit, cli->out, " (a file there is left as it was)");
        else if (done)
            fprintf(stderr, "%s: orbit interrupted: kept %u of %u frames, %s .. %s\n", prog, done,
                    cli->orbit, first, last);
        else
            fprintf(stderr, "%s: orbit interrupted before the first frame\n", prog);
        return stop_status();
    }
    if (rc != BT_EXIT_OK && !anim && done)
        fprintf(stderr, "%s: orbit: kept the %u frames written before the error, %s .. %s\n",
                prog, done, first, last);
    if (rc == BT_EXIT_OK && !cli->quiet)
        printf("orbit: %u frames to %s%s in %.1f ms\n", cli->orbit, cli->out,
               anim ? "" : " (numbered)", bt_now_ms() - t0);
    return rc;
}

/* Sleeps ms, or less when a signal stops the run. */
static void nap(double ms)
{
    double end = bt_now_ms() + ms;
    while (!stop_sig) {
        double left = end - bt_now_ms();
        if (left <= 0)
            break;
        struct timespec ts = {(time_t)(left / 1e3), (long)(fmod(left, 1e3) * 1e6)};
        nanosleep(&ts, NULL); /* EINTR: look at stop_sig again */
    }
}

/* --watch: one render per scene generation.  The wait is held by the server
 * (no polling); it is bounded only so a signal that lands between two calls
 * is noticed within a second.  When the connection goes (the server
 * restarted, a network cut), it connects again with a growing pause (0.25 s
 * doubling to 8 s), says so, and renders the new server's scene at once.
 * The first connection is main's: a server that was never there is an
 * error, not something to wait for. */
#define WATCH_BACKOFF_FIRST_MS 250.0
#define WATCH_BACKOFF_MAX_MS 8000.0

static int cmd_watch(const bt_cli *cli, source *src)
{
    int chunk = 1000;
    if (cli->timeout_ms > 0 && cli->timeout_ms < 2 * chunk)
        chunk = cli->timeout_ms / 2 > 0 ? cli->timeout_ms / 2 : 1;

    char err[BT_ERR_LEN];
    uint32_t known = 0;
    int have = 0, rc = BT_EXIT_OK;
    bt_frame f = {0};
    while (!stop_sig) {
        if (!src->conn) { /* lost: connect again */
            double pause = WATCH_BACKOFF_FIRST_MS;
            while (!stop_sig) {
                fprintf(stderr, "%s: watch: reconnecting to %s in %.2f s\n", prog, cli->host,
                        pause / 1e3);
                nap(pause);
                if (stop_sig)
                    break;
                src->conn =
                    bt_conn_open_token(cli->host, cli->timeout_ms, src->token, src->token_len, err);
                if (src->conn)
                    break;
                fprintf(stderr, "%s: watch: %s: %s\n", prog, cli->host, err);
                pause = pause * 2 > WATCH_BACKOFF_MAX_MS ? WATCH_BACKOFF_MAX_MS : pause * 2;
            }
            if (!src->conn)
                break;
            fprintf(stderr, "%s: watch: reconnected to %s\n", prog, cli->host);
            bt_frame_free(&f); /* the new connection knows nothing of it */
            have = 0;
        }
        int lost = 0;
        if (have) {
            uint32_t gen;
            int w = bt_conn_wait_scene(src->conn, known, chunk, &gen, err);
            if (stop_sig)
                break;
            if (w < 0) {
                lost = !bt_conn_alive(src->conn);
                if (!lost) {
                    say("watch: %s", err);
                    rc = BT_EXIT_RUNTIME;
                    break;
                }
            } else if (w == 0) {
                continue;
            }
        }
        render_info info;
        if (!lost && render_one(src, NULL, &f, &info, err) != 0) {
            if (stop_sig)
                break;
            lost = !bt_conn_alive(src->conn);
            if (!lost) {
                say("watch: render failed: %s", err);
                rc = BT_EXIT_RUNTIME;
                break;
            }
        }
        if (lost) {
            fprintf(stderr, "%s: watch: lost the server: %s\n", prog, err);
            bt_conn_close(src->conn);
            src->conn = NULL;
            continue;
        }
        if (write_frame(cli, cli->out, &f, NULL, err) != 0) {
            if (!stop_sig) {
                say("watch: %s", err);
                rc = BT_EXIT_RUNTIME;
            }
            break;
        }
        /* The frame's own generation, not the one the wait reported: a change
         * that raced the render is then still waited for, not skipped. */
        known = info.rs.generation;
        have = 1;
        if (!cli->quiet) {
            printf("generation %u: wrote %s (%.1f ms)\n", known, cli->out, info.ms);
            fflush(stdout);
        }
    }
    bt_frame_free(&f); /* a server's frame: f's own planes */
    if (rc == BT_EXIT_OK && !cli->quiet)
        fprintf(stderr, "%s: watch stopped\n", prog);
    return stop_sig ? stop_status() : rc;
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
    if (!cli->quiet)
        printf("scene set: generation %u\n", gen);
    return BT_EXIT_OK;
}

/* stats --json: the "name value" lines as one object of integers. */
static void json_counters(const char *text)
{
    const char *sep = "";
    fputc('{', stdout);
    for (const char *p = text; *p;) {
        size_t len = strcspn(p, "\n");
        char name[128];
        unsigned long long v;
        char line[256];
        snprintf(line, sizeof line, "%.*s", (int)len, p);
        if (sscanf(line, "%127s %llu", name, &v) == 2) {
            printf("%s", sep);
            json_string(stdout, name);
            printf(": %llu", v);
            sep = ", ";
        }
        p += len;
        if (*p == '\n')
            p++;
    }
    fputs("}\n", stdout);
}

/* scene get --json: the generation, the flags line and the scene itself. */
static void json_scene(const bt_scene *s, uint32_t gen)
{
    char *flags = NULL;
    size_t len = 0;
    FILE *m = open_memstream(&flags, &len);
    if (m) {
        bt_cli_print_scene(m, s);
        fclose(m);
    }
    if (flags && len && flags[len - 1] == '\n')
        flags[len - 1] = '\0';
    printf("{\"generation\": %u, \"flags\": ", gen);
    json_string(stdout, flags ? flags : "");
    fputs(", \"scene\": ", stdout);
    bt_cli_print_scene_json(stdout, s);
    fputs("}\n", stdout);
    free(flags);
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
        if (!cli->quiet)
            printf("pong from %s in %.3f ms\n", cli->host, bt_now_ms() - t0);
        return BT_EXIT_OK;
    }
    case BT_CMD_STATS: {
        char text[8192];
        if (bt_conn_stats(c, text, sizeof text, err) != 0) {
            say("stats: %s", err);
            return BT_EXIT_RUNTIME;
        }
        if (cli->json) {
            json_counters(text);
            return BT_EXIT_OK;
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
        if (cli->json) {
            json_scene(&s, gen);
            return BT_EXIT_OK;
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

/* The token for a protected server into src: from --token-file, else from
 * $BT_TOKEN (so the secret stays off the command line).  BT_EXIT_OK, or the
 * exit code: a file that cannot be opened is I/O (1); one that can, but
 * does not hold a token, a bad value (2). */
static int read_token(const bt_cli *cli, source *src)
{
    char err[BT_ERR_LEN];
    src->token_len = 0;
    if (!cli->token_file) {
        const char *env = getenv("BT_TOKEN");
        size_t n = env ? strlen(env) : 0;
        if (n > BT_MAX_TOKEN) {
            fprintf(stderr, "%s: BT_TOKEN is longer than %u bytes\n", prog, BT_MAX_TOKEN);
            return BT_EXIT_RUNTIME;
        }
        memcpy(src->token, env ? env : "", n);
        src->token_len = n;
        return BT_EXIT_OK;
    }
    int probe = open(cli->token_file, O_RDONLY | O_CLOEXEC);
    if (probe < 0) {
        fprintf(stderr, "%s: --token-file: cannot open '%s': %s\n", prog, cli->token_file,
                strerror(errno));
        return BT_EXIT_RUNTIME;
    }
    close(probe);
    if (bt_token_read(cli->token_file, src->token, &src->token_len, NULL, err) != 0) {
        fprintf(stderr, "%s: --token-file: %s\n", prog, err);
        return BT_EXIT_USAGE;
    }
    return BT_EXIT_OK;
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
        if (cli.io_error)
            return BT_EXIT_RUNTIME;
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

    catch_stops();
    source src = {.conn = NULL};
    bt_renderer_init(&src.rd);
    /* the float planes: for EXR, alpha and the sRGB encoding (image.h) */
    if (cli.alpha || cli.srgb || (cli.out && bt_image_is_exr(cli.out)))
        src.rd.planes = BT_FRAME_LINEAR;
    if (cli.host) {
        int rc = read_token(&cli, &src);
        if (rc != BT_EXIT_OK)
            return rc;
    }
    if (cli.host) {
        src.conn = bt_conn_open_token(cli.host, cli.timeout_ms, src.token, src.token_len, err);
        if (!cli.watch) { /* --watch keeps it to connect again */
            explicit_bzero(src.token, sizeof src.token);
            src.token_len = 0;
        }
        if (!src.conn) {
            fprintf(stderr, "%s: %s: %s\n", prog, cli.host, err);
            return stop_sig ? stop_status() : BT_EXIT_RUNTIME;
        }
        /* what the file keeps (the float planes, and Z in an .exr) comes
           from the server's shading as in process */
        int exr = cli.out && bt_image_is_exr(cli.out);
        if (cli.depth || exr)
            src.want |= BT_WANT_DEPTH;
        if (src.rd.planes & BT_FRAME_LINEAR)
            src.want |= BT_WANT_LINEAR;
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
    if (stop_sig) {
        bt_image_drop_temps(); /* none should be left; this makes sure */
        fflush(stdout); /* the summary before this line */
        if (!cli.quiet)
            fprintf(stderr, "%s: stopped by %s\n", prog, stop_sig == SIGINT ? "SIGINT" : "SIGTERM");
        rc = stop_status();
    }
    return rc;
}
