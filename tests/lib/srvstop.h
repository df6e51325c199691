/* srvstop.h - the end of a Criterion test that ran a real btserver: SIGTERM,
 * expect exit 0 within timeout_ms, expect no sanitizer report in its log
 * (dumped if there is one), remove its temp directory.
 *
 * Header-only and Criterion's: srvutil.c stays free of Criterion, so the
 * benchmark links it too.
 */
#ifndef BT_TESTS_SRVSTOP_H
#define BT_TESTS_SRVSTOP_H

#include <criterion/criterion.h>
#include <signal.h>
#include <sys/wait.h>

#include "tests/lib/srvutil.h"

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

#endif
