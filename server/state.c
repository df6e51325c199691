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
    for (int k = 0; k < 2; k++)
        st->set[k].runs_state = 0;
    st->has_last = 0;
}

void bt_planes_unknown(bt_planes *p)
{
    bt_rect all = {0, 0, (int32_t)p->width, (int32_t)p->height};
    p->shown = all;
}

void bt_state_planes(bt_state *st, uint8_t *rgb[2], float *depth[2], uint8_t *runs[2],
                     uint8_t *linear[2])
{
    for (int k = 0; k < 2; k++) {
        st->set[k].rgb = rgb[k];
        st->set[k].depth = depth[k];
        st->set[k].runs = runs[k];
        st->set[k].linear = linear[k];
        st->set[k].has_linear = 0;
        st->set[k].width = st->set[k].height = 0;
    }
}

const uint8_t *bt_state_last_linear(const bt_state *st)
{
    const bt_planes *c = &st->set[st->cur];
    return st->has_last && c->has_linear ? c->linear : NULL;
}

int bt_state_set_scene(bt_state *st, const bt_scene *s, char err[BT_ERR_LEN])
{
    if (bt_scene_validate(s, &st->lim, err) != 0)
        return -1;
    st->scene = *s;
    st->generation++;
    if (st->generation == 0) /* 0 means "no generation" on the wire; skip it on wrap */
        st->generation = 1;
    return 0;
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
    n->has_linear = 0; /* until a frame with it is shaded here */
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
    st->has_last = 1;
}

size_t bt_planes_code_rows(const uint8_t *rgb, uint32_t w, uint32_t y0, uint32_t y1, bt_rect shown,
                           uint8_t *runs)
{
    if (y1 <= y0)
        return 0;
    uint32_t box[4] = {0, 0, 0, 0}; /* nothing painted: all background */
    if (!bt_rect_is_empty(shown) && shown.x1 > 0 && shown.y1 > 0) {
        box[0] = shown.x0 > 0 ? (uint32_t)shown.x0 : 0;
        box[1] = shown.y0 > 0 ? (uint32_t)shown.y0 : 0;
        box[2] = (uint32_t)shown.x1;
        box[3] = (uint32_t)shown.y1;
    }
    size_t at = 3 * (size_t)y0 * w;
    return bt_runs_encode_rows(rgb, w, y0, y1, box, runs + at, 3 * (size_t)(y1 - y0) * w);
}

void bt_planes_join_runs(bt_planes *p, const bt_runs_piece *pieces, int n)
{
    size_t at = 0;
    uint32_t row = 0;
    p->runs_state = 0; /* unless joined: coded whole when asked for */
    for (int k = 0; k < n; k++) {
        const bt_runs_piece *q = &pieces[k];
        /* Each band's runs are shorter than its stretch (a worker's word for
           their length is checked like the rest of its answer), so the
           joined runs are shorter than the raw plane. */
        if (q->y0 != row || q->y1 < q->y0 || q->y1 > p->height || q->len == 0 ||
            q->len >= 3 * (size_t)(q->y1 - q->y0) * p->width)
            return;
        memmove(p->runs + at, p->runs + 3 * (size_t)q->y0 * p->width, q->len);
        at += q->len;
        row = q->y1;
    }
    if (row != p->height || at == 0)
        return;
    p->runs_len = at;
    p->runs_state = 1;
}

const uint8_t *bt_state_last_runs(bt_state *st, size_t *len)
{
    if (!st->has_last)
        return NULL;
    bt_planes *c = &st->set[st->cur];
    if (c->runs_state == 0) { /* the whole frame as one band */
        c->runs_len = bt_planes_code_rows(c->rgb, c->width, 0, c->height, c->shown, c->runs);
        c->runs_state = c->runs_len > 0 ? 1 : 2;
    }
    if (c->runs_state != 1)
        return NULL;
    *len = c->runs_len;
    return c->runs;
}
