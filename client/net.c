/* PLACEHOLDER: replaced by the real protocol client. */
#include "client/net.h"
#include <stdio.h>
bt_conn *bt_conn_open(const char *hp, int t, char err[BT_ERR_LEN]) { (void)hp; (void)t; if (err) snprintf(err, BT_ERR_LEN, "network client not built yet"); return NULL; }
void bt_conn_close(bt_conn *c) { (void)c; }
int bt_conn_ping(bt_conn *c, char err[BT_ERR_LEN]) { (void)c; (void)err; return -1; }
int bt_conn_render(bt_conn *c, const bt_scene *s, unsigned w, bt_frame *o, bt_remote_stats *r, char err[BT_ERR_LEN]) { (void)c; (void)s; (void)w; (void)o; (void)r; (void)err; return -1; }
int bt_conn_render_current(bt_conn *c, unsigned w, bt_frame *o, bt_remote_stats *r, char err[BT_ERR_LEN]) { (void)c; (void)w; (void)o; (void)r; (void)err; return -1; }
int bt_conn_get_scene(bt_conn *c, bt_scene *s, uint32_t *g, char err[BT_ERR_LEN]) { (void)c; (void)s; (void)g; (void)err; return -1; }
int bt_conn_set_scene(bt_conn *c, const bt_scene *s, uint32_t *g, char err[BT_ERR_LEN]) { (void)c; (void)s; (void)g; (void)err; return -1; }
int bt_conn_wait_scene(bt_conn *c, uint32_t k, int t, uint32_t *g, char err[BT_ERR_LEN]) { (void)c; (void)k; (void)t; (void)g; (void)err; return -1; }
int bt_conn_stats(bt_conn *c, char *t, size_t n, char err[BT_ERR_LEN]) { (void)c; (void)t; (void)n; (void)err; return -1; }
