/* srvcheck.h - Criterion-side helpers shared by the server's integration
 * tests: the checked stop every test ends with, whether the server's RSS
 * means anything, and running one of the programs to look at its exit code
 * and output.
 *
 * Header-only (static functions) because it uses Criterion's assertions,
 * which tests/lib/srvutil.c (linked into the benchmark too) must not.
 */
#ifndef BT_TESTS_SRVCHECK_H
#define BT_TESTS_SRVCHECK_H

#include <criterion/criterion.h>

#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/lib/srvutil.h"

/* Stops s with SIGTERM, expects a clean exit 0 within timeout_ms (so leaks
 * show too) and a log free of sanitizer reports, then removes its temp
 * directory.  bt_srv_stop_checked waits 20 s. */
static inline void bt_srv_stop_checked_in(bt_srv *s, int timeout_ms)
{
    if (s->pid > 0) {
        int self = bt_srv_stop(s, SIGTERM, timeout_ms);
        cr_expect_eq(self, 0, "btserver did not stop on SIGTERM");
        cr_expect(WIFEXITED(s->status) && WEXITSTATUS(s->status) == 0,
                  "btserver exit status 0x%x", s->status);
    }
    int bad = bt_srv_log_has(s, "AddressSanitizer") || bt_srv_log_has(s, "runtime error") ||
              bt_srv_log_has(s, "LeakSanitizer");
    if (bad)
        bt_srv_dump_log(s);
    cr_expect(!bad, "the server's log has a sanitizer report");
    bt_srv_cleanup(s);
}

static inline void bt_srv_stop_checked(bt_srv *s) { bt_srv_stop_checked_in(s, 20000); }

/* Starts s with BT_FAULT=fault (NULL: none; server/SERVER.md) in its
 * environment and args (NULL-terminated); asserts that it started. */
static inline void bt_srv_start_faulty(bt_srv *s, const char *fault, const char *const *args)
{
    char err[BT_SRVUTIL_ERR];
    if (fault)
        setenv("BT_FAULT", fault, 1);
    int rc = bt_srv_start(s, args, 20000, err);
    unsetenv("BT_FAULT");
    cr_assert_eq(rc, 0, "cannot start btserver: %s", err);
}

/* A connection to s; asserts that it opened. */
static inline int bt_srv_conn_checked(const bt_srv *s, int timeout_ms)
{
    int fd = bt_tcp_connect(s->port, timeout_ms);
    cr_assert_geq(fd, 0, "connect to 127.0.0.1:%d failed", s->port);
    return fd;
}

/* 0 when the server's RSS says nothing about its own memory: under
 * AddressSanitizer (this test is built with it, so the server is too) freed
 * blocks wait in a quarantine of up to 256 MB and every block has redzones;
 * under valgrind the RSS is the tool's.  LeakSanitizer and memcheck look for
 * leaks there instead. */
static inline int bt_srv_rss_meaningful(const bt_srv *s)
{
#if defined(__SANITIZE_ADDRESS__)
    (void)s;
    return 0;
#else
    return !bt_srv_under_valgrind(s);
#endif
}

/* Runs $BT_BIN/prog (else bin/prog) with args (NULL-terminated, at most
 * 22), without $BT_TOKEN; its stdout and stderr into out.  Returns the
 * exit code, -1 if it did not exit. */
static inline int bt_run_prog(const char *prog, const char *const *args, char *out, size_t cap)
{
    int p[2];
    if (pipe(p) != 0)
        return -1;
    pid_t pid = fork();
    if (pid == 0) {
        dup2(p[1], 1);
        dup2(p[1], 2);
        close(p[0]);
        unsetenv("BT_TOKEN");
        const char *bin = getenv("BT_BIN");
        char exe[512];
        snprintf(exe, sizeof exe, "%s/%s", bin && *bin ? bin : "bin", prog);
        const char *argv[24] = {exe};
        for (int i = 0; args[i] && i < 22; i++)
            argv[i + 1] = args[i];
        execv(exe, (char *const *)argv);
        _exit(127);
    }
    close(p[1]);
    size_t len = 0;
    ssize_t r;
    while (len + 1 < cap && (r = read(p[0], out + len, cap - 1 - len)) > 0)
        len += (size_t)r;
    out[len] = '\0';
    close(p[0]);
    int st;
    waitpid(pid, &st, 0);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

#endif
