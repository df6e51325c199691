/* test_budget.c - every method's work bound (worker/budget.h): what the
 * check before sampling refuses and why, that the methods refuse the same
 * scenes themselves with a refusal's message, and that what they spend on
 * scenes they do render stays within their bound. */
#include <criterion/criterion.h>

#include <stdio.h>
#include <string.h>

#include "worker/budget.h"
#include "worker/render.h"
#include "worker/sampling.h"

static void scene_of(bt_scene *s, bt_method m, uint32_t w, uint32_t h)
{
    bt_scene_default(s);
    s->method = m;
    s->cam.width = w;
    s->cam.height = h;
}

static void view_of(bt_view *v, const bt_scene *s)
{
    char err[BT_ERR_LEN];
    cr_assert_eq(bt_view_init(v, s, NULL, err), 0, "%s", err);
}

/* The whole domain as one tile into a fresh buffer: bt_render_tile's
 * status, *st its counters, err its message. */
static int render_all(const bt_view *v, bt_stats *st, char err[BT_ERR_LEN])
{
    static uint64_t px[320 * 180];
    cr_assert_leq((size_t)v->width * v->height, sizeof px / sizeof px[0]);
    bt_zbuf zb = {px, v->width, v->height};
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
    uint32_t nu, nv;
    bt_domain(v, &nu, &nv);
    bt_tile t = {0, nu, 0, nv};
    bt_stats_init(st);
    err[0] = '\0';
    return bt_render_tile(v, &t, &zb, st, err);
}

/* Figure 4.3's scene, aimed at the near tube's centre so that constgrid
 * and iterative apply too: every method passes the check and renders it
 * within its bound. */
Test(budget, every_method_within_its_bound_on_the_figure_scene)
{
    for (int m = 0; m < BT_METHOD_COUNT; m++) {
        bt_scene s;
        scene_of(&s, (bt_method)m, 320, 180);
        s.cam.target = (bt_vec3){0, -3, 0};
        bt_view v;
        view_of(&v, &s);
        char err[BT_ERR_LEN] = "";
        cr_expect_eq(bt_work_check(&v, err), 0, "%s: refused: %s", bt_method_name(s.method), err);
        bt_stats st;
        cr_expect_eq(render_all(&v, &st, err), 0, "%s: %s", bt_method_name(s.method), err);
        cr_expect_leq(bt_work_spent(&v, &st), bt_work_limit(&v), "%s: spent %llu, bound %llu",
                      bt_method_name(s.method), (unsigned long long)bt_work_spent(&v, &st),
                      (unsigned long long)bt_work_limit(&v));
        cr_expect_gt(bt_work_spent(&v, &st), 0, "%s counted no work", bt_method_name(s.method));
    }
}

/* R = r = 1e6 seen from 8 inside the tube: paper is refused before any
 * square is split, naming the eye's distance; hybrid (which stops at its
 * level) and the per-pixel methods render it within their bounds. */
Test(budget, huge_torus_paper_refused_others_bounded)
{
    bt_scene s;
    scene_of(&s, BT_METHOD_PAPER, 160, 90);
    s.torus.R = 1e6;
    s.torus.r = 1e6;
    bt_view v;
    view_of(&v, &s);
    char err[BT_ERR_LEN] = "";
    cr_assert_neq(bt_work_check(&v, err), 0, "paper's check let it through");
    cr_expect(bt_work_refused(err), "not a refusal: %s", err);
    cr_expect(strstr(err, "the eye is 8 from the surface") != NULL, "%s", err);
    bt_stats st;
    char err2[BT_ERR_LEN] = "";
    cr_expect_eq(render_all(&v, &st, err2), -1, "paper rendered it");
    cr_expect_str_eq(err2, err, "the method and the check disagree");
    cr_expect_eq(st.cells, 0, "paper split %llu squares before refusing",
                 (unsigned long long)st.cells);
    const bt_method others[] = {BT_METHOD_HYBRID, BT_METHOD_ANALYTIC, BT_METHOD_MARCH};
    for (size_t k = 0; k < sizeof others / sizeof others[0]; k++) {
        s.method = others[k];
        view_of(&v, &s);
        cr_expect_eq(bt_work_check(&v, err), 0, "%s refused: %s", bt_method_name(s.method), err);
        cr_expect_eq(render_all(&v, &st, err), 0, "%s: %s", bt_method_name(s.method), err);
        cr_expect_leq(bt_work_spent(&v, &st), bt_work_limit(&v), "%s over its bound",
                      bt_method_name(s.method));
    }
}

/* The eye a little farther than paper's limit passes the check: the
 * refusal is about the split depth, not the size of the torus. */
Test(budget, paper_check_is_about_the_eye_distance)
{
    bt_scene s;
    scene_of(&s, BT_METHOD_PAPER, 160, 90);
    s.torus.R = 1e6;
    s.torus.r = 1e6;
    s.cam.eye = (bt_vec3){0, -8, 9e5}; /* 3.4e5 from the tube, looking at its centre */
    bt_view v;
    view_of(&v, &s);
    char err[BT_ERR_LEN] = "";
    cr_expect_eq(bt_work_check(&v, err), 0, "refused far from the surface: %s", err);
}

/* Conditions and budgets are refusals; other failures are not. */
Test(budget, refusals_told_from_failures)
{
    bt_scene s;
    scene_of(&s, BT_METHOD_CONSTGRID, 320, 180); /* aimed at the origin: condition 2 */
    bt_view v;
    view_of(&v, &s);
    char err[BT_ERR_LEN] = "";
    cr_assert_neq(bt_work_check(&v, err), 0);
    cr_expect(bt_work_refused(err) && strstr(err, "condition 2") != NULL, "%s", err);
    s.method = BT_METHOD_ITERATIVE;
    view_of(&v, &s);
    cr_assert_neq(bt_work_check(&v, err), 0);
    cr_expect(bt_work_refused(err) && strncmp(err, "iterative: ", 11) == 0, "%s", err);
    bt_stats st;
    cr_expect_eq(render_all(&v, &st, err), -1);
    cr_expect(bt_work_refused(err), "iterative's own refusal: %s", err);
    cr_expect(!bt_work_refused("paper: out of memory for the queue"));
    cr_expect(!bt_work_refused(NULL));
}
