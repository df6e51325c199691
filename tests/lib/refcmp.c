/* PLACEHOLDER: replaced by the real comparison. */
#include "tests/lib/refcmp.h"
#include <string.h>
void bt_cmp_frames(const bt_frame *f, const bt_frame *ref, bt_cmp *out) { (void)f; (void)ref; memset(out, 0, sizeof *out); }
int bt_cmp_scene(const bt_scene *s, bt_method m, bt_cmp *out, bt_frame *fo, bt_frame *ro, char err[BT_ERR_LEN]) { (void)s; (void)m; (void)out; (void)fo; (void)ro; (void)err; return -1; }
