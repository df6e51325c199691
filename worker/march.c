/* PLACEHOLDER: replaced by the real march method. */
#include "render.h"
#include <stdio.h>

int bt_march_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)v; (void)t; (void)zb; (void)st;
    if (err) snprintf(err, BT_ERR_LEN, "march: not built yet");
    return -1;
}
