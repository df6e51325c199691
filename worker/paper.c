/* PLACEHOLDER: replaced by the real paper method. */
#include "render.h"
#include <stdio.h>
void bt_paper_domain(const bt_view *v, uint32_t *nu, uint32_t *nv) { (void)v; *nu = 1; *nv = 1; }
int bt_paper_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    (void)v; (void)t; (void)zb; (void)st;
    if (err) snprintf(err, BT_ERR_LEN, "paper: not built yet");
    return -1;
}
