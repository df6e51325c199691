/* fuzz_scene.c - libFuzzer target: arbitrary scenes through bt_scene_validate,
 * and every scene it accepts through bt_view_init and all four renderers.
 *
 * Input: the first BT_SCENE_WIRE_SIZE bytes are a scene in its wire layout
 * (PROTOCOL.md 6.4: big-endian float64 bit patterns, so NaN, infinities,
 * subnormals and 1e308 all occur); a shorter input overrides the start of
 * the default scene.  The method and policy bytes are taken raw (out of
 * range included) and the reserved bytes ignored, so the validator, not the
 * codec, sees every value.  4 further bytes place a tile of 1..4 x 1..4
 * work units (without them, one on the side facing the default eye).  Any
 * bytes after those are an object list (PROTOCOL.md 6.4, offset 184 on): its
 * three counts are folded into range (more tori mod 16, spheres mod 17,
 * planes within what is left), the records are the bytes that follow,
 * zero-padded, so every input past 188 bytes is a scene of several objects
 * (worker/gsdf.c).  paper renders only one-torus scenes here.
 *
 * Steps and invariants (abort, so libFuzzer reports them):
 *   1. validate the raw scene with the default limits (huge sizes included);
 *   2. fold width and height into 0..16 and validate with 16 x 16 limits;
 *      when the raw size already was that small, both verdicts agree;
 *   3. if accepted: for every method bt_view_init succeeds with a finite
 *      camera frame; a scene bt_work_check refuses, the method refuses at
 *      once too, with a refusal's message; a tile past the domain is
 *      refused and writes nothing; the tile renders (or the method refuses
 *      it under its work bound, with a refusal's message, and the method is
 *      done), spending no more than its bound (bt_work_limit), writing no
 *      pixel outside its reported bbox; cut in
 *      two halves rendered into separate buffers and merged it gives the
 *      same buffer (render.h's tiling rule); shading gives depths that are
 *      +inf or >= 0, never NaN, and the same image through bt_shade and
 *      bt_shade_region over the bbox.  paper runs with a 512-entry queue
 *      and 10 levels, for one input in 256 (FS_PAPER_*), so that an exec
 *      stays short.
 *
 * The entry point is bt_fuzz_scene_one (replayed by test_fuzz_regress.c).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "proto/proto.h"
#include "worker/budget.h"
#include "worker/paper.h"
#include "worker/render.h"
#include "worker/sampling.h"

#include "tests/fuzz/fuzz.h"

#define FS_DIM 16u
#define FS_PX (FS_DIM * FS_DIM)
/* paper's queue and depth, smaller than its defaults so one exec stays short
 * (a surface crossing the eye plane fills the default 2^24-entry queue) */
#define FS_PAPER_QUEUE 512u
#define FS_PAPER_LEVEL 10u
/* paper allocates a 2 MB queue block per tile, which under ASan costs some
 * 3 ms against tens of microseconds for the rest of an exec: it renders for
 * one input in FS_PAPER_EVERY, chosen by a hash of the input, so a replay of
 * the same bytes does the same */
#define FS_PAPER_EVERY 256u

static uint32_t fs_hash(const uint8_t *p, size_t n)
{
    uint32_t h = 2166136261u; /* FNV-1a */
    for (size_t i = 0; i < n; i++)
        h = (h ^ p[i]) * 16777619u;
    return h;
}

static int fs_finite3(bt_vec3 a) { return isfinite(a.x) && isfinite(a.y) && isfinite(a.z); }

/* Size folded into 0..16: 0 stays 0 (the validator must refuse it). */
static uint32_t fs_fold(uint32_t d) { return d <= FS_DIM ? d : 1 + (d - 1) % FS_DIM; }

/* The tile's work is within its method's bound (budget.h; one-torus
 * scenes, whose stats are the method's alone). */
static void fs_check_work(const bt_view *v, const bt_stats *st)
{
    if (bt_scene_single(&v->s))
        CHECK(bt_work_spent(v, st) <= bt_work_limit(v));
}

/* One tile of v->s.method into a cleared zb; paper runs with the fuzzing
 * caps.  Returns bt_render_tile's status; *drops gets paper's queue drops. */
static int fs_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, uint64_t *drops)
{
    char err[BT_ERR_LEN];
    err[0] = '\0';
    bt_zbuf_clear(zb, bt_zbuf_full(zb));
    bt_stats_init(st);
    *drops = 0;
    if (v->s.method != BT_METHOD_PAPER) {
        int rc = bt_render_tile(v, t, zb, st, err);
        /* the one failure a valid scene may get is a refusal (a method's
         * work bound, budget.h): it says so, and the rest of the checks
         * skip this method */
        if (rc != 0) {
            CHECK(bt_work_refused(err));
            return 1;
        }
        fs_check_work(v, st);
        return 0;
    }
    static bt_paper_trace tr;
    bt_paper_opts o = {FS_PAPER_QUEUE, FS_PAPER_LEVEL};
    int rc = bt_paper_render_ex(v, t, zb, st, &o, &tr, err);
    *drops = tr.cap_drops;
    if (rc == 0)
        fs_check_work(v, st);
    return rc;
}

/* No pixel outside the tile's reported bbox was written. */
static void fs_check_bbox(const bt_zbuf *zb, const bt_stats *st)
{
    for (uint32_t y = 0; y < zb->height; y++)
        for (uint32_t x = 0; x < zb->width; x++)
            if (zb->px[(size_t)y * zb->width + x] != BT_Z_EMPTY)
                CHECK((int32_t)x >= st->bbox.x0 && (int32_t)x < st->bbox.x1 &&
                      (int32_t)y >= st->bbox.y0 && (int32_t)y < st->bbox.y1);
}

/* A tile of 1..4 x 1..4 work units placed by ctl (or a default one). */
static bt_tile fs_pick(uint32_t nu, uint32_t nv, const uint8_t *ctl, size_t nctl)
{
    uint8_t c[4] = {0xC0, 1, 0x00, 1}; /* theta 3/4 turn: the side facing the default eye */
    if (nctl >= 4)
        memcpy(c, ctl, 4);
    bt_tile t;
    t.u0 = (uint32_t)((uint64_t)c[0] * nu / 256);
    t.v0 = (uint32_t)((uint64_t)c[2] * nv / 256);
    t.u1 = t.u0 + 1 + c[1] % 4;
    t.v1 = t.v0 + 1 + c[3] % 4;
    if (t.u1 > nu)
        t.u1 = nu;
    if (t.v1 > nv)
        t.v1 = nv;
    return t;
}

static void fs_render(const bt_scene *s, const bt_limits *lim, const uint8_t *ctl, size_t nctl)
{
    char err[BT_ERR_LEN];
    bt_view v;
    CHECK(bt_view_init(&v, s, lim, err) == 0); /* validated, so it must derive */
    int finite = fs_finite3(v.fwd) && fs_finite3(v.right) && fs_finite3(v.up) &&
                 isfinite(v.focal) && v.focal > 0.0 && fs_finite3(v.b1) && fs_finite3(v.b2) &&
                 fs_finite3(v.b3);
    CHECK(finite);

    uint32_t nu, nv;
    bt_domain(&v, &nu, &nv);
    CHECK(nu >= 1 && nv >= 1);

    /* what the check before sampling refuses, the method refuses too, at
     * once and with a refusal's message (the server answers CANNOT_RENDER
     * from the check alone) */
    if (bt_work_check(&v, err) != 0) {
        CHECK(bt_work_refused(err));
        static uint64_t rpx[FS_PX];
        bt_zbuf rz = {rpx, v.width, v.height};
        bt_stats rst;
        bt_stats_init(&rst);
        bt_tile all = {0, nu, 0, nv};
        CHECK(bt_render_tile(&v, &all, &rz, &rst, err) == -1 && bt_work_refused(err));
        return;
    }

    static uint64_t px[FS_PX], px2[FS_PX];
    bt_zbuf zb = {px, v.width, v.height}, zb2 = {px2, v.width, v.height};
    bt_stats st, st2;
    uint64_t drops, drops2;

    /* a tile past the domain is refused and writes nothing */
    bt_tile bad = {0, nu + 1, 0, nv};
    bt_zbuf_clear(&zb, bt_zbuf_full(&zb));
    bt_stats_init(&st);
    CHECK(bt_render_tile(&v, &bad, &zb, &st, err) == -1);
    for (size_t i = 0; i < (size_t)v.width * v.height; i++)
        CHECK(px[i] == BT_Z_EMPTY);

    /* the tile cut in two, each half in its own buffer, merged */
    bt_tile t = fs_pick(nu, nv, ctl, nctl);
    bt_tile h1 = t, h2 = t;
    int cut = 0;
    if (t.u1 - t.u0 >= 2) {
        h1.u1 = h2.u0 = t.u0 + (t.u1 - t.u0) / 2;
        cut = 1;
    } else if (t.v1 - t.v0 >= 2) {
        h1.v1 = h2.v0 = t.v0 + (t.v1 - t.v0) / 2;
        cut = 1;
    }
    static uint64_t halves[FS_PX];
    uint64_t hdrops = 0;
    if (cut) {
        int r1 = fs_tile(&v, &h1, &zb, &st, &drops), r2;
        CHECK(r1 == 0 || r1 == 1);
        if (r1 == 1)
            return;
        fs_check_bbox(&zb, &st);
        r2 = fs_tile(&v, &h2, &zb2, &st2, &drops2);
        CHECK(r2 == 0 || r2 == 1);
        if (r2 == 1)
            return;
        fs_check_bbox(&zb2, &st2);
        bt_zbuf_merge(&zb2, &zb, bt_zbuf_full(&zb));
        memcpy(halves, px2, sizeof halves);
        hdrops = drops + drops2;
    }

    /* the whole tile (a half under the work bound does not make the whole
     * tile so: it has one budget for more work) */
    int rw = fs_tile(&v, &t, &zb, &st, &drops);
    CHECK(rw == 0 || rw == 1);
    if (rw == 1)
        return;
    fs_check_bbox(&zb, &st);
    size_t n = (size_t)v.width * v.height;
    /* however the domain is tiled, the merged buffer is the same (render.h),
     * except paper's order-dependent policies and a paper run that hit its
     * queue cap */
    int order_free = v.s.method != BT_METHOD_PAPER ||
                     (v.s.policy == BT_POLICY_DEPTH && drops == 0 && hdrops == 0);
    if (cut && order_free)
        CHECK(memcmp(halves, px, n * sizeof px[0]) == 0);

    static uint8_t rgb[3 * FS_PX], rgb2[3 * FS_PX];
    static float depth[FS_PX], depth2[FS_PX];
    uint64_t cov = bt_shade(&v, &zb, 0, v.height, rgb, depth);
    CHECK(cov <= n);
    for (size_t i = 0; i < n; i++)
        CHECK(!isnan(depth[i]) && depth[i] >= 0.0f);

    bt_rect live = bt_rect_clip(st.bbox, bt_zbuf_full(&zb));
    uint64_t cov2 = bt_shade_region(&v, &zb, bt_zbuf_full(&zb), live, rgb2, depth2);
    CHECK(cov2 == cov);
    CHECK(memcmp(rgb, rgb2, 3 * n) == 0);
    CHECK(memcmp(depth, depth2, sizeof(float) * n) == 0);

    /* shaded in two bands of rows, each reading the other's as neighbours
     * (the exact pass), the frame is the same; and so are the float planes */
    static float alpha[FS_PX], lin[3 * FS_PX];
    bt_shade_out o = {rgb2, depth2, alpha, lin};
    int32_t mid = (int32_t)v.height / 2;
    bt_rect top = {0, 0, (int32_t)v.width, mid}, bottom = {0, mid, (int32_t)v.width, (int32_t)v.height};
    uint64_t c3 = bt_shade_region_ex(&v, &zb, top, bt_rect_clip(live, top), NULL, &o) +
                  bt_shade_region_ex(&v, &zb, bottom, bt_rect_clip(live, bottom), NULL, &o);
    CHECK(c3 == cov);
    CHECK(memcmp(rgb, rgb2, 3 * n) == 0);
    CHECK(memcmp(depth, depth2, sizeof(float) * n) == 0);
    for (size_t i = 0; i < n; i++) {
        CHECK(alpha[i] >= 0.0f && alpha[i] <= 1.0f);
        for (int ch = 0; ch < 3; ch++)
            CHECK(lin[3 * i + ch] >= 0.0f && lin[3 * i + ch] <= 1.0f + 1e-6f);
    }
}

int bt_fuzz_scene_one(const uint8_t *data, size_t size);
int bt_fuzz_scene_one(const uint8_t *data, size_t size)
{
    uint8_t w[BT_SCENE_WIRE_SIZE];
    bt_scene s;
    char err[BT_ERR_LEN];
    bt_scene_default(&s);
    bt_scene_put(w, &s);
    memcpy(w, data, size < sizeof w ? size : sizeof w);
    const uint8_t *ctl = size > sizeof w ? data + sizeof w : NULL;
    size_t nctl = size > sizeof w ? size - sizeof w : 0;

    int method = (int8_t)w[179], policy = (int8_t)w[180]; /* negatives too */
    w[181] = (uint8_t)(w[181] % (BT_MAX_AA + 1)); /* anti-aliasing: the exact pass (edge.h) */
    w[179] = w[180] = w[182] = w[183] = 0;
    CHECK(bt_scene_get(w, &s, err) == 0);
    if (nctl > 4) {
        /* the object list after the tile bytes, folded into range */
        static uint8_t all[BT_SCENE_WIRE_MAX];
        const uint8_t *ob = ctl + 4;
        size_t nob = nctl - 4;
        memset(all, 0, sizeof all);
        memcpy(all, w, sizeof w);
        uint8_t *cnt = all + BT_SCENE_WIRE_SIZE;
        cnt[0] = (uint8_t)(ob[0] % BT_MAX_TORI);
        cnt[1] = (uint8_t)(nob > 1 ? ob[1] % (BT_MAX_PRIMS + 1) : 0);
        cnt[2] = (uint8_t)(nob > 2 ? ob[2] % (BT_MAX_PRIMS + 1 - cnt[1]) : 0);
        bt_scene objs = s;
        objs.more_tori = cnt[0];
        objs.nspheres = cnt[1];
        objs.nplanes = cnt[2];
        size_t len = bt_scene_wire_size(&objs), rec = BT_SCENE_WIRE_SIZE + BT_OBJS_FIXED_SIZE;
        if (nob > 3)
            memcpy(all + rec, ob + 3, nob - 3 < len - rec ? nob - 3 : len - rec);
        /* the records' reserved bytes are the codec's business, not ours */
        for (size_t k = 0; k < cnt[0]; k++)
            all[rec + k * BT_TORUS_WIRE_SIZE + 67] = 0;
        rec += cnt[0] * (size_t)BT_TORUS_WIRE_SIZE;
        for (size_t k = 0; k < cnt[1]; k++)
            all[rec + k * BT_SPHERE_WIRE_SIZE + 35] = 0;
        rec += cnt[1] * (size_t)BT_SPHERE_WIRE_SIZE;
        for (size_t k = 0; k < cnt[2]; k++)
            all[rec + k * BT_PLANE_WIRE_SIZE + 51] = 0;
        CHECK(bt_scene_get_all(all, len, &s, err) == 0);
    }
    s.method = (bt_method)method;
    s.policy = (bt_policy)policy;

    /* 1: the raw scene, as a server with default limits sees it */
    int raw = bt_scene_validate(&s, NULL, err);
    CHECK(raw == 0 || raw == -1);
    CHECK(raw == 0 || memchr(err, '\0', sizeof err) != NULL);

    /* 2: the same scene at most 16 x 16 */
    bt_limits lim = {FS_DIM, FS_DIM, FS_PX};
    bt_scene t = s;
    t.cam.width = fs_fold(s.cam.width);
    t.cam.height = fs_fold(s.cam.height);
    int tiny = bt_scene_validate(&t, &lim, err);
    if (s.cam.width == t.cam.width && s.cam.height == t.cam.height)
        CHECK(tiny == raw);
    if (tiny != 0)
        return 0;

    /* 3: every method renders it (paper for one input in FS_PAPER_EVERY) */
    int paper = fs_hash(data, size) % FS_PAPER_EVERY == 0;
    for (int m = 0; m < BT_METHOD_COUNT; m++) {
        if ((m == BT_METHOD_PAPER || m == BT_METHOD_HYBRID) && (!paper || !bt_scene_single(&t)))
            continue;
        /* constgrid and iterative: the PLC case is a one-torus question */
        if ((m == BT_METHOD_CONSTGRID || m == BT_METHOD_ITERATIVE) && !bt_scene_single(&t))
            continue;
        t.method = (bt_method)m;
        /* the paper's studies refuse anti-aliasing (scene.c): give them aa 1 */
        t.aa = (m == BT_METHOD_CONSTGRID || m == BT_METHOD_ITERATIVE ||
                (m == BT_METHOD_PAPER && t.policy != BT_POLICY_DEPTH))
                   ? 1
                   : s.aa;
        if (m == BT_METHOD_CONSTGRID || m == BT_METHOD_ITERATIVE) {
            /* these refuse scenes outside the paper's PLC case, with a reason */
            bt_view pv;
            bt_plc plc;
            CHECK(bt_view_init(&pv, &t, &lim, err) == 0);
            err[0] = '\0';
            if (bt_plc_find(&pv, &plc, err) != 0) {
                CHECK(strncmp(err, "constgrid: ", 11) == 0);
                continue;
            }
        }
        fs_render(&t, &lim, ctl, nctl);
    }
    return 0;
}

BT_FUZZ_ENTRY(bt_fuzz_scene_one)
