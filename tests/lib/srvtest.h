/* srvtest.h - Criterion-side helpers for tests that run a real btserver.
 *
 * Header-only and Criterion's: srvutil.c stays free of Criterion, so the
 * benchmark links it too.
 */
#ifndef BT_TESTS_SRVTEST_H
#define BT_TESTS_SRVTEST_H

#include <criterion/criterion.h>
#include <signal.h>
#include <sys/wait.h>

#include "tests/lib/srvutil.h"

/* The end of a test: SIGTERM, expect exit 0 within timeout_ms, expect no
 * sanitizer report in the log (dumped if there is one), remove the temp
 * directory. */
static inline void srv_stop_checked(bt_srv *s, int timeout_ms)
{
    if (s->pid > 0) { /* a clean stop at the end, so leaks show too */
        int self = bt_srv_stop(s, SIGTERM, timeout_ms);
        cr_expect_eq(self, 0, "btserver did not stop on SIGTERM");
        cr_expect(WIFEXITED(s->status) && WEXITSTATUS(s->status) == 0, "btserver exit status 0x%x",
                  s->status);
    }
    int bad = bt_srv_log_has(s, "AddressSanitizer") || bt_srv_log_has(s, "runtime error") ||
              bt_srv_log_has(s, "LeakSanitizer");
    if (bad)
        bt_srv_dump_log(s);
    cr_expect(!bad, "the server's log has a sanitizer report");
    bt_srv_cleanup(s);
}

/* 0 when the server's RSS says nothing about its own memory: under
 * AddressSanitizer (this test is built with it, so the server is too) freed
 * blocks wait in a quarantine of up to 256 MB and every block has redzones;
 * under valgrind the RSS is the tool's.  LeakSanitizer and memcheck look for
 * leaks there instead. */
static inline int srv_rss_meaningful(const bt_srv *s)
{
#if defined(__SANITIZE_ADDRESS__)
    (void)s;
    return 0;
#else
    return !bt_srv_under_valgrind(s);
#endif
}

#endif
