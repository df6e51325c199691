/* srvutil.c - spawning btserver, procfs and /dev/shm checks, raw sockets. */
#define _GNU_SOURCE
#include "tests/lib/srvutil.h"

#include <arpa/inet.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/time.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

double bt_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static void nap(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

static void log_tail(const bt_srv *s, char *out, size_t cap)
{
    out[0] = '\0';
    FILE *f = fopen(s->log, "r");
    if (!f)
        return;
    char buf[4096];
    fseek(f, 0, SEEK_END);
    long sz = ftell(f), from = sz > (long)sizeof buf - 1 ? sz - (long)sizeof buf + 1 : 0;
    fseek(f, from, SEEK_SET);
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    buf[n] = '\0';
    fclose(f);
    size_t keep = cap > 1 ? cap - 1 : 0;
    const char *p = n > keep ? buf + (n - keep) : buf;
    size_t m = strlen(p) < keep ? strlen(p) : keep;
    memcpy(out, p, m);
    out[m] = '\0';
}

int bt_srv_log_has(const bt_srv *s, const char *needle)
{
    FILE *f = fopen(s->log, "r");
    if (!f)
        return 0;
    char line[1024];
    int hit = 0;
    while (!hit && fgets(line, sizeof line, f))
        hit = strstr(line, needle) != NULL;
    fclose(f);
    return hit;
}

void bt_srv_dump_log(const bt_srv *s)
{
    FILE *f = fopen(s->log, "r");
    if (!f)
        return;
    char line[1024];
    fprintf(stderr, "---- %s\n", s->log);
    while (fgets(line, sizeof line, f))
        fputs(line, stderr);
    fclose(f);
}

int bt_srv_start(bt_srv *s, const char *const *args, int timeout_ms, char err[BT_SRVUTIL_ERR])
{
    return bt_srv_start_owned(s, args, (uid_t)-1, (gid_t)-1, timeout_ms, err);
}

int bt_srv_start_owned(bt_srv *s, const char *const *args, uid_t uid, gid_t gid, int timeout_ms,
                       char err[BT_SRVUTIL_ERR])
{
    memset(s, 0, sizeof *s);
    snprintf(s->dir, sizeof s->dir, "/tmp/bt-srv-XXXXXX");
    if (!mkdtemp(s->dir)) {
        snprintf(err, BT_SRVUTIL_ERR, "mkdtemp: %s", strerror(errno));
        return -1;
    }
    if (uid != (uid_t)-1 && chown(s->dir, uid, gid) != 0) {
        snprintf(err, BT_SRVUTIL_ERR, "chown %s: %s", s->dir, strerror(errno));
        return -1;
    }
    snprintf(s->port_file, sizeof s->port_file, "%s/port", s->dir);
    snprintf(s->log, sizeof s->log, "%s/log", s->dir);
    const char *bin = getenv("BT_BIN");
    char exe[512];
    snprintf(exe, sizeof exe, "%s/btserver", bin && *bin ? bin : "bin");

    const char *argv[80];
    int n = 0;
    argv[n++] = exe;
    argv[n++] = "--bind";
    argv[n++] = "127.0.0.1";
    argv[n++] = "--port";
    argv[n++] = "0";
    argv[n++] = "--port-file";
    argv[n++] = s->port_file;
    for (int i = 0; args && args[i] && n < 76; i++)
        argv[n++] = args[i];
    if (getenv("BT_SRV_DEBUG")) { /* later flags win */
        argv[n++] = "--log-level";
        argv[n++] = "debug";
    }
    argv[n] = NULL;

    pid_t parent = getpid();
    pid_t pid = fork();
    if (pid < 0) {
        snprintf(err, BT_SRVUTIL_ERR, "fork: %s", strerror(errno));
        return -1;
    }
    if (pid == 0) {
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        if (getppid() != parent)
            _exit(127);
        int fd = open(s->log, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        if (fd >= 0) {
            dup2(fd, 2);
            close(fd);
        }
        int nul = open("/dev/null", O_RDWR);
        if (nul >= 0) {
            dup2(nul, 0);
            dup2(nul, 1);
            close(nul);
        }
        signal(SIGPIPE, SIG_DFL);
        sigset_t none;
        sigemptyset(&none);
        sigprocmask(SIG_SETMASK, &none, NULL);
        execv(exe, (char *const *)argv);
        fprintf(stderr, "exec %s: %s\n", exe, strerror(errno));
        _exit(127);
    }
    s->pid = pid;
    double end = bt_ms() + timeout_ms;
    for (;;) {
        FILE *f = fopen(s->port_file, "r");
        if (f) {
            char line[128];
            while (fgets(line, sizeof line, f))
                if (sscanf(line, "proto=%d", &s->port) == 1)
                    break;
            fclose(f);
            if (s->port > 0)
                return 0;
        }
        int st;
        if (waitpid(pid, &st, WNOHANG) == pid) {
            s->pid = 0;
            s->status = st;
            char tail[160];
            log_tail(s, tail, sizeof tail);
            snprintf(err, BT_SRVUTIL_ERR, "btserver exited (status 0x%x) before listening: %s", st,
                     tail);
            return -1;
        }
        if (bt_ms() > end) {
            bt_srv_stop(s, SIGKILL, 1000);
            snprintf(err, BT_SRVUTIL_ERR, "btserver wrote no port file in %d ms", timeout_ms);
            return -1;
        }
        nap(5);
    }
}

int bt_srv_stop(bt_srv *s, int sig, int timeout_ms)
{
    if (s->pid <= 0)
        return 0;
    kill(s->pid, sig);
    double end = bt_ms() + timeout_ms;
    for (;;) {
        int st;
        pid_t r = waitpid(s->pid, &st, WNOHANG);
        if (r == s->pid) {
            s->status = st;
            s->pid = 0;
            return 0;
        }
        if (r < 0 && errno != EINTR) {
            s->pid = 0;
            return -1;
        }
        if (bt_ms() > end)
            break;
        nap(5);
    }
    kill(s->pid, SIGKILL);
    waitpid(s->pid, &s->status, 0);
    s->pid = 0;
    return -1;
}

void bt_srv_cleanup(bt_srv *s)
{
    if (!s->dir[0] || getenv("BT_SRV_KEEP"))
        return;
    unlink(s->port_file);
    unlink(s->log);
    char tmp[512];
    DIR *d = opendir(s->dir);
    if (d) { /* e.g. a port file's temp name */
        struct dirent *e;
        while ((e = readdir(d)))
            if (e->d_name[0] != '.') {
                snprintf(tmp, sizeof tmp, "%s/%s", s->dir, e->d_name);
                unlink(tmp);
            }
        closedir(d);
    }
    rmdir(s->dir);
    s->dir[0] = '\0';
}

/* Reads field `state` and `ppid` of /proc/pid/stat. */
static int proc_stat(pid_t pid, char *state, pid_t *ppid)
{
    char path[64], buf[512];
    snprintf(path, sizeof path, "/proc/%d/stat", (int)pid);
    FILE *f = fopen(path, "r");
    if (!f)
        return -1;
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = '\0';
    char *p = strrchr(buf, ')'); /* the command name may hold spaces */
    int pp;
    if (!p || sscanf(p + 1, " %c %d", state, &pp) != 2)
        return -1;
    *ppid = pp;
    return 0;
}

int bt_children(pid_t pid, pid_t *out, int cap)
{
    DIR *d = opendir("/proc");
    if (!d)
        return 0;
    int n = 0;
    struct dirent *e;
    while ((e = readdir(d)) && n < cap) {
        char *end;
        long v = strtol(e->d_name, &end, 10);
        if (*end || v <= 0)
            continue;
        char st;
        pid_t pp;
        if (proc_stat((pid_t)v, &st, &pp) == 0 && pp == pid)
            out[n++] = (pid_t)v;
    }
    closedir(d);
    return n;
}

uint64_t bt_cpus_allowed(pid_t pid)
{
    char path[64], line[256];
    snprintf(path, sizeof path, "/proc/%d/status", (int)pid);
    FILE *f = fopen(path, "r");
    uint64_t mask = 0;
    if (!f)
        return 0;
    while (fgets(line, sizeof line, f))
        if (strncmp(line, "Cpus_allowed_list:", 18) == 0) {
            char *p = line + 18;
            while (*p) { /* "0-1,3" */
                while (*p == ' ' || *p == '\t' || *p == ',')
                    p++;
                if (*p < '0' || *p > '9')
                    break;
                long a = strtol(p, &p, 10), b = a;
                if (*p == '-')
                    b = strtol(p + 1, &p, 10);
                for (long c = a; c <= b && c < 64; c++)
                    mask |= 1ull << c;
            }
        }
    fclose(f);
    return mask;
}

int bt_pid_gone(pid_t pid)
{
    char st;
    pid_t pp;
    if (proc_stat(pid, &st, &pp) != 0)
        return 1;
    return st == 'Z' || st == 'X';
}

int bt_srv_under_valgrind(const bt_srv *s)
{
    char path[64], exe[512];
    snprintf(path, sizeof path, "/proc/%d/exe", (int)s->pid);
    ssize_t n = readlink(path, exe, sizeof exe - 1);
    if (n <= 0)
        return 0;
    exe[n] = '\0';
    return strstr(exe, "valgrind") != NULL || strstr(exe, "memcheck") != NULL;
}

long bt_rss_kb(pid_t pid)
{
    char path[64], line[256];
    snprintf(path, sizeof path, "/proc/%d/status", (int)pid);
    FILE *f = fopen(path, "r");
    if (!f)
        return -1;
    long kb = -1;
    while (kb < 0 && fgets(line, sizeof line, f))
        if (sscanf(line, "VmRSS: %ld kB", &kb) != 1)
            kb = -1;
    fclose(f);
    return kb;
}

int bt_fd_count(pid_t pid)
{
    char path[64];
    snprintf(path, sizeof path, "/proc/%d/fd", (int)pid);
    DIR *d = opendir(path);
    if (!d)
        return -1;
    int n = 0;
    struct dirent *e;
    while ((e = readdir(d)))
        n += e->d_name[0] != '.';
    closedir(d);
    return n;
}

void bt_shm_snapshot(bt_shm_snap *snap)
{
    snap->names[0] = '\0';
    DIR *d = opendir("/dev/shm");
    if (!d)
        return;
    size_t len = 0;
    struct dirent *e;
    while ((e = readdir(d))) {
        if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, ".."))
            continue;
        int w = snprintf(snap->names + len, sizeof snap->names - len, "%s\n", e->d_name);
        if (w < 0 || (size_t)w >= sizeof snap->names - len)
            break;
        len += (size_t)w;
    }
    closedir(d);
}

int bt_shm_new_entries(const bt_shm_snap *before, char *out, size_t cap)
{
    bt_shm_snap now;
    bt_shm_snapshot(&now);
    int count = 0;
    size_t len = 0;
    if (cap)
        out[0] = '\0';
    char *save = NULL;
    for (char *name = strtok_r(now.names, "\n", &save); name; name = strtok_r(NULL, "\n", &save)) {
        if (strncmp(name, "bxfi_", 5) == 0)
            continue; /* Criterion's own (BoxFort), from tests running alongside */
        char key[300];
        snprintf(key, sizeof key, "%s\n", name);
        /* at the start of the list or after a newline */
        const char *hit = before->names;
        int found = 0;
        while ((hit = strstr(hit, key))) {
            if (hit == before->names || hit[-1] == '\n') {
                found = 1;
                break;
            }
            hit++;
        }
        if (found)
            continue;
        count++;
        if (len < cap) {
            int w = snprintf(out + len, cap - len, "%s\n", name);
            if (w > 0)
                len += (size_t)w;
        }
    }
    return count;
}

int bt_tcp_connect(int port, int timeout_ms)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0)
        return -1;
    struct timeval tv = {timeout_ms / 1000, (timeout_ms % 1000) * 1000};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons((uint16_t)port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) != 0) {
        close(fd);
        return -1;
    }
    return fd;
}

int bt_send_all(int fd, const void *p, size_t n)
{
    const uint8_t *b = p;
    while (n > 0) {
        ssize_t w = send(fd, b, n, MSG_NOSIGNAL);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0)
            return -1;
        b += w;
        n -= (size_t)w;
    }
    return 0;
}

int bt_recv_all(int fd, void *p, size_t n, int timeout_ms)
{
    uint8_t *b = p;
    double end = bt_ms() + timeout_ms;
    while (n > 0) {
        int left = (int)(end - bt_ms());
        if (left <= 0)
            return -1;
        struct pollfd pf = {fd, POLLIN, 0};
        int r = poll(&pf, 1, left);
        if (r < 0 && errno == EINTR)
            continue;
        if (r <= 0)
            return -1;
        ssize_t got = recv(fd, b, n, 0);
        if (got < 0 && (errno == EINTR || errno == EAGAIN))
            continue;
        if (got == 0)
            return 1;
        if (got < 0)
            return errno == ECONNRESET ? 1 : -1;
        b += got;
        n -= (size_t)got;
    }
    return 0;
}

int bt_wait_closed(int fd, int timeout_ms)
{
    double end = bt_ms() + timeout_ms;
    uint8_t sink[4096];
    for (;;) {
        int left = (int)(end - bt_ms());
        if (left <= 0)
            return 0;
        struct pollfd pf = {fd, POLLIN, 0};
        int r = poll(&pf, 1, left);
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0)
            return -1;
        if (r == 0)
            return 0;
        ssize_t got = recv(fd, sink, sizeof sink, 0);
        if (got == 0 || (got < 0 && errno == ECONNRESET))
            return 1;
        if (got < 0 && errno != EINTR && errno != EAGAIN)
            return -1;
    }
}
