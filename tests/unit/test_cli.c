/* test_cli.c - btclient as a user meets it: the built binary, run with flags.
 *
 * The binary comes from $BT_BIN (the Makefile's `test` target exports the
 * absolute bin directory), else "bin".  Images are inspected with iinfo
 * (openimageio-tools), so these tests check what a reader of the file sees.
 * They only need a render method that produces a frame of the right size:
 * correctness of the pictures is the renderer tests' business.
 */
#define _GNU_SOURCE /* posix_openpt, ptsname */
#include <criterion/criterion.h>
#include <math.h>

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/mount.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "proto/proto.h"
#include "tests/lib/srvutil.h"

#define OUT_CAP 65536
#define MAX_ARGS 64

/* What one run of a program gave: exit status (-1 if it did not exit) and
 * its stdout and stderr, interleaved. */
typedef struct run_result {
    int status;
    char out[OUT_CAP];
} run_result;

static char workdir[] = "/tmp/bt-test-cli-XXXXXX";
static int same_file(const char *a, const char *b);
static int exists(const char *path);

static void setup(void)
{
    cr_assert_not_null(mkdtemp(workdir), "mkdtemp: %s", strerror(errno));
}

static void remove_tree(const char *dir)
{
    DIR *d = opendir(dir);
    if (!d)
        return;
    struct dirent *e;
    char p[4096];
    while ((e = readdir(d)) != NULL) {
        if (strcmp(e->d_name, ".") == 0 || strcmp(e->d_name, "..") == 0)
            continue;
        snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
        unlink(p);
    }
    closedir(d);
    rmdir(dir);
}

static void teardown(void)
{
    char disk[4200];
    snprintf(disk, sizeof disk, "%s/disk", workdir);
    umount2(disk, MNT_DETACH); /* the full-disk tests' tmpfs, if a test left it */
    remove_tree(disk);
    remove_tree(workdir);
}

static const char *bin_dir(void)
{
    const char *b = getenv("BT_BIN");
    return b && *b ? b : "bin";
}

/* Runs argv (argv[0] a program on PATH, or a path) in cwd, NULL-terminated. */
static void run_argv(run_result *r, const char *cwd, char *const argv[])
{
    int fd[2];
    cr_assert_eq(pipe(fd), 0, "pipe: %s", strerror(errno));
    pid_t pid = fork();
    cr_assert_neq(pid, -1, "fork: %s", strerror(errno));
    if (pid == 0) {
        dup2(fd[1], STDOUT_FILENO);
        dup2(fd[1], STDERR_FILENO);
        close(fd[0]);
        close(fd[1]);
        int null = open("/dev/null", O_RDONLY);
        if (null >= 0)
            dup2(null, STDIN_FILENO);
        if (cwd && chdir(cwd) != 0)
            _exit(126);
        execvp(argv[0], argv);
        fprintf(stderr, "exec %s: %s\n", argv[0], strerror(errno));
        _exit(127);
    }
    close(fd[1]);
    size_t n = 0;
    ssize_t k;
    while ((k = read(fd[0], r->out + n, OUT_CAP - 1 - n)) > 0 || (k < 0 && errno == EINTR))
        if (k > 0)
            n += (size_t)k;
    r->out[n] = '\0';
    close(fd[0]);
    int st;
    while (waitpid(pid, &st, 0) < 0 && errno == EINTR)
        ;
    r->status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

/* argv of btclient (in prog[4096]) and the flags in ap up to a NULL. */
static void btclient_argv(char *argv[MAX_ARGS], char *prog, va_list ap)
{
    snprintf(prog, 4096, "%s/btclient", bin_dir());
    argv[0] = prog;
    int n = 1;
    const char *a;
    while ((a = va_arg(ap, const char *)) != NULL && n < MAX_ARGS - 1)
        argv[n++] = (char *)a;
    argv[n] = NULL;
}

/* btclient with the given flags (NULL-terminated), run in the work dir. */
static void btclient(run_result *r, ...)
{
    char prog[4096], *argv[MAX_ARGS];
    va_list ap;
    va_start(ap, r);
    btclient_argv(argv, prog, ap);
    va_end(ap);
    run_argv(r, workdir, argv);
}

static char *in_work(const char *name)
{
    static char p[8][4096];
    static int next;
    char *s = p[next++ % 8];
    snprintf(s, sizeof p[0], "%s/%s", workdir, name);
    return s;
}

/* Width, height and channel list of an image as iinfo reports them. */
static void image_info(const char *path, int *w, int *h, char *channels, size_t cap)
{
    static run_result r;
    char *argv[] = {"iinfo", "-v", (char *)path, NULL};
    run_argv(&r, NULL, argv);
    cr_assert_eq(r.status, 0, "iinfo %s failed: %s", path, r.out);
    const char *colon = strstr(r.out, " : ");
    cr_assert_not_null(colon, "unexpected iinfo output: %s", r.out);
    cr_assert_eq(sscanf(colon + 3, "%d x %d", w, h), 2, "unexpected iinfo output: %s", r.out);
    const char *cl = strstr(r.out, "channel list: ");
    cr_assert_not_null(cl, "no channel list in: %s", r.out);
    cl += strlen("channel list: ");
    size_t len = strcspn(cl, "\n");
    snprintf(channels, cap, "%.*s", (int)len, cl);
}

/* A usage error: status 2 and the message names what was wrong. */
#define expect_usage(needle, ...)                                                                  \
    do {                                                                                           \
        static run_result r_;                                                                      \
        btclient(&r_, __VA_ARGS__, NULL);                                                          \
        cr_expect_eq(r_.status, 2, "exit status %d, want 2; output:\n%s", r_.status, r_.out);      \
        cr_expect_not_null(strstr(r_.out, needle), "message does not mention '%s':\n%s", needle,   \
                           r_.out);                                                                \
    } while (0)

TestSuite(cli, .init = setup, .fini = teardown, .timeout = 120);

/* ---- usage errors ---------------------------------------------------------- */

/* Each group stays small: every run loads OpenImageIO's ~260 shared
 * libraries, which takes a second or more on a loaded machine. */

Test(cli, invalid_fov_and_size_exit_2_naming_the_field)
{
    expect_usage("fov", "--fov", "0");
    expect_usage("fov", "--fov", "180");
    expect_usage("width", "--size", "0x5");
    expect_usage("height", "--size", "5x0");
    expect_usage("size", "--size", "16384x16384");
}

Test(cli, invalid_vectors_and_radii_exit_2_naming_the_field)
{
    expect_usage("up", "--up", "0,0,0");
    expect_usage("up", "--up", "0,8,-6"); /* parallel to the view */
    expect_usage("axis", "--axis", "0,0,0");
    expect_usage("target", "--target", "0,-8,6"); /* the eye itself */
    expect_usage("minor radius", "--torus", "3,0");
    expect_usage("major radius", "--torus", "-3,0.5");
}

Test(cli, malformed_vectors_exit_2_naming_the_flag)
{
    expect_usage("--eye", "--eye", "1,2");
    expect_usage("--eye", "--eye", "1,2,3,4");
    expect_usage("--eye", "--eye", "1,2,3x");
    expect_usage("--eye", "--eye", " 1,2,3");
    expect_usage("--eye", "--eye", "1,,3");
    expect_usage("--light", "--light", "nan,0,1");
}

Test(cli, malformed_numbers_exit_2_naming_the_flag)
{
    expect_usage("--fov", "--fov", "abc");
    expect_usage("--fov", "--fov", "inf");
    expect_usage("--fov", "--fov", "1e999");
    expect_usage("--fov", "--fov", "");
    expect_usage("--torus", "--torus", "3");
}

Test(cli, malformed_sizes_exit_2_naming_the_flag)
{
    expect_usage("--size", "--size", "10x-5");
    expect_usage("--size", "--size", "-10x5");
    expect_usage("--size", "--size", "10x");
    expect_usage("--size", "--size", "10x5px");
    expect_usage("--size", "--size", "99999999999x5");
}

Test(cli, malformed_colors_and_names_exit_2_naming_the_flag)
{
    expect_usage("--color", "--color", "1,2,256");
    expect_usage("--color", "--color", "1,2,-3");
    expect_usage("--color", "--color", "1.5,2,3");
    expect_usage("--method", "--method", "nope");
    expect_usage("--policy", "--policy", "nearest");
}

Test(cli, malformed_counts_and_switches_exit_2_naming_the_flag)
{
    expect_usage("--repeat", "--repeat", "0");
    expect_usage("--repeat", "--repeat", "3x");
    expect_usage("--timeout", "--timeout", "-1");
    expect_usage("--fov", "--fov");       /* value missing at the end */
    expect_usage("--stats", "--stats=1"); /* a switch takes no value */
}

Test(cli, unknown_flags_and_commands_exit_2)
{
    expect_usage("--bogus", "--bogus");
    expect_usage("--bogus", "--bogus=3");
    expect_usage("-x", "-x");
    expect_usage("frobnicate", "frobnicate");
    expect_usage("scene", "scene", "list");
}

Test(cli, unknown_image_formats_exit_2)
{
    expect_usage("unknown image format", "-o", "x.bmp");
    expect_usage("unknown image format", "-o", "noextension");
}

Test(cli, server_only_requests_without_host_exit_2)
{
    expect_usage("--host", "ping");
    expect_usage("--host", "scene", "get");
    expect_usage("--host", "--current");
    expect_usage("--host", "--watch");
}

Test(cli, flags_that_do_not_go_together_exit_2)
{
    expect_usage("--fov", "--host", "127.0.0.1:1", "--current", "--fov", "30");
    expect_usage("--repeat", "--host", "127.0.0.1:1", "--watch", "--repeat", "3");
    expect_usage("--eye", "--host", "127.0.0.1:1", "ping", "--eye", "1,2,3");
    expect_usage("-o", "--host", "127.0.0.1:1", "stats", "-o", "x.png");
    expect_usage("scene set", "--host", "127.0.0.1:1", "scene", "set");
}

/* ---- help and version ------------------------------------------------------ */

Test(cli, help_exits_0_and_documents_every_flag)
{
    static const char *const flags[] = {
        "--scene",  "--sphere", "--plane", "docs/SCENE.md",
        "--size",   "--eye",   "--target", "--up",   "--fov",     "--torus",  "--center",
        "--axis",   "--light", "--color",  "--method", "--policy", "-o",      "--repeat",
        "--stats",  "--host",  "--timeout", "--depth", "--current", "--watch", "--help",
        "--version", "ping",   "stats",    "scene get", "scene set", "backtrace", "paper",
        "analytic", "march",   ".png",     ".tif",   ".jpg",      ".ppm",     ".exr",
        "constgrid", "iterative", "hybrid", "--orbit", ".gif", "--json", "--quiet",
        "Exit status", "130",
    };
    static run_result r;
    btclient(&r, "--help", NULL);
    cr_assert_eq(r.status, 0, "--help exited %d:\n%s", r.status, r.out);
    for (size_t i = 0; i < sizeof flags / sizeof flags[0]; i++)
        cr_expect_not_null(strstr(r.out, flags[i]), "--help does not mention '%s'", flags[i]);
    btclient(&r, "-h", NULL);
    cr_expect_eq(r.status, 0);
}

Test(cli, version_exits_0)
{
    static run_result r;
    btclient(&r, "--version", NULL);
    cr_expect_eq(r.status, 0, "--version exited %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "btclient"), "%s", r.out);
}

/* ---- rendering and files --------------------------------------------------- */

static void expect_image(const char *name, int w, int h, const char *channels)
{
    static run_result r;
    char size[32];
    snprintf(size, sizeof size, "%dx%d", w, h);
    const char *path = in_work(name);
    btclient(&r, "--method", "analytic", "--size", size, "-o", path, NULL);
    cr_assert_eq(r.status, 0, "%s: exit %d:\n%s", name, r.status, r.out);
    int gw = 0, gh = 0;
    char ch[256];
    image_info(path, &gw, &gh, ch, sizeof ch);
    cr_expect_eq(gw, w, "%s: width %d, want %d", name, gw, w);
    cr_expect_eq(gh, h, "%s: height %d, want %d", name, gh, h);
    cr_expect_str_eq(ch, channels, "%s: channels '%s', want '%s'", name, ch, channels);
}

Test(cli, writes_png) { expect_image("a.png", 64, 48, "R, G, B"); }
Test(cli, writes_tif) { expect_image("a.tif", 50, 30, "R, G, B"); }
Test(cli, writes_jpg) { expect_image("a.jpg", 40, 20, "R, G, B"); }
Test(cli, writes_ppm) { expect_image("a.ppm", 33, 17, "R, G, B"); }
Test(cli, writes_exr_with_depth_as_z)
{
    expect_image("a.exr", 64, 36, "R (half), G (half), B (half), A (half), Z (float)");
}

static int same_file(const char *a, const char *b);

/* The EXR of an anti-aliased frame: half R, G, B, A and a float Z; the
 * colours are the shading's own values (not 8-bit steps), premultiplied by
 * a coverage that is fractional on the edges; the background has A = 0
 * and Z = 1e10; the camera and the scene travel as attributes. */
Test(cli, exr_is_compositing_grade)
{
    static run_result r;
    const char *path = in_work("aa.exr");
    btclient(&r, "--size", "32x20", "--aa", "4", "--eye", "0,-7,4", "-o", path, NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    char *info[] = {"iinfo", "-v", (char *)path, NULL};
    run_argv(&r, NULL, info);
    cr_assert_eq(r.status, 0, "iinfo: %s", r.out);
    static const char *const want[] = {"R (half), G (half), B (half), A (half), Z (float)",
                                       "worldToCamera:", "worldToNDC:", "chromaticities: 0.64",
                                       "backtrace:scene: \"btclient --size 32x20", "--aa 4"};
    for (size_t k = 0; k < sizeof want / sizeof want[0]; k++)
        cr_expect_not_null(strstr(r.out, want[k]), "no '%s' in:\n%s", want[k], r.out);
    char *dump[] = {"oiiotool", "--dumpdata", (char *)path, NULL};
    run_argv(&r, NULL, dump);
    cr_assert_eq(r.status, 0, "oiiotool: %s", r.out);
    int pixels = 0, edge = 0, unquantised = 0, background = 0;
    for (const char *p = strstr(r.out, "Pixel ("); p; p = strstr(p + 1, "Pixel (")) {
        double c[5];
        const char *colon = strchr(p, ':');
        cr_assert_not_null(colon);
        cr_assert_eq(sscanf(colon + 1, "%lf %lf %lf %lf %lf", &c[0], &c[1], &c[2], &c[3], &c[4]), 5,
                     "bad line: %.80s", p);
        pixels++;
        for (int k = 0; k < 3; k++) {
            cr_expect_leq(c[k], c[3] + 1e-3, "colour %g over the coverage %g", c[k], c[3]);
            double v = c[k] * 255.0;
            unquantised += c[3] == 1.0 && fabs(v - floor(v + 0.5)) > 0.05;
        }
        edge += c[3] > 0.0 && c[3] < 1.0;
        if (c[3] == 0.0) {
            background++;
            cr_expect_eq(c[4], 1e10, "background Z %g", c[4]);
        }
    }
    cr_assert_eq(pixels, 32 * 20);
    cr_expect_gt(edge, 10, "%d edge pixels with a fractional A", edge);
    cr_expect_gt(unquantised, 10, "%d channels off the 8-bit steps", unquantised);
    cr_expect_gt(background, 10, "%d background pixels", background);
}

/* --alpha: RGBA PNG and TIFF; formats without alpha refuse it.  The 8-bit
 * files say what their numbers are: linear by default, sRGB with --srgb. */
Test(cli, alpha_and_colour_labels)
{
    expect_usage("cannot hold alpha", "--alpha", "-o", in_work("x.jpg"));
    expect_usage("cannot hold alpha", "--alpha", "-o", in_work("x.ppm"));
    static run_result r;
    static const char *const files[] = {"a.png", "a.tif"};
    for (int k = 0; k < 2; k++) {
        const char *path = in_work(files[k]);
        btclient(&r, "--size", "40x24", "--aa", "2", "--alpha", "-o", path, NULL);
        cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
        int w, h;
        char ch[64];
        image_info(path, &w, &h, ch, sizeof ch);
        cr_expect_str_eq(ch, "R, G, B, A", "%s: channels %s", files[k], ch);
    }
    char *lin[] = {"iinfo", "-v", (char *)in_work("a.png"), NULL};
    run_argv(&r, NULL, lin);
    cr_expect_not_null(strstr(r.out, "oiio:Gamma: 1"), "linear PNG: %s", r.out);
    char *icc[] = {"iinfo", "-v", (char *)in_work("a.tif"), NULL};
    run_argv(&r, NULL, icc);
    cr_expect_not_null(strstr(r.out, "backtrace linear sRGB primaries"), "linear TIFF: %s", r.out);
    btclient(&r, "--size", "40x24", "--srgb", "-o", in_work("s.png"), NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    char *srgb[] = {"iinfo", "-v", (char *)in_work("s.png"), NULL};
    run_argv(&r, NULL, srgb);
    cr_expect_not_null(strstr(r.out, "oiio:ColorSpace: \"sRGB\""), "sRGB PNG: %s", r.out);
    /* an sRGB TIFF (with and without alpha) is a TIFF a reader opens, and
     * carries an sRGB profile: OpenImageIO 2.4 wrote one whose header
     * pointed at its Exif directory when it went through our temporary */
    static const char *const stiff[] = {"s.tif", "sa.tif"};
    for (int k = 0; k < 2; k++) {
        btclient(&r, "--size", "40x24", "--srgb", k ? "--alpha" : "--quiet", "-o",
                 in_work(stiff[k]), NULL);
        cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
        char *tinfo[] = {"iinfo", "-v", (char *)in_work(stiff[k]), NULL};
        run_argv(&r, NULL, tinfo);
        cr_expect_eq(r.status, 0, "%s unreadable: %s", stiff[k], r.out);
        cr_expect_not_null(strstr(r.out, "40 x   24"), "%s: %s", stiff[k], r.out);
        cr_expect_not_null(strstr(r.out, "profile_description: \"backtrace sRGB\""), "%s: %s",
                           stiff[k], r.out);
    }
    /* the default bytes are the linear ones of before: --aa 1 PNG equals
     * the frame's RGB8 (a PPM carries the same bytes) */
    btclient(&r, "--size", "40x24", "-o", in_work("d.png"), NULL);
    btclient(&r, "--size", "40x24", "--srgb", "-o", in_work("d2.png"), NULL);
    cr_expect(!same_file(in_work("d.png"), in_work("d2.png")), "--srgb changed nothing");
}

Test(cli, negative_values_parse)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "32x24", "--eye", "-3,2,-1", "--target",
             "-0.5,0,-0", "--light", "-1e1,-2,3", "--center", "-0.25,0,0", "-o", in_work("neg.png"),
             NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    btclient(&r, "--method=analytic", "--size=32x24", "--eye=-3,2,-1", "-o", in_work("neg2.png"),
             NULL);
    cr_expect_eq(r.status, 0, "--flag=value form: exit %d:\n%s", r.status, r.out);
}

Test(cli, default_output_is_torus_png)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "40x30", NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    int w, h;
    char ch[256];
    image_info(in_work("torus.png"), &w, &h, ch, sizeof ch);
    cr_expect_eq(w, 40);
    cr_expect_eq(h, 30);
}

Test(cli, leaves_no_temporary_file_behind)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "20x10", "-o", in_work("only.png"), NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    DIR *d = opendir(workdir);
    cr_assert_not_null(d);
    struct dirent *e;
    int files = 0;
    while ((e = readdir(d)) != NULL)
        if (e->d_name[0] != '.' || strstr(e->d_name, ".tmp-")) {
            files++;
            cr_expect_str_eq(e->d_name, "only.png", "stray file '%s'", e->d_name);
        }
    closedir(d);
    cr_expect_eq(files, 1);
}

Test(cli, unwritable_output_exits_1)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "20x10", "-o", in_work("missing/dir/x.png"),
             NULL);
    cr_expect_eq(r.status, 1, "exit %d:\n%s", r.status, r.out);
    /* the path the user gave and errno's text; not the temporary's name */
    char want[4200];
    snprintf(want, sizeof want, "cannot write %s: No such file or directory",
             in_work("missing/dir/x.png"));
    cr_expect_not_null(strstr(r.out, want), "want '%s' in:\n%s", want, r.out);
    cr_expect_null(strstr(r.out, ".tmp-"), "names the temporary:\n%s", r.out);
    btclient(&r, "--method", "analytic", "--size", "20x10", "--orbit", "2", "-o",
             in_work("missing/dir/x.gif"), NULL);
    cr_expect_eq(r.status, 1, "gif: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "x.gif: No such file or directory"), "%s", r.out);
}

/* One rule: 2 for usage and bad values (a port too), 1 for run-time and I/O. */
Test(cli, exit_status_rule)
{
    expect_usage("port must be 1..65535", "--host", "127.0.0.1:99999", "ping");
    expect_usage("port must be 1..65535", "--host", "127.0.0.1:0", "ping");
    expect_usage("port must be 1..65535", "--host", "localhost:http", "ping");
    expect_usage("--host", "--host", "", "ping");
    expect_usage("--json", "--host", "127.0.0.1:1", "--json", "ping");
    static run_result r;
    btclient(&r, "--host", "127.0.0.1:1", "--token-file", in_work("no-such-token"), "ping", NULL);
    cr_expect_eq(r.status, 1, "missing token file: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "No such file or directory"), "%s", r.out);
    const char *empty = in_work("empty-token");
    FILE *f = fopen(empty, "w");
    cr_assert_not_null(f);
    fclose(f);
    btclient(&r, "--host", "127.0.0.1:1", "--token-file", empty, "ping", NULL);
    cr_expect_eq(r.status, 2, "empty token file: exit %d:\n%s", r.status, r.out);
}

/* --repeat, --stats and --json measure: they write no file unless -o says where. */
Test(cli, benchmark_runs_write_no_file_without_o)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "32x24", "--repeat", "2", NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    btclient(&r, "--method", "analytic", "--size", "32x24", "--stats", NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    btclient(&r, "--method", "analytic", "--size", "32x24", "--json", NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect(!exists(in_work("torus.png")), "a benchmark run wrote ./torus.png");
    btclient(&r, "--method", "analytic", "--size", "32x24", "--repeat", "2", "-o",
             in_work("r.png"), NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect(exists(in_work("r.png")), "--repeat with -o wrote nothing");
    btclient(&r, "--method", "analytic", "--size", "32x24", NULL);
    cr_expect(exists(in_work("torus.png")), "a plain render writes the default file");
}

Test(cli, repeat_prints_min_median_max)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "32x24", "--repeat", "3", "-o",
             in_work("rep.png"), NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "x 3"), "%s", r.out);
    cr_expect_not_null(strstr(r.out, "min"), "%s", r.out);
    cr_expect_not_null(strstr(r.out, "median"), "%s", r.out);
    cr_expect_not_null(strstr(r.out, "max"), "%s", r.out);
    int w, h;
    char ch[256];
    image_info(in_work("rep.png"), &w, &h, ch, sizeof ch);
    cr_expect_eq(w, 32);
}

Test(cli, stats_prints_samples_and_covered)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "32x24", "--stats", "-o", in_work("st.png"),
             NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    unsigned long long samples = 0, covered = 0;
    const char *s = strstr(r.out, "samples ");
    const char *c = strstr(r.out, "covered ");
    cr_assert_not_null(s, "%s", r.out);
    cr_assert_not_null(c, "%s", r.out);
    cr_expect_eq(sscanf(s, "samples %llu", &samples), 1, "%s", r.out);
    cr_expect_eq(sscanf(c, "covered %llu", &covered), 1, "%s", r.out);
    cr_expect_leq(covered, 32ull * 24ull, "covered %llu of 768 pixels", covered);
}

/* ---- the network path, as far as it goes without a server ------------------ */

Test(cli, unreachable_server_exits_1_with_a_message)
{
    static run_result r;
    /* port 1 (tcpmux) is not served here: connect is refused at once */
    btclient(&r, "--host", "127.0.0.1:1", "--timeout", "2000", "ping", NULL);
    cr_expect_eq(r.status, 1, "exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "127.0.0.1:1"), "%s", r.out);
}

/* ---- scenes of several objects ---------------------------------------------- */

Test(cli, scene_file_renders)
{
    static run_result r;
    char path[4096];
    cr_assert_not_null(realpath("docs/chain.scene", path), "run from the repository root");
    const char *out = in_work("chain.png");
    btclient(&r, "--scene", path, "--size", "96x60", "-o", out, NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    int w = 0, h = 0;
    char ch[256];
    image_info(out, &w, &h, ch, sizeof ch);
    cr_expect(w == 96 && h == 60, "%dx%d", w, h);
}

Test(cli, scene_file_errors_name_the_line)
{
    const char *bad = in_work("bad.scene");
    FILE *f = fopen(bad, "w");
    cr_assert_not_null(f);
    fputs("# ok\ntorus 1,0.4\n  sphere 1,2,3 color 1,2,3\n", f);
    fclose(f);
    expect_usage("bad.scene:3: sphere: expected X,Y,Z,RADIUS", "--scene", bad);
    expect_usage("bad.scene:3: sphere", "--size", "8x8", "--scene", bad);
    expect_usage("--scene: given twice", "--scene", bad, "--scene", bad);
    /* a file that cannot be read is I/O, not usage: exit 1, with errno's text */
    static run_result r;
    btclient(&r, "--scene", in_work("missing.scene"), NULL);
    cr_expect_eq(r.status, 1, "missing scene file: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "missing.scene': No such file or directory"), "%s", r.out);
    btclient(&r, "--scene", workdir, NULL);
    cr_expect_eq(r.status, 1, "a directory: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "Is a directory"), "%s", r.out);
}

/* The file first, then the flags, whatever the order (as POV-Ray's INI). */
Test(cli, scene_file_then_flags_in_any_order)
{
    char path[4096];
    cr_assert_not_null(realpath("docs/chain.scene", path), "run from the repository root");
    static run_result r;
    btclient(&r, "--size", "96x60", "--fov", "30", "--scene", path, "-o", in_work("a.ppm"), NULL);
    cr_assert_eq(r.status, 0, "flags before --scene: exit %d:\n%s", r.status, r.out);
    btclient(&r, "--scene", path, "--size", "96x60", "--fov", "30", "-o", in_work("b.ppm"), NULL);
    cr_assert_eq(r.status, 0, "flags after --scene: exit %d:\n%s", r.status, r.out);
    btclient(&r, "--scene", path, "--size", "96x60", "-o", in_work("c.ppm"), NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    int w = 0, h = 0;
    char ch[256];
    image_info(in_work("a.ppm"), &w, &h, ch, sizeof ch);
    cr_expect(w == 96 && h == 60, "--size before --scene was overridden: %dx%d", w, h);
    cr_expect(same_file(in_work("a.ppm"), in_work("b.ppm")), "the order changed the picture");
    cr_expect(!same_file(in_work("a.ppm"), in_work("c.ppm")), "--fov before --scene was lost");
}

Test(cli, object_flags)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "48x32", "--torus", "3,0.5", "--torus",
             "1,0.3", "--center", "3,0,0", "--axis", "0,1,0", "--color", "10,20,30", "--sphere",
             "0,0,2,0.5", "--color", "255,0,0", "--plane", "0,0,-1,0,0,1", "-o",
             in_work("objs.png"), NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    expect_usage("--sphere: expected X,Y,Z,RADIUS", "--sphere", "1,2,3");
    expect_usage("--plane: expected X,Y,Z,NX,NY,NZ", "--plane", "1,2,3,4");
    expect_usage("(--sphere): sphere[0].radius", "--sphere", "1,2,3,-1");
}

Test(cli, seventeen_tori_refused)
{
    const char *argv[40];
    int n = 0;
    for (int k = 0; k < 17; k++) {
        argv[n++] = "--torus";
        argv[n++] = "1,0.2";
    }
    static run_result r;
    btclient(&r, argv[0], argv[1], argv[2], argv[3], argv[4], argv[5], argv[6], argv[7], argv[8],
             argv[9], argv[10], argv[11], argv[12], argv[13], argv[14], argv[15], argv[16],
             argv[17], argv[18], argv[19], argv[20], argv[21], argv[22], argv[23], argv[24],
             argv[25], argv[26], argv[27], argv[28], argv[29], argv[30], argv[31], argv[32],
             argv[33], NULL);
    cr_expect_eq(r.status, 2, "exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "--torus: torus: a scene holds at most 16 tori"), "%s", r.out);
}

/* A btserver with 2 workers on a free port (hostport "127.0.0.1:PORT"), and
 * the chain's scene file (path, absolute). */
static void chain_server(bt_srv *srv, char path[4096], char hostport[64])
{
    char err[BT_SRVUTIL_ERR];
    cr_assert_not_null(realpath("docs/chain.scene", path), "run from the repository root");
    const char *args[] = {"--workers", "2", "--no-modbus", NULL};
    cr_assert_eq(bt_srv_start(srv, args, 20000, err), 0, "btserver: %s", err);
    snprintf(hostport, 64, "127.0.0.1:%d", srv->port);
}

/* The same scene file through a btserver gives the same file, byte for byte
 * (PNG of identical pixels), and scene set/get carries the object list. */
Test(cli, scene_file_through_a_server, .timeout = 180)
{
    char path[4096], hostport[64];
    static bt_srv srv;
    chain_server(&srv, path, hostport);
    static run_result r;
    const char *local = in_work("local.ppm"), *remote = in_work("remote.ppm");
    btclient(&r, "--scene", path, "--size", "160x100", "-o", local, NULL);
    cr_expect_eq(r.status, 0, "in-process: exit %d:\n%s", r.status, r.out);
    btclient(&r, "--host", hostport, "--scene", path, "--size", "160x100", "-o", remote, NULL);
    cr_expect_eq(r.status, 0, "--host: exit %d:\n%s", r.status, r.out);
    char cmd[8400];
    snprintf(cmd, sizeof cmd, "cmp -s '%s' '%s'", local, remote);
    cr_expect_eq(system(cmd), 0, "the server's image differs from the in-process one");
    btclient(&r, "--host", hostport, "scene", "set", "--scene", path, NULL);
    cr_expect_eq(r.status, 0, "scene set: exit %d:\n%s", r.status, r.out);
    btclient(&r, "--host", hostport, "scene", "get", NULL);
    cr_expect_eq(r.status, 0);
    cr_expect_not_null(strstr(r.out, "--torus 1.5,0.4 --center 4,0,0 --axis 0,0,1"), "%s", r.out);
    cr_expect_not_null(strstr(r.out, "--plane 0,0,-2.6,0,0,1 --color 200,200,200"), "%s", r.out);
    bt_srv_stop(&srv, SIGTERM, 20000);
    bt_srv_cleanup(&srv);
}

/* What a file keeps of the shading through a btserver is what it keeps in
 * process: the EXR's half RGBA and float Z, the straight alpha of a PNG
 * and a TIFF, the sRGB bytes, for an anti-aliased chain and an aliased
 * torus.  Compared pixel for pixel with idiff at a tolerance of 0 (the
 * EXRs differ only in their DateTime). */
Test(cli, float_planes_through_a_server, .timeout = 180)
{
    char path[4096], hostport[64];
    static bt_srv srv;
    chain_server(&srv, path, hostport);
    static run_result r;
    static const struct { const char *file, *flag, *aa; int chain; } cases[] = {
        {"f.exr", NULL, "4", 1},      {"f1.exr", NULL, "1", 0},   {"fa.png", "--alpha", "4", 1},
        {"fa.tif", "--alpha", "2", 0}, {"fs.png", "--srgb", "4", 1},
    };
    for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        char local[4096], remote[4200];
        snprintf(local, sizeof local, "%s", in_work(cases[k].file));
        snprintf(remote, sizeof remote, "%.4000s.remote%s", local, strrchr(cases[k].file, '.'));
        /* the chain from its file, or the default torus */
        const char *sk = cases[k].chain ? "--scene" : "--method";
        const char *sv = cases[k].chain ? path : "backtrace";
        const char *flag = cases[k].flag ? cases[k].flag : "--quiet";
        btclient(&r, sk, sv, "--size", "96x60", "--aa", cases[k].aa, flag, "-o", local, NULL);
        cr_assert_eq(r.status, 0, "%s in process: exit %d:\n%s", cases[k].file, r.status, r.out);
        btclient(&r, "--host", hostport, sk, sv, "--size", "96x60", "--aa", cases[k].aa, flag,
                 "-o", remote, NULL);
        cr_assert_eq(r.status, 0, "%s --host: exit %d:\n%s", cases[k].file, r.status, r.out);
        char *diff[] = {"idiff", "-fail", "0", "-warn", "0", local, remote, NULL};
        run_argv(&r, NULL, diff);
        cr_expect_eq(r.status, 0, "%s: the server's file differs from the in-process one:\n%s",
                     cases[k].file, r.out);
    }
    /* and the EXR over the wire has its Z and its fractional coverage */
    char *info[] = {"iinfo", "-v", (char *)in_work("f.exr.remote.exr"), NULL};
    run_argv(&r, NULL, info);
    cr_expect_not_null(strstr(r.out, "A (half), Z (float)"), "%s", r.out);
    bt_srv_stop(&srv, SIGTERM, 20000);
    bt_srv_cleanup(&srv);
}

/* ---- --orbit ----------------------------------------------------------------- */

/* The bytes of a file (NULL if unreadable); *n its size.  Caller frees. */
static unsigned char *slurp(const char *path, size_t *n)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return NULL;
    unsigned char *b = malloc(1 << 22);
    *n = b ? fread(b, 1, 1 << 22, f) : 0;
    fclose(f);
    return b;
}

static int same_file(const char *a, const char *b)
{
    size_t na = 0, nb = 0;
    unsigned char *x = slurp(a, &na), *y = slurp(b, &nb);
    int same = x && y && na == nb && memcmp(x, y, na) == 0;
    free(x);
    free(y);
    return same;
}

static int exists(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0;
}

Test(cli, orbit_writes_an_animated_gif)
{
    static run_result r;
    const char *path = in_work("o.gif");
    btclient(&r, "--method", "analytic", "--size", "48x32", "--orbit", "5", "-o", path, NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "orbit: 5 frames"), "%s", r.out);
    char *argv[] = {"iinfo", "-v", (char *)path, NULL};
    run_argv(&r, NULL, argv);
    cr_assert_eq(r.status, 0, "iinfo: %s", r.out);
    cr_expect_not_null(strstr(r.out, "48 x   32"), "size: %s", r.out);
    cr_expect_not_null(strstr(r.out, "5 subimages"), "one subimage a frame: %s", r.out);
    cr_expect_not_null(strstr(r.out, "(20)"), "20 frames a second: %s", r.out);
}

/* Frame 0 is the scene as given; the eye then turns about the up axis, so a
 * torus tilted off that axis looks different in frame 1. */
Test(cli, orbit_writes_a_numbered_sequence)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "40x30", "--axis", "1,0,2", "--orbit", "3",
             "-o", in_work("s.png"), NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect(exists(in_work("s_000.png")) && exists(in_work("s_001.png")) &&
              exists(in_work("s_002.png")), "three numbered frames");
    cr_expect(!exists(in_work("s_003.png")) && !exists(in_work("s.png")));
    btclient(&r, "--method", "analytic", "--size", "40x30", "--axis", "1,0,2", "-o",
             in_work("plain.png"), NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect(same_file(in_work("s_000.png"), in_work("plain.png")), "frame 0 is the scene");
    cr_expect(!same_file(in_work("s_000.png"), in_work("s_001.png")), "frame 1 has moved");
    /* half a turn puts the eye at the mirror point through the target */
    btclient(&r, "--method", "analytic", "--size", "40x30", "--axis", "1,0,2", "--orbit", "2",
             "-o", in_work("h.png"), NULL);
    btclient(&r, "--method", "analytic", "--size", "40x30", "--axis", "1,0,2", "--eye", "0,8,6",
             "-o", in_work("mirror.png"), NULL);
    cr_expect(same_file(in_work("h_001.png"), in_work("mirror.png")),
              "frame 1 of 2 looks from (0,8,6)");
}

Test(cli, orbit_usage_errors_exit_2)
{
    expect_usage("--orbit", "--orbit", "0");
    expect_usage("--orbit", "--orbit", "2", "--repeat", "2");
    expect_usage("--orbit", "-o", "x.gif");
    expect_usage("--orbit", "--host", "127.0.0.1:1", "--current", "--orbit", "2");
}

/* Through a server: one frame at a time, the same frames as in-process (the
 * analytic method is per pixel, so tiling changes nothing); and a method
 * that refuses the scene comes back as the server's error, exit 1. */
/* Frame after frame from a server, each decoded over the last
 * (BT_WANT_OVER): the torus moves across the frame as the eye orbits, so
 * every frame lights pixels the last left black and leaves black some it
 * lit.  Each must match the in-process frame byte for byte. */
Test(cli, orbit_through_a_server_frame_after_frame, .timeout = 180)
{
    static bt_srv srv;
    char err[BT_SRVUTIL_ERR];
    const char *args[] = {"--workers", "2", "--no-modbus", NULL};
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "cannot start btserver: %s", err);
    char host[32];
    snprintf(host, sizeof host, "127.0.0.1:%d", srv.port);
    static run_result r;
    const char *view[] = {"--size", "240x150", "--axis", "1,0,2", "--target", "1.5,0,0",
                          "--orbit", "7"};
    btclient(&r, "--host", host, view[0], view[1], view[2], view[3], view[4], view[5], view[6],
             view[7], "-o", in_work("s.ppm"), NULL);
    cr_assert_eq(r.status, 0, "remote orbit: exit %d:\n%s", r.status, r.out);
    btclient(&r, view[0], view[1], view[2], view[3], view[4], view[5], view[6], view[7], "-o",
             in_work("t.ppm"), NULL);
    cr_assert_eq(r.status, 0, "local orbit: exit %d:\n%s", r.status, r.out);
    for (int k = 0; k < 7; k++) {
        char a[64], b[64];
        snprintf(a, sizeof a, "s_%03d.ppm", k);
        snprintf(b, sizeof b, "t_%03d.ppm", k);
        char pa[4096];
        snprintf(pa, sizeof pa, "%s", in_work(a));
        cr_expect(same_file(pa, in_work(b)), "frame %d differs from the in-process one", k);
    }
    cr_expect_eq(bt_srv_stop(&srv, SIGTERM, 20000), 0, "btserver did not stop");
    bt_srv_cleanup(&srv);
}

Test(cli, orbit_through_a_server_and_method_errors)
{
    static bt_srv srv;
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start(&srv, NULL, 20000, err), 0, "cannot start btserver: %s", err);
    char host[32];
    snprintf(host, sizeof host, "127.0.0.1:%d", srv.port);
    static run_result r;
    btclient(&r, "--host", host, "--method", "analytic", "--size", "40x30", "--axis", "1,0,2",
             "--orbit", "2", "-o", in_work("n.png"), NULL);
    cr_expect_eq(r.status, 0, "remote orbit: exit %d:\n%s", r.status, r.out);
    btclient(&r, "--method", "analytic", "--size", "40x30", "--axis", "1,0,2", "--orbit", "2",
             "-o", in_work("l.png"), NULL);
    cr_expect_eq(r.status, 0, "local orbit: exit %d:\n%s", r.status, r.out);
    cr_expect(same_file(in_work("n_000.png"), in_work("l_000.png")), "frame 0 as in-process");
    cr_expect(same_file(in_work("n_001.png"), in_work("l_001.png")), "frame 1 as in-process");
    btclient(&r, "--host", host, "--method", "constgrid", "--size", "40x30", "-o",
             in_work("c.png"), NULL);
    cr_expect_eq(r.status, 1, "constgrid off its case: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "condition 2"), "the server's error names it:\n%s", r.out);
    btclient(&r, "--host", host, "--method", "constgrid", "--target", "0,-3,0", "--size",
             "40x30", "-o", in_work("c.png"), NULL);
    cr_expect_eq(r.status, 0, "constgrid in its case: exit %d:\n%s", r.status, r.out);
    /* a view backtrace refuses under its work bound (worker/backtrace.c): the
     * eye inside a thin tube; here and in process alike */
    const char *hug[] = {"--eye", "3.0000152,0,0", "--target", "0,0,0", "--fov", "2",
                         "--torus", "3,3.0517585e-05", "--size", "320x180"};
    for (int remote = 1; remote >= 0; remote--) {
        if (remote)
            btclient(&r, "--host", host, hug[0], hug[1], hug[2], hug[3], hug[4], hug[5], hug[6],
                     hug[7], hug[8], hug[9], "-o", in_work("h.png"), NULL);
        else
            btclient(&r, hug[0], hug[1], hug[2], hug[3], hug[4], hug[5], hug[6], hug[7], hug[8],
                     hug[9], "-o", in_work("h.png"), NULL);
        cr_expect_eq(r.status, 1, "%s: exit %d:\n%s", remote ? "remote" : "local", r.status, r.out);
        cr_expect_not_null(strstr(r.out, "needs more than"), "%s: %s", remote ? "remote" : "local",
                           r.out);
    }
    cr_expect_eq(bt_srv_stop(&srv, SIGTERM, 20000), 0, "btserver did not stop");
    bt_srv_cleanup(&srv);
}

/* ---- --json ------------------------------------------------------------------ */

/* Runs python3 on out (the text of one btclient run): it must be exactly one
 * JSON object, holding every key of the space-separated list. */
static void expect_json(const char *out, const char *keys)
{
    const char *file = in_work("out.json");
    FILE *f = fopen(file, "w");
    cr_assert_not_null(f);
    fputs(out, f);
    fclose(f);
    static run_result r;
    char *argv[] = {"python3", "-c",
                    "import json, sys\n"
                    "d = json.load(open(sys.argv[1]))\n"
                    "assert isinstance(d, dict), 'not an object'\n"
                    "missing = [k for k in sys.argv[2].split() if k not in d]\n"
                    "assert not missing, 'missing keys %s' % missing\n",
                    (char *)file, (char *)keys, NULL};
    run_argv(&r, NULL, argv);
    cr_expect_eq(r.status, 0, "not the JSON wanted: %s\n--- output was:\n%s", r.out, out);
}

Test(cli, json_summary_of_a_render)
{
    static run_result r;
    btclient(&r, "--method", "analytic", "--size", "32x24", "--repeat", "3", "--stats", "--json",
             NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    expect_json(r.out, "remote frames asked interrupted width height min_ms median_ms max_ms "
                       "p90_ms p99_ms fps wall_ms out stats");
    cr_expect_not_null(strstr(r.out, "\"frames\": 3"), "%s", r.out);
    cr_expect_not_null(strstr(r.out, "\"out\": null"), "no -o, no file: %s", r.out);
    cr_expect_not_null(strstr(r.out, "\"samples_per_covered\": "), "%s", r.out);
    /* the text output stays as it was */
    btclient(&r, "--method", "analytic", "--size", "32x24", "--repeat", "3", NULL);
    cr_expect_not_null(strstr(r.out, "render x 3: min "), "%s", r.out);
    cr_expect_null(strstr(r.out, "{"), "%s", r.out);
}

/* A btserver for the tests below; *srv is started with args. */
static void start_server(bt_srv *srv, const char *const *args, char *host, size_t cap)
{
    char err[BT_SRVUTIL_ERR];
    cr_assert_eq(bt_srv_start(srv, args, 20000, err), 0, "cannot start btserver: %s", err);
    snprintf(host, cap, "127.0.0.1:%d", srv->port);
}

Test(cli, json_stats_and_scene_get, .timeout = 180)
{
    static bt_srv srv;
    char host[64];
    const char *args[] = {"--workers", "1", "--no-modbus", NULL};
    start_server(&srv, args, host, sizeof host);
    static run_result r;
    btclient(&r, "--host", host, "stats", "--json", NULL);
    cr_expect_eq(r.status, 0, "stats --json: exit %d:\n%s", r.status, r.out);
    expect_json(r.out, "protocol_version");
    btclient(&r, "--host", host, "stats", NULL);
    cr_expect_not_null(strstr(r.out, "protocol_version "), "text stats unchanged: %s", r.out);
    btclient(&r, "--host", host, "scene", "set", "--fov", "35", "--sphere", "1,2,3,0.5", NULL);
    cr_expect_eq(r.status, 0, "scene set: exit %d:\n%s", r.status, r.out);
    btclient(&r, "--host", host, "scene", "get", "--json", NULL);
    cr_expect_eq(r.status, 0, "scene get --json: exit %d:\n%s", r.status, r.out);
    expect_json(r.out, "generation flags scene");
    cr_expect_not_null(strstr(r.out, "\"fov\": 35"), "%s", r.out);
    cr_expect_not_null(strstr(r.out, "\"spheres\": [{\"center\": [1, 2, 3], \"radius\": 0.5"),
                       "%s", r.out);
    cr_expect_not_null(strstr(r.out, "--fov 35"), "the flags line: %s", r.out);
    btclient(&r, "--host", host, "--size", "40x30", "--repeat", "2", "--json", NULL);
    cr_expect_eq(r.status, 0, "remote --repeat --json: exit %d:\n%s", r.status, r.out);
    expect_json(r.out, "remote frames p99_ms fps");
    cr_expect_not_null(strstr(r.out, "\"remote\": true"), "%s", r.out);
    /* the median is printed once, not a second time as the p50 */
    btclient(&r, "--host", host, "--size", "40x30", "--repeat", "3", NULL);
    cr_expect_eq(r.status, 0, "remote --repeat: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "remote render x 3: min "), "%s", r.out);
    cr_expect_not_null(strstr(r.out, "latency p90 "), "%s", r.out);
    cr_expect_null(strstr(r.out, "p50"), "%s", r.out);
    bt_srv_stop(&srv, SIGTERM, 20000);
    bt_srv_cleanup(&srv);
}

/* ---- the server's own error messages ---------------------------------------- */

/* A server of one connection that answers the handshake and then every
 * request with ERROR code/msg (a code this client may not know). */
static pid_t fake_error_server(int *port, uint16_t code, const char *msg)
{
    int ls = socket(AF_INET, SOCK_STREAM, 0);
    cr_assert_geq(ls, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    socklen_t al = sizeof a;
    cr_assert_eq(bind(ls, (struct sockaddr *)&a, sizeof a), 0);
    cr_assert_eq(listen(ls, 1), 0);
    cr_assert_eq(getsockname(ls, (struct sockaddr *)&a, &al), 0);
    *port = ntohs(a.sin_port);
    pid_t pid = fork();
    cr_assert_neq(pid, -1);
    if (pid) {
        close(ls);
        return pid;
    }
    alarm(60);
    int fd = accept(ls, NULL, NULL);
    bt_buf b;
    bt_buf_init(&b, BT_HDR_SIZE + BT_MAX_PAYLOAD);
    for (int k = 0; fd >= 0; k++) {
        uint8_t hb[BT_HDR_SIZE], pl[BT_MAX_REQUEST];
        bt_hdr h;
        if (bt_recv_all(fd, hb, sizeof hb, 20000) != 0 ||
            bt_hdr_parse(hb, sizeof hb, BT_ROLE_SERVER, &h, NULL, NULL) != BT_PARSE_OK ||
            h.len > sizeof pl || (h.len && bt_recv_all(fd, pl, h.len, 20000) != 0))
            break;
        b.len = 0;
        if (k == 0) {
            bt_hello_ok ok = {.version = BT_PROTO_VERSION, .min_version = 1, .max_width = 8192,
                              .max_height = 8192, .max_pixels = 1u << 26,
                              .max_request = BT_MAX_REQUEST};
            bt_enc_hello_ok(&b, h.rid, &ok, NULL);
        } else {
            bt_enc_error(&b, h.rid, 0, code, msg, NULL);
        }
        if (bt_send_all(fd, b.data, b.len) != 0)
            break;
    }
    _exit(0);
}

Test(cli, server_errors_print_the_servers_message)
{
    /* a code this client knows (CANNOT_RENDER, 15), and one it does not */
    static const struct { uint16_t code; const char *want; } cases[] = {
        {15, "server error 15 (CANNOT_RENDER): iterative: the camera must look along the normal"},
        {99, "server error 99 (UNKNOWN): iterative: the camera must look along the normal"},
    };
    for (int k = 0; k < 2; k++) {
        int port;
        pid_t pid =
            fake_error_server(&port, cases[k].code, "iterative: the camera must look along the normal");
        char host[64];
        snprintf(host, sizeof host, "127.0.0.1:%d", port);
        static run_result r;
        btclient(&r, "--host", host, "--method", "iterative", "--size", "40x30", "-o",
                 in_work("it.png"), NULL);
        waitpid(pid, NULL, 0);
        cr_expect_eq(r.status, 1, "exit %d:\n%s", r.status, r.out);
        cr_expect_not_null(strstr(r.out, cases[k].want), "the code, a name and the server's words:\n%s",
                           r.out);
        cr_expect(!exists(in_work("it.png")));
    }
}

/* ---- whole files: signals ----------------------------------------------------- */

/* Set: btclient_bg starts btclient with SIGINT ignored (as a shell's "cmd &"). */
static int bg_ignore_sigint;

/* btclient with the given flags in the background, stdout and stderr to
 * the file log.  Returns its pid. */
static pid_t btclient_bg(const char *log, ...)
{
    char prog[4096], *argv[MAX_ARGS];
    va_list ap;
    va_start(ap, log);
    btclient_argv(argv, prog, ap);
    va_end(ap);
    pid_t pid = fork();
    cr_assert_neq(pid, -1, "fork: %s", strerror(errno));
    if (pid == 0) {
        int fd = open(log, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        int null = open("/dev/null", O_RDONLY);
        if (fd < 0 || null < 0 || chdir(workdir) != 0)
            _exit(126);
        dup2(fd, STDOUT_FILENO);
        dup2(fd, STDERR_FILENO);
        dup2(null, STDIN_FILENO);
        if (bg_ignore_sigint)
            signal(SIGINT, SIG_IGN);
        execv(prog, argv);
        _exit(127);
    }
    return pid;
}

/* Exit status of pid (-1: killed by a signal), waiting at most timeout_ms
 * (then SIGKILL). */
static int wait_exit(pid_t pid, int timeout_ms)
{
    int st = 0;
    double end = bt_ms() + timeout_ms;
    while (waitpid(pid, &st, WNOHANG) == 0) {
        if (bt_ms() > end) {
            kill(pid, SIGKILL);
            waitpid(pid, &st, 0);
            return -2;
        }
        usleep(5000);
    }
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

/* Temporaries (".NAME.tmp-PID.EXT") in dir. */
static int count_temps(const char *dir)
{
    DIR *d = opendir(dir);
    cr_assert_not_null(d, "%s: %s", dir, strerror(errno));
    int n = 0;
    struct dirent *e;
    while ((e = readdir(d)) != NULL)
        n += strstr(e->d_name, ".tmp-") != NULL;
    closedir(d);
    return n;
}

/* Waits up to timeout_ms for a temporary in dir of at least min bytes. */
static int wait_temp(const char *dir, off_t min, int timeout_ms)
{
    double end = bt_ms() + timeout_ms;
    while (bt_ms() < end) {
        DIR *d = opendir(dir);
        struct dirent *e;
        while (d && (e = readdir(d)) != NULL) {
            char p[4400];
            struct stat st;
            snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
            if (strstr(e->d_name, ".tmp-") && stat(p, &st) == 0 && st.st_size >= min) {
                closedir(d);
                return 1;
            }
        }
        if (d)
            closedir(d);
        usleep(2000);
    }
    return 0;
}

static int wait_file(const char *path, int timeout_ms)
{
    double end = bt_ms() + timeout_ms;
    while (!exists(path) && bt_ms() < end)
        usleep(5000);
    return exists(path);
}

static void copy_file(const char *from, const char *to)
{
    char cmd[9000];
    snprintf(cmd, sizeof cmd, "cp '%s' '%s'", from, to);
    cr_assert_eq(system(cmd), 0, "%s", cmd);
}

static void read_log(const char *log, char *buf, size_t cap)
{
    FILE *f = fopen(log, "r");
    size_t n = f ? fread(buf, 1, cap - 1, f) : 0;
    buf[n] = '\0';
    if (f)
        fclose(f);
}

/* An orbit into a .gif that is interrupted leaves the old .gif as it was
 * (the animation grows in a temporary) and no temporary. */
Test(cli, sigint_during_a_gif_keeps_the_old_gif)
{
    static run_result r;
    const char *gif = in_work("big.gif"), *keep = in_work("keep.gif"), *log = in_work("log");
    btclient(&r, "--method", "analytic", "--size", "48x32", "--orbit", "3", "-o", gif, NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    copy_file(gif, keep);
    pid_t pid = btclient_bg(log, "--method", "analytic", "--size", "640x360", "--axis", "1,0,2",
                            "--orbit", "3000", "-o", gif, NULL);
    cr_assert(wait_temp(workdir, 1, 60000), "no temporary appeared");
    usleep(300000); /* a few frames in */
    kill(pid, SIGINT);
    int st = wait_exit(pid, 30000);
    static char out[8192];
    read_log(log, out, sizeof out);
    cr_expect_eq(st, 130, "exit %d, want 130:\n%s", st, out);
    cr_expect(same_file(gif, keep), "the old .gif was changed");
    cr_expect_eq(count_temps(workdir), 0, "a temporary was left");
    cr_expect_not_null(strstr(out, "interrupted"), "%s", out);
}

/* A sequence interrupted keeps every frame already written, each whole. */
Test(cli, sigint_during_a_sequence_keeps_the_complete_frames)
{
    const char *log = in_work("log");
    pid_t pid = btclient_bg(log, "--method", "analytic", "--size", "320x200", "--axis", "1,0,2",
                            "--orbit", "3000", "-o", in_work("s.tif"), NULL);
    cr_assert(wait_file(in_work("s_0002.tif"), 60000), "no third frame");
    kill(pid, SIGINT);
    int st = wait_exit(pid, 30000);
    static char out[8192];
    read_log(log, out, sizeof out);
    cr_expect_eq(st, 130, "exit %d, want 130:\n%s", st, out);
    cr_expect_eq(count_temps(workdir), 0, "a temporary was left");
    int last = -1;
    for (int k = 0; k < 3000; k++) {
        char name[64];
        snprintf(name, sizeof name, "s_%04d.tif", k);
        if (!exists(in_work(name)))
            break;
        last = k;
    }
    cr_expect_geq(last, 2, "frames written before the signal are gone");
    char name[64];
    snprintf(name, sizeof name, "s_%04d.tif", last);
    int w = 0, h = 0;
    char ch[256];
    image_info(in_work(name), &w, &h, ch, sizeof ch); /* the last one kept is whole */
    cr_expect(w == 320 && h == 200, "%s: %dx%d", name, w, h);
    cr_expect_not_null(strstr(out, "kept"), "%s", out);
}

/* SIGTERM while a big frame is being written: the old file stays, 143. */
Test(cli, sigterm_during_a_write_keeps_the_old_file)
{
    static run_result r;
    const char *exr = in_work("x.exr"), *keep = in_work("keep.exr"), *log = in_work("log");
    btclient(&r, "--method", "analytic", "--size", "64x48", "-o", exr, NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    copy_file(exr, keep);
    pid_t pid = btclient_bg(log, "--method", "analytic", "--size", "4000x4000", "-o", exr, NULL);
    cr_assert(wait_temp(workdir, 0, 120000), "no temporary appeared");
    kill(pid, SIGTERM);
    int st = wait_exit(pid, 30000);
    static char out[8192];
    read_log(log, out, sizeof out);
    cr_expect_eq(st, 143, "exit %d, want 143:\n%s", st, out);
    cr_expect(same_file(exr, keep), "the old file was replaced");
    cr_expect_eq(count_temps(workdir), 0, "a temporary was left");
}

/* Ctrl-C on a long --repeat: the summary of the frames done, then 130. */
Test(cli, sigint_on_repeat_prints_a_partial_summary)
{
    const char *log = in_work("log");
    pid_t pid = btclient_bg(log, "--method", "analytic", "--size", "64x48", "--repeat", "1000000",
                            NULL);
    usleep(1500000);
    kill(pid, SIGINT);
    int st = wait_exit(pid, 30000);
    static char out[8192];
    read_log(log, out, sizeof out);
    cr_expect_eq(st, 130, "exit %d, want 130:\n%s", st, out);
    unsigned n = 0, of = 0;
    const char *p = strstr(out, "(interrupted after ");
    cr_assert_not_null(p, "no partial summary:\n%s", out);
    cr_expect_eq(sscanf(p, "(interrupted after %u of %u)", &n, &of), 2, "%s", out);
    cr_expect(n > 0 && of == 1000000, "%s", out);
    cr_expect_not_null(strstr(out, "median"), "%s", out);
    cr_expect(!exists(in_work("torus.png")), "a --repeat run wrote a file");
}

/* A SIGINT ignored from the start (a background job of a script) stays
 * ignored; SIGTERM still stops the run. */
Test(cli, sigint_ignored_from_the_start_stays_ignored)
{
    const char *log = in_work("log");
    bg_ignore_sigint = 1;
    pid_t pid = btclient_bg(log, "--method", "analytic", "--size", "64x48", "--repeat", "1000000",
                            NULL);
    bg_ignore_sigint = 0;
    usleep(1000000);
    kill(pid, SIGINT);
    usleep(500000);
    cr_expect_eq(waitpid(pid, NULL, WNOHANG), 0, "btclient stopped on an ignored SIGINT");
    kill(pid, SIGTERM);
    int st = wait_exit(pid, 30000);
    static char out[8192];
    read_log(log, out, sizeof out);
    cr_expect_eq(st, 143, "exit %d, want 143:\n%s", st, out);
}

/* ---- whole files: a full disk ------------------------------------------------- */

/* A tmpfs of 256 KiB at workdir/disk (root only); 0 if it cannot be had. */
static int small_disk(char *dir, size_t cap)
{
    snprintf(dir, cap, "%s/disk", workdir);
    if (geteuid() != 0)
        return 0;
    if (mkdir(dir, 0755) != 0 || mount("tmpfs", dir, "tmpfs", 0, "size=256k") != 0)
        return 0;
    return 1;
}

/* Fills dir's file system, then frees `leave` bytes of it. */
static void fill_disk(const char *dir, off_t leave)
{
    char p[4200];
    snprintf(p, sizeof p, "%s/filler", dir);
    int fd = open(p, O_WRONLY | O_CREAT | O_TRUNC, 0644);
    cr_assert_geq(fd, 0);
    static char block[4096];
    off_t size = 0;
    ssize_t k;
    while ((k = write(fd, block, sizeof block)) > 0)
        size += k;
    cr_assert_eq(errno, ENOSPC, "filling: %s", strerror(errno));
    cr_assert_eq(ftruncate(fd, size > leave ? size - leave : 0), 0);
    close(fd);
}

/* Every line of out is btclient's (no library speaking for itself). */
static void expect_prefixed(const char *out)
{
    for (const char *l = out; *l; l = strchr(l, '\n') ? strchr(l, '\n') + 1 : l + strlen(l))
        if (*l != '\n')
            cr_expect_eq(strncmp(l, "btclient: ", 10), 0, "a line without the prefix:\n%s", out);
}

Test(cli, full_disk_fails_whole_and_keeps_the_old_files, .timeout = 240)
{
    char disk[4200];
    if (!small_disk(disk, sizeof disk))
        cr_skip_test("full-disk test skipped: mounting a tmpfs needs root (and CAP_SYS_ADMIN)");
    static run_result r;
    char path[4400], keep[4400];
    const char *ext[] = {".png", ".jpg", ".tif", ".exr", ".ppm"};
    for (int k = 0; k < 5; k++) {
        snprintf(path, sizeof path, "%s/old%s", disk, ext[k]);
        btclient(&r, "--method", "analytic", "--size", "32x24", "-o", path, NULL);
        cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
        snprintf(keep, sizeof keep, "%s/keep%s", workdir, ext[k]);
        copy_file(path, keep);
    }
    fill_disk(disk, 0);
    for (int k = 0; k < 5; k++) {
        snprintf(path, sizeof path, "%s/old%s", disk, ext[k]);
        snprintf(keep, sizeof keep, "%s/keep%s", workdir, ext[k]);
        btclient(&r, "--method", "analytic", "--size", "1280x720", "-o", path, NULL);
        cr_expect_eq(r.status, 1, "%s: exit %d:\n%s", ext[k], r.status, r.out);
        char want[4600];
        snprintf(want, sizeof want, "btclient: cannot write %s: No space left on device", path);
        cr_expect_not_null(strstr(r.out, want), "%s: want '%s':\n%s", ext[k], want, r.out);
        expect_prefixed(r.out);
        cr_expect(same_file(path, keep), "%s: the old file was changed", ext[k]);
        cr_expect_eq(count_temps(disk), 0, "%s: a temporary was left", ext[k]);
    }
    /* room for a few frames: those are whole, the rest fail, exit 1 */
    fill_disk(disk, 40 * 1024);
    snprintf(path, sizeof path, "%s/s.png", disk);
    btclient(&r, "--method", "analytic", "--size", "320x200", "--axis", "1,0,2", "--orbit", "40",
             "-o", path, NULL);
    cr_expect_eq(r.status, 1, "sequence: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "No space left on device"), "%s", r.out);
    cr_expect_eq(count_temps(disk), 0, "sequence: a temporary was left");
    int kept = 0;
    for (int k = 0; k < 40; k++) {
        char name[64];
        snprintf(name, sizeof name, "disk/s_%03d.png", k);
        if (!exists(in_work(name)))
            break;
        int w = 0, h = 0;
        char ch[256];
        image_info(in_work(name), &w, &h, ch, sizeof ch);
        cr_expect(w == 320 && h == 200, "%s is not whole", name);
        kept++;
    }
    cr_expect(kept >= 1 && kept < 40, "%d frames of 40 on a 40 KiB disk", kept);
    /* a .gif that does not fit: the old one stays */
    snprintf(path, sizeof path, "%s/old.gif", workdir);
    btclient(&r, "--method", "analytic", "--size", "48x32", "--orbit", "2", "-o", path, NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    snprintf(keep, sizeof keep, "%s/old.gif", disk);
    copy_file(path, keep);
    fill_disk(disk, 0);
    btclient(&r, "--method", "analytic", "--size", "320x200", "--orbit", "20", "-o", keep, NULL);
    cr_expect_eq(r.status, 1, "gif: exit %d:\n%s", r.status, r.out);
    cr_expect_not_null(strstr(r.out, "old.gif: No space left on device"), "%s", r.out);
    cr_expect(same_file(path, keep), "the old .gif was changed");
    cr_expect_eq(count_temps(disk), 0, "gif: a temporary was left");
    umount2(disk, MNT_DETACH);
}

/* ---- progress on a terminal ----------------------------------------------------- */

/* Runs btclient with stdout and stderr on a pseudo-terminal; r gets what it
 * printed there. */
static void btclient_tty(run_result *r, ...)
{
    char prog[4096], *argv[MAX_ARGS];
    va_list ap;
    va_start(ap, r);
    btclient_argv(argv, prog, ap);
    va_end(ap);
    int m = posix_openpt(O_RDWR | O_NOCTTY);
    cr_assert_geq(m, 0, "posix_openpt: %s", strerror(errno));
    cr_assert_eq(grantpt(m), 0);
    cr_assert_eq(unlockpt(m), 0);
    const char *sname = ptsname(m);
    cr_assert_not_null(sname);
    char slave[256];
    snprintf(slave, sizeof slave, "%s", sname);
    pid_t pid = fork();
    cr_assert_neq(pid, -1);
    if (pid == 0) {
        setsid();
        int s = open(slave, O_RDWR);
        if (s < 0 || chdir(workdir) != 0)
            _exit(126);
        dup2(s, STDOUT_FILENO);
        dup2(s, STDERR_FILENO);
        close(m);
        execv(prog, argv);
        _exit(127);
    }
    size_t got = 0;
    ssize_t k;
    while ((k = read(m, r->out + got, OUT_CAP - 1 - got)) > 0 || (k < 0 && errno == EINTR))
        if (k > 0)
            got += (size_t)k;
    r->out[got] = '\0';
    close(m);
    int st;
    waitpid(pid, &st, 0);
    r->status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

Test(cli, progress_on_a_terminal_only)
{
    static run_result r;
    btclient_tty(&r, "--method", "analytic", "--size", "64x48", "--orbit", "6", "-o",
                 in_work("p.png"), NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    /* "\r", then erase to the end of the line, then the new text */
    cr_expect_not_null(strstr(r.out, "\r\033[Korbit: frame "), "no line rewritten in place:\n%s",
                       r.out);
    cr_expect_not_null(strstr(r.out, "frame 6/6, "), "%s", r.out);
    cr_expect_not_null(strstr(r.out, " fps, ETA 0:00"), "%s", r.out);
    btclient_tty(&r, "--method", "analytic", "--size", "64x48", "--repeat", "5", NULL);
    cr_expect_not_null(strstr(r.out, "render: frame 5/5, "), "%s", r.out);
    /* --quiet, and anything that is not a terminal: no progress */
    btclient_tty(&r, "--quiet", "--method", "analytic", "--size", "64x48", "--orbit", "3", "-o",
                 in_work("q.png"), NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect_null(strstr(r.out, "frame 1/"), "--quiet printed:\n%s", r.out);
    btclient(&r, "--method", "analytic", "--size", "64x48", "--orbit", "3", "-o", in_work("n.png"),
             NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    cr_expect_null(strstr(r.out, "frame 1/"), "progress into a pipe:\n%s", r.out);
    cr_expect_null(strstr(r.out, "\r"), "%s", r.out);
}

/* ---- --watch after a server restart -------------------------------------------- */

/* Width and height from a PNG's IHDR; 0 if unreadable. */
static int png_size(const char *path, unsigned *w, unsigned *h)
{
    unsigned char b[24];
    FILE *f = fopen(path, "rb");
    if (!f)
        return 0;
    size_t n = fread(b, 1, sizeof b, f);
    fclose(f);
    if (n != sizeof b)
        return 0;
    *w = (unsigned)b[16] << 24 | (unsigned)b[17] << 16 | (unsigned)b[18] << 8 | b[19];
    *h = (unsigned)b[20] << 24 | (unsigned)b[21] << 16 | (unsigned)b[22] << 8 | b[23];
    return 1;
}

static int wait_png(const char *path, unsigned w, unsigned h, int timeout_ms)
{
    double end = bt_ms() + timeout_ms;
    unsigned gw, gh;
    while (bt_ms() < end) {
        if (png_size(path, &gw, &gh) && gw == w && gh == h)
            return 1;
        usleep(20000);
    }
    return 0;
}

Test(cli, watch_reconnects_after_a_server_restart, .timeout = 240)
{
    static bt_srv a, b;
    char host[64], port[16];
    const char *args[] = {"--workers", "1", "--no-modbus", NULL};
    start_server(&a, args, host, sizeof host);
    snprintf(port, sizeof port, "%d", a.port);
    static run_result r;
    btclient(&r, "--host", host, "scene", "set", "--size", "40x30", "--method", "analytic", NULL);
    cr_assert_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    const char *live = in_work("live.png"), *log = in_work("watch.log");
    pid_t pid = btclient_bg(log, "--host", host, "--timeout", "5000", "--watch", "-o", live, NULL);
    cr_assert(wait_png(live, 40, 30, 30000), "the first frame never came");
    cr_assert_eq(bt_srv_stop(&a, SIGTERM, 20000), 0, "btserver did not stop");
    bt_srv_cleanup(&a);
    usleep(500000); /* the watcher sees the server go */
    const char *args2[] = {"--workers", "1", "--no-modbus", "--port", port, NULL};
    start_server(&b, args2, host, sizeof host);
    btclient(&r, "--host", host, "scene", "set", "--size", "50x20", "--method", "analytic", NULL);
    cr_expect_eq(r.status, 0, "exit %d:\n%s", r.status, r.out);
    int followed = wait_png(live, 50, 20, 60000);
    kill(pid, SIGTERM);
    int st = wait_exit(pid, 20000);
    static char out[16384];
    read_log(log, out, sizeof out);
    cr_expect(followed, "the file did not follow the new server's scene:\n%s", out);
    cr_expect_not_null(strstr(out, "reconnected to"), "%s", out);
    cr_expect_eq(st, 143, "exit %d after SIGTERM:\n%s", st, out);
    bt_srv_stop(&b, SIGTERM, 20000);
    bt_srv_cleanup(&b);
}
