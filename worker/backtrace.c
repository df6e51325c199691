/* PLACEHOLDER: replaced by the real backtrace method. */
#include "render.h"
#include <stdio.h>
void bt_backtrace_domain(const bt_view *v, uint32_t *nu, uint32_t *nv) { (void)v; *nu = 1; *nv = 1; }
int bt_backtrace_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)v; (void)t; (void)zb; (void)st;
    if (err) snprintf(err, BT_ERR_LEN, "backtrace: not built yet");
    return -1;
}
