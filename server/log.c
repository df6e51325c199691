/* log.c - timestamped, levelled lines on stderr. */
#include "server/log.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

static bt_log_level g_level = BT_LOG_INFO;
static char g_tag[32];

void bt_log_set_level(bt_log_level l) { g_level = l; }
bt_log_level bt_log_get_level(void) { return g_level; }

void bt_log_set_tag(const char *tag)
{
    if (tag)
        snprintf(g_tag, sizeof g_tag, "%s", tag);
    else
        g_tag[0] = '\0';
}

int bt_log_parse_level(const char *name, bt_log_level *out)
{
    static const struct { const char *name; bt_log_level l; } t[] = {
        {"debug", BT_LOG_DEBUG}, {"info", BT_LOG_INFO},   {"warn", BT_LOG_WARN},
        {"warning", BT_LOG_WARN}, {"error", BT_LOG_ERROR},
    };
    for (size_t i = 0; i < sizeof t / sizeof t[0]; i++)
        if (strcmp(name, t[i].name) == 0) {
            *out = t[i].l;
            return 0;
        }
    return -1;
}

void bt_log(bt_log_level l, const char *fmt, ...)
{
    static const char *const names[] = {"DEBUG", "INFO ", "WARN ", "ERROR"};
    if (l < g_level)
        return;
    struct timespec ts;
    struct tm tm;
    clock_gettime(CLOCK_REALTIME, &ts);
    gmtime_r(&ts.tv_sec, &tm);
    char line[1024];
    int n = snprintf(line, sizeof line, "%04d-%02d-%02dT%02d:%02d:%02d.%03ldZ %s ",
                     tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min,
                     tm.tm_sec, ts.tv_nsec / 1000000L, names[l]);
    if (g_tag[0] && n < (int)sizeof line)
        n += snprintf(line + n, sizeof line - (size_t)n, "[%s] ", g_tag);
    va_list ap;
    va_start(ap, fmt);
    if (n < (int)sizeof line)
        n += vsnprintf(line + n, sizeof line - (size_t)n, fmt, ap);
    va_end(ap);
    if (n > (int)sizeof line - 2)
        n = (int)sizeof line - 2;
    line[n++] = '\n';
    /* one write per line, so lines of the parent and the workers never interleave */
    ssize_t w = write(STDERR_FILENO, line, (size_t)n);
    (void)w;
}
