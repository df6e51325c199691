/* err.c - the error setter (err.h). */
#include "worker/err.h"

#include <stdio.h>

int bt_failv(char *err, const char *fmt, va_list ap)
{
    if (err)
        vsnprintf(err, BT_ERR_LEN, fmt, ap);
    return -1;
}

int bt_fail(char *err, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    bt_failv(err, fmt, ap);
    va_end(ap);
    return -1;
}
