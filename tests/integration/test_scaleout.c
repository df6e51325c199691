/* test_scaleout.c - frames across machines: two btservers behind Debian's
 * haproxy, running docker/haproxy.cfg, the file compose uses.  Only its
 * addresses change, through the environment variables the file reads
 * (BT_LISTEN, BT_DNS, BT_BACKEND); every other line is what a deployment runs.
 *
 * The file finds its servers as it does under compose, through DNS: it asks
 * for the name "btserver".  Here a small responder in a child process answers
 * that name with 127.0.0.1 and 127.0.0.2, and the two servers listen on the
 * same port at those two loopback addresses, so HAProxy's server-template
 * fills two slots exactly as it does for two replicas.
 *
 * Checks: the config is valid (haproxy -c); frames through HAProxy are
 * bit-identical to the in-process render; with one connection per frame both
 * servers serve frames (their own STATS say so); after SIGKILL to one of
 * them, frames keep coming, from the other.
 *
 * Needs /usr/sbin/haproxy (scripts/deps.sh installs it; BT_HAPROXY overrides
 * the path) and skips with a message without it.  BT_SRV_KEEP=1 keeps the
 * temp directory (HAProxy's log) for a look afterwards.
 */
#define _GNU_SOURCE
#include <criterion/criterion.h>

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/time.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "tests/lib/srvutil.h"
#include "tests/lib/srvwire.h"
#include "worker/render.h"

#define IO_MS 60000        /* bound on one reply; generous: the machine is shared */
#define UP_MS 30000        /* HAProxy resolving and checking its servers */
#define DNS_NAME "btserver" /* the replica name in docker/haproxy.cfg */
#define NSRV 2
#define NSCENES 3

static const char *const srv_ip[NSRV] = {"127.0.0.1", "127.0.0.2"};

static bt_srv srv[NSRV];
static pid_t dns_pid, hap_pid;
static char dir[64];           /* haproxy's log and -c output */
static char hap_log[128];
static char cfg[512];          /* the committed docker/haproxy.cfg */
static char env_listen[64], env_dns[64], env_backend[64];
static int lb_port;

static void nap(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

static const char *haproxy_path(void)
{
    const char *p = getenv("BT_HAPROXY");
    return p && *p ? p : "/usr/sbin/haproxy";
}

/* docker/haproxy.cfg: from the current directory (make test runs in the
 * repository), else from a parent of $BT_BIN. */
static int find_cfg(void)
{
    if (access("docker/haproxy.cfg", R_OK) == 0) {
        snprintf(cfg, sizeof cfg, "docker/haproxy.cfg");
        return 0;
    }
    const char *bin = getenv("BT_BIN");
    if (!bin || !*bin)
        return -1;
    for (int up = 1; up <= 3; up++) {
        char p[512];
        int n = snprintf(p, sizeof p, "%s", bin);
        for (int i = 0; i < up && n > 0 && (size_t)n < sizeof p; i++)
            n += snprintf(p + n, sizeof p - (size_t)n, "/..");
        if (n > 0 && (size_t)n < sizeof p)
            snprintf(p + n, sizeof p - (size_t)n, "/docker/haproxy.cfg");
        if (access(p, R_OK) == 0) {
            snprintf(cfg, sizeof cfg, "%s", p);
            return 0;
        }
    }
    return -1;
}

static void dump_file(const char *path)
{
    FILE *f = fopen(path, "r");
    if (!f)
        return;
    char line[1024];
    fprintf(stderr, "---- %s\n", path);
    while (fgets(line, sizeof line, f))
        fputs(line, stderr);
    fclose(f);
}

static void dump_logs(void)
{
    if (hap_log[0])
        dump_file(hap_log);
    for (int i = 0; i < NSRV; i++)
        if (srv[i].log[0])
            bt_srv_dump_log(&srv[i]);
}

/* cr_assert with the logs of every process on failure. */
#define must(cond, ...)                  \
    do {                                 \
        if (!(cond)) {                   \
            dump_logs();                 \
            cr_assert_fail(__VA_ARGS__); \
        }                                \
    } while (0)

/* ---- sockets ------------------------------------------------------------- */

static int inet_addr_of(const char *ip, int port, struct sockaddr_in *a)
{
    memset(a, 0, sizeof *a);
    a->sin_family = AF_INET;
    a->sin_port = htons((uint16_t)port);
    return inet_pton(AF_INET, ip, &a->sin_addr) == 1 ? 0 : -1;
}

/* A socket of `type` bound to ip:port (0: any free port); its port in *got. */
static int bound(const char *ip, int type, int port, int *got)
{
    struct sockaddr_in a;
    if (inet_addr_of(ip, port, &a) != 0)
        return -1;
    int fd = socket(AF_INET, type | SOCK_CLOEXEC, 0);
    if (fd < 0)
        return -1;
    socklen_t al = sizeof a;
    if (bind(fd, (struct sockaddr *)&a, sizeof a) != 0 ||
        getsockname(fd, (struct sockaddr *)&a, &al) != 0) {
        close(fd);
        return -1;
    }
    if (got)
        *got = ntohs(a.sin_port);
    return fd;
}

/* A TCP port free right now on every address in ips (the caller binds it
 * soon after; a clash only makes a server fail to start, and we retry). */
static int free_port(const char *const *ips, int n)
{
    for (int attempt = 0; attempt < 50; attempt++) {
        int port = 0, fd = bound(ips[0], SOCK_STREAM, 0, &port);
        if (fd < 0)
            return -1;
        int ok = 1;
        for (int i = 1; i < n && ok; i++) {
            int fd2 = bound(ips[i], SOCK_STREAM, port, NULL);
            if (fd2 < 0)
                ok = 0;
            else
                close(fd2);
        }
        close(fd);
        if (ok)
            return port;
    }
    return -1;
}

static int connect_to(const char *ip, int port, int timeout_ms)
{
    struct sockaddr_in a;
    if (inet_addr_of(ip, port, &a) != 0)
        return -1;
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0)
        return -1;
    struct timeval tv = {timeout_ms / 1000, (timeout_ms % 1000) * 1000};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) != 0) {
        close(fd);
        return -1;
    }
    return fd;
}

/* ---- a DNS responder: DNS_NAME -> the servers' addresses ------------------
 * Just what HAProxy's resolvers ask: one question per query.  A queries for
 * DNS_NAME get one A record per server, other types of that name an empty
 * answer, other names NXDOMAIN.  The EDNS record of the query is dropped
 * from the reply (plain DNS is a valid answer to it). */

static void dns_serve(int fd)
{
    uint8_t q[1500], r[1500];
    for (;;) {
        struct sockaddr_storage from;
        socklen_t fl = sizeof from;
        ssize_t n = recvfrom(fd, q, sizeof q, 0, (struct sockaddr *)&from, &fl);
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0)
            _exit(1);
        /* a query (QR clear), standard opcode, exactly one question */
        if (n < 12 || (q[2] & 0xf8) != 0 || q[4] != 0 || q[5] != 1)
            continue;
        size_t off = 12, nl = 0;
        char name[256];
        int ok = 1;
        while (off < (size_t)n && q[off] != 0) {
            size_t l = q[off];
            if (l > 63 || off + 1 + l >= (size_t)n || nl + l + 2 > sizeof name) {
                ok = 0;
                break;
            }
            if (nl)
                name[nl++] = '.';
            memcpy(name + nl, q + off + 1, l);
            nl += l;
            off += 1 + l;
        }
        if (!ok || off + 5 > (size_t)n)
            continue;
        name[nl] = '\0';
        off++; /* the root label */
        unsigned qtype = (unsigned)q[off] << 8 | q[off + 1];
        off += 4; /* type, class */

        memcpy(r, q, off);
        int known = strcasecmp(name, DNS_NAME) == 0;
        r[2] = (uint8_t)(0x84 | (q[2] & 0x01)); /* QR, AA, RD as asked */
        r[3] = (uint8_t)(0x80 | (known ? 0 : 3)); /* RA; NOERROR or NXDOMAIN */
        memset(r + 6, 0, 6);                     /* no answers, authority, extra yet */
        size_t len = off;
        unsigned an = 0;
        if (known && qtype == 1)
            for (int i = 0; i < NSRV; i++) {
                static const uint8_t rr[] = {0xc0, 0x0c, 0, 1, 0, 1, 0, 0, 0, 60, 0, 4};
                struct in_addr ip;
                inet_pton(AF_INET, srv_ip[i], &ip);
                memcpy(r + len, rr, sizeof rr);
                memcpy(r + len + sizeof rr, &ip, 4);
                len += sizeof rr + 4;
                an++;
            }
        r[7] = (uint8_t)an;
        sendto(fd, r, len, 0, (struct sockaddr *)&from, fl);
    }
}

static int dns_start(void)
{
    int port = 0, fd = bound("127.0.0.1", SOCK_DGRAM, 0, &port);
    cr_assert_geq(fd, 0, "DNS responder: cannot bind a UDP port: %s", strerror(errno));
    pid_t parent = getpid();
    pid_t pid = fork();
    cr_assert_geq(pid, 0, "fork: %s", strerror(errno));
    if (pid == 0) {
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        if (getppid() != parent)
            _exit(1);
        dns_serve(fd);
        _exit(0);
    }
    close(fd);
    dns_pid = pid;
    return port;
}

/* ---- haproxy ----------------------------------------------------------------- */

/* Runs haproxy with argv (after the program), the BT_* variables set and
 * both outputs appended to `log`.  Returns the child's pid. */
static pid_t haproxy_spawn(const char *const *args, const char *log)
{
    pid_t parent = getpid();
    pid_t pid = fork();
    cr_assert_geq(pid, 0, "fork: %s", strerror(errno));
    if (pid != 0)
        return pid;
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() != parent)
        _exit(127);
    int fd = open(log, O_WRONLY | O_CREAT | O_APPEND, 0644);
    if (fd >= 0) {
        dup2(fd, 1);
        dup2(fd, 2);
        close(fd);
    }
    int nul = open("/dev/null", O_RDONLY);
    if (nul >= 0) {
        dup2(nul, 0);
        close(nul);
    }
    /* an empty value: the variable unset, so the file's default applies */
    const char *const vars[][2] = {
        {"BT_LISTEN", env_listen}, {"BT_DNS", env_dns}, {"BT_BACKEND", env_backend}};
    for (size_t i = 0; i < sizeof vars / sizeof vars[0]; i++) {
        if (vars[i][1][0])
            setenv(vars[i][0], vars[i][1], 1);
        else
            unsetenv(vars[i][0]);
    }
    sigset_t none;
    sigemptyset(&none);
    sigprocmask(SIG_SETMASK, &none, NULL);
    const char *argv[16];
    int n = 0;
    argv[n++] = haproxy_path();
    for (int i = 0; args[i] && n < 15; i++)
        argv[n++] = args[i];
    argv[n] = NULL;
    execv(argv[0], (char *const *)argv);
    fprintf(stderr, "exec %s: %s\n", argv[0], strerror(errno));
    _exit(127);
}

static void skip_without_haproxy(void)
{
    if (access(haproxy_path(), X_OK) != 0)
        cr_skip_test("%s not found: install Debian's haproxy (scripts/deps.sh) to run the "
                     "scale-out test",
                     haproxy_path());
}

static void setup_dirs(void)
{
    snprintf(dir, sizeof dir, "/tmp/bt-scaleout-XXXXXX");
    cr_assert_not_null(mkdtemp(dir), "mkdtemp: %s", strerror(errno));
    snprintf(hap_log, sizeof hap_log, "%s/haproxy.log", dir);
    cr_assert_eq(find_cfg(), 0, "docker/haproxy.cfg not found (run from the repository)");
}

/* haproxy -c on the committed file with the current BT_* values. */
static void check_cfg(void)
{
    const char *args[] = {"-c", "-f", cfg, NULL};
    pid_t pid = haproxy_spawn(args, hap_log);
    int st = 0;
    cr_assert_eq(waitpid(pid, &st, 0), pid);
    must(WIFEXITED(st) && WEXITSTATUS(st) == 0,
         "haproxy -c -f %s (BT_LISTEN='%s' BT_DNS='%s' BT_BACKEND='%s', '' for the file's "
         "default) refused the config (status 0x%x)",
         cfg, env_listen, env_dns, env_backend, st);
}

static void teardown(void)
{
    for (int i = 0; i < NSRV; i++) {
        if (srv[i].pid > 0)
            bt_srv_stop(&srv[i], SIGTERM, 15000);
        bt_srv_cleanup(&srv[i]);
    }
    pid_t *kids[] = {&hap_pid, &dns_pid};
    for (size_t i = 0; i < sizeof kids / sizeof kids[0]; i++)
        if (*kids[i] > 0) {
            kill(*kids[i], SIGKILL);
            waitpid(*kids[i], NULL, 0);
            *kids[i] = 0;
        }
    if (dir[0] && !getenv("BT_SRV_KEEP")) {
        unlink(hap_log);
        rmdir(dir);
    }
}

/* ---- scenes and frames ------------------------------------------------------ */

/* Frames small enough to be quick, different enough to exercise the
 * methods: the paper's view, a close view cut by the frame, a tilted
 * self-intersecting torus. */
static void scene(int k, bt_scene *s)
{
    bt_scene_default(s);
    switch (k) {
    case 0:
        s->cam.width = 480;
        s->cam.height = 270;
        break;
    case 1:
        s->method = BT_METHOD_ANALYTIC;
        s->cam.eye = v3(2, -4, 1.5);
        s->cam.target = v3(1, 0, 0);
        s->cam.fov_deg = 70;
        s->cam.width = 321;
        s->cam.height = 203;
        break;
    default:
        s->method = BT_METHOD_PAPER;
        s->torus.R = 1.0;
        s->torus.r = 1.3;
        s->torus.axis = v3(0.3, 0.2, 1);
        s->cam.eye = v3(0, -6, 3);
        s->cam.width = 256;
        s->cam.height = 256;
        break;
    }
}

static bt_scene scenes[NSCENES];
static bt_frame refs[NSCENES];

static void make_references(void)
{
    for (int k = 0; k < NSCENES; k++) {
        char err[BT_ERR_LEN];
        scene(k, &scenes[k]);
        cr_assert_eq(bt_render_frame(&scenes[k], NULL, &refs[k], err), 0, "in-process render: %s",
                     err);
    }
}

static void free_references(void)
{
    for (int k = 0; k < NSCENES; k++)
        bt_frame_free(&refs[k]);
}

/* One frame through HAProxy on a connection of its own.  0: a FRAME
 * bit-identical to the in-process render; 1: no FRAME (why says what came);
 * -1: a FRAME that differs (why says where). */
static int frame_through_lb(int k, uint32_t rid, char *why, size_t cap)
{
    int fd = connect_to("127.0.0.1", lb_port, IO_MS);
    if (fd < 0) {
        snprintf(why, cap, "connect to HAProxy at 127.0.0.1:%d: %s", lb_port, strerror(errno));
        return 1;
    }
    bt_wire_frame f;
    uint16_t code = 0;
    int rc = w_render(fd, rid, &scenes[k], BT_OUT_DEPTH | BT_OUT_STATS, &f, &code, IO_MS);
    close(fd);
    if (rc == 1) {
        snprintf(why, cap, "server error %u (%s)", code, bt_err_name(code));
        return 1;
    }
    if (rc != 0) {
        snprintf(why, cap, "no reply (HAProxy closed the connection, or a timeout)");
        return 1;
    }
    int same = w_frame_equal(&f, &refs[k], why, cap);
    if (same && !f.depth) {
        snprintf(why, cap, "FRAME without the depth plane asked for");
        same = 0;
    }
    bt_wire_frame_free(&f);
    return same ? 0 : -1;
}

/* Counter `name` of server i, asked directly (not through HAProxy). */
static long long stat_of(int i, const char *name)
{
    int fd = connect_to(srv_ip[i], srv[i].port, IO_MS);
    if (fd < 0)
        return -1;
    long long v = w_stat(fd, name, IO_MS);
    close(fd);
    return v;
}

static long long frames_of(int i) { return stat_of(i, "frames"); }

/* ---- the tests ----------------------------------------------------------------- */

/* The file as compose runs it (the defaults of its variables), then with the
 * loopback addresses the scale-out test gives it. */
Test(scaleout, haproxy_accepts_the_config, .fini = teardown, .timeout = 60)
{
    skip_without_haproxy();
    setup_dirs();
    env_listen[0] = env_dns[0] = env_backend[0] = '\0';
    check_cfg();

    snprintf(env_listen, sizeof env_listen, "127.0.0.1:%d", 7878);
    snprintf(env_dns, sizeof env_dns, "127.0.0.1:%d", 53);
    snprintf(env_backend, sizeof env_backend, "%s:%d", DNS_NAME, 7878);
    check_cfg();
}

Test(scaleout, two_servers_behind_haproxy, .fini = teardown, .timeout = 300)
{
    skip_without_haproxy();
    setup_dirs();
    make_references();

    /* Two servers on one port at two loopback addresses, like two replicas
     * answering to one name; the port must be free on both. */
    int port = -1;
    for (int attempt = 0; attempt < 5; attempt++) {
        port = free_port(srv_ip, NSRV);
        cr_assert_gt(port, 0, "no TCP port free on both %s and %s", srv_ip[0], srv_ip[1]);
        char ps[16], err[BT_SRVUTIL_ERR];
        snprintf(ps, sizeof ps, "%d", port);
        int started = 0;
        for (int i = 0; i < NSRV; i++) {
            /* no Modbus door, as on the compose replicas (two doors on the
             * default port would collide) */
            const char *args[] = {"--bind", srv_ip[i], "--port", ps, "--workers", "2",
                                  "--no-modbus", NULL};
            if (bt_srv_start(&srv[i], args, 20000, err) != 0) {
                fprintf(stderr, "scaleout: server %s:%d did not start (retrying): %s\n",
                        srv_ip[i], port, err);
                break;
            }
            started++;
        }
        if (started == NSRV)
            break;
        for (int i = 0; i < started; i++) {
            bt_srv_stop(&srv[i], SIGKILL, 5000);
            bt_srv_cleanup(&srv[i]);
        }
        port = -1;
    }
    cr_assert_gt(port, 0, "could not start two btservers on one port");
    for (int i = 0; i < NSRV; i++)
        cr_assert_eq(srv[i].port, port, "server %d listens on %d, asked for %d", i, srv[i].port,
                     port);

    int dns_port = dns_start();
    const char *lo[] = {"127.0.0.1"};
    lb_port = free_port(lo, 1);
    cr_assert_gt(lb_port, 0, "no free port for HAProxy");
    snprintf(env_listen, sizeof env_listen, "127.0.0.1:%d", lb_port);
    snprintf(env_dns, sizeof env_dns, "127.0.0.1:%d", dns_port);
    snprintf(env_backend, sizeof env_backend, "%s:%d", DNS_NAME, port);
    check_cfg();

    const char *args[] = {"-db", "-f", cfg, NULL};
    hap_pid = haproxy_spawn(args, hap_log);

    /* HAProxy listening: it accepts. */
    double end = bt_ms() + UP_MS;
    for (;;) {
        int fd = connect_to("127.0.0.1", lb_port, 1000);
        if (fd >= 0) {
            close(fd);
            break;
        }
        int st;
        must(waitpid(hap_pid, &st, WNOHANG) != hap_pid, "haproxy exited (status 0x%x)", st);
        must(bt_ms() < end, "haproxy does not listen on 127.0.0.1:%d after %d ms", lb_port, UP_MS);
        nap(20);
    }

    /* Until HAProxy has resolved the name and checked the servers, it closes
     * the connections it cannot place: wait for a first frame.  After that
     * every frame must arrive, and be the in-process frame bit for bit. */
    uint32_t rid = 1;
    char why[256];
    int rc;
    while ((rc = frame_through_lb(0, rid, why, sizeof why)) == 1) {
        must(bt_ms() < end, "no frame through HAProxy after %d ms: %s", UP_MS, why);
        nap(100);
    }
    must(rc == 0, "frame 0 through HAProxy differs from the in-process render: %s", why);
    rid++;
    int sent = 1;

    /* A new connection per frame: leastconn takes turns among idle servers,
     * so both serve soon (a server HAProxy has not yet checked may wait a
     * round or two). */
    long long f0 = 0, f1 = 0;
    for (;;) {
        f0 = frames_of(0);
        f1 = frames_of(1);
        must(f0 >= 0 && f1 >= 0, "STATS from the servers directly: %lld, %lld", f0, f1);
        if ((f0 >= 2 && f1 >= 2 && sent >= 8) || bt_ms() > end)
            break;
        int k = sent % NSCENES;
        rc = frame_through_lb(k, rid++, why, sizeof why);
        must(rc == 0, "frame %d (scene %d) through HAProxy: %s", sent, k, why);
        sent++;
    }
    cr_log_info("%d frames through HAProxy: %lld served by %s, %lld by %s", sent, f0, srv_ip[0],
                f1, srv_ip[1]);
    must(f0 >= 2 && f1 >= 2, "after %d frames one connection each, server %s served %lld and %s %lld",
         sent, srv_ip[0], f0, srv_ip[1], f1);
    must(f0 + f1 == sent, "the servers count %lld + %lld frames, %d were sent", f0, f1, sent);

    /* Several connections at once: each gets its frame, from either server. */
    int fds[4];
    for (int i = 0; i < 4; i++) {
        fds[i] = connect_to("127.0.0.1", lb_port, IO_MS);
        must(fds[i] >= 0, "connect to HAProxy: %s", strerror(errno));
        bt_buf b;
        w_buf(&b);
        must(bt_enc_render(&b, 100 + (uint32_t)i, BT_OUT_DEPTH, &scenes[i % NSCENES], NULL) == 0 &&
                 w_flush(fds[i], &b) == 0,
             "sending RENDER on connection %d", i);
        bt_buf_free(&b);
    }
    for (int i = 0; i < 4; i++) {
        wmsg m;
        must(w_read(fds[i], &m, IO_MS) == 0, "no reply on concurrent connection %d", i);
        bt_wire_frame f;
        int dec = m.h.type == BT_MSG_FRAME && m.h.rid == 100 + (uint32_t)i &&
                  bt_dec_frame(m.p, m.h.len, &f, NULL) == 0;
        w_free(&m);
        must(dec, "concurrent connection %d: reply type 0x%02x is not its FRAME", i, m.h.type);
        int same = w_frame_equal(&f, &refs[i % NSCENES], why, sizeof why);
        bt_wire_frame_free(&f);
        must(same, "concurrent connection %d: %s", i, why);
        close(fds[i]);
    }
    sent += 4;

    /* One server dies without a word.  HAProxy's next connection to it is
     * refused, it redispatches to the other, and its health check soon takes
     * the dead one out: frames keep flowing, all from the survivor. */
    long long before = frames_of(1);
    must(before >= 0, "STATS from %s", srv_ip[1]);
    bt_srv_stop(&srv[0], SIGKILL, 5000);
    const int after_kill = 9;
    for (int i = 0; i < after_kill; i++) {
        int k = i % NSCENES;
        rc = frame_through_lb(k, rid++, why, sizeof why);
        must(rc == 0, "frame %d after %s was killed (scene %d): %s", i, srv_ip[0], k, why);
    }
    long long now = frames_of(1);
    must(now - before == after_kill, "the survivor %s served %lld of the %d frames after the kill",
         srv_ip[1], now - before, after_kill);

    /* Idle for 5 s: HAProxy's health check (inter 2s, fall 2) marks the dead
     * server down, and keeps PINGing the survivor.  Those PINGs are well-formed
     * requests (its request count grows, its error count does not), and their
     * PONGs match the check's expect, else the survivor too would now be down
     * and the frames below would find no server. */
    long long req0 = stat_of(1, "requests"), err0 = stat_of(1, "errors");
    nap(5000);
    long long req1 = stat_of(1, "requests"), err1 = stat_of(1, "errors");
    must(req0 >= 0 && req1 - req0 >= 3,
         "the survivor got %lld requests in 5 s idle: no health-check PINGs?", req1 - req0);
    must(err1 == err0, "the survivor counted %lld errors in 5 s idle: the health check is not "
                       "a valid PING", err1 - err0);
    for (int i = 0; i < 3; i++) {
        rc = frame_through_lb(i, rid++, why, sizeof why);
        must(rc == 0, "frame %d, 5 s after the kill: %s", i, why);
    }
    must(frames_of(1) - before == after_kill + 3, "the survivor did not serve every frame");
    int st;
    must(waitpid(hap_pid, &st, WNOHANG) == 0, "haproxy exited during the test");
    free_references();
}
