/* chain.h - the test suites' scene of several objects: links of a chain.
 *
 * Links 2 units apart along x (R 1.5, r 0.4), alternately lying in the xy
 * and the xz plane, so each ring passes through its neighbours' holes with
 * 0.2 of clearance; with prims, a sphere in front (centre (0.5, -2.3, -1.6),
 * radius 0.9) and a floor plane z = -2.6 below, touching nothing.  The
 * camera looks at the middle of the chain from the front and above.
 */
#ifndef BT_TESTS_CHAIN_H
#define BT_TESTS_CHAIN_H

#include "worker/scene.h"

static inline bt_scene bt_test_chain(uint32_t links, int prims, uint32_t w, uint32_t h)
{
    bt_scene s;
    bt_scene_default(&s);
    s.cam.eye = v3(1.0 * (links - 1), -8.5, 4.5);
    s.cam.target = v3(1.0 * (links - 1), 0, -0.6);
    s.cam.fov_deg = links > 2 ? 55 : 45;
    s.cam.width = w;
    s.cam.height = h;
    s.light = v3(3, -4, 10);
    static const uint8_t col[3][3] = {{246, 217, 150}, {120, 200, 240}, {230, 120, 110}};
    for (uint32_t k = 0; k < links; k++) {
        bt_torus t = {v3(2.0 * k, 0, 0), k % 2 ? v3(0, 1, 0) : v3(0, 0, 1), 1.5, 0.4,
                      {col[k % 3][0], col[k % 3][1], col[k % 3][2]}};
        s.tori[k] = t;
    }
    s.more_tori = links - 1;
    if (prims) {
        bt_sphere sp = {v3(0.5, -2.3, -1.6), 0.9, {150, 230, 140}};
        bt_plane pl = {v3(0, 0, -2.6), v3(0, 0, 1), {200, 200, 200}};
        s.nspheres = 1;
        s.spheres[0] = sp;
        s.nplanes = 1;
        s.planes[0] = pl;
    }
    return s;
}

#endif
