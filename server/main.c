/* main.c - btserver: flags, then bt_server_run (server.h). */
#include <errno.h>
#include <getopt.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <unistd.h>

#include "proto/token.h"
#include "server/priv.h"
#include "server/server.h"

static void usage(FILE *f)
{
    fprintf(f,
            "usage: btserver [options]\n"
            "Renders torus frames for btclient over TCP (proto/PROTOCOL.md, server/SERVER.md).\n"
            "\n"
            "  --bind ADDR        address to listen on (default 127.0.0.1)\n"
            "  --port P           TCP port (default %d; 0 picks a free one)\n"
            "  --port-file FILE   once listening, write \"proto=PORT\", \"modbus=PORT\" and\n"
            "                     \"http=PORT\" lines there (temp + rename)\n"
            "  --workers N        worker processes (default: online cores, here %ld; 1..%d)\n"
            "  --cpu-affinity M   auto: pin worker i to the i-th CPU the server may use, when\n"
            "                     there are two or more (default); none: leave it to the\n"
            "                     scheduler\n"
            "  --max-pixels N     largest frame, width * height (default %llu, at most %llu)\n"
            "  --max-clients N    simultaneous connections (default %d); one more gets\n"
            "                     ERROR BUSY and is closed\n"
            "  --frame-timeout MS a frame not done MS after it entered the pool fails with\n"
            "                     ERROR TIMEOUT and its workers are restarted (default %d;\n"
            "                     0 none)\n"
            "  --idle-timeout MS  close a connection that sent nothing and is owed nothing\n"
            "                     for MS (default %d; 0 never)\n"
            "  --request-timeout MS  close a connection whose request, once begun, is not\n"
            "                     whole within MS (default %d; 0 never); with every slot\n"
            "                     taken, the connection with the oldest whole request makes\n"
            "                     room for a new one\n"
            "  --max-output-bytes N  unsent output of all connections together (suffix k, M,\n"
            "                     G: powers of 1024; default a quarter of the RAM, at least\n"
            "                     two largest frames); a connection holding more than its\n"
            "                     share is dropped\n"
            "  --token-file PATH  shared secret (1..%u bytes, one trailing newline ignored):\n"
            "                     RENDER, RENDER_CURRENT and SET_SCENE need a HELLO with it\n"
            "  --user NAME        started as root: bind the ports, then run as NAME (server\n"
            "                     and workers); without it a root server logs a warning\n"
            "  --log-level L      debug, info, warn or error (default info)\n"
            "\n"
            "Modbus TCP (proto/MODBUS.md).  Modbus has no authentication: anyone who can\n"
            "connect can change the scene and start renders.\n"
            "  --modbus-bind ADDR          address to listen on (default 127.0.0.1)\n"
            "  --modbus-port P             TCP port (default %d; 0 picks a free one)\n"
            "  --no-modbus                 no Modbus listener\n"
            "  --modbus-allow CIDR[,CIDR]  only these peers may connect (default: anyone)\n"
            "  --modbus-read-only          every write gets exception 01\n"
            "  --modbus-max-clients N      simultaneous Modbus connections (default %d)\n"
            "  --modbus-idle-timeout MS    close a silent connection after MS (default %d; 0 never)\n",
            BT_DEFAULT_PORT, sysconf(_SC_NPROCESSORS_ONLN), BT_POOL_MAX_WORKERS,
            (unsigned long long)BT_WIRE_MAX_PIXELS, (unsigned long long)BT_WIRE_MAX_PIXELS,
            BT_SRV_DEFAULT_MAX_CLIENTS, BT_SRV_DEFAULT_FRAME_TIMEOUT_MS,
            BT_SRV_DEFAULT_IDLE_TIMEOUT_MS, BT_SRV_DEFAULT_REQUEST_TIMEOUT_MS, BT_MAX_TOKEN,
            BT_MB_DEFAULT_PORT, BT_MB_DEFAULT_MAX_CLIENTS, BT_MB_DEFAULT_IDLE_MS);
    fprintf(f,
            "\n"
            "HTTP (server/HTTP.md): live view (/stream.mjpg), snapshots (/frame.png,\n"
            "/frame.jpg), the scene as JSON (/scene), /metrics (Prometheus), /healthz.\n"
            "  --http-bind ADDR            address to listen on (default 127.0.0.1)\n"
            "  --http-port P               TCP port (default %d; 0 picks a free one); the port\n"
            "                              file gains \"http=PORT\"\n"
            "  --no-http                   no HTTP listener\n"
            "  --http-max-clients N        simultaneous HTTP connections (default %d)\n"
            "  --http-max-fps N            stream frames a second at most (default %d)\n"
            "  --http-read-only            PUT /scene gets 405 (with --token-file it needs\n"
            "                              Authorization: Bearer TOKEN)\n",
            BT_HTTP_DEFAULT_PORT, BT_HTTP_DEFAULT_MAX_CLIENTS, BT_HTTP_DEFAULT_MAX_FPS);
    fprintf(f,
            "\n"
            "  --version          print the version and the protocol version, exit 0\n"
            "  --help             this text\n"
            "\n"
            "SIGINT / SIGTERM: stop accepting, finish the frame in flight (%.0f s at most),\n"
            "stop the workers, exit 0.\n"
            "\n"
            "BT_FAULT=ACTION:tile=N[,frame=F][,width=W] (tests only; server/SERVER.md): a\n"
            "worker crashes (crash, abort, exit) or hangs (hang) on that tile.\n",
            BT_SRV_SHUTDOWN_MS / 1000);
}

/* Every client is a descriptor: lift the soft limit of open files to the
 * hard one (the usual soft 1024 would refuse clients far below
 * --max-clients), and say so when even that is too few. */
static void raise_nofile(const bt_srv_opts *o)
{
    struct rlimit rl;
    if (getrlimit(RLIMIT_NOFILE, &rl) != 0)
        return;
    if (rl.rlim_cur < rl.rlim_max) {
        rlim_t soft = rl.rlim_cur;
        rl.rlim_cur = rl.rlim_max;
        if (setrlimit(RLIMIT_NOFILE, &rl) != 0)
            rl.rlim_cur = soft;
    }
    /* the rest: listeners, self-pipe, worker channels, Modbus clients, log */
    rlim_t need = (rlim_t)o->max_clients + 64 + (o->modbus ? (rlim_t)o->mb.max_clients : 0) +
                  (o->http ? (rlim_t)o->web.max_clients : 0);
    if (rl.rlim_cur != RLIM_INFINITY && rl.rlim_cur < need)
        bt_warn("open-file limit %llu is below what --max-clients %d needs (about %llu): "
                "clients past it wait until others leave",
                (unsigned long long)rl.rlim_cur, o->max_clients, (unsigned long long)need);
}

/* Whole decimal number in [lo, hi]. */
static int parse_u64(const char *flag, const char *s, unsigned long long lo, unsigned long long hi,
                     unsigned long long *out)
{
    char *end;
    errno = 0;
    if (!s || !*s || *s == '-') {
        fprintf(stderr, "btserver: %s: expected a number, got \"%s\"\n", flag, s ? s : "");
        return -1;
    }
    unsigned long long v = strtoull(s, &end, 10);
    if (errno || *end) {
        fprintf(stderr, "btserver: %s: expected a number, got \"%s\"\n", flag, s);
        return -1;
    }
    if (v < lo || v > hi) {
        fprintf(stderr, "btserver: %s: %llu is not in %llu..%llu\n", flag, v, lo, hi);
        return -1;
    }
    *out = v;
    return 0;
}

/* A byte count, with an optional k, M or G (powers of 1024), at least 1. */
static int parse_size(const char *flag, const char *s, uint64_t *out)
{
    char num[32];
    size_t n = s ? strlen(s) : 0;
    unsigned shift = 0;
    if (n > 0 && strchr("kKmMgG", s[n - 1])) {
        char u = s[n - 1];
        shift = (u == 'k' || u == 'K') ? 10 : (u == 'm' || u == 'M') ? 20 : 30;
        n--;
    }
    if (n == 0 || n >= sizeof num) {
        fprintf(stderr, "btserver: %s: expected a byte count such as 512M, got \"%s\"\n", flag,
                s ? s : "");
        return -1;
    }
    memcpy(num, s, n);
    num[n] = '\0';
    unsigned long long v;
    if (parse_u64(flag, num, 1, (1ull << 50) >> shift, &v) != 0)
        return -1;
    *out = (uint64_t)v << shift;
    return 0;
}

enum {
    O_BIND = 1, O_PORT, O_PORT_FILE, O_WORKERS, O_MAX_PIXELS, O_MAX_CLIENTS, O_LOG, O_HELP,
    O_MB_BIND, O_MB_PORT, O_NO_MB, O_MB_ALLOW, O_MB_RO, O_MB_MAX_CLIENTS, O_MB_IDLE, O_VERSION,
    O_FRAME_TIMEOUT, O_IDLE_TIMEOUT, O_TOKEN_FILE, O_USER, O_CPU_AFFINITY,
    O_REQUEST_TIMEOUT, O_MAX_OUTPUT,
    O_HTTP_BIND, O_HTTP_PORT, O_NO_HTTP, O_HTTP_MAX_CLIENTS, O_HTTP_MAX_FPS, O_HTTP_RO
};

static const struct option opts[] = {
    {"bind", required_argument, NULL, O_BIND},
    {"port", required_argument, NULL, O_PORT},
    {"port-file", required_argument, NULL, O_PORT_FILE},
    {"workers", required_argument, NULL, O_WORKERS},
    {"cpu-affinity", required_argument, NULL, O_CPU_AFFINITY},
    {"max-pixels", required_argument, NULL, O_MAX_PIXELS},
    {"max-clients", required_argument, NULL, O_MAX_CLIENTS},
    {"frame-timeout", required_argument, NULL, O_FRAME_TIMEOUT},
    {"idle-timeout", required_argument, NULL, O_IDLE_TIMEOUT},
    {"request-timeout", required_argument, NULL, O_REQUEST_TIMEOUT},
    {"max-output-bytes", required_argument, NULL, O_MAX_OUTPUT},
    {"token-file", required_argument, NULL, O_TOKEN_FILE},
    {"user", required_argument, NULL, O_USER},
    {"log-level", required_argument, NULL, O_LOG},
    {"help", no_argument, NULL, O_HELP},
    {"version", no_argument, NULL, O_VERSION},
    {"modbus-bind", required_argument, NULL, O_MB_BIND},
    {"modbus-port", required_argument, NULL, O_MB_PORT},
    {"no-modbus", no_argument, NULL, O_NO_MB},
    {"modbus-allow", required_argument, NULL, O_MB_ALLOW},
    {"modbus-read-only", no_argument, NULL, O_MB_RO},
    {"modbus-max-clients", required_argument, NULL, O_MB_MAX_CLIENTS},
    {"modbus-idle-timeout", required_argument, NULL, O_MB_IDLE},
    {"http-bind", required_argument, NULL, O_HTTP_BIND},
    {"http-port", required_argument, NULL, O_HTTP_PORT},
    {"no-http", no_argument, NULL, O_NO_HTTP},
    {"http-max-clients", required_argument, NULL, O_HTTP_MAX_CLIENTS},
    {"http-max-fps", required_argument, NULL, O_HTTP_MAX_FPS},
    {"http-read-only", no_argument, NULL, O_HTTP_RO},
    {NULL, 0, NULL, 0},
};

/* The flags' outcome: go on, or exit with this code. */
#define OPT_OK (-1)

/* A whole number flag in [lo, hi] into *out. */
static int int_opt(const char *flag, const char *arg, unsigned long long lo, unsigned long long hi,
                   int *out)
{
    unsigned long long v;
    if (parse_u64(flag, arg, lo, hi, &v) != 0)
        return 2;
    *out = (int)v;
    return OPT_OK;
}

static void opts_default(bt_srv_opts *o)
{
    memset(o, 0, sizeof *o);
    o->bind = "127.0.0.1";
    o->port = BT_DEFAULT_PORT;
    long cores = sysconf(_SC_NPROCESSORS_ONLN);
    o->workers = cores < 1 ? 1 : cores > BT_POOL_MAX_WORKERS ? BT_POOL_MAX_WORKERS : (int)cores;
    o->cpu_affinity = 1;
    o->max_pixels = BT_WIRE_MAX_PIXELS;
    o->max_clients = BT_SRV_DEFAULT_MAX_CLIENTS;
    o->frame_timeout_ms = BT_SRV_DEFAULT_FRAME_TIMEOUT_MS;
    o->idle_timeout_ms = BT_SRV_DEFAULT_IDLE_TIMEOUT_MS;
    o->request_timeout_ms = BT_SRV_DEFAULT_REQUEST_TIMEOUT_MS;
    o->modbus = 1;
    bt_mb_opts_default(&o->mb);
    o->http = 1;
    bt_http_opts_default(&o->web);
}

/* --token-file, --user and --log-level: each read and checked now. */
static int access_option(bt_srv_opts *o, int ch, const char *arg)
{
    char err[BT_ERR_LEN];
    if (ch == O_TOKEN_FILE) {
        int loose = 0;
        if (bt_token_read(arg, o->token, &o->token_len, &loose, err) != 0) {
            fprintf(stderr, "btserver: --token-file: %s\n", err);
            return 2;
        }
        if (loose)
            fprintf(stderr, "btserver: warning: token file %s is readable by others "
                            "(chmod 600 it)\n", arg);
        return OPT_OK;
    }
    if (ch == O_USER) {
        uid_t uid;
        gid_t gid;
        if (bt_priv_lookup(arg, &uid, &gid, err) != 0) {
            fprintf(stderr, "btserver: %s\n", err);
            return 2;
        }
        if (uid == 0) {
            fprintf(stderr, "btserver: --user %s: that user is root; name an unprivileged one\n",
                    arg);
            return 2;
        }
        o->user = arg;
        return OPT_OK;
    }
    bt_log_level l; /* O_LOG */
    if (bt_log_parse_level(arg, &l) != 0) {
        fprintf(stderr, "btserver: --log-level: \"%s\" is not debug, info, warn or error\n", arg);
        return 2;
    }
    bt_log_set_level(l);
    return OPT_OK;
}

/* The --modbus-* flags and --no-modbus. */
static int modbus_option(bt_srv_opts *o, int ch, const char *arg)
{
    switch (ch) {
    case O_MB_BIND:
        o->mb.bind = arg;
        return OPT_OK;
    case O_MB_PORT:
        o->modbus_port_set = 1;
        return int_opt("--modbus-port", arg, 0, 65535, &o->mb.port);
    case O_NO_MB:
        o->modbus = 0;
        return OPT_OK;
    case O_MB_ALLOW: {
        bt_mb_cidr list[BT_MB_MAX_ALLOW];
        int nl;
        char err[BT_ERR_LEN];
        if (bt_mb_allow_parse(arg, list, BT_MB_MAX_ALLOW, &nl, err) != 0) {
            fprintf(stderr, "btserver: %s\n", err);
            return 2;
        }
        o->mb.allow = arg;
        return OPT_OK;
    }
    case O_MB_RO:
        o->mb.read_only = 1;
        return OPT_OK;
    case O_MB_MAX_CLIENTS:
        return int_opt("--modbus-max-clients", arg, 1, 10000, &o->mb.max_clients);
    default: /* O_MB_IDLE */
        return int_opt("--modbus-idle-timeout", arg, 0, 86400000, &o->mb.idle_ms);
    }
}

/* The --http-* flags and --no-http (server/HTTP.md). */
static int http_option(bt_srv_opts *o, int ch, const char *arg)
{
    switch (ch) {
    case O_HTTP_BIND:
        o->web.bind = arg;
        return OPT_OK;
    case O_HTTP_PORT:
        o->web.port_set = 1;
        return int_opt("--http-port", arg, 0, 65535, &o->web.port);
    case O_NO_HTTP:
        o->http = 0;
        return OPT_OK;
    case O_HTTP_MAX_CLIENTS:
        return int_opt("--http-max-clients", arg, 1, 10000, &o->web.max_clients);
    case O_HTTP_MAX_FPS:
        return int_opt("--http-max-fps", arg, 1, 1000, &o->web.max_fps);
    default: /* O_HTTP_RO */
        o->web.read_only = 1;
        return OPT_OK;
    }
}

/* One flag (getopt_long's ch, its value arg): OPT_OK, or the exit code. */
static int apply_option(bt_srv_opts *o, int ch, const char *arg)
{
    unsigned long long v;
    switch (ch) {
    case O_BIND:
        o->bind = arg;
        return OPT_OK;
    case O_PORT:
        return int_opt("--port", arg, 0, 65535, &o->port);
    case O_PORT_FILE:
        o->port_file = arg;
        return OPT_OK;
    case O_WORKERS:
        return int_opt("--workers", arg, 1, BT_POOL_MAX_WORKERS, &o->workers);
    case O_CPU_AFFINITY:
        if (strcmp(arg, "auto") != 0 && strcmp(arg, "none") != 0) {
            fprintf(stderr, "btserver: --cpu-affinity: \"%s\" is not auto or none\n", arg);
            return 2;
        }
        o->cpu_affinity = strcmp(arg, "auto") == 0;
        return OPT_OK;
    case O_MAX_PIXELS:
        if (parse_u64("--max-pixels", arg, 1, BT_WIRE_MAX_PIXELS, &v) != 0)
            return 2;
        o->max_pixels = v;
        return OPT_OK;
    case O_MAX_CLIENTS:
        return int_opt("--max-clients", arg, 1, 100000, &o->max_clients);
    case O_FRAME_TIMEOUT:
        return int_opt("--frame-timeout", arg, 0, 86400000, &o->frame_timeout_ms);
    case O_IDLE_TIMEOUT:
        return int_opt("--idle-timeout", arg, 0, 86400000, &o->idle_timeout_ms);
    case O_REQUEST_TIMEOUT:
        return int_opt("--request-timeout", arg, 0, 86400000, &o->request_timeout_ms);
    case O_MAX_OUTPUT:
        return parse_size("--max-output-bytes", arg, &o->max_output_bytes) != 0 ? 2 : OPT_OK;
    case O_TOKEN_FILE:
    case O_USER:
    case O_LOG:
        return access_option(o, ch, arg);
    case O_MB_BIND:
    case O_MB_PORT:
    case O_NO_MB:
    case O_MB_ALLOW:
    case O_MB_RO:
    case O_MB_MAX_CLIENTS:
    case O_MB_IDLE:
        return modbus_option(o, ch, arg);
    case O_HTTP_BIND:
    case O_HTTP_PORT:
    case O_NO_HTTP:
    case O_HTTP_MAX_CLIENTS:
    case O_HTTP_MAX_FPS:
    case O_HTTP_RO:
        return http_option(o, ch, arg);
    default:
        return 2;
    }
}

/* The flags into o: OPT_OK, or the exit code (--help and --version: 0). */
static int parse_args(int argc, char **argv, bt_srv_opts *o)
{
    int ch;
    opterr = 0;
    while ((ch = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        if (ch == O_VERSION) {
            printf("btserver %s (protocol %u)\n", BT_VERSION, BT_PROTO_VERSION);
            return 0;
        }
        if (ch == 'h' || ch == O_HELP) {
            usage(stdout);
            return 0;
        }
        if (ch == '?' || ch == ':') {
            if (optopt)
                fprintf(stderr, "btserver: option needs a value or is unknown: %s\n",
                        argv[optind - 1]);
            else
                fprintf(stderr, "btserver: unknown option %s\n", argv[optind - 1]);
            usage(stderr);
            return 2;
        }
        int rc = apply_option(o, ch, optarg);
        if (rc != OPT_OK)
            return rc;
    }
    if (optind < argc) {
        fprintf(stderr, "btserver: unexpected argument \"%s\"\n", argv[optind]);
        return 2;
    }
    size_t frame = bt_srv_max_frame_bytes(o->max_pixels);
    if (o->max_output_bytes && o->max_output_bytes < frame) {
        fprintf(stderr,
                "btserver: --max-output-bytes %llu is less than one largest frame (%zu bytes "
                "for --max-pixels %llu)\n",
                (unsigned long long)o->max_output_bytes, frame, (unsigned long long)o->max_pixels);
        return 2;
    }
    return OPT_OK;
}

int main(int argc, char **argv)
{
    bt_srv_opts o;
    opts_default(&o);
    int rc = parse_args(argc, argv, &o);
    if (rc != OPT_OK)
        return rc;
    raise_nofile(&o);
    return bt_server_run(&o);
}
