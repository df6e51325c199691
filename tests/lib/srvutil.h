/* srvutil.h - run a real btserver from a test or a benchmark, and talk to it
 * with raw sockets.
 *
 * bt_srv_start forks and execs $BT_BIN/btserver (else bin/btserver) with
 * --bind 127.0.0.1 --port 0 --port-file <tmp> plus the caller's arguments,
 * its stderr going to a log file, and waits until the port file appears (the
 * server writes it once listening, workers forked).  The child gets
 * PR_SET_PDEATHSIG(SIGKILL) so a crashed test leaves no server behind.
 *
 * Environment: BT_SRV_DEBUG=1 adds --log-level debug; BT_SRV_KEEP=1 keeps
 * the temp directory (port file, log) for a look afterwards.
 *
 * Only libc and procfs here: no codec, no Criterion, so the benchmark links
 * it too.  Status convention: 0 / -1 with err (BT_ERR_LEN) where there is one.
 */
#ifndef BT_TESTS_SRVUTIL_H
#define BT_TESTS_SRVUTIL_H

#include <stddef.h>
#include <stdint.h>
#include <sys/types.h>

#define BT_SRVUTIL_ERR 256
#define BT_SRVUTIL_MAX_PIDS 128

typedef struct bt_srv {
    pid_t pid;              /* the btserver process; 0 once reaped */
    int port;               /* its proto= port */
    int status;             /* wait status once reaped */
    char dir[64];           /* private temp directory (port file, log) */
    char port_file[128];
    char log[128];
} bt_srv;

/* Starts a server; args is NULL-terminated (may be NULL).  Waits up to
 * timeout_ms for the port file.  0, or -1 with err (and the log's tail). */
int bt_srv_start(bt_srv *s, const char *const *args, int timeout_ms, char err[BT_SRVUTIL_ERR]);
/* The same with the temp directory chowned to uid:gid first, so a server
 * that drops to that user (--user) can still write and remove its port
 * file there. */
int bt_srv_start_owned(bt_srv *s, const char *const *args, uid_t uid, gid_t gid, int timeout_ms,
                       char err[BT_SRVUTIL_ERR]);
/* Sends sig and waits up to timeout_ms for the exit (then SIGKILL and reap).
 * Returns 0 if it exited by itself (s->status holds the wait status), -1 if
 * it had to be killed. */
int bt_srv_stop(bt_srv *s, int sig, int timeout_ms);
/* Removes the temp directory (call after stop). */
void bt_srv_cleanup(bt_srv *s);
/* 1 if the server's log holds needle (e.g. a sanitizer report). */
int bt_srv_log_has(const bt_srv *s, const char *needle);
/* Prints the server's log to stderr (for a failing test). */
void bt_srv_dump_log(const bt_srv *s);

/* Direct children of pid, from /proc.  Returns the count (at most cap). */
int bt_children(pid_t pid, pid_t *out, int cap);
/* The CPUs pid may run on, as a bit mask (CPUs 0..63), from
 * /proc/pid/status; 0 if unreadable. */
uint64_t bt_cpus_allowed(pid_t pid);
/* 1 if no such process exists any more (or it is a zombie not ours to reap). */
int bt_pid_gone(pid_t pid);

/* 1 if the server process runs under valgrind (BT_BIN's wrapper of `make
 * valgrind`): its RSS is the tool's, and it fakes RLIMIT_NOFILE. */
int bt_srv_under_valgrind(const bt_srv *s);
/* VmRSS of pid in KiB, from /proc/pid/status; -1 if unreadable. */
long bt_rss_kb(pid_t pid);
/* Open descriptors of pid (entries of /proc/pid/fd); -1 if unreadable. */
int bt_fd_count(pid_t pid);

/* /dev/shm snapshot: names, newline-separated. */
typedef struct bt_shm_snap {
    char names[8192];
} bt_shm_snap;
void bt_shm_snapshot(bt_shm_snap *snap);
/* Entries in /dev/shm now that were not in before; names into out (cap
 * bytes, newline-separated).  Returns their count.  Criterion's own
 * "bxfi_*" entries (from tests running in parallel) are not counted. */
int bt_shm_new_entries(const bt_shm_snap *before, char *out, size_t cap);

/* Blocking TCP connection to 127.0.0.1:port with send/receive timeouts.
 * Returns the fd or -1. */
int bt_tcp_connect(int port, int timeout_ms);
/* Writes all n bytes.  0 or -1. */
int bt_send_all(int fd, const void *p, size_t n);
/* Reads exactly n bytes, waiting at most timeout_ms in all.  0: done; 1: EOF
 * first; -1: error or timeout. */
int bt_recv_all(int fd, void *p, size_t n, int timeout_ms);
/* Waits up to timeout_ms for the peer to close: 1 closed (EOF or reset),
 * 0 still open, -1 error.  Discards what arrives meanwhile. */
int bt_wait_closed(int fd, int timeout_ms);

/* Milliseconds, monotonic. */
double bt_ms(void);

#endif
