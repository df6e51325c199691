/* log.h - the server's log: one line per event on stderr, with a UTC
 * timestamp and a level, e.g.
 *     2026-12-14T03:04:05.123Z INFO  listening proto=127.0.0.1:7878
 * Lines below the configured level are dropped.  Not for signal handlers.
 */
#ifndef BT_SRV_LOG_H
#define BT_SRV_LOG_H

typedef enum bt_log_level {
    BT_LOG_DEBUG = 0, /* per-request and per-frame detail */
    BT_LOG_INFO = 1,  /* lifecycle: listening, clients, workers, shutdown */
    BT_LOG_WARN = 2,  /* a client misbehaved, a worker died */
    BT_LOG_ERROR = 3, /* a system call failed, the server cannot go on */
} bt_log_level;

void bt_log_set_level(bt_log_level l);
bt_log_level bt_log_get_level(void);
/* "debug", "info", "warn" (or "warning"), "error"; 0 and *out set, or -1. */
int bt_log_parse_level(const char *name, bt_log_level *out);
/* Tag put after the level, e.g. "worker 1"; NULL for none (the parent). */
void bt_log_set_tag(const char *tag);

void bt_log(bt_log_level l, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

#define bt_debug(...) bt_log(BT_LOG_DEBUG, __VA_ARGS__)
#define bt_info(...) bt_log(BT_LOG_INFO, __VA_ARGS__)
#define bt_warn(...) bt_log(BT_LOG_WARN, __VA_ARGS__)
#define bt_error(...) bt_log(BT_LOG_ERROR, __VA_ARGS__)

#endif
