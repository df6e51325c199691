/* cli.h - btclient's command line: flags into a request, and a scene back into flags.
 *
 * Parsing is separate from doing (client/btclient.c) so that every usage
 * error is found before a file is touched or a socket opened, and so that
 * the help text is generated from the same table that parses: a flag cannot
 * exist without being documented.
 */
#ifndef BT_CLIENT_CLI_H
#define BT_CLIENT_CLI_H

#include <stdio.h>
#include "worker/scene.h"

#include "proto/proto.h"
#define BT_CLIENT_VERSION BT_VERSION /* proto/proto.h */

/* Exit statuses of btclient. */
#define BT_EXIT_OK 0
#define BT_EXIT_RUNTIME 1 /* render failed, server error, network, file I/O (a scene file too) */
#define BT_EXIT_USAGE 2   /* bad flag, bad value (a port too), invalid scene */
/* Stopped by a signal: 128 + its number, after the temporaries are removed. */
#define BT_EXIT_SIGINT 130
#define BT_EXIT_SIGTERM 143

#define BT_CLI_DEFAULT_OUT "torus.png"
#define BT_CLI_DEFAULT_TIMEOUT_MS 30000
#define BT_CLI_MAX_REPEAT 1000000u

/* What btclient was asked to do. */
typedef enum bt_cli_cmd {
    BT_CMD_RENDER = 0, /* render a frame (in-process, or on --host) and write it */
    BT_CMD_PING,       /* server round trip */
    BT_CMD_STATS,      /* server counters */
    BT_CMD_SCENE_GET,  /* print the server's current scene as flags */
    BT_CMD_SCENE_SET,  /* change the server's current scene */
} bt_cli_cmd;

/* Scene flags given on the command line, one bit each: `scene set` changes
 * only these fields of the server's scene. */
#define BT_SF_SIZE   (1u << 0)  /* --size */
#define BT_SF_EYE    (1u << 1)  /* --eye */
#define BT_SF_TARGET (1u << 2)  /* --target */
#define BT_SF_UP     (1u << 3)  /* --up */
#define BT_SF_FOV    (1u << 4)  /* --fov */
#define BT_SF_TORUS  (1u << 5)  /* --torus R,r */
#define BT_SF_CENTER (1u << 6)  /* --center */
#define BT_SF_AXIS   (1u << 7)  /* --axis */
#define BT_SF_LIGHT  (1u << 8)  /* --light */
#define BT_SF_COLOR  (1u << 9)  /* --color */
#define BT_SF_METHOD (1u << 10) /* --method */
#define BT_SF_POLICY (1u << 11) /* --policy */
#define BT_SF_OBJECTS (1u << 12) /* the tori after the first, the spheres and planes:
                                    --sphere, --plane, a second --torus, and
                                    --center/--axis/--color of those */
#define BT_SF_AA     (1u << 13) /* --aa */
#define BT_SF_ALL ((1u << 14) - 1u) /* --scene FILE: everything */

typedef struct bt_cli {
    bt_cli_cmd cmd;
    bt_scene scene;      /* bt_scene_default, then the scene flags */
    unsigned scene_mask; /* BT_SF_* of the scene flags given */
    const char *host;    /* --host; NULL renders in-process */
    const char *out;     /* -o; BT_CLI_DEFAULT_OUT when not given */
    unsigned repeat;     /* --repeat, >= 1 */
    int timeout_ms;      /* --timeout, 0: unbounded */
    const char *token_file; /* --token-file; NULL: $BT_TOKEN, if set */
    int stats;           /* --stats */
    int depth;           /* --depth */
    int alpha;           /* --alpha: coverage as A in PNG and TIFF */
    int srgb;            /* --srgb: 8-bit files sRGB-encoded */
    int current;         /* --current */
    int watch;           /* --watch */
    int help;            /* --help: print help, do nothing else */
    int version;         /* --version */
    /* Where the per-object flags go (see --help): */
    uint32_t cur_torus;  /* --center, --axis: the latest --torus's (0 before any) */
    int color_kind;      /* --color: the latest object: 0 torus, 1 sphere, 2 plane */
    uint32_t color_idx;
    unsigned torus_flags; /* --torus flags so far: the first sets torus 0 */
    int other_object;    /* set by a handler: it changed an object other than torus 0 */
    unsigned orbit;      /* --orbit N: frames of an orbit animation, 0: none */
    int out_given;       /* -o was given (a benchmark run writes a file only then) */
    int repeat_given;    /* --repeat was given */
    int quiet;           /* --quiet: no progress line, no status lines */
    int json;            /* --json: the summary, stats or scene as one JSON object */
    int io_error;        /* bt_cli_parse failed on file I/O (--scene), not on usage */
} bt_cli;

/* --orbit: at most this many frames, shown at this rate in a .gif. */
#define BT_CLI_MAX_ORBIT 3600u
#define BT_CLI_ORBIT_FPS 20u

/* Parses argv (argv[0] is the program) into *cli.  Checks the syntax of every
 * value and which flags go together; does not validate the scene's semantics
 * (bt_scene_validate does).  A --scene FILE is read first, wherever it
 * stands, and the other scene flags then change its scene.  Returns 0, or
 * -1 with err naming the flag (and cli->io_error set when the failure was
 * reading the scene file rather than a usage error). */
int bt_cli_parse(int argc, char **argv, bt_cli *cli, char err[BT_ERR_LEN]);

/* The full help text, exit statuses included. */
void bt_cli_help(FILE *f, const char *prog);

/* Copies the fields selected by mask (BT_SF_*) from src into dst. */
void bt_cli_apply(bt_scene *dst, const bt_scene *src, unsigned mask);

/* Writes s as one line of btclient flags that parse back to the same scene
 * (numbers printed to round-trip exactly). */
void bt_cli_print_scene(FILE *f, const bt_scene *s);

/* d as the shortest decimal that reads back as exactly d (integers without
 * a fraction): what bt_cli_print_scene writes, valid JSON for finite d. */
void bt_cli_fmt_num(char *buf, size_t cap, double d);
/* v as "x,y,z", each number as bt_cli_fmt_num writes it. */
void bt_cli_fmt_vec(char *buf, size_t cap, bt_vec3 v);

/* Writes s as one JSON object (keys: docs/btclient.1, --json). */
void bt_cli_print_scene_json(FILE *f, const bt_scene *s);

/* The flag that sets the field a bt_scene_validate message starts with
 * ("fov: ..." -> "--fov"), or NULL if none matches. */
const char *bt_cli_flag_for(const char *validate_msg);

#endif
