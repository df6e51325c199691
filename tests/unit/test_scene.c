/* test_scene.c - defaults, validation (one message per field) and the torus basis. */
#include <criterion/criterion.h>
#include <math.h>
#include <string.h>

#include "worker/scene.h"
#include "worker/view.h"

Test(scene, defaults_are_figure_4_3)
{
    bt_scene s;
    bt_scene_default(&s);
    cr_expect_eq(s.torus.R, 3.0);
    cr_expect_eq(s.torus.r, 0.5);
    cr_expect_eq(s.torus.color[0], 246);
    cr_expect_eq(s.torus.color[1], 217);
    cr_expect_eq(s.torus.color[2], 150);
    cr_expect_eq(s.light.z, 10.0);
    cr_expect_eq(s.cam.eye.y, -8.0);
    cr_expect_eq(s.cam.eye.z, 6.0);
    cr_expect_eq(s.cam.fov_deg, 50.0);
    cr_expect_eq(s.cam.width, 1280u);
    cr_expect_eq(s.cam.height, 720u);
    cr_expect_eq(s.method, BT_METHOD_BACKTRACE);
    cr_expect_eq(s.policy, BT_POLICY_DEPTH);
    char err[BT_ERR_LEN] = "";
    cr_expect_eq(bt_scene_validate(&s, NULL, err), 0, "%s", err);
}

typedef struct bad {
    const char *field; /* the message must start with this */
    void (*spoil)(bt_scene *);
} bad;

static void eye_nan(bt_scene *s) { s->cam.eye.x = NAN; }
static void target_inf(bt_scene *s) { s->cam.target.z = INFINITY; }
static void target_is_eye(bt_scene *s) { s->cam.target = s->cam.eye; }
static void up_zero(bt_scene *s) { s->cam.up = v3(0, 0, 0); }
static void up_parallel(bt_scene *s) { s->cam.up = v3_sub(s->cam.target, s->cam.eye); }
static void up_nan(bt_scene *s) { s->cam.up.y = NAN; }
static void fov_zero(bt_scene *s) { s->cam.fov_deg = 0; }
static void fov_180(bt_scene *s) { s->cam.fov_deg = 180; }
static void fov_nan(bt_scene *s) { s->cam.fov_deg = NAN; }
static void R_zero(bt_scene *s) { s->torus.R = 0; }
static void R_neg(bt_scene *s) { s->torus.R = -1; }
static void r_zero(bt_scene *s) { s->torus.r = 0; }
static void r_nan(bt_scene *s) { s->torus.r = NAN; }
static void center_nan(bt_scene *s) { s->torus.center.y = NAN; }
static void axis_zero(bt_scene *s) { s->torus.axis = v3(0, 0, 0); }
static void light_inf(bt_scene *s) { s->light.x = -INFINITY; }
static void width_zero(bt_scene *s) { s->cam.width = 0; }
static void height_zero(bt_scene *s) { s->cam.height = 0; }
static void width_huge(bt_scene *s) { s->cam.width = BT_DEFAULT_MAX_DIM + 1; }
static void too_many_pixels(bt_scene *s) { s->cam.width = s->cam.height = 16000; }
static void eye_far(bt_scene *s) { s->cam.eye.z = 2e6; }
static void fov_tiny(bt_scene *s) { s->cam.fov_deg = 1e-5; }
static void r_ratio(bt_scene *s) { s->torus.r = 1e-7 * s->torus.R; }
static void R_huge(bt_scene *s) { s->torus.R = 1e7; }
static void r_tiny(bt_scene *s) { s->torus.r = 1e-7; }
static void method_bad(bt_scene *s) { s->method = (bt_method)77; }
static void policy_bad(bt_scene *s) { s->policy = (bt_policy)9; }

Test(scene, each_invalid_field_names_itself)
{
    const bad cases[] = {
        {"eye", eye_nan},          {"target", target_inf},   {"target", target_is_eye},
        {"up", up_zero},           {"up", up_parallel},      {"up", up_nan},
        {"fov", fov_zero},         {"fov", fov_180},         {"fov", fov_nan},
        {"R", R_zero},             {"R", R_neg},             {"r", r_zero},
        {"r", r_nan},              {"center", center_nan},   {"axis", axis_zero},
        {"light", light_inf},      {"width", width_zero},    {"height", height_zero},
        {"width", width_huge},     {"size", too_many_pixels}, {"method", method_bad},
        {"policy", policy_bad},    {"eye", eye_far},         {"fov", fov_tiny},
        {"r", r_ratio},            {"R", R_huge},            {"r", r_tiny},
    };
    for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        bt_scene s;
        bt_scene_default(&s);
        cases[k].spoil(&s);
        char err[BT_ERR_LEN] = "";
        cr_expect_eq(bt_scene_validate(&s, NULL, err), -1, "case %zu (%s) accepted", k,
                     cases[k].field);
        size_t n = strlen(cases[k].field);
        cr_expect(strncmp(err, cases[k].field, n) == 0 && err[n] == ':',
                  "case %zu: message \"%s\" should name %s", k, err, cases[k].field);
    }
}

Test(scene, limits_are_configurable)
{
    bt_scene s;
    bt_scene_default(&s);
    bt_limits lim = {2000, 2000, 1000000};
    char err[BT_ERR_LEN];
    cr_expect_eq(bt_scene_validate(&s, &lim, err), 0, "1280x720 fits 1e6 pixels");
    s.cam.width = 1920;
    s.cam.height = 1080;
    cr_expect_eq(bt_scene_validate(&s, &lim, err), -1);
    cr_expect(strncmp(err, "size:", 5) == 0, "%s", err);
}

Test(scene, horn_and_spindle_are_valid)
{
    bt_scene s;
    bt_scene_default(&s);
    s.torus.r = s.torus.R;
    cr_expect_eq(bt_scene_validate(&s, NULL, NULL), 0);
    s.torus.r = 2 * s.torus.R;
    cr_expect_eq(bt_scene_validate(&s, NULL, NULL), 0);
}

Test(scene, torus_basis_is_orthonormal_and_right_handed)
{
    bt_vec3 axes[] = {{0, 0, 1}, {0, 0, -3}, {1, 0, 0}, {0.3, -0.8, 0.5}, {1e-9, 1, 1e-9}};
    for (size_t k = 0; k < sizeof axes / sizeof axes[0]; k++) {
        bt_torus t = {.axis = axes[k], .R = 1, .r = 0.5};
        bt_vec3 b1, b2, b3;
        bt_torus_basis(&t, &b1, &b2, &b3);
        cr_expect_float_eq(v3_len(b1), 1.0, 1e-12);
        cr_expect_float_eq(v3_len(b2), 1.0, 1e-12);
        cr_expect_float_eq(v3_len(b3), 1.0, 1e-12);
        cr_expect_float_eq(v3_dot(b1, b2), 0.0, 1e-12);
        cr_expect_float_eq(v3_dot(b1, b3), 0.0, 1e-12);
        cr_expect_float_eq(v3_dot(b3, v3_norm(axes[k])), 1.0, 1e-12);
        bt_vec3 c = v3_cross(b1, b2);
        cr_expect_float_eq(v3_dot(c, b3), 1.0, 1e-12, "b1 x b2 = b3");
    }
}

Test(scene, names_round_trip)
{
    for (int m = 0; m < BT_METHOD_COUNT; m++) {
        bt_method out;
        cr_expect_eq(bt_method_parse(bt_method_name((bt_method)m), &out), 0);
        cr_expect_eq(out, m);
    }
    for (int p = 0; p < BT_POLICY_COUNT; p++) {
        bt_policy out;
        cr_expect_eq(bt_policy_parse(bt_policy_name((bt_policy)p), &out), 0);
        cr_expect_eq(out, p);
    }
    bt_method m;
    cr_expect_eq(bt_method_parse("Backtrace", &m), -1);
}

Test(scene, view_projects_the_target_to_the_centre)
{
    bt_scene s;
    bt_scene_default(&s);
    bt_view v;
    cr_assert_eq(bt_view_init(&v, &s, NULL, NULL), 0);
    /* the centre ray of a pixel pair straddling the image centre points at the target */
    bt_vec3 d = v3_norm(v3_sub(s.cam.target, s.cam.eye));
    cr_expect_float_eq(v3_dot(d, v.fwd), 1.0, 1e-12);
    /* up on screen is the world's +z side */
    cr_expect_gt(v.up.z, 0.0);
    bt_vec3 top = bt_view_ray(&v, v.width / 2, 0);
    cr_expect_gt(top.z - d.z, 0.0, "row 0 looks higher than the centre");
    cr_expect_float_eq(bt_torus_sdf(&v, v3(3.5, 0, 0)), 0.0, 1e-12);
    cr_expect_float_eq(bt_torus_sdf(&v, v3(3.0, 0, 0)), -0.5, 1e-12);
}
