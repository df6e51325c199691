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
    for (int k = 0; k < 2; k++) {
        free(st->set[k].runs);
        st->set[k].runs = NULL;
        st->set[k].runs_cap = 0;
        st->set[k].runs_state = 0;
    }
    st->has_last = 0;
}

void bt_planes_unknown(bt_planes *p)
{
    bt_rect all = {0, 0, (int32_t)p->width, (int32_t)p->height};
    p->shown = all;
}

void bt_state_planes(bt_state *st, uint8_t *rgb[2], float *depth[2])
{
    for (int k = 0; k < 2; k++) {
        st->set[k].rgb = rgb[k];
        st->set[k].depth = depth[k];
        st->set[k].width = st->set[k].height = 0;
    }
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

bt_planes *bt_state_next(bt_state *st, uint32_t w, uint32_t h)
{
    bt_planes *n = &st->set[st->cur ^ 1];
    if (n->width != w || n->height != h) {
        n->width = w;
        n->height = h;
        bt_planes_unknown(n);
    }
    n->runs_state = 0;
    return n;
}

void bt_state_publish(bt_state *st)
{
    st->cur ^= 1;
    bt_planes *c = &st->set[st->cur];
    st->last.rgb = c->rgb;
    st->last.depth = c->depth;
    st->last.width = c->width;
    st->last.height = c->height;
    c->runs_state = 0;
    st->has_last = 1;
}

const uint8_t *bt_state_last_runs(bt_state *st, size_t *len)
{
    if (!st->has_last)
        return NULL;
    bt_planes *c = &st->set[st->cur];
    if (c->runs_state == 0) {
        size_t raw = 3 * (size_t)c->width * c->height;
        c->runs_state = 2;
        if (raw > c->runs_cap) {
            /* the first frames of a size pay for the whole plane; runs
               longer than that are never sent, so it is enough */
            uint8_t *b = realloc(c->runs, raw);
            if (!b)
                return NULL;
            c->runs = b;
            c->runs_cap = raw;
        }
        bt_rect r = c->shown;
        uint32_t box[4] = {r.x0 > 0 ? (uint32_t)r.x0 : 0, r.y0 > 0 ? (uint32_t)r.y0 : 0,
                           r.x1 > 0 ? (uint32_t)r.x1 : 0, r.y1 > 0 ? (uint32_t)r.y1 : 0};
        c->runs_len = bt_runs_encode(c->rgb, c->width, c->height, box, c->runs, raw);
        if (c->runs_len > 0)
            c->runs_state = 1;
    }
    if (c->runs_state != 1)
        return NULL;
    *len = c->runs_len;
    return c->runs;
}
