/* PLACEHOLDER: replaced by the real analytic method. */
#include "render.h"
#include <stdio.h>

int bt_analytic_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)v; (void)t; (void)zb; (void)st;
    if (err) snprintf(err, BT_ERR_LEN, "analytic: not built yet");
    return -1;
}
