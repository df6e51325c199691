/* test_scenetext.c - the plain-text scene format (worker/scenetext.h,
 * docs/SCENE.md): a good file gives the scene it says, every error names
 * its line, and the limits hold before anything is stored. */
#include <criterion/criterion.h>
#include <stdio.h>
#include <string.h>

#include "worker/scenetext.h"

static int parse(const char *text, bt_scene *s, char *err)
{
    return bt_scene_text_parse(text, strlen(text), "t.scene", s, err);
}

Test(scenetext, good_file)
{
    const char *text = "# a comment line\n"
                       "size 640x400   # trailing comment\n"
                       "\n"
                       "eye 2,-8.5,4.5\r\n"
                       "target 2,0,-0.6\n"
                       "up 0,0,1\n"
                       "fov 55\n"
                       "light 3,-4,10\n"
                       "method analytic\n"
                       "policy first\n"
                       "\ttorus 1.5,0.4 center 0,0,0 axis 0,0,1 color 1,2,3\n"
                       "torus 1.5,0.4 axis 0,1,0 center 2,0,0\n"
                       "sphere 0.5,-2.3,-1.6,0.9 color 150,230,140\n"
                       "plane 0,0,-2.6,0,0,1";
    bt_scene s;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(parse(text, &s, err), 0, "%s", err);
    cr_expect(s.cam.width == 640 && s.cam.height == 400);
    cr_expect(s.cam.eye.x == 2 && s.cam.eye.y == -8.5 && s.cam.eye.z == 4.5);
    cr_expect(s.cam.target.z == -0.6 && s.cam.fov_deg == 55 && s.light.y == -4);
    cr_expect(s.method == BT_METHOD_ANALYTIC && s.policy == BT_POLICY_FIRST);
    cr_expect_eq(bt_scene_ntori(&s), 2u);
    cr_expect(s.torus.R == 1.5 && s.torus.r == 0.4);
    cr_expect(s.torus.color[0] == 1 && s.torus.color[1] == 2 && s.torus.color[2] == 3);
    cr_expect(s.tori[1].center.x == 2 && s.tori[1].axis.y == 1);
    cr_expect_eq(s.tori[1].color[0], 246, "a torus without color has the paper's");
    cr_expect_eq(s.nspheres, 1u);
    cr_expect(s.spheres[0].radius == 0.9 && s.spheres[0].color[1] == 230);
    cr_expect_eq(s.nplanes, 1u, "the last line needs no newline");
    cr_expect(s.planes[0].point.z == -2.6 && s.planes[0].normal.z == 1);
    cr_expect_eq(s.planes[0].color[0], 160, "default plane colour");
}

Test(scenetext, defaults_where_not_given)
{
    bt_scene s, d;
    bt_scene_default(&d);
    cr_assert_eq(parse("torus 3,0.5\n", &s, NULL), 0);
    cr_expect_eq(memcmp(&s, &d, sizeof s), 0, "one torus line of the defaults is the default");
}

/* Each bad file, the line its message must name, and a part of the message. */
Test(scenetext, errors_name_their_line)
{
    static const struct {
        const char *text, *want;
    } cases[] = {
        {"torus 1,0.5\nsphere 1,2,3\n", "t.scene:2: sphere: expected X,Y,Z,RADIUS"},
        {"\n\n# x\nbogus 1\ntorus 1,0.5\n", "t.scene:4: unknown keyword 'bogus'"},
        {"torus 1,0.5\nsize 10y10\n", "t.scene:2: size: expected WIDTHxHEIGHT"},
        {"torus 1,0.5\neye 1,2\n", "t.scene:2: eye: expected X,Y,Z"},
        {"torus 1,0.5\neye 1,2,nan\n", "t.scene:2: eye: expected X,Y,Z"},
        {"torus 1,0.5\nfov\n", "t.scene:2: fov: expected one value, got 0"},
        {"torus 1,0.5\nfov 1 2\n", "t.scene:2: fov: expected one value, got 2"},
        {"torus 1,0.5\nmethod fast\n", "t.scene:2: method: unknown method 'fast'"},
        {"torus 1,0.5\npolicy any\n", "t.scene:2: policy: unknown policy 'any'"},
        {"torus 1\n", "t.scene:1: torus: expected R,r"},
        {"torus 1,0.5 colour 1,2,3\n", "t.scene:1: torus: unknown attribute 'colour'"},
        {"torus 1,0.5 color 1,2,256\n", "t.scene:1: torus: color: expected R,G,B"},
        {"torus 1,0.5 center\n", "t.scene:1: torus: 'center' needs a value"},
        {"torus 1,0.5\nsphere 0,0,0,1 axis 0,0,1\n", "t.scene:2: sphere: unknown attribute 'axis'"},
        {"torus 1,0.5\nplane 0,0,0,0,0\n", "t.scene:2: plane: expected X,Y,Z,NX,NY,NZ"},
        {"torus\n", "t.scene:1: torus: needs a value"},
        {"size 10x10\n", "t.scene: no torus line"},
        /* validation, put at the object's line */
        {"torus 1,0.5\n\ntorus 1,-0.5\n", "t.scene:3: torus[1].r:"},
        {"torus 1,0.5\nsphere 0,0,0,0\n", "t.scene:2: sphere[0].radius:"},
        {"torus 1,0.5\nplane 0,0,0,0,0,0\n", "t.scene:2: plane[0].normal:"},
        {"fov 10\ntorus 0,0.5\n", "t.scene:2: R:"},
        {"torus 1,0.5\nup 0,-8,6\neye 0,-8,6\ntarget 0,0,0\n", "t.scene: up:"},
    };
    for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        bt_scene s;
        char err[BT_ERR_LEN] = "";
        cr_expect_eq(parse(cases[k].text, &s, err), -1, "case %zu accepted", k);
        cr_expect(strncmp(err, cases[k].want, strlen(cases[k].want)) == 0,
                  "case %zu: \"%s\" should start \"%s\"", k, err, cases[k].want);
    }
}

Test(scenetext, limits)
{
    char text[8192] = "", err[BT_ERR_LEN] = "";
    bt_scene s;
    for (int k = 0; k < 17; k++)
        strcat(text, "torus 1,0.2\n");
    cr_expect_eq(parse(text, &s, err), -1);
    cr_expect_str_eq(err, "t.scene:17: torus: a scene holds at most 16 tori");
    strcpy(text, "torus 1,0.2\n");
    for (int k = 0; k < 10; k++)
        strcat(text, "sphere 0,0,0,1\n");
    for (int k = 0; k < 7; k++)
        strcat(text, "plane 0,0,0,0,0,1\n");
    cr_expect_eq(parse(text, &s, err), -1);
    cr_expect_str_eq(err, "t.scene:18: plane: a scene holds at most 16 spheres and planes together");
    /* a line past the cap, and a file past the cap (not read at all) */
    memset(text, ' ', 2000);
    text[2000] = '\0';
    cr_expect_eq(parse(text, &s, err), -1);
    cr_expect(strstr(err, "t.scene:1: line longer than 1024 bytes"), "%s", err);
    cr_expect_eq(bt_scene_text_parse(text, BT_SCENE_TEXT_MAX + 1u, "big", &s, err), -1);
    cr_expect(strstr(err, "big: 1048577 bytes"), "%s", err);
    cr_expect_eq(bt_scene_text_parse("torus 1,0.5\0x\n", 14, "nul", &s, err), -1);
    cr_expect(strstr(err, "nul:1: NUL byte"), "%s", err);
}

/* The example in docs parses and holds a chain. */
Test(scenetext, docs_chain_scene)
{
    FILE *f = fopen("docs/chain.scene", "rb");
    if (!f)
        cr_skip_test("run from the repository root");
    static char buf[BT_SCENE_TEXT_MAX];
    size_t n = fread(buf, 1, sizeof buf, f);
    fclose(f);
    bt_scene s;
    char err[BT_ERR_LEN] = "";
    cr_assert_eq(bt_scene_text_parse(buf, n, "docs/chain.scene", &s, err), 0, "%s", err);
    cr_expect_eq(bt_scene_ntori(&s), 3u);
    cr_expect_eq(s.nspheres + s.nplanes, 2u);
}
