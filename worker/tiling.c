/* tiling.c - which methods may be tiled, and how (render.h): the renderer's
 * knowledge, asked by the server's planner (server/frame.c). */
#include "render.h"

bt_tiling bt_method_tiling(const bt_scene *s)
{
    switch (s->method) {
    case BT_METHOD_PAPER: /* center and first depend on the order of the squares */
        return s->policy == BT_POLICY_DEPTH ? BT_TILING_PARAM : BT_TILING_ONE;
    case BT_METHOD_BACKTRACE:
        return BT_TILING_PARAM;
    default:
        return BT_TILING_ROWS;
    }
}
