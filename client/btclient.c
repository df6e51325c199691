/* PLACEHOLDER: replaced by the real command line. */
#include "worker/render.h"
#include <stdio.h>
int main(void) { bt_scene s; bt_frame f; char err[BT_ERR_LEN]; bt_scene_default(&s); if (bt_render_frame(&s, NULL, &f, err)) { fprintf(stderr, "%s\n", err); return 1; } bt_frame_free(&f); return 0; }
