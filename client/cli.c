/* cli.c - btclient's flags: one table parses them, checks where they may go,
 * and writes the help text. */
#include "client/cli.h"

#include <ctype.h>
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stddef.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "client/image.h"
#include "client/net.h"
#include "worker/scenetext.h"

static int parse_vec(const char *flag, const char *v, bt_vec3 *out, char *err)
{
    double d[3];
    if (bt_parse_doubles(v, d, 3) != 0)
        return bt_fail(err, "%s: expected " BT_SYN_VEC ", got '%s'", flag, v);
    *out = v3(d[0], d[1], d[2]);
    return 0;
}

/* ---- one handler per flag ------------------------------------------------- */

typedef int (*set_fn)(bt_cli *c, const char *flag, const char *v, char *err);

static int set_size(bt_cli *c, const char *flag, const char *v, char *err)
{
    if (bt_parse_size(v, &c->scene.cam.width, &c->scene.cam.height) != 0)
        return bt_fail(err, "%s: expected " BT_SYN_SIZE ", got '%s'", flag, v);
    return 0;
}

static int set_eye(bt_cli *c, const char *f, const char *v, char *err) { return parse_vec(f, v, &c->scene.cam.eye, err); }
static int set_target(bt_cli *c, const char *f, const char *v, char *err) { return parse_vec(f, v, &c->scene.cam.target, err); }
static int set_up(bt_cli *c, const char *f, const char *v, char *err) { return parse_vec(f, v, &c->scene.cam.up, err); }
/* --center and --axis change the torus of the latest --torus (the first
 * torus before any), --color the latest object of any kind. */
static int set_center(bt_cli *c, const char *f, const char *v, char *err) { c->other_object = c->cur_torus > 0; return parse_vec(f, v, &c->scene.tori[c->cur_torus].center, err); }
static int set_axis(bt_cli *c, const char *f, const char *v, char *err) { c->other_object = c->cur_torus > 0; return parse_vec(f, v, &c->scene.tori[c->cur_torus].axis, err); }
static int set_light(bt_cli *c, const char *f, const char *v, char *err) { return parse_vec(f, v, &c->scene.light, err); }

static int set_fov(bt_cli *c, const char *flag, const char *v, char *err)
{
    if (bt_parse_doubles(v, &c->scene.cam.fov_deg, 1) != 0)
        return bt_fail(err, "%s: expected a number of degrees, got '%s'", flag, v);
    return 0;
}

static int set_torus(bt_cli *c, const char *flag, const char *v, char *err)
{
    double d[2];
    if (bt_parse_doubles(v, d, 2) != 0)
        return bt_fail(err, "%s: expected " BT_SYN_TORUS ", got '%s'", flag, v);
    /* the first --torus is the first torus, each later one adds one */
    if (c->torus_flags++ == 0) {
        c->scene.torus.R = d[0];
        c->scene.torus.r = d[1];
    } else {
        char msg[BT_ERR_LEN];
        if (bt_scene_add_torus(&c->scene, d[0], d[1], msg) != 0)
            return bt_fail(err, "%s: %s", flag, msg);
        c->cur_torus = c->scene.more_tori;
        c->other_object = 1;
    }
    c->color_kind = 0;
    c->color_idx = c->cur_torus;
    return 0;
}

/* --sphere and --plane: the flag's name says which. */
static int set_prim(bt_cli *c, const char *flag, const char *v, char *err)
{
    char msg[BT_ERR_LEN];
    int plane = strcmp(flag, "--plane") == 0;
    if (bt_scene_add_prim(&c->scene, plane, v, NULL, msg) != 0)
        return bt_fail(err, "%s: %s", flag, msg);
    c->color_kind = plane ? 2 : 1;
    c->color_idx = (plane ? c->scene.nplanes : c->scene.nspheres) - 1;
    return 0;
}

/* --scene FILE: the file's scene replaces the defaults.  bt_cli_parse reads
 * it before any other flag, wherever it stands, so the other scene flags
 * change the file's scene whatever their order.  A file that cannot be read
 * is a run-time error (io_error), one that does not parse a usage error. */
static int set_scene_file(bt_cli *c, const char *flag, const char *v, char *err)
{
    FILE *f = fopen(v, "rb");
    if (!f) {
        c->io_error = 1;
        return bt_fail(err, "%s: cannot open '%s': %s", flag, v, strerror(errno));
    }
    /* the cap before the buffer: one byte more tells a file that is too long */
    char *buf = malloc(BT_SCENE_TEXT_MAX + 1);
    if (!buf) {
        fclose(f);
        c->io_error = 1;
        return bt_fail(err, "%s: out of memory", flag);
    }
    size_t n = fread(buf, 1, BT_SCENE_TEXT_MAX + 1, f);
    int read_errno = ferror(f) ? errno : 0;
    fclose(f);
    if (read_errno) {
        free(buf);
        c->io_error = 1;
        return bt_fail(err, "%s: cannot read '%s': %s", flag, v, strerror(read_errno));
    }
    char msg[BT_ERR_LEN];
    int rc = bt_scene_text_parse(buf, n, v, &c->scene, msg);
    free(buf);
    if (rc != 0)
        return bt_fail(err, "%s: %s", flag, msg);
    c->torus_flags = 0; /* a --torus then changes the file's first torus */
    return 0;
}

static int set_color(bt_cli *c, const char *flag, const char *v, char *err)
{
    bt_scene *s = &c->scene;
    uint8_t *to = c->color_kind == 1   ? s->spheres[c->color_idx].color
                  : c->color_kind == 2 ? s->planes[c->color_idx].color
                                       : s->tori[c->color_idx].color;
    if (bt_parse_color(v, to) != 0)
        return bt_fail(err, "%s: expected " BT_SYN_COLOR ", got '%s'", flag, v);
    c->other_object = to != s->torus.color;
    return 0;
}

static int set_method(bt_cli *c, const char *flag, const char *v, char *err)
{
    if (bt_method_parse(v, &c->scene.method) != 0)
        return bt_fail(err, "%s: unknown method '%s' (backtrace, paper, analytic, march, "
                         "constgrid, iterative, hybrid)", flag, v);
    return 0;
}

static int set_policy(bt_cli *c, const char *flag, const char *v, char *err)
{
    if (bt_policy_parse(v, &c->scene.policy) != 0)
        return bt_fail(err, "%s: unknown policy '%s' (depth, center, first)", flag, v);
    return 0;
}

/* A whole number in 1..max, what it counts named in the message. */
static int take_count(const char *flag, const char *v, unsigned max, const char *what,
                      unsigned *out, char *err)
{
    unsigned long u;
    const char *e;
    if (bt_take_uint(v, max, &u, &e) != 0 || *e || u == 0) {
        bt_fail(err, "%s: expected %s in 1..%u, got '%s'", flag, what, max, v);
        return -1;
    }
    *out = (unsigned)u;
    return 0;
}

static int set_aa(bt_cli *c, const char *flag, const char *v, char *err)
{
    unsigned u;
    if (take_count(flag, v, BT_MAX_AA, "an anti-aliasing level", &u, err) != 0)
        return -1;
    c->scene.aa = (uint32_t)u;
    return 0;
}

/* ---- --orbit (an animation: frames with the eye orbiting the target) ---- */

static int set_orbit(bt_cli *c, const char *flag, const char *v, char *err)
{
    return take_count(flag, v, BT_CLI_MAX_ORBIT, "a frame count", &c->orbit, err);
}

/* What goes with --orbit, checked after parsing; a .gif is only an orbit. */
static int check_orbit(const bt_cli *c, char *err)
{
    if (!c->orbit)
        return bt_image_is_gif(c->out)
                   ? bt_fail(err, "--out: a .gif is written only as an --orbit animation")
                   : 0;
    if (c->current || c->watch)
        return bt_fail(err, "--orbit: orbits the scene given by flags; it does not go with "
                         "--current or --watch");
    if (c->repeat > 1)
        return bt_fail(err, "--orbit: does not go with --repeat");
    return 0;
}

static int set_out(bt_cli *c, const char *flag, const char *v, char *err)
{
    char msg[BT_ERR_LEN];
    if (bt_image_is_gif(v)) { /* --orbit's format; check_orbit refuses it otherwise */
        c->out = v;
        return 0;
    }
    if (bt_image_check_path(v, msg) != 0)
        return bt_fail(err, "%s: %s", flag, msg);
    c->out = v;
    return 0;
}

static int set_repeat(bt_cli *c, const char *flag, const char *v, char *err)
{
    return take_count(flag, v, BT_CLI_MAX_REPEAT, "a count", &c->repeat, err);
}

static int set_timeout(bt_cli *c, const char *flag, const char *v, char *err)
{
    unsigned long u;
    const char *e;
    if (bt_take_uint(v, INT_MAX, &u, &e) != 0 || *e)
        return bt_fail(err, "%s: expected milliseconds in 0..%d (0: no limit), got '%s'", flag,
                    INT_MAX, v);
    c->timeout_ms = (int)u;
    return 0;
}

static int set_host(bt_cli *c, const char *flag, const char *v, char *err)
{
    char msg[BT_ERR_LEN];
    if (!*v)
        return bt_fail(err, "%s: expected HOST or HOST:PORT, got an empty string", flag);
    if (bt_addr_check(v, msg) != 0) /* a bad port is a bad value, like any other */
        return bt_fail(err, "%s: %s", flag, msg);
    c->host = v;
    return 0;
}

static int set_token_file(bt_cli *c, const char *flag, const char *v, char *err)
{
    if (!*v)
        return bt_fail(err, "%s: expected the path of a file holding the token", flag);
    c->token_file = v; /* read by btclient before it connects */
    return 0;
}

/* ---- the table ------------------------------------------------------------ */

/* Where a flag may appear. */
#define WHERE_SCENE  0x1u /* renders from flags, and scene set */
#define WHERE_RENDER 0x2u /* any render (flags, --current, --watch) */
#define WHERE_HOST   0x4u /* needs --host */
#define WHERE_ANY    0x8u

typedef enum section { SEC_SCENE, SEC_OUTPUT, SEC_SERVER, SEC_OTHER, SEC_COUNT } section;
static const char *const section_title[SEC_COUNT] = {
    "Scene (defaults: the paper's figure 4.3)", "Output", "Server", "Other"};

typedef struct opt {
    const char *name;  /* long form */
    const char *alias; /* short form or NULL */
    const char *arg;   /* value's name in the help; NULL for a switch */
    set_fn set;        /* NULL for a switch */
    size_t sw;         /* switch: offsetof the int it sets in bt_cli */
    unsigned mask;     /* BT_SF_* for scene flags */
    unsigned where;
    section sec;
    const char *help;
} opt;

#define SW(field) NULL, offsetof(bt_cli, field)

static const opt opts[] = {
    {"--size", NULL, "WxH", set_size, 0, BT_SF_SIZE, WHERE_SCENE, SEC_SCENE, "image size in pixels"},
    {"--eye", NULL, "X,Y,Z", set_eye, 0, BT_SF_EYE, WHERE_SCENE, SEC_SCENE, "camera position (the focus)"},
    {"--target", NULL, "X,Y,Z", set_target, 0, BT_SF_TARGET, WHERE_SCENE, SEC_SCENE, "point the camera looks at"},
    {"--up", NULL, "X,Y,Z", set_up, 0, BT_SF_UP, WHERE_SCENE, SEC_SCENE, "camera up vector, not parallel to the view"},
    {"--fov", NULL, "DEG", set_fov, 0, BT_SF_FOV, WHERE_SCENE, SEC_SCENE, "vertical field of view in degrees, in (0, 180)"},
    {"--scene", NULL, "FILE", set_scene_file, 0, BT_SF_ALL, WHERE_SCENE, SEC_SCENE,
     "read the scene from FILE (format: docs/SCENE.md); it\n"
     "is read first, wherever it stands, and the other\n"
     "scene flags change it (a --torus: the file's first\n"
     "torus)"},
    {"--torus", NULL, "R,r", set_torus, 0, BT_SF_TORUS, WHERE_SCENE, SEC_SCENE,
     "major and minor radius, both > 0.  The first --torus\n"
     "is the first torus; each later one adds a torus (at\n"
     "most 16), centred at 0 with axis z"},
    {"--center", NULL, "X,Y,Z", set_center, 0, BT_SF_CENTER, WHERE_SCENE, SEC_SCENE, "centre of the latest --torus (the first before any)"},
    {"--axis", NULL, "X,Y,Z", set_axis, 0, BT_SF_AXIS, WHERE_SCENE, SEC_SCENE, "axis of the latest --torus (any length but zero)"},
    {"--sphere", NULL, "X,Y,Z,RADIUS", set_prim, 0, BT_SF_OBJECTS, WHERE_SCENE, SEC_SCENE,
     "add a sphere (repeatable; spheres and planes: at\n"
     "most 16 together)"},
    {"--plane", NULL, "X,Y,Z,NX,NY,NZ", set_prim, 0, BT_SF_OBJECTS, WHERE_SCENE, SEC_SCENE,
     "add a plane through X,Y,Z with normal NX,NY,NZ\n"
     "(repeatable)"},
    {"--light", NULL, "X,Y,Z", set_light, 0, BT_SF_LIGHT, WHERE_SCENE, SEC_SCENE, "point light position (Lambert shading)"},
    {"--color", NULL, "R,G,B", set_color, 0, BT_SF_COLOR, WHERE_SCENE, SEC_SCENE,
     "colour, integers 0..255, of the latest --torus,\n"
     "--sphere or --plane (the first torus before any)"},
    {"--method", NULL, "NAME", set_method, 0, BT_SF_METHOD, WHERE_SCENE, SEC_SCENE,
     "backtrace (diced forward projection), paper (recursive\n"
     "sampling as the paper has it), analytic (ray-torus\n"
     "quartic per pixel), march (sphere tracing), constgrid\n"
     "and iterative (paper 2.3, 2.4: only with the camera\n"
     "aimed along the normal of the nearest torus point) or\n"
     "hybrid (recursive sampling, then an analytic fill)"},
    {"--policy", NULL, "NAME", set_policy, 0, BT_SF_POLICY, WHERE_SCENE, SEC_SCENE,
     "collision policy of the paper method: depth, center\n"
     "or first"},
    {"--aa", NULL, "N", set_aa, 0, BT_SF_AA, WHERE_SCENE, SEC_SCENE,
     "anti-aliasing, 1..8: each pixel is the average of the\n"
     "picture over its square, from N x N exact rays where an\n"
     "edge crosses it (1, the default: one ray per pixel)"},
    {"--out", "-o", "FILE", set_out, 0, 0, WHERE_RENDER, SEC_OUTPUT,
     "output image (default " BT_CLI_DEFAULT_OUT ", but --repeat, --stats\n"
     "and --json write no file unless -o is given); the\n"
     "format follows the extension: " BT_IMAGE_EXTENSIONS ";\n"
     ".exr holds float RGB plus the depth as channel Z.\n"
     "Written whole or not at all (a temporary, renamed)"},
    {"--repeat", NULL, "N", set_repeat, 0, 0, WHERE_RENDER, SEC_OUTPUT,
     "render N times, print min/median/max time (--host:\n"
     "also p90/p99 latency and frames/s); with -o, write the\n"
     "last frame"},
    {"--orbit", NULL, "N", set_orbit, 0, 0, WHERE_RENDER, SEC_OUTPUT,
     "render N frames with the eye orbiting the target about\n"
     "the up axis (360/N degrees a frame, starting at --eye);\n"
     "-o X.gif writes one animated GIF (20 frames/s), any\n"
     "other extension numbered files X_000.png, X_001.png..."},
    {"--alpha", NULL, NULL, SW(alpha), 0, WHERE_RENDER, SEC_OUTPUT,
     "write the coverage as a straight alpha channel into\n"
     ".png and .tif (.exr always has A, premultiplied)"},
    {"--srgb", NULL, NULL, SW(srgb), 0, WHERE_RENDER, SEC_OUTPUT,
     "encode .png .tif .jpg .ppm with the sRGB curve and\n"
     "label them sRGB (default: the linear shading * 255,\n"
     "labelled linear)"},
    {"--stats", NULL, NULL, SW(stats), 0, WHERE_RENDER, SEC_OUTPUT,
     "print samples, covered pixels and stage times of the\n"
     "(last) frame"},
    {"--json", NULL, NULL, SW(json), 0, WHERE_ANY, SEC_OUTPUT,
     "print the render's summary (--repeat, --stats), the\n"
     "server's stats or scene get as one JSON object"},
    {"--quiet", "-q", NULL, SW(quiet), 0, WHERE_ANY, SEC_OUTPUT,
     "no progress line and no status lines; errors and\n"
     "what was asked for (--stats, --json...) still print"},
    {"--host", NULL, "HOST[:PORT]", set_host, 0, 0, WHERE_ANY, SEC_SERVER,
     "render on a btserver instead of in this process"},
    {"--timeout", NULL, "MS", set_timeout, 0, 0, WHERE_ANY, SEC_SERVER,
     "bound on connecting and on each reply in milliseconds\n"
     "(default 30000; 0: none)"},
    {"--token-file", NULL, "PATH", set_token_file, 0, 0, WHERE_ANY | WHERE_HOST, SEC_SERVER,
     "send the token in PATH (one trailing newline ignored)\n"
     "to a token-protected server; overrides $BT_TOKEN"},
    {"--depth", NULL, NULL, SW(depth), 0, WHERE_RENDER, SEC_SERVER,
     "also fetch the depth plane (an .exr fetches it anyway,\n"
     "for its Z; in-process the depth is always there)"},
    {"--current", NULL, NULL, SW(current), 0, WHERE_RENDER | WHERE_HOST, SEC_SERVER,
     "render the server's current scene, not one from flags"},
    {"--watch", NULL, NULL, SW(watch), 0, WHERE_RENDER | WHERE_HOST, SEC_SERVER,
     "keep FILE updated with the server's current scene\n"
     "whenever it changes; stops on SIGINT or SIGTERM"},
    {"--help", "-h", NULL, SW(help), 0, WHERE_ANY, SEC_OTHER, "this text"},
    {"--version", NULL, NULL, SW(version), 0, WHERE_ANY, SEC_OTHER, "print the version and exit"},
};
#define NOPTS (sizeof opts / sizeof opts[0])

static const opt *find_opt(const char *name, size_t len)
{
    for (size_t i = 0; i < NOPTS; i++) {
        if (strlen(opts[i].name) == len && strncmp(opts[i].name, name, len) == 0)
            return &opts[i];
        if (opts[i].alias && strlen(opts[i].alias) == len && strncmp(opts[i].alias, name, len) == 0)
            return &opts[i];
    }
    return NULL;
}

/* Commands are words, so they can be told from flag values by position. */
static int take_command(bt_cli *c, int argc, char **argv, int *i, char *err)
{
    const char *w = argv[*i];
    bt_cli_cmd cmd;
    if (strcmp(w, "ping") == 0) {
        cmd = BT_CMD_PING;
    } else if (strcmp(w, "stats") == 0) {
        cmd = BT_CMD_STATS;
    } else if (strcmp(w, "scene") == 0) {
        const char *sub = *i + 1 < argc ? argv[*i + 1] : "";
        if (strcmp(sub, "get") == 0)
            cmd = BT_CMD_SCENE_GET;
        else if (strcmp(sub, "set") == 0)
            cmd = BT_CMD_SCENE_SET;
        else
            return bt_fail(err, "scene: expected 'scene get' or 'scene set', got 'scene %s'", sub);
        (*i)++;
    } else {
        return bt_fail(err, "unknown command or stray value '%s' (commands: ping, stats, scene get, "
                         "scene set; see --help)", w);
    }
    if (c->cmd != BT_CMD_RENDER)
        return bt_fail(err, "%s: only one command at a time", w);
    c->cmd = cmd;
    return 0;
}

static const char *cmd_name(bt_cli_cmd cmd)
{
    switch (cmd) {
    case BT_CMD_PING: return "ping";
    case BT_CMD_STATS: return "stats";
    case BT_CMD_SCENE_GET: return "scene get";
    case BT_CMD_SCENE_SET: return "scene set";
    default: return "render";
    }
}

/* --scene first, wherever it stands (as POV-Ray reads its INI file before
 * the command line): parse_flags then skips it. */
static int scene_file_first(int argc, char **argv, bt_cli *c, char err[BT_ERR_LEN])
{
    const char *scene_file = NULL;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (a[0] != '-' || a[1] == '\0')
            continue;
        const char *eq = strncmp(a, "--", 2) == 0 ? strchr(a, '=') : NULL;
        size_t len = eq ? (size_t)(eq - a) : strlen(a);
        const opt *o = find_opt(a, len);
        if (!o || !o->set)
            continue; /* unknown flags and switches: parse_flags reports them */
        const char *v = eq ? eq + 1 : i + 1 < argc ? argv[i + 1] : NULL;
        if (!eq)
            i++;
        if (o->set != set_scene_file || !v)
            continue;
        if (scene_file)
            return bt_fail(err, "%s: given twice ('%s', '%s')", o->name, scene_file, v);
        scene_file = v;
    }
    return scene_file ? set_scene_file(c, "--scene", scene_file, err) : 0;
}

/* Every flag and the command, in order; given[k] marks opts[k] as seen. */
static int parse_flags(int argc, char **argv, bt_cli *c, unsigned char *given,
                       char err[BT_ERR_LEN])
{
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (a[0] != '-' || a[1] == '\0') {
            if (take_command(c, argc, argv, &i, err) != 0)
                return -1;
            continue;
        }
        /* --flag=value or --flag value; the value is taken whatever it looks
         * like, which is what lets "--eye -3,2,-1" through. */
        const char *eq = strncmp(a, "--", 2) == 0 ? strchr(a, '=') : NULL;
        size_t len = eq ? (size_t)(eq - a) : strlen(a);
        const opt *o = find_opt(a, len);
        if (!o)
            return bt_fail(err, "unknown flag '%.*s' (see --help)", (int)len, a);
        given[o - opts] = 1;
        if (!o->set) {
            if (eq)
                return bt_fail(err, "%s: takes no value", o->name);
            *(int *)((char *)c + o->sw) = 1;
            continue;
        }
        const char *v;
        if (eq) {
            v = eq + 1;
        } else if (i + 1 < argc) {
            v = argv[++i];
        } else {
            return bt_fail(err, "%s: needs a value %s", o->name, o->arg);
        }
        c->other_object = 0;
        c->out_given |= o->set == set_out;
        c->repeat_given |= o->set == set_repeat;
        if (o->set != set_scene_file && o->set(c, o->name, v, err) != 0)
            return -1;
        /* a field of another object than the first torus is in the list */
        c->scene_mask |= c->other_object ? BT_SF_OBJECTS : o->mask;
    }
    return 0;
}

/* Which flags go with which request: refused rather than ignored, so a
 * typo in intent is not a silent no-op. */
static int check_combinations(const bt_cli *c, const unsigned char *given, char err[BT_ERR_LEN])
{
    int from_server = c->current || c->watch;
    for (size_t k = 0; k < NOPTS; k++) {
        if (!given[k])
            continue;
        const opt *o = &opts[k];
        if ((o->where & WHERE_HOST) && !c->host)
            return bt_fail(err, "%s: needs --host (it is about a server's scene)", o->name);
        if ((o->where & WHERE_RENDER) && c->cmd != BT_CMD_RENDER)
            return bt_fail(err, "%s: only goes with rendering, not with '%s'", o->name,
                        cmd_name(c->cmd));
        if (o->where & WHERE_SCENE) {
            if (c->cmd != BT_CMD_RENDER && c->cmd != BT_CMD_SCENE_SET)
                return bt_fail(err, "%s: scene flags do not go with '%s'", o->name, cmd_name(c->cmd));
            if (from_server)
                return bt_fail(err, "%s: --current and --watch render the server's scene; scene "
                                 "flags do not go with them", o->name);
        }
    }
    if (c->cmd != BT_CMD_RENDER && !c->host)
        return bt_fail(err, "%s: needs --host", cmd_name(c->cmd));
    if (c->cmd == BT_CMD_SCENE_SET && c->scene_mask == 0)
        return bt_fail(err, "scene set: give at least one scene flag (see --help)");
    if (c->watch && c->repeat > 1)
        return bt_fail(err, "--watch: does not go with --repeat");
    if (c->alpha && c->out) {
        const char *dot = strrchr(c->out, '.');
        if (!dot || (strcasecmp(dot, ".png") && strcasecmp(dot, ".tif") && strcasecmp(dot, ".tiff") &&
                     strcasecmp(dot, ".exr")))
            return bt_fail(err, "--alpha: %s cannot hold alpha; use .png, .tif or .exr", c->out);
    }
    if (c->json && (c->watch || c->orbit || c->cmd == BT_CMD_PING || c->cmd == BT_CMD_SCENE_SET))
        return bt_fail(err, "--json: goes with a render's summary, 'stats' and 'scene get', not "
                         "with %s", c->watch ? "--watch" : c->orbit ? "--orbit" : cmd_name(c->cmd));
    return 0;
}

int bt_cli_parse(int argc, char **argv, bt_cli *c, char err[BT_ERR_LEN])
{
    unsigned char given[NOPTS] = {0};
    memset(c, 0, sizeof *c);
    bt_scene_default(&c->scene);
    c->out = BT_CLI_DEFAULT_OUT;
    c->repeat = 1;
    c->timeout_ms = BT_CLI_DEFAULT_TIMEOUT_MS;
    if (scene_file_first(argc, argv, c, err) != 0 || parse_flags(argc, argv, c, given, err) != 0)
        return -1;
    if (c->help || c->version)
        return 0;
    if (check_combinations(c, given, err) != 0)
        return -1;
    return check_orbit(c, err);
}

/* ---- printing scenes ------------------------------------------------------ */

#define fmt_num bt_cli_fmt_num
#define fmt_vec bt_cli_fmt_vec

void bt_cli_fmt_num(char *buf, size_t cap, double d)
{
    /* integers as integers: %g would pick "5e+01" for 50 as shortest */
    if (d == floor(d) && fabs(d) < 1e15) {
        snprintf(buf, cap, "%.0f", d);
        return;
    }
    for (int prec = 1; prec <= 17; prec++) {
        snprintf(buf, cap, "%.*g", prec, d);
        if (strtod(buf, NULL) == d)
            return;
    }
}

void bt_cli_fmt_vec(char *buf, size_t cap, bt_vec3 v)
{
    char x[32], y[32], z[32];
    fmt_num(x, sizeof x, v.x);
    fmt_num(y, sizeof y, v.y);
    fmt_num(z, sizeof z, v.z);
    snprintf(buf, cap, "%s,%s,%s", x, y, z);
}

/* The value of one scene flag (selected by its BT_SF_* bit) as it is typed. */
static void fmt_field(char *buf, size_t cap, const bt_scene *s, unsigned mask)
{
    char a[32], b[32];
    switch (mask) {
    case BT_SF_SIZE: snprintf(buf, cap, "%ux%u", s->cam.width, s->cam.height); break;
    case BT_SF_EYE: fmt_vec(buf, cap, s->cam.eye); break;
    case BT_SF_TARGET: fmt_vec(buf, cap, s->cam.target); break;
    case BT_SF_UP: fmt_vec(buf, cap, s->cam.up); break;
    case BT_SF_FOV: fmt_num(buf, cap, s->cam.fov_deg); break;
    case BT_SF_TORUS:
        fmt_num(a, sizeof a, s->torus.R);
        fmt_num(b, sizeof b, s->torus.r);
        snprintf(buf, cap, "%s,%s", a, b);
        break;
    case BT_SF_CENTER: fmt_vec(buf, cap, s->torus.center); break;
    case BT_SF_AXIS: fmt_vec(buf, cap, s->torus.axis); break;
    case BT_SF_LIGHT: fmt_vec(buf, cap, s->light); break;
    case BT_SF_COLOR:
        snprintf(buf, cap, "%u,%u,%u", s->torus.color[0], s->torus.color[1], s->torus.color[2]);
        break;
    case BT_SF_METHOD: snprintf(buf, cap, "%s", bt_method_name(s->method)); break;
    case BT_SF_POLICY: snprintf(buf, cap, "%s", bt_policy_name(s->policy)); break;
    case BT_SF_AA: snprintf(buf, cap, "%u", bt_scene_aa(s)); break;
    default: snprintf(buf, cap, "?"); break;
    }
}

/* A flag of one field of the first torus or the camera (what fmt_field prints). */
static int field_flag(const opt *o)
{
    return o->mask && o->mask != BT_SF_OBJECTS && o->mask != BT_SF_ALL;
}

void bt_cli_print_scene(FILE *f, const bt_scene *s)
{
    const char *sep = "";
    for (size_t k = 0; k < NOPTS; k++) {
        if (!field_flag(&opts[k]))
            continue;
        char v[128];
        fmt_field(v, sizeof v, s, opts[k].mask);
        fprintf(f, "%s%s %s", sep, opts[k].name, v);
        sep = " ";
    }
    /* the rest of the list, each object followed by what attaches to it */
    char a[32], b[32], c[128], d[128];
    for (uint32_t k = 1; k < bt_scene_ntori(s); k++) {
        const bt_torus *t = &s->tori[k];
        fmt_num(a, sizeof a, t->R);
        fmt_num(b, sizeof b, t->r);
        fmt_vec(c, sizeof c, t->center);
        fmt_vec(d, sizeof d, t->axis);
        fprintf(f, " --torus %s,%s --center %s --axis %s --color %u,%u,%u", a, b, c, d,
                t->color[0], t->color[1], t->color[2]);
    }
    for (uint32_t k = 0; k < s->nspheres; k++) {
        const bt_sphere *sp = &s->spheres[k];
        fmt_vec(c, sizeof c, sp->center);
        fmt_num(a, sizeof a, sp->radius);
        fprintf(f, " --sphere %s,%s --color %u,%u,%u", c, a, sp->color[0], sp->color[1],
                sp->color[2]);
    }
    for (uint32_t k = 0; k < s->nplanes; k++) {
        const bt_plane *pl = &s->planes[k];
        fmt_vec(c, sizeof c, pl->point);
        fmt_vec(d, sizeof d, pl->normal);
        fprintf(f, " --plane %s,%s --color %u,%u,%u", c, d, pl->color[0], pl->color[1],
                pl->color[2]);
    }
    fputc('\n', f);
}

/* ---- the scene as JSON ----------------------------------------------------- */

static void json_vec(FILE *f, const char *key, bt_vec3 v)
{
    char x[32], y[32], z[32];
    fmt_num(x, sizeof x, v.x);
    fmt_num(y, sizeof y, v.y);
    fmt_num(z, sizeof z, v.z);
    fprintf(f, "\"%s\": [%s, %s, %s]", key, x, y, z);
}

static void json_color(FILE *f, const uint8_t *c)
{
    fprintf(f, "\"color\": [%u, %u, %u]", c[0], c[1], c[2]);
}

void bt_cli_print_scene_json(FILE *f, const bt_scene *s)
{
    char a[32], b[32];
    fmt_num(a, sizeof a, s->cam.fov_deg);
    fprintf(f, "{\"width\": %u, \"height\": %u, ", s->cam.width, s->cam.height);
    json_vec(f, "eye", s->cam.eye);
    fputs(", ", f);
    json_vec(f, "target", s->cam.target);
    fputs(", ", f);
    json_vec(f, "up", s->cam.up);
    fprintf(f, ", \"fov\": %s, ", a);
    json_vec(f, "light", s->light);
    fprintf(f, ", \"method\": \"%s\", \"policy\": \"%s\", \"aa\": %u, \"tori\": [",
            bt_method_name(s->method), bt_policy_name(s->policy), bt_scene_aa(s));
    for (uint32_t k = 0; k < bt_scene_ntori(s); k++) {
        const bt_torus *t = &s->tori[k];
        fmt_num(a, sizeof a, t->R);
        fmt_num(b, sizeof b, t->r);
        fprintf(f, "%s{\"R\": %s, \"r\": %s, ", k ? ", " : "", a, b);
        json_vec(f, "center", t->center);
        fputs(", ", f);
        json_vec(f, "axis", t->axis);
        fputs(", ", f);
        json_color(f, t->color);
        fputc('}', f);
    }
    fputs("], \"spheres\": [", f);
    for (uint32_t k = 0; k < s->nspheres; k++) {
        const bt_sphere *sp = &s->spheres[k];
        fmt_num(a, sizeof a, sp->radius);
        fprintf(f, "%s{", k ? ", " : "");
        json_vec(f, "center", sp->center);
        fprintf(f, ", \"radius\": %s, ", a);
        json_color(f, sp->color);
        fputc('}', f);
    }
    fputs("], \"planes\": [", f);
    for (uint32_t k = 0; k < s->nplanes; k++) {
        const bt_plane *pl = &s->planes[k];
        fprintf(f, "%s{", k ? ", " : "");
        json_vec(f, "point", pl->point);
        fputs(", ", f);
        json_vec(f, "normal", pl->normal);
        fputs(", ", f);
        json_color(f, pl->color);
        fputc('}', f);
    }
    fputs("]}", f);
}

void bt_cli_apply(bt_scene *dst, const bt_scene *src, unsigned m)
{
    if (m & BT_SF_SIZE) {
        dst->cam.width = src->cam.width;
        dst->cam.height = src->cam.height;
    }
    if (m & BT_SF_EYE) dst->cam.eye = src->cam.eye;
    if (m & BT_SF_TARGET) dst->cam.target = src->cam.target;
    if (m & BT_SF_UP) dst->cam.up = src->cam.up;
    if (m & BT_SF_FOV) dst->cam.fov_deg = src->cam.fov_deg;
    if (m & BT_SF_TORUS) {
        dst->torus.R = src->torus.R;
        dst->torus.r = src->torus.r;
    }
    if (m & BT_SF_CENTER) dst->torus.center = src->torus.center;
    if (m & BT_SF_AXIS) dst->torus.axis = src->torus.axis;
    if (m & BT_SF_LIGHT) dst->light = src->light;
    if (m & BT_SF_COLOR) memcpy(dst->torus.color, src->torus.color, sizeof dst->torus.color);
    if (m & BT_SF_METHOD) dst->method = src->method;
    if (m & BT_SF_POLICY) dst->policy = src->policy;
    if (m & BT_SF_AA) dst->aa = src->aa;
    if (m & BT_SF_OBJECTS) {
        /* the whole list after the first torus */
        dst->more_tori = src->more_tori;
        memcpy(&dst->tori[1], &src->tori[1], sizeof dst->tori - sizeof dst->tori[0]);
        dst->nspheres = src->nspheres;
        dst->nplanes = src->nplanes;
        memcpy(dst->spheres, src->spheres, sizeof dst->spheres);
        memcpy(dst->planes, src->planes, sizeof dst->planes);
    }
}

const char *bt_cli_flag_for(const char *msg)
{
    static const struct { const char *field; const char *flag; } map[] = {
        {"width", "--size"}, {"height", "--size"}, {"size", "--size"},
        {"eye", "--eye"}, {"target", "--target"}, {"up", "--up"}, {"fov", "--fov"},
        {"R", "--torus"}, {"r", "--torus"}, {"R, r", "--torus"},
        {"center", "--center"}, {"axis", "--axis"}, {"light", "--light"},
        {"color", "--color"}, {"method", "--method"}, {"policy", "--policy"}, {"aa", "--aa"},
        {"tori", "--torus"}, {"torus", "--torus"}, {"spheres", "--sphere"},
        {"sphere", "--sphere"}, {"plane", "--plane"},
    };
    const char *colon = strchr(msg, ':');
    if (!colon)
        return NULL;
    size_t len = (size_t)(colon - msg);
    const char *bracket = memchr(msg, '[', len); /* "torus[3].r: ..." */
    if (bracket)
        len = (size_t)(bracket - msg);
    for (size_t i = 0; i < sizeof map / sizeof map[0]; i++)
        if (strlen(map[i].field) == len && strncmp(map[i].field, msg, len) == 0)
            return map[i].flag;
    return NULL;
}

/* ---- help ----------------------------------------------------------------- */

void bt_cli_help(FILE *f, const char *prog)
{
    bt_scene def;
    bt_scene_default(&def);
    fprintf(f,
            "usage: %s [FLAGS]                                render in this process\n"
            "       %s --host HOST[:PORT] [FLAGS]             render on a btserver\n"
            "       %s --host HOST[:PORT] --current [-o FILE] render the server's scene\n"
            "       %s --host HOST[:PORT] --watch -o FILE     follow the server's scene\n"
            "       %s --host HOST[:PORT] ping | stats | scene get\n"
            "       %s --host HOST[:PORT] scene set SCENE-FLAGS\n"
            "\n"
            "Renders the torus of the paper \"Exploring backtracing as an O(n) alternative to\n"
            "generalized SDF\" and writes it as an image.  Values may be given as\n"
            "'--flag VALUE' or '--flag=VALUE'; negative numbers are fine ('--eye -3,2,-1').\n",
            prog, prog, prog, prog, prog, prog);
    for (int sec = 0; sec < SEC_COUNT; sec++) {
        fprintf(f, "\n%s:\n", section_title[sec]);
        for (size_t k = 0; k < NOPTS; k++) {
            const opt *o = &opts[k];
            if ((int)o->sec != sec)
                continue;
            char head[64];
            snprintf(head, sizeof head, "%s%s%s%s%s", o->alias ? o->alias : "",
                     o->alias ? ", " : "", o->name, o->arg ? " " : "", o->arg ? o->arg : "");
            fprintf(f, "  %-22s ", head);
            for (const char *p = o->help; *p; p++) {
                fputc(*p, f);
                if (*p == '\n')
                    fprintf(f, "  %-22s ", "");
            }
            if (field_flag(o)) {
                char v[128];
                fmt_field(v, sizeof v, &def, o->mask);
                fprintf(f, " [%s]", v);
            }
            fputc('\n', f);
        }
    }
    fprintf(f,
            "\nCommands (need --host):\n"
            "  ping                   one round trip to the server\n"
            "  stats                  the server's counters\n"
            "  scene get              print the server's scene as flags, to paste back\n"
            "  scene set FLAGS        change the given fields of the server's current scene\n"
            "\nExit status:\n"
            "  0    success\n"
            "  1    run-time error: the render failed, the server answered an error (printed\n"
            "       with its code, name and message), the network, or file I/O (the output,\n"
            "       a --scene or --token-file that cannot be read, a full disk)\n"
            "  2    usage error: unknown flag, bad value (a port too), flags that do not go\n"
            "       together, a scene that does not parse or validate\n"
            "  130  stopped by SIGINT, 143 by SIGTERM: temporaries removed, complete files kept\n");
}
