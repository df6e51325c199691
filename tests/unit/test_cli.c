/* test_cli.c - btclient as a user meets it: the built binary, run with flags.
 *
 * The binary comes from $BT_BIN (the Makefile's `test` target exports the
 * absolute bin directory), else "bin".  Images are inspected with iinfo
 * (openimageio-tools), so these tests check what a reader of the file sees.
 * They only need a render method that produces a frame of the right size:
 * correctness of the pictures is the renderer tests' business.
 */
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
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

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

/* btclient with the given flags (NULL-terminated), run in the work dir. */
static void btclient(run_result *r, ...)
{
    char prog[4096];
    snprintf(prog, sizeof prog, "%s/btclient", bin_dir());
    char *argv[MAX_ARGS] = {prog};
    int n = 1;
    va_list ap;
    va_start(ap, r);
    const char *a;
    while ((a = va_arg(ap, const char *)) != NULL && n < MAX_ARGS - 1)
        argv[n++] = (char *)a;
    va_end(ap);
    argv[n] = NULL;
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
        "constgrid", "iterative", "hybrid", "--orbit", ".gif",
        "Exit status",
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
    cr_expect_not_null(strstr(r.out, "x.png"), "%s", r.out);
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
    expect_usage("cannot open", "--scene", in_work("missing.scene"));
    expect_usage("--scene: must come before the other scene flags", "--size", "8x8", "--scene",
                 bad);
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

/* The same scene file through a btserver gives the same file, byte for byte
 * (PNG of identical pixels), and scene set/get carries the object list. */
Test(cli, scene_file_through_a_server, .timeout = 180)
{
    char path[4096], err[BT_SRVUTIL_ERR], hostport[64];
    cr_assert_not_null(realpath("docs/chain.scene", path), "run from the repository root");
    static bt_srv srv;
    const char *args[] = {"--workers", "2", "--no-modbus", NULL};
    cr_assert_eq(bt_srv_start(&srv, args, 20000, err), 0, "btserver: %s", err);
    snprintf(hostport, sizeof hostport, "127.0.0.1:%d", srv.port);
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
