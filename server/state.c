/* state.c - the current scene, its generation, and the last frame. */
#include "server/state.h"
#include "proto/proto.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void bt_state_init(bt_state *st, const bt_limits *lim)
{
    memset(st, 0, sizeof *st);
    st->lim = *lim;
    bt_scene_default(&st->scene);
    st->generation = 1;
}

void bt_state_free(bt_state *st)
{
    bt_frame_free(&st->last);
    free(st->last_runs);
    st->last_runs = NULL;
    st->last_runs_cap = 0;
    st->last_runs_state = 0;
    st->last_cap = 0;
    st->has_last = 0;
}

uint32_t bt_state_set_scene(bt_state *st, const bt_scene *s, char err[BT_ERR_LEN])
{
    if (bt_scene_validate(s, &st->lim, err) != 0)
        return 0;
    st->scene = *s;
    st->generation++;
    if (st->generation == 0) /* 0 means "no generation" on the wire; skip it on wrap */
        st->generation = 1;
    return st->generation;
}

int bt_state_last_reserve(bt_state *st, uint32_t w, uint32_t h, char err[BT_ERR_LEN])
{
    size_t n = (size_t)w * h;
    st->has_last = 0;
    st->last_runs_state = 0;
    if (w != st->last.width || h != st->last.height || !st->last.rgb) {
        bt_rect all = {0, 0, (int32_t)w, (int32_t)h};
        st->last_shown = all;
    }
    if (n > st->last_cap) {
        bt_frame_free(&st->last);
        st->last_cap = 0;
        st->last.rgb = malloc(n * 3);
        st->last.depth = malloc(n * sizeof(float));
        if (!st->last.rgb || !st->last.depth) {
            bt_frame_free(&st->last);
            if (err)
                snprintf(err, BT_ERR_LEN, "out of memory for a %ux%u frame", w, h);
            return -1;
        }
        st->last_cap = n;
    }
    st->last.width = w;
    st->last.height = h;
    return 0;
}

const uint8_t *bt_state_last_runs(bt_state *st, size_t *len)
{
    if (!st->has_last)
        return NULL;
    if (st->last_runs_state == 0) {
        size_t raw = 3 * (size_t)st->last.width * st->last.height;
        st->last_runs_state = 2;
        if (raw > st->last_runs_cap) {
            /* the first frames of a size pay for the whole plane; runs
               longer than that are never sent, so it is enough */
            uint8_t *b = realloc(st->last_runs, raw);
            if (!b)
                return NULL;
            st->last_runs = b;
            st->last_runs_cap = raw;
        }
        bt_rect r = st->last_shown;
        uint32_t box[4] = {r.x0 > 0 ? (uint32_t)r.x0 : 0, r.y0 > 0 ? (uint32_t)r.y0 : 0,
                           r.x1 > 0 ? (uint32_t)r.x1 : 0, r.y1 > 0 ? (uint32_t)r.y1 : 0};
        st->last_runs_len = bt_runs_encode(st->last.rgb, st->last.width, st->last.height, box,
                                           st->last_runs, raw);
        if (st->last_runs_len > 0)
            st->last_runs_state = 1;
    }
    if (st->last_runs_state != 1)
        return NULL;
    *len = st->last_runs_len;
    return st->last_runs;
}
