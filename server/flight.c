/* flight.c - the frame in flight's stages: every move between them goes
 * through go(), which refuses an illegal one and checks the invariant of
 * the stage entered (flight.h).  Like SQLite's pager state checks: the
 * asserts are on in every build of this tree (no NDEBUG), tests and
 * sanitizer builds included. */
#include "server/flight.h"

#include <assert.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "server/log.h"

const char *bt_fl_stage_name(bt_fl_stage s)
{
    static const char *const names[] = {"IDLE", "RENDER", "SHADE", "SPOILED", "FAILED"};
    return (unsigned)s < sizeof names / sizeof names[0] ? names[s] : "?";
}

void bt_fl_check(const bt_flight *f)
{
    switch (f->stage) {
    case BT_FL_IDLE:
        assert(f->client == NULL && !f->modbus && f->why == BT_FL_OK);
        assert(f->fr.ntiles == 0 && f->fr.tiles == NULL);
        break;
    case BT_FL_RENDER:
        assert(!f->fr.failed && f->why == BT_FL_OK && f->fr.ntiles > 0);
        assert((f->client != NULL) != (f->modbus != 0)); /* one asker */
        break;
    case BT_FL_SHADE: /* entered with every tile in */
        assert(f->fr.ndone == f->fr.ntiles);
        /* fall through */
    case BT_FL_SPOILED: /* a dead worker's tiles may be pending again */
        assert(!f->fr.failed && f->why == BT_FL_OK && f->out != NULL);
        assert(f->stage == BT_FL_SHADE || f->parent_shades);
        assert((f->client != NULL) != (f->modbus != 0));
        break;
    case BT_FL_FAILED:
        assert(f->fr.failed && f->why != BT_FL_OK && f->fr.err[0]);
        assert(f->why != BT_FL_CANCELLED || f->client == NULL);
        break;
    }
    (void)f;
}

/* The moves flight.h draws, and no other. */
static int legal(bt_fl_stage from, bt_fl_stage to)
{
    switch (from) {
    case BT_FL_IDLE:
        return to == BT_FL_RENDER;
    case BT_FL_RENDER:
        return to == BT_FL_SHADE || to == BT_FL_FAILED;
    case BT_FL_SHADE:
        return to == BT_FL_SPOILED || to == BT_FL_FAILED || to == BT_FL_IDLE;
    case BT_FL_SPOILED:
        return to == BT_FL_RENDER || to == BT_FL_FAILED;
    case BT_FL_FAILED:
        return to == BT_FL_IDLE;
    }
    return 0;
}

static void go(bt_flight *f, bt_fl_stage to)
{
    if (!legal(f->stage, to)) {
        bt_error("frame %u: illegal move %s -> %s", f->fr.id, bt_fl_stage_name(f->stage),
                 bt_fl_stage_name(to));
        assert(!"illegal frame stage move");
        return;
    }
    f->stage = to;
    bt_fl_check(f);
}

void bt_fl_begin(bt_flight *f, struct bt_client *c, double t0, double t_req, uint32_t generation,
                 double deadline)
{
    f->why = BT_FL_OK;
    f->parent_shades = 0;
    f->failed_in_shade = 0;
    f->client = c;
    f->modbus = c == NULL;
    f->linear = 0;
    f->deadline = deadline;
    f->t0 = t0;
    f->t_req = t_req;
    f->generation = generation;
    f->out = NULL;
    f->t_done = 0;
    f->t_disp = t0;
    go(f, BT_FL_RENDER);
}

void bt_fl_want_linear(bt_flight *f)
{
    assert(f->stage == BT_FL_RENDER && f->client);
    f->linear = 1;
}

void bt_fl_shade(bt_flight *f, bt_planes *out, double now)
{
    if (!f->t_done) /* the first time: the render stage ends */
        f->t_done = now;
    f->out = out;
    f->t_shade = now;
    f->merge_ms = 0;
    f->covered = 0;
    f->shown = bt_rect_empty();
    go(f, BT_FL_SHADE);
}

void bt_fl_spoil(bt_flight *f)
{
    if (f->stage == BT_FL_SPOILED)
        return;
    f->parent_shades = 1;
    go(f, BT_FL_SPOILED);
}

void bt_fl_rerender(bt_flight *f) { go(f, BT_FL_RENDER); }

int bt_fl_fail(bt_flight *f, bt_fl_why why, const char *fmt, ...)
{
    if (!bt_fl_live(f))
        return 0;
    if (!f->fr.failed) { /* else frame.c said why already */
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(f->fr.err, sizeof f->fr.err, fmt, ap);
        va_end(ap);
        f->fr.failed = 1;
    }
    f->why = why;
    f->failed_in_shade = bt_fl_shading(f);
    if (why == BT_FL_CANCELLED)
        f->client = NULL;
    go(f, BT_FL_FAILED);
    return 1;
}

int bt_fl_cancel(bt_flight *f, const char *why)
{
    if (bt_fl_live(f))
        return bt_fl_fail(f, BT_FL_CANCELLED, "%s", why);
    if (f->stage == BT_FL_FAILED) { /* it waits for owed answers: nobody to answer then */
        f->why = BT_FL_CANCELLED;
        f->client = NULL;
        bt_fl_check(f);
    }
    return 0;
}

int bt_fl_sync(bt_flight *f)
{
    if (!bt_fl_live(f) || !f->fr.failed)
        return 0;
    return bt_fl_fail(f, BT_FL_ERROR, "%s", f->fr.err);
}

struct bt_client *bt_fl_release(bt_flight *f)
{
    struct bt_client *c = f->client;
    f->client = NULL;
    return c;
}

void bt_fl_end(bt_flight *f)
{
    bt_fr_free(&f->fr);
    f->client = NULL;
    f->modbus = 0;
    f->why = BT_FL_OK;
    f->out = NULL;
    go(f, BT_FL_IDLE);
}
