/* test_shade_bands.c - the server's shade stage without processes: rows of
 * a frame merged, shaded and run-coded band by band (bt_fr_merge_shade,
 * bt_planes_code_rows), the bands' runs joined (bt_planes_join_runs), and the
 * result against the in-process render, pixel by pixel; and the split of
 * the rows between shaders by their measured speed.
 *
 * The samples come from bt_renderer (its depth buffer after a frame), so
 * the shading under test starts from exactly what the in-process path
 * shaded; only the cutting into bands and the run coding differ.
 */
#include <criterion/criterion.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "proto/proto.h"
#include "server/frame.h"
#include "server/state.h"
#include "worker/render.h"

typedef struct rig {
    bt_view v;
    bt_renderer rd;        /* the reference frame, and its samples in rd.zb */
    size_t px;
    uint64_t *scratch;     /* all EMPTY */
    uint8_t *rgb, *runs;   /* one plane set */
    float *depth;
    float *lin, *alpha;    /* the shading's floats, on their way to: */
    uint8_t *linear;       /* the set's linear plane */
    bt_planes set;
} rig;

static void rig_init(rig *g, uint32_t w, uint32_t h, double eye_x)
{
    char err[BT_ERR_LEN];
    bt_scene s;
    bt_scene_default(&s);
    s.cam.width = w;
    s.cam.height = h;
    s.cam.eye.x = eye_x;
    cr_assert_eq(bt_view_init(&g->v, &s, NULL, err), 0, "%s", err);
    bt_renderer_init(&g->rd);
    g->rd.planes = BT_FRAME_LINEAR; /* the reference of the linear plane too */
    cr_assert_not_null(bt_renderer_frame(&g->rd, &s, NULL, err), "%s", err);
    g->px = (size_t)w * h;
    g->scratch = malloc(g->px * sizeof(uint64_t));
    memset(g->scratch, 0xff, g->px * sizeof(uint64_t));
    g->rgb = malloc(3 * g->px);
    g->runs = malloc(3 * g->px);
    g->depth = malloc(g->px * sizeof(float));
    g->lin = malloc(3 * g->px * sizeof(float));
    g->alpha = malloc(g->px * sizeof(float));
    g->linear = malloc(BT_LINEAR_PX * g->px);
    memset(&g->set, 0, sizeof g->set);
    g->set.rgb = g->rgb;
    g->set.depth = g->depth;
    g->set.runs = g->runs;
    g->set.width = w;
    g->set.height = h;
}

static void rig_free(rig *g)
{
    bt_renderer_free(&g->rd);
    free(g->scratch);
    free(g->rgb);
    free(g->runs);
    free(g->depth);
    free(g->lin);
    free(g->alpha);
    free(g->linear);
}

/* Shades and codes the frame in nb bands cut at cut[1..nb-1] (cut[0] = 0,
 * cut[nb] = height) over a plane set holding garbage (prev = everything),
 * joins the runs.  Returns how many pixels differ from the reference after
 * decoding the runs (-1: no runs).  With linear, the linear plane too, over
 * garbage of its own and with prev = nothing. */
static long shade_bands(rig *g, const uint32_t *cut, int nb, int drop_piece, int linear)
{
    memset(g->rgb, 0x5a, 3 * g->px); /* whatever a last frame left */
    memset(g->linear, 0xa5, BT_LINEAR_PX * g->px);
    memset(g->lin, 0x3c, 3 * g->px * sizeof(float));
    memset(g->alpha, 0x3c, g->px * sizeof(float));
    const bt_fr_out out = {g->rgb, g->depth, linear ? g->lin : NULL, linear ? g->alpha : NULL,
                           linear ? g->linear : NULL};
    bt_fr_src src = {g->rd.zb, &g->rd.dirty, 1};
    bt_runs_piece pieces[16];
    bt_rect all = {0, 0, (int32_t)g->v.width, (int32_t)g->v.height}, shown_all = bt_rect_empty();
    for (int k = 0; k < nb; k++) {
        bt_rect shown = linear ? bt_rect_empty() : all;
        double mm = 0, sm = 0;
        uint64_t cov = 0;
        bt_fr_merge_shade(&g->v, &src, 1, g->scratch, &out, cut[k], cut[k + 1], &shown, &mm, &sm,
                          &cov);
        size_t len = bt_planes_code_rows(g->rgb, g->v.width, cut[k], cut[k + 1], shown, g->runs);
        pieces[k] = (bt_runs_piece){cut[k], cut[k + 1], len};
        cr_assert_gt(pieces[k].len, 0, "band %d [%u, %u) not coded", k, cut[k], cut[k + 1]);
        shown_all = bt_rect_union(shown_all, shown);
    }
    if (drop_piece >= 0)
        pieces[drop_piece].len = 0;
    g->set.shown = shown_all;
    bt_planes_join_runs(&g->set, pieces, nb);
    if (g->set.runs_state != 1)
        return -1;
    cr_assert_lt(g->set.runs_len, 3 * g->px);
    uint8_t *back = malloc(3 * g->px);
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_runs_decode(g->runs, g->set.runs_len, g->v.width, g->v.height, back, err), 0,
                 "%s", err);
    long bad = 0;
    for (size_t i = 0; i < 3 * g->px; i++)
        bad += back[i] != g->rd.frame.rgb[i];
    free(back);
    if (linear) { /* what the in-process frame's floats are on the wire */
        uint8_t *want = malloc(BT_LINEAR_PX * g->px);
        bt_enc_linear(want, g->rd.frame.lin, g->rd.frame.alpha, g->px);
        for (size_t i = 0; i < g->px; i++)
            bad += memcmp(want + BT_LINEAR_PX * i, g->linear + BT_LINEAR_PX * i, BT_LINEAR_PX) != 0;
        free(want);
    }
    return bad;
}

static long shade_in_bands(rig *g, const uint32_t *cut, int nb, int drop_piece)
{
    return shade_bands(g, cut, nb, drop_piece, 0);
}

/* One band, two, three and seven, cut anywhere (through the torus, above
 * it, one row thick): the joined runs are the in-process image exactly. */
Test(bands, joined_runs_are_the_in_process_image)
{
    static const uint32_t sizes[][2] = {{320, 240}, {641, 359}, {1920, 1080}};
    uint32_t seed = 7;
    for (size_t z = 0; z < sizeof sizes / sizeof sizes[0]; z++) {
        rig g;
        rig_init(&g, sizes[z][0], sizes[z][1], 0.0);
        uint32_t h = g.v.height;
        for (int nb = 1; nb <= 7; nb += (nb < 3 ? 1 : 4)) {
            for (int trial = 0; trial < 4; trial++) {
                uint32_t cut[16];
                cut[0] = 0;
                cut[nb] = h;
                for (int k = 1; k < nb; k++) { /* increasing, at least one row each */
                    seed = seed * 1103515245u + 12345u;
                    uint32_t lo = cut[k - 1] + 1, hi = h - (uint32_t)(nb - k);
                    cut[k] = trial == 0 ? lo : lo + (seed >> 8) % (hi - lo + 1);
                }
                long bad = shade_in_bands(&g, cut, nb, -1);
                cr_assert_eq(bad, 0, "%ux%u in %d bands (trial %d): %ld bytes differ", g.v.width,
                             h, nb, trial, bad);
            }
        }
        rig_free(&g);
    }
}

/* With the linear plane every pixel of the rows is painted whatever the set
 * last held (here garbage, and prev says nothing was painted): the plane
 * is the in-process frame's floats, in every band. */
Test(bands, linear_plane_is_the_in_process_floats)
{
    rig g;
    rig_init(&g, 641, 359, 1.5);
    uint32_t cuts[][4] = {{0, 359}, {0, 1, 200, 359}, {0, 150, 151, 359}};
    int nbs[] = {1, 3, 3};
    for (int k = 0; k < 3; k++) {
        long bad = shade_bands(&g, cuts[k], nbs[k], -1, 1);
        cr_expect_eq(bad, 0, "cut %d: %ld pixels differ", k, bad);
    }
    rig_free(&g);
}

/* The joined runs cost at most 8 bytes a band more than coding the frame
 * whole (a band may end in a background run of its own). */
Test(bands, joining_costs_a_run_a_band_at_most)
{
    rig g;
    rig_init(&g, 1920, 1080, 1.5);
    uint8_t *whole = malloc(3 * g.px);
    uint32_t box[4] = {0, 0, g.v.width, g.v.height};
    size_t n1 = bt_runs_encode(g.rd.frame.rgb, g.v.width, g.v.height, box, whole, 3 * g.px);
    cr_assert_gt(n1, 0);
    uint32_t cut[] = {0, 300, 541, 542, 800, 1080};
    cr_assert_eq(shade_in_bands(&g, cut, 5, -1), 0);
    cr_expect_leq(g.set.runs_len, n1 + 8 * 5, "%zu against %zu whole", g.set.runs_len, n1);
    cr_expect_geq(g.set.runs_len, n1);
    free(whole);
    rig_free(&g);
}

/* A band that was not coded (its shader's answer said 0) leaves the set's
 * runs to be made whole when asked for; a gap between bands too. */
Test(bands, a_missing_band_leaves_the_runs_unmade)
{
    rig g;
    rig_init(&g, 640, 480, 0.0);
    uint32_t cut[] = {0, 200, 480};
    cr_assert_eq(shade_in_bands(&g, cut, 2, 1), -1);
    cr_expect_eq(g.set.runs_state, 0);
    bt_runs_piece gap[] = {{0, 200, 100}, {201, 480, 100}};
    bt_planes_join_runs(&g.set, gap, 2);
    cr_expect_eq(g.set.runs_state, 0);
    bt_runs_piece short_of_bottom[] = {{0, 479, 100}};
    bt_planes_join_runs(&g.set, short_of_bottom, 1);
    cr_expect_eq(g.set.runs_state, 0);
    /* a length past the band's stretch is not believed */
    bt_runs_piece overlong[] = {{0, 2, 100}, {2, 480, 3 * 640 * 2}};
    bt_planes_join_runs(&g.set, overlong, 2);
    cr_expect_eq(g.set.runs_state, 1, "a band's runs may fill most of its stretch");
    overlong[0].len = 3 * 640 * 2;
    bt_planes_join_runs(&g.set, overlong, 2);
    cr_expect_eq(g.set.runs_state, 0, "runs as long as the band's stretch are not runs");
    rig_free(&g);
}

/* ---- the split: bt_fr_cut_bands, bt_shade_split, bt_shade_rate_add ---- */

/* pre[] of rows costing cost[y] */
static void prefix(const double *cost, uint32_t rows, double *pre)
{
    pre[0] = 0;
    for (uint32_t y = 0; y < rows; y++)
        pre[y + 1] = pre[y] + cost[y];
}

Test(split, bands_take_their_weights_share_to_a_row)
{
    enum { ROWS = 700 };
    double cost[ROWS], pre[ROWS + 1];
    srand(7);
    for (int trial = 0; trial < 200; trial++) {
        double most = 0;
        for (uint32_t y = 0; y < ROWS; y++) {
            cost[y] = (rand() % 4 == 0) ? 0.1 : (double)(rand() % 2000); /* background rows too */
            if (cost[y] > most)
                most = cost[y];
        }
        prefix(cost, ROWS, pre);
        int bands = 2 + trial % 4;
        double w[8], sum = 0;
        for (int k = 0; k < bands; k++)
            sum += w[k] = (trial % 3 == 0) ? 1.0 : 0.2 + rand() % 100;
        uint32_t end[8];
        bt_fr_cut_bands(pre, ROWS, w, bands, end);
        cr_assert_eq(end[bands - 1], ROWS);
        double acc = 0;
        uint32_t at = 0;
        for (int k = 0; k < bands; k++) {
            cr_assert_geq(end[k], at, "trial %d: band %d ends before it starts", trial, k);
            acc += w[k];
            if (k + 1 < bands) { /* the first row where the running share reaches its goal */
                double goal = pre[ROWS] * acc / sum;
                cr_assert_geq(pre[end[k]], goal - 1e-6 * pre[ROWS], "trial %d band %d", trial, k);
                cr_assert(end[k] == 0 || pre[end[k] - 1] < goal, "trial %d band %d: a row too many",
                          trial, k);
                cr_assert_leq(pre[end[k]] - goal, most, "trial %d band %d", trial, k);
            }
            at = end[k];
        }
    }
}

Test(split, zero_weights_get_no_rows_and_bad_ones_count_as_equal)
{
    enum { ROWS = 100 };
    double cost[ROWS], pre[ROWS + 1];
    for (int y = 0; y < ROWS; y++)
        cost[y] = 1;
    prefix(cost, ROWS, pre);
    uint32_t end[3];
    bt_fr_cut_bands(pre, ROWS, (double[]){1, 3}, 2, end);
    cr_assert_eq(end[0], 25);
    bt_fr_cut_bands(pre, ROWS, (double[]){0, 1}, 2, end);
    cr_assert_eq(end[0], 0);
    bt_fr_cut_bands(pre, ROWS, (double[]){1, 0}, 2, end);
    cr_assert_eq(end[0], ROWS);
    cr_assert_eq(end[1], ROWS);
    bt_fr_cut_bands(pre, ROWS, (double[]){1, 0, 1}, 3, end);
    cr_assert_eq(end[0], 50);
    cr_assert_eq(end[1], 50);
    const double bad[][2] = {{0, 0}, {-1, 3}, {NAN, 1}, {INFINITY, 1}};
    for (int i = 0; i < 4; i++) {
        bt_fr_cut_bands(pre, ROWS, bad[i], 2, end);
        cr_assert_eq(end[0], 50, "weights %g %g", bad[i][0], bad[i][1]);
        cr_assert_eq(end[1], ROWS);
    }
}

Test(split, shaders_finish_together)
{
    bt_shade_rate a = {0}, b = {0}, c = {0};
    const bt_shade_rate *r[3] = {&a, &b, &c};
    double w[3];
    /* unmeasured: equal shares */
    bt_shade_rate_add(&a, 0.0, 100, 1.0, 1000);
    bt_shade_split(r, 2, 300, 1000, w);
    cr_assert(w[0] == 0 && w[1] == 0);
    /* twice as fast, both starting at once: twice the share */
    bt_shade_rate_add(&b, 0.0, 50, 1.0, 1000);
    bt_shade_split(r, 2, 300, 1000, w);
    cr_assert_float_eq(w[0], 200, 1e-9);
    cr_assert_float_eq(w[1], 100, 1e-9);
    /* the same speed, one starting 1 ms late: both finish at T */
    bt_shade_rate c0 = {1.0, 100, 1000}, c1 = {0.0, 100, 1000};
    const bt_shade_rate *q[2] = {&c0, &c1};
    bt_shade_split(q, 2, 300, 1000, w);
    cr_assert_float_eq(w[0] + w[1], 300, 1e-9);
    cr_assert_float_eq(w[0] / 100 + 1.0, w[1] / 100 + 0.0, 1e-9);
    /* one that would start after the others are done gets nothing */
    c0.start = 5.0;
    bt_shade_split(q, 2, 300, 1000, w);
    cr_assert_eq(w[0], 0);
    cr_assert_float_eq(w[1], 300, 1e-9);
    /* a frame of another size: its fixed costs weigh differently, equal shares */
    bt_shade_split(q, 2, 300, 5000, w);
    cr_assert(w[0] == 0 && w[1] == 0);
    /* three shaders, one of them unmeasured: equal shares */
    bt_shade_split(r, 3, 300, 1000, w);
    cr_assert(w[0] == 0 && w[1] == 0 && w[2] == 0);
}

Test(split, rates_average_and_forget)
{
    bt_shade_rate r = {0};
    bt_shade_rate_add(&r, 0.1, 400, 2.0, 1000); /* 200 a ms */
    cr_assert_float_eq(r.rate, 200, 1e-9);
    cr_assert_float_eq(r.start, 0.1, 1e-12);
    bt_shade_rate_add(&r, 0.3, 600, 1.0, 1500); /* 600 a ms, a similar frame */
    cr_assert(r.rate > 200 && r.rate < 600, "%g", r.rate);
    cr_assert(r.start > 0.1 && r.start < 0.3, "%g", r.start);
    double before = r.rate;
    const double bad[][3] = {{0.1, 0, 1}, {0.1, 10, 0}, {-1, 10, 1}, {NAN, 10, 1}, {0.1, INFINITY, 1}};
    for (int i = 0; i < 5; i++)
        bt_shade_rate_add(&r, bad[i][0], bad[i][1], bad[i][2], 1500);
    cr_assert_eq(r.rate, before, "a bad measurement changed the rate");
    bt_shade_rate_add(&r, 0.05, 100, 1.0, 10000); /* another size: starts over */
    cr_assert_float_eq(r.rate, 100, 1e-9);
    cr_assert_float_eq(r.start, 0.05, 1e-12);
}
