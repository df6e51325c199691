/* httpscene.h - what an HTTP client says about a scene, into a scene: the
 * query of /frame.png and /frame.jpg, and the JSON body of PUT /scene.
 *
 * Both are turned into btclient's scene flags and parsed by btclient's own
 * parser (client/cli.h), then applied to the current scene the way `scene
 * set` applies them: only the fields named change.  So a value is checked
 * with the same words btclient uses, and every message names the flag
 * ("--fov: expected a number of degrees, got 'x'").  Pure functions: no
 * socket, no server state; tests/fuzz/fuzz_http.c feeds them anything.
 *
 * Query keys are the flags without their dashes: size, eye, target, up,
 * fov, torus, center, axis, sphere, plane, light, color, method, policy,
 * aa (a key may repeat where the flag may: torus, sphere, plane, color).
 * `scene` (a file on the server) and every other key are refused.
 *
 * JSON: the object `btclient scene get --json` prints (GET /scene), any
 * subset of its keys.  width and height go together as --size (one given:
 * the other is the current one).  A list given (tori, spheres, planes) is
 * the new list; its first torus changes only the fields given, the other
 * entries are whole objects (tori: R and r; spheres: center and radius;
 * planes: point and normal; center, axis and color optional).
 *
 * Status: 0, or -1 with err (one line, the field named).
 */
#ifndef BT_SRV_HTTPSCENE_H
#define BT_SRV_HTTPSCENE_H

#include <stddef.h>
#include "proto/proto.h"
#include "worker/scene.h"

#define BT_HS_MAX_KEYS 64        /* query parameters in one request */
#define BT_HS_MAX_JSON 16384u    /* bytes of a PUT /scene body */
#define BT_HS_MAX_DEPTH 4        /* JSON nesting: {"tori": [{"center": [..]}]} is 3 */

/* keys[i]=vals[i], i < n, in the order given (already URL-decoded): the
 * current scene cur with those fields changed, into *out, validated
 * against lim. */
int bt_hs_query(const char *const *keys, const char *const *vals, size_t n, const bt_scene *cur,
                const bt_limits *lim, bt_scene *out, char err[BT_ERR_LEN]);

/* A JSON object of len bytes (not NUL-terminated): cur with the fields it
 * gives changed, into *out, validated against lim. */
int bt_hs_json(const char *json, size_t len, const bt_scene *cur, const bt_limits *lim,
               bt_scene *out, char err[BT_ERR_LEN]);

/* s as the JSON object of `scene get --json`, into a malloc'd
 * NUL-terminated string (*len bytes); NULL when out of memory. */
char *bt_hs_scene_json(const bt_scene *s, size_t *len);

#endif
