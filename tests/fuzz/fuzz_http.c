/* fuzz_http.c - libFuzzer target: the HTTP door's own parsing
 * (server/httpscene.h), the query of /frame.png and the JSON of PUT /scene.
 *
 * Input: the first byte picks the parser (even: the query, odd: JSON); the
 * rest is a query string ("k=v&k=v", cut at '&' and the first '=' of each
 * pair, as libmicrohttpd hands them over) or a JSON body.  Both apply to
 * the default scene under the default limits, with a small size cap so an
 * accepted scene is cheap to check.
 *
 * Invariants (abort, so libFuzzer reports them): a refusal has a one-line
 * message; an accepted scene validates; its JSON (bt_hs_scene_json) put
 * back through bt_hs_json gives the same scene's JSON again (GET /scene
 * then PUT /scene of it changes nothing).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "server/httpscene.h"

static void check(const bt_scene *out, const bt_limits *lim)
{
    char err[BT_ERR_LEN];
    if (bt_scene_validate(out, lim, err) != 0)
        abort();
    size_t n1, n2;
    char *j1 = bt_hs_scene_json(out, &n1);
    bt_scene again;
    if (!j1 || bt_hs_json(j1, n1, out, lim, &again, err) != 0)
        abort();
    char *j2 = bt_hs_scene_json(&again, &n2);
    if (!j2 || n1 != n2 || memcmp(j1, j2, n1) != 0)
        abort();
    free(j1);
    free(j2);
}

static void one_line(const char *err)
{
    if (!err[0] || strchr(err, '\n'))
        abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size < 1 || size > BT_HS_MAX_JSON + 1)
        return 0;
    bt_limits lim;
    bt_limits_default(&lim);
    lim.max_width = lim.max_height = 64;
    lim.max_pixels = 64 * 64;
    bt_scene cur, out;
    bt_scene_default(&cur);
    cur.cam.width = 32;
    cur.cam.height = 24;
    char err[BT_ERR_LEN] = "";
    int rc;
    if (data[0] & 1) {
        rc = bt_hs_json((const char *)data + 1, size - 1, &cur, &lim, &out, err);
    } else {
        char *q = malloc(size);
        memcpy(q, data + 1, size - 1);
        q[size - 1] = 0;
        const char *k[BT_HS_MAX_KEYS + 1], *v[BT_HS_MAX_KEYS + 1];
        size_t n = 0;
        for (char *p = q; p && n <= BT_HS_MAX_KEYS;) {
            char *amp = strchr(p, '&');
            if (amp)
                *amp = 0;
            char *eq = strchr(p, '=');
            if (eq)
                *eq = 0;
            k[n] = p;
            v[n++] = eq ? eq + 1 : NULL;
            p = amp ? amp + 1 : NULL;
        }
        rc = bt_hs_query(k, v, n, &cur, &lim, &out, err);
        free(q);
    }
    if (rc == 0)
        check(&out, &lim);
    else
        one_line(err);
    return 0;
}
