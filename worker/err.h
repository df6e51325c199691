/* err.h - the one error convention of the tree: a function that can fail
 * takes `char err[BT_ERR_LEN]` (may be NULL), returns 0, or -1 with err
 * holding one line that says why.  bt_fail is its one setter (as redis's
 * anet.c has one): every layer (worker, proto, server, client, the test
 * helpers) formats its errors through it. */
#ifndef BT_ERR_H
#define BT_ERR_H

#include <stdarg.h>

#define BT_ERR_LEN 256

/* Formats a message into err (if not NULL) and returns -1. */
int bt_fail(char *err, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
/* The same with a va_list. */
int bt_failv(char *err, const char *fmt, va_list ap) __attribute__((format(printf, 2, 0)));

#endif
