/* test_flight.c - the frame in flight's stages (server/flight.h): the moves
 * the loop makes, the ones it must not (an assertion aborts), and what each
 * move leaves behind (the asker, the failure, the plan). */
#include <criterion/criterion.h>

#include <signal.h>
#include <string.h>

#include "server/flight.h"
#include "worker/render.h"

const char *__lsan_default_suppressions(void);
const char *__lsan_default_suppressions(void) { return "leak:libcriterion.so\n"; }

static bt_planes planes; /* only its address matters here */
static int fake_client;  /* a connection, by address */

/* A planned frame (2 workers) in f, IDLE. */
static void planned(bt_flight *f)
{
    memset(f, 0, sizeof *f);
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = 64;
    s.cam.height = 48;
    bt_limits lim;
    bt_limits_default(&lim);
    bt_view v;
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_view_init(&v, &s, &lim, err), 0, "%s", err);
    cr_assert_eq(bt_fr_plan(&f->fr, &v, 1, 2, err), 0, "%s", err);
    cr_assert_gt(f->fr.ntiles, 0);
}

static void all_tiles_in(bt_flight *f) { f->fr.ndone = f->fr.ntiles; }

Test(flight, a_frame_rendered_and_shaded)
{
    bt_flight f;
    planned(&f);
    cr_expect_eq(f.stage, BT_FL_IDLE);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 7, 0);
    cr_expect_eq(f.stage, BT_FL_RENDER);
    cr_expect(bt_fl_busy(&f) && bt_fl_live(&f) && !bt_fl_shading(&f));
    cr_expect_eq(f.modbus, 0);
    all_tiles_in(&f);
    bt_fl_shade(&f, &planes, 5);
    cr_expect_eq(f.stage, BT_FL_SHADE);
    cr_expect(bt_fl_shading(&f) && bt_fl_shade_round(&f));
    cr_expect_eq(f.t_done, 5);
    cr_expect_eq(bt_fl_release(&f), (struct bt_client *)&fake_client);
    f.client = (struct bt_client *)&fake_client; /* (the loop releases it when it answers) */
    bt_fl_end(&f);
    cr_expect_eq(f.stage, BT_FL_IDLE);
    cr_expect_null(f.client);
    cr_expect_null(f.fr.tiles, "the plan was not freed");
}

Test(flight, the_modbus_coil_asks_with_no_client)
{
    bt_flight f;
    planned(&f);
    bt_fl_begin(&f, NULL, 1, 1, 1, 0);
    cr_expect_eq(f.modbus, 1);
    all_tiles_in(&f);
    bt_fl_shade(&f, &planes, 2);
    bt_fl_end(&f);
    cr_expect_eq(f.modbus, 0);
}

Test(flight, a_worker_lost_while_shading)
{
    bt_flight f;
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    all_tiles_in(&f);
    bt_fl_shade(&f, &planes, 3);
    bt_fl_spoil(&f);
    cr_expect_eq(f.stage, BT_FL_SPOILED);
    cr_expect(f.parent_shades);
    bt_fl_spoil(&f); /* a second death: nothing more */
    cr_expect_eq(f.stage, BT_FL_SPOILED);
    f.fr.ndone = 0; /* its tiles are pending again */
    bt_fl_rerender(&f);
    cr_expect_eq(f.stage, BT_FL_RENDER);
    all_tiles_in(&f);
    bt_fl_shade(&f, &planes, 9);
    cr_expect_eq(f.t_done, 3, "the render stage ended at the first shade");
    cr_expect(f.parent_shades, "the parent shades the frame alone from now on");
    bt_fl_end(&f);
}

Test(flight, failures_and_their_reasons)
{
    bt_flight f;
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    cr_expect_eq(bt_fl_fail(&f, BT_FL_TIMEOUT, "late by %d ms", 5), 1);
    cr_expect_eq(f.stage, BT_FL_FAILED);
    cr_expect_eq(f.why, BT_FL_TIMEOUT);
    cr_expect_str_eq(f.fr.err, "late by 5 ms");
    cr_expect_eq(f.client, (struct bt_client *)&fake_client, "a timeout keeps its client");
    cr_expect_eq(bt_fl_fail(&f, BT_FL_CANCELLED, "again"), 0, "failed twice");
    cr_expect_str_eq(f.fr.err, "late by 5 ms");
    cr_expect(!bt_fl_shade_round(&f));
    bt_fl_end(&f);
    cr_expect_eq(f.why, BT_FL_OK);

    /* cancelled while shading: it lets go of its client, and its round is
       still the shade round */
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    all_tiles_in(&f);
    bt_fl_shade(&f, &planes, 2);
    cr_expect_eq(bt_fl_fail(&f, BT_FL_CANCELLED, "client left"), 1);
    cr_expect_null(f.client);
    cr_expect(bt_fl_shade_round(&f));
    bt_fl_end(&f);

    /* frame.c failed it (a tile): sync moves it, keeping frame.c's words */
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    cr_expect_eq(bt_fl_sync(&f), 0, "nothing failed yet");
    bt_stats none;
    bt_stats_init(&none);
    bt_fr_add(&f.fr, &none, -1, "tile 3: out of memory");
    cr_expect_eq(bt_fl_sync(&f), 1);
    cr_expect_eq(f.stage, BT_FL_FAILED);
    cr_expect_eq(f.why, BT_FL_ERROR);
    cr_expect_str_eq(f.fr.err, "tile 3: out of memory");
    bt_fl_end(&f);
}

Test(flight, a_failed_frame_lets_its_client_go)
{
    bt_flight f;
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    cr_expect_eq(bt_fl_fail(&f, BT_FL_ERROR, "tile failed"), 1);
    cr_expect_eq(f.client, (struct bt_client *)&fake_client, "answered once it settles");
    /* its client leaves while workers still owe it answers */
    cr_expect_eq(bt_fl_cancel(&f, "client left"), 0, "it was not live");
    cr_expect_null(f.client, "a client that left is still held");
    cr_expect_eq(f.why, BT_FL_CANCELLED, "reported as a failure nobody waits for");
    cr_expect_str_eq(f.fr.err, "tile failed");
    bt_fl_end(&f);
    /* live: it fails, cancelled */
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    cr_expect_eq(bt_fl_cancel(&f, "client left"), 1);
    cr_expect_eq(f.stage, BT_FL_FAILED);
    cr_expect_null(f.client);
    bt_fl_end(&f);
    cr_expect_eq(bt_fl_cancel(&f, "idle"), 0, "nothing to cancel");
    cr_expect_eq(f.stage, BT_FL_IDLE);
}

Test(flight, no_shade_before_every_tile, .signal = SIGABRT)
{
    bt_flight f;
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    f.fr.ndone = 0;
    bt_fl_shade(&f, &planes, 2); /* the SHADE invariant: every tile in */
}

Test(flight, no_end_while_rendering, .signal = SIGABRT)
{
    bt_flight f;
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    bt_fl_end(&f); /* RENDER -> IDLE is not a move */
}

Test(flight, no_second_begin, .signal = SIGABRT)
{
    bt_flight f;
    planned(&f);
    bt_fl_begin(&f, (struct bt_client *)&fake_client, 1, 1, 1, 0);
    bt_fl_begin(&f, NULL, 1, 1, 1, 0);
}
