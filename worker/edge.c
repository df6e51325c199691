/* edge.c - the exact pass (contract and reasoning in edge.h). */
#include "edge.h"
#include "hit.h"

#include <assert.h>
#include <stdlib.h>
#include <string.h>

typedef struct edge_ctx {
    const bt_view *v;
    const bt_zbuf *zb;
    bt_rect region, live;
    const bt_zlook *outside;
    const bt_shade_out *o;
    uint32_t n;          /* rays per side */
    double off[BT_MAX_AA]; /* (u + 0.5) / n: the sub-squares' centres, divided once */
    int all;             /* aa > 1: every flagged pixel; else torus samples only */
    uint32_t ntori, nprims;
    bt_local_cam lc[BT_MAX_TORI];
    bt_vec3 light[BT_MAX_TORI]; /* the light in each torus's frame */
    bt_rect sbox[BT_MAX_TORI];  /* where each torus may be seen (hit.h) */
    double R[BT_MAX_TORI], r[BT_MAX_TORI];
} edge_ctx;

int bt_edge_wanted(const bt_scene *s)
{
    switch (s->method) {
    case BT_METHOD_BACKTRACE:
    case BT_METHOD_HYBRID:
        return 1;
    case BT_METHOD_PAPER:
        return s->policy == BT_POLICY_DEPTH;
    case BT_METHOD_ANALYTIC:
    case BT_METHOD_MARCH:
        return bt_scene_aa(s) > 1;
    default:
        return 0;
    }
}

static inline int in_rect(bt_rect r, int32_t x, int32_t y)
{
    return x >= r.x0 && x < r.x1 && y >= r.y0 && y < r.y1;
}

/* The merged entry of any pixel (edge.h: EMPTY outside the frame). */
static uint64_t entry_at(const edge_ctx *c, int32_t x, int32_t y)
{
    const bt_view *v = c->v;
    if (x < 0 || y < 0 || x >= (int32_t)v->width || y >= (int32_t)v->height)
        return BT_Z_EMPTY;
    if (in_rect(c->region, x, y))
        return in_rect(c->live, x, y) ? c->zb->px[(size_t)y * v->width + (size_t)x] : BT_Z_EMPTY;
    if (c->outside)
        return c->outside->at(c->outside->ctx, x, y);
    return c->zb->px[(size_t)y * v->width + (size_t)x];
}

/* Object index + 1, or 0 for an empty entry. */
static inline uint8_t key_of(uint64_t z)
{
    return z == BT_Z_EMPTY ? 0 : (uint8_t)(bt_z_obj(z) + 1);
}

/* Lambert at the local point p of torus k (its frame: centre at the
 * origin, axis z), the side facing the eye: the same rule as shade.h,
 * from the exact point instead of the quantised parameters.  Without
 * branches, so that the loop over a cast's rays vectorises. */
static inline float torus_lambert_at(const edge_ctx *c, uint32_t k, double px, double py,
                                     double pz)
{
    const double R = c->R[k], r = c->r[k];
    const bt_vec3 li = c->light[k], e = c->lc[k].eye;
    double rho = sqrt(px * px + py * py);
    /* the tube circle's centre: on p's side of the axis, or on the far side
     * for the lemon of a spindle torus (view.h, bt_local_point_bits) */
    double side = ((r > R) & (px * px + py * py + pz * pz < r * r - R * R)) ? -1.0 : 1.0;
    double nx = rho > 0.0 ? px - side * R * px / rho : 0.0;
    double ny = rho > 0.0 ? py - side * R * py / rho : 0.0;
    double nl = sqrt(nx * nx + ny * ny + pz * pz), inl = 1.0 / nl;
    nx *= inl;
    ny *= inl;
    double nz = pz * inl;
    double Lx = li.x - px, Ly = li.y - py, Lz = li.z - pz;
    double kk = (nx * Lx + ny * Ly + nz * Lz) / sqrt(Lx * Lx + Ly * Ly + Lz * Lz);
    kk = nx * (px - e.x) + ny * (py - e.y) + nz * (pz - e.z) > 0.0 ? -kk : kk;
    kk = ((nl > 0.0) & (kk > 0.0)) ? kk : 0.0; /* NaN too */
    return (float)(kk < 1.0 ? kk : 1.0);
}

/* Pixels whose rays are cast together: a vector's lanes are filled from
 * several pixels (at aa 1 a pixel has one ray; the corner probe of aa 4
 * is four, half a vector of AVX-512), and several vectors side by side
 * (rays.c).  At most QUEUE pixels wait, and fewer when their rays could
 * overflow CAP (queue_len). */
#define QUEUE 64
#define CAP 512

/* What the rays of one cast saw: per ray, 0 for a miss or the nearest
 * hit's object + 1, its distance and its colour (0..255, unrounded). */
typedef struct seen {
    int who[CAP];
    float depth[CAP], rgb[CAP][3];
} seen;

/* The rays through screen points (sx[i], sy[i]), i < nr, intersected with
 * the tori in `tori` (a bit per torus, the union of the rays' rtori[i]) a
 * torus at a time, all of its rays together (bt_torus_rays), and with
 * every sphere and plane.  Ray i keeps only the hits of the tori in
 * rtori[i], its pixel's, so that what it sees does not depend on the
 * pixels it is cast with (none other could be hit anyway: hit.h's screen
 * boxes have a pixel of margin).  nearp[i][k]:
 * where torus k was met near ray i (0: unknown), where its search starts
 * (hit.h); the rays of a pixel share one such array, and it is updated
 * with their hits, the last one winning. */
static void cast(const edge_ctx *c, int nr, const double *sx, const double *sy,
                 const uint32_t *rtori, uint32_t tori, double *const *nearp, seen *out)
{
    const bt_view *v = c->v;
    const bt_scene *s = &v->s;
    static _Thread_local double px[CAP], py[CAP], best[CAP], dx[CAP], dy[CAP], dz[CAP], t[CAP],
        nk[CAP];
    static _Thread_local int who[CAP]; /* torus index, or BT_MAX_TORI + prim; -1 */
    static _Thread_local float kt[CAP], kl[CAP]; /* the Lambert factor of the nearest torus hit */
    for (int i = 0; i < nr; i++) {
        px[i] = sx[i] - v->cx;
        py[i] = sy[i] - v->cy;
        best[i] = INFINITY;
        who[i] = -1;
    }
    for (uint32_t k = 0; k < c->ntori; k++) {
        if (!(tori >> k & 1u))
            continue;
        const bt_local_cam *lc = &c->lc[k];
        const bt_vec3 fw = v3_scale(lc->fwd, v->focal), rt = lc->right, up = lc->up, e = lc->eye;
        /* the same direction as v3_norm(fw + rt px - up py) */
        for (int i = 0; i < nr; i++) {
            double ax = fw.x + (rt.x * px[i] + up.x * -py[i]);
            double ay = fw.y + (rt.y * px[i] + up.y * -py[i]);
            double az = fw.z + (rt.z * px[i] + up.z * -py[i]);
            double inv = 1.0 / sqrt(ax * ax + ay * ay + az * az);
            dx[i] = ax * inv;
            dy[i] = ay * inv;
            dz[i] = az * inv;
        }
        for (int i = 0; i < nr; i++)
            nk[i] = nearp[i][k];
        bt_torus_rays(e, dx, dy, dz, nk, nr, c->R[k], c->r[k], t);
        for (int i = 0; i < nr; i++)
            if (!(rtori[i] >> k & 1u))
                t[i] = -1.0;
        for (int i = 0; i < nr; i++)
            if (t[i] > 0.0)
                nearp[i][k] = t[i];
        /* the shade of every ray's point, in vectors, kept where this torus is nearest */
        for (int i = 0; i < nr; i++) {
            double ti = t[i] > 0.0 ? t[i] : 0.0;
            kl[i] = torus_lambert_at(c, k, e.x + dx[i] * ti, e.y + dy[i] * ti, e.z + dz[i] * ti);
        }
        for (int i = 0; i < nr; i++) {
            if (!(t[i] > 0.0 && t[i] < best[i]))
                continue;
            best[i] = t[i];
            who[i] = (int)k;
            kt[i] = kl[i];
        }
    }
    for (int i = 0; i < nr; i++) {
        bt_vec3 dir = v3(0, 0, 0); /* only the spheres and planes need the world ray */
        if (c->nprims)
            dir = v3_norm(v3_add(v3_scale(v->fwd, v->focal), v3_lin(v->right, px[i], v->up, -py[i])));
        for (uint32_t k = 0; k < c->nprims; k++) {
            double th = k < s->nspheres ? bt_sphere_ray(&s->spheres[k], v->eye, dir)
                                        : bt_plane_ray(&s->planes[k - s->nspheres], v->eye, dir);
            if (th > 0.0 && th < best[i]) {
                best[i] = th;
                who[i] = (int)(BT_MAX_TORI + k);
            }
        }
        out->who[i] = 0;
        if (who[i] < 0 || !(best[i] < BT_MAX_HIT_DEPTH))
            continue;
        float kk;
        const uint8_t *col;
        if (who[i] < BT_MAX_TORI) {
            kk = kt[i];
            col = s->tori[who[i]].color;
        } else {
            kk = bt_prim_lambert(v, (uint32_t)who[i], v3_add(v->eye, v3_scale(dir, best[i])));
            col = bt_prim_color(v, (uint32_t)who[i]);
        }
        for (int ch = 0; ch < 3; ch++)
            out->rgb[i][ch] = (float)col[ch] * kk;
        out->depth[i] = (float)best[i];
        out->who[i] = who[i] + 1;
    }
}

/* The running box average of a pixel's rays. */
typedef struct pix_acc {
    float sum[3], dmin, dmax;
    uint32_t hits, rays;
    int first, same; /* the first ray's object + 1 (0 a miss); all rays saw it */
} pix_acc;

static void acc_add(pix_acc *a, const seen *sn, int i0, int nr)
{
    for (int i = i0; i < i0 + nr; i++) {
        int who = sn->who[i];
        a->rays++;
        if (a->first < 0)
            a->first = who;
        a->same &= who == a->first;
        if (!who)
            continue;
        for (int ch = 0; ch < 3; ch++)
            a->sum[ch] += sn->rgb[i][ch];
        a->dmin = sn->depth[i] < a->dmin ? sn->depth[i] : a->dmin;
        a->dmax = sn->depth[i] > a->dmax ? sn->depth[i] : a->dmax;
        a->hits++;
    }
}

/* A pixel on its way through its rays (edge.h says which):
 *   RAYS_FIRST  the Gauss points, the corner probe (n >= 4) or the grid;
 *   RAYS_REST   after a probe that saw an edge: the rest of the grid;
 *   RAYS_CENTRE after a probe that saw none: the centre ray;
 *   RAYS_DONE. */
enum { RAYS_FIRST, RAYS_REST, RAYS_CENTRE, RAYS_DONE };
typedef struct pend {
    int32_t x, y;
    uint64_t e;
    uint32_t tori; /* the tori it may see */
    int smooth, was, stage;
    int i0, nr; /* its rays in the cast under way */
    pix_acc a;
    float cs[3]; /* the probe's sum, for RAYS_CENTRE */
    double near[BT_MAX_TORI]; /* each torus's last hit in the pixel, from its entry first */
} pend;

/* Pixels waiting for their rays (up to len of them), with the rays of the
 * cast under way. */
typedef struct rayq {
    pend px[QUEUE];
    int n, len;
    uint32_t tori; /* every torus any of them may see */
    int nr;
    double sx[CAP], sy[CAP];
    double *nearp[CAP];
    uint32_t rtori[CAP];
    seen out;
} rayq;

static void add_ray(rayq *rq, pend *p, double sx, double sy)
{
    assert(rq->nr < CAP); /* queue_len keeps a step's rays under CAP */
    rq->sx[rq->nr] = sx;
    rq->sy[rq->nr] = sy;
    rq->rtori[rq->nr] = p->tori;
    rq->nearp[rq->nr++] = p->near;
    p->nr++;
}

/* Queues the rays of p's stage. */
static void stage_rays(const edge_ctx *c, rayq *rq, pend *p)
{
    const uint32_t n = c->n;
    const int32_t x = p->x, y = p->y;
    p->i0 = rq->nr;
    p->nr = 0;
    if (p->stage == RAYS_CENTRE) {
        add_ray(rq, p, x + 0.5, y + 0.5);
    } else if (p->stage == RAYS_FIRST && p->smooth && n > 1) {
        /* No edge, only a shade that turns fast: the box average of a
         * smooth picture from the 2 x 2 Gauss points, exact for cubics. */
        const double g = 0.5 / sqrt(3.0);
        for (int k = 0; k < 4; k++)
            add_ray(rq, p, x + 0.5 + (k & 1 ? g : -g), y + 0.5 + (k & 2 ? g : -g));
    } else {
        /* the centres of an n x n grid of sub-squares (edge.h); with n >= 4
         * the four corner ones first, the probe */
        const int probe = n >= 4, want = p->stage == RAYS_FIRST;
        for (uint32_t u = 0; u < n; u++)
            for (uint32_t w = 0; w < n; w++) {
                int corner = (u == 0 || u == n - 1) && (w == 0 || w == n - 1);
                if (!probe || corner == want)
                    add_ray(rq, p, x + c->off[u], y + c->off[w]);
            }
    }
}

/* p's rays have been cast: adds them, and sets its next stage. */
static void stage_done(const edge_ctx *c, const rayq *rq, pend *p)
{
    pix_acc *a = &p->a;
    const uint32_t n = c->n;
    if (p->stage == RAYS_CENTRE) {
        /* the box average of a smooth picture from the corners and the
         * centre, weighted to be exact for quadratics (each corner sits
         * u = (n - 1) / 2n off the centre in x and y; a box has second
         * moment 1/12) */
        a->hits = 0;
        acc_add(a, &rq->out, p->i0, p->nr);
        double u = (n - 1) / (2.0 * n), wq = 1.0 / (48.0 * u * u);
        if (a->hits == 1) {
            for (int ch = 0; ch < 3; ch++)
                a->sum[ch] = (float)(wq * p->cs[ch] + (1.0 - 4.0 * wq) * a->sum[ch]);
            a->hits = a->rays = 1; /* the weights sum to one */
        } else {
            for (int ch = 0; ch < 3; ch++)
                a->sum[ch] += p->cs[ch];
            a->hits = 4;
        }
        p->stage = RAYS_DONE;
        return;
    }
    acc_add(a, &rq->out, p->i0, p->nr);
    if (p->stage != RAYS_FIRST || (p->smooth && n > 1) || n < 4) {
        p->stage = RAYS_DONE;
        return;
    }
    /* The probe: when the corners see one object at about one depth, and
     * it is the pixel's own, no edge crosses the pixel's inside. */
    const uint64_t e = p->e;
    int own = e == BT_Z_EMPTY ? a->first == 0 : a->first == (int)bt_z_obj(e) + 1;
    if (!(a->same && own && (a->first == 0 || a->dmax - a->dmin <= (float)BT_EDGE_JUMP * a->dmin))) {
        p->stage = RAYS_REST;
        return;
    }
    if (a->first == 0) { /* background all over */
        p->stage = RAYS_DONE;
        return;
    }
    memcpy(p->cs, a->sum, sizeof p->cs);
    a->sum[0] = a->sum[1] = a->sum[2] = 0.0f;
    p->stage = RAYS_CENTRE;
}

/* p's box average into the output planes.  Returns the change in
 * coverage. */
static int write_pixel(const edge_ctx *c, const pend *p)
{
    const pix_acc *a = &p->a;
    const bt_view *v = c->v;
    const float inv = 1.0f / (float)a->rays;
    size_t px = (size_t)p->y * v->width + (size_t)p->x;
    const bt_shade_out *o = c->o;
    for (int ch = 0; ch < 3; ch++) {
        float m = a->sum[ch] * inv;
        o->rgb[3 * px + ch] = (uint8_t)(m + 0.5f);
        if (o->lin)
            o->lin[3 * px + ch] = m * (1.0f / 255.0f);
    }
    if (o->depth)
        o->depth[px] = a->dmin;
    if (o->alpha)
        o->alpha[px] = (float)a->hits * inv;
    return (a->hits > 0) - p->was;
}

/* Renders the queued pixels: each stage's rays of all of them in one
 * cast, until every pixel is done.  Returns the change in coverage. */
static int64_t flush(const edge_ctx *c, rayq *rq)
{
    for (;;) {
        rq->nr = 0;
        for (int k = 0; k < rq->n; k++)
            if (rq->px[k].stage != RAYS_DONE)
                stage_rays(c, rq, &rq->px[k]);
        if (rq->nr == 0)
            break;
        cast(c, rq->nr, rq->sx, rq->sy, rq->rtori, rq->tori, rq->nearp, &rq->out);
        for (int k = 0; k < rq->n; k++)
            if (rq->px[k].stage != RAYS_DONE && rq->px[k].nr > 0)
                stage_done(c, rq, &rq->px[k]);
    }
    int64_t delta = 0;
    for (int k = 0; k < rq->n; k++)
        delta += write_pixel(c, &rq->px[k]);
    rq->n = 0;
    rq->tori = 0;
    return delta;
}

/* How many pixels may wait at aa n: the most rays one casts at once (the
 * grid less its corners after the probe, the Gauss points, the grid),
 * CAP over that. */
static int queue_len(uint32_t n)
{
    uint32_t most = n >= 4 ? n * n - 4 : n > 1 ? (n * n > 4 ? n * n : 4) : 1;
    uint32_t len = CAP / most;
    return len < QUEUE ? (int)len : QUEUE;
}

/* Queues pixel (x, y) for its rays; renders the queue when it is full.
 * Returns the change in coverage of the pixels rendered. */
static int64_t resolve(const edge_ctx *c, rayq *rq, int32_t x, int32_t y, uint32_t tori,
                       uint64_t e, int smooth)
{
    pend *p = &rq->px[rq->n++];
    memset(p, 0, sizeof *p);
    p->x = x;
    p->y = y;
    p->e = e;
    p->tori = tori;
    p->smooth = smooth;
    p->was = e != BT_Z_EMPTY;
    p->stage = RAYS_FIRST;
    p->a = (pix_acc){{0, 0, 0}, INFINITY, 0.0f, 0, 0, -1, 1};
    if (e != BT_Z_EMPTY && bt_z_obj(e) < BT_MAX_TORI)
        p->near[bt_z_obj(e)] = bt_z_depth(e);
    rq->tori |= tori;
    return rq->n == rq->len ? flush(c, rq) : 0;
}

/* Pixel (x, y), a candidate (its neighbourhood holds two objects, or the
 * shading marked it), given its 3 x 3 neighbourhood's entries (row-major;
 * the centre is its own) and its marks: applies edge.h's rules and
 * resolves it.  Returns the change in coverage. */
static int64_t check(const edge_ctx *c, rayq *rq, int32_t x, int32_t y, const uint64_t z9[9],
                     uint8_t mark)
{
    const uint64_t e = z9[4];
    if (!c->all && (e == BT_Z_EMPTY || bt_z_obj(e) >= BT_MAX_TORI))
        return 0; /* aa 1: only a torus sample can be on the wrong surface */
    const uint8_t own = key_of(e);
    uint8_t lo = 255, hi = 0;
    int other = 0; /* an object besides e's own in the neighbourhood */
    for (int q = 0; q < 9; q++) {
        uint8_t k = key_of(z9[q]);
        lo = k < lo ? k : lo;
        hi = k > hi ? k : hi;
        other |= k != 0 && k != own;
    }
    if (hi == 0)
        return 0; /* background all round */
    if (!c->all && lo == 0 && !other && !(mark & (BT_EDGE_GRAZE | BT_EDGE_STEEP)))
        return 0; /* aa 1, a torus sample beside background only: unmarked, it lies
                     farther from the contour than its pixel's centre can (rule 2 at
                     the centre's reach), so the centre ray meets this surface too */
    int smooth = 0;
    if (lo == hi) {
        /* one object all round: an edge only where a grazing sample sits
         * beside a jump in depth to another part of the same torus;
         * otherwise only a steep shade (rule 3) is left to take care of */
        int jump = 0;
        if (mark & BT_EDGE_GRAZE) {
            float d = bt_z_depth(e), tol = (float)BT_EDGE_JUMP * d;
            for (int q = 0; q < 9; q++)
                jump |= fabsf(bt_z_depth(z9[q]) - d) > tol;
        }
        if (!jump && !(mark & BT_EDGE_STEEP))
            return 0;
        smooth = !jump;
    }
    /* every torus that may be seen here, not only those sampled around:
     * one may show at the centre and nowhere else in the neighbourhood */
    uint32_t tori = 0;
    for (uint32_t k = 0; k < c->ntori; k++)
        if (in_rect(c->sbox[k], x, y))
            tori |= 1u << k;
    return resolve(c, rq, x, y, tori, e, smooth);
}

/* The marks' memory for boxes up to BT_EDGE_SCRATCH bytes (a 1080p frame's
 * box takes about 2 MB), kept for the process's next frame; one shading at
 * a time per thread. */
#define BT_EDGE_SCRATCH ((size_t)8 << 20)
static _Thread_local uint8_t *scratch;
static _Thread_local size_t scratch_cap;

int bt_edge_marks_init(bt_edge_marks *m, const bt_view *v, bt_rect region, bt_rect live)
{
    memset(m, 0, sizeof *m);
    if (!bt_edge_wanted(&v->s) || bt_rect_is_empty(live))
        return 0;
    m->box = bt_rect_clip((bt_rect){live.x0 - 1, live.y0 - 1, live.x1 + 1, live.y1 + 1}, region);
    m->stride = m->box.x1 - m->box.x0 + 2;
    size_t bw = (size_t)(m->box.x1 - m->box.x0), bh = (size_t)(m->box.y1 - m->box.y0);
    const size_t nkey = (bw + 2) * (bh + 2), need = nkey + bw * bh;
    if (need <= BT_EDGE_SCRATCH) {
        /* Kept from call to call: a fresh calloc of this size is fresh
         * pages, and their faults cost more than zeroing warm memory
         * (measured: 0.2 ms of a 1080p frame). */
        if (scratch_cap < need) {
            free(scratch);
            scratch = malloc(need);
            scratch_cap = scratch ? need : 0;
            if (!scratch)
                return -1;
        }
        memset(scratch, 0, need);
        m->key = scratch;
        m->mark = scratch + nkey;
    } else {
        m->key = calloc(nkey, 1);
        m->mark = calloc(bw * bh, 1);
        m->owned = 1;
        if (!m->key || !m->mark) {
            bt_edge_marks_free(m);
            return -1;
        }
    }
    const double aa = bt_scene_aa(&v->s);
    m->graze = (float)(2.0 * (aa > 1 ? BT_EDGE_REACH : BT_EDGE_REACH_CENTRE) / v->focal);
    m->turn2 = (float)(v->focal * BT_EDGE_TURN * v->focal * BT_EDGE_TURN);
    return 0;
}

void bt_edge_marks_free(bt_edge_marks *m)
{
    if (m->owned) {
        free(m->key);
        free(m->mark);
    }
    m->key = m->mark = NULL;
    m->owned = 0;
}

/* The per-frame part of the context: each torus's camera, light, radii and
 * screen box. */
static void ctx_init(edge_ctx *c, const bt_view *v, const bt_zbuf *zb, bt_rect region,
                     bt_rect live, const bt_zlook *outside, const bt_shade_out *o)
{
    memset(c, 0, sizeof *c);
    c->v = v;
    c->zb = zb;
    c->region = region;
    c->live = live;
    c->outside = outside;
    c->o = o;
    c->n = bt_scene_aa(&v->s);
    for (uint32_t u = 0; u < c->n; u++)
        c->off[u] = (u + 0.5) / c->n;
    c->all = c->n > 1;
    c->ntori = bt_scene_ntori(&v->s);
    c->nprims = v->s.nspheres + v->s.nplanes;
    for (uint32_t k = 0; k < c->ntori; k++) {
        bt_view vk;
        bt_view_torus(v, k, &vk);
        bt_view_local_cam(&vk, &c->lc[k]);
        bt_vec3 l = v3_sub(v->s.light, vk.c);
        c->light[k] = v3(v3_dot(l, vk.b1), v3_dot(l, vk.b2), v3_dot(l, vk.b3));
        c->R[k] = vk.R;
        c->r[k] = vk.r;
        c->sbox[k] = bt_torus_screen_rect(&vk);
    }
}

/* The apron: keys of the pixels around box that lie outside region (inside
 * region they are background). */
static void fill_apron(const edge_ctx *c, const bt_edge_marks *m, bt_rect box)
{
    const int32_t S = m->stride;
    for (int32_t y = box.y0 - 1; y <= box.y1; y++)
        for (int32_t x = box.x0 - 1; x <= box.x1; x++) {
            if (y >= box.y0 && y < box.y1 && x == box.x0) {
                x = box.x1 - 1; /* on to the right column */
                continue;
            }
            if (!in_rect(c->region, x, y))
                m->key[(size_t)(y - box.y0 + 1) * (size_t)S + (size_t)(x - box.x0 + 1)] =
                    key_of(entry_at(c, x, y));
        }
}

/* Candidate t of row y (x = box.x0 + t): its 3 x 3 entries, then check. */
static int64_t check_at(const edge_ctx *c, rayq *rq, int32_t x, int32_t y, uint8_t mark)
{
    const bt_view *v = c->v;
    const bt_rect live = c->live;
    uint64_t z9[9];
    if (x > live.x0 && x + 1 < live.x1 && y > live.y0 && y + 1 < live.y1) {
        /* all nine inside live (so inside region): read them */
        const uint64_t *r = c->zb->px + (size_t)(y - 1) * v->width + (size_t)x;
        for (int u = 0; u < 3; u++, r += v->width) {
            z9[3 * u] = r[-1];
            z9[3 * u + 1] = r[0];
            z9[3 * u + 2] = r[1];
        }
    } else {
        for (int u = 0; u < 9; u++)
            z9[u] = entry_at(c, x + u % 3 - 1, y + u / 3 - 1);
    }
    return check(c, rq, x, y, z9, mark);
}

/* The pixels of box: candidates where the 3 x 3 holds two keys or the
 * shading marked them, a row at a time, first as bytes (the compiler
 * vectorises these loops), then scanned a word at a time. */
static int64_t pass_box(const edge_ctx *c, rayq *rq, const bt_edge_marks *m, bt_rect box)
{
    const int32_t S = m->stride, bw = box.x1 - box.x0;
    uint8_t *vlo = malloc(3 * (size_t)S + 8);
    if (!vlo)
        return 0; /* the frame keeps its entries' shading */
    uint8_t *vhi = vlo + S, *cand = vhi + S;
    const int lone = !c->all && c->ntori == 1 && c->nprims == 0;
    int64_t delta = 0;
    for (int32_t y = box.y0; y < box.y1; y++) {
        const uint8_t *k0 = m->key + (size_t)(y - box.y0) * (size_t)S, *k1 = k0 + S, *k2 = k1 + S;
        for (int32_t q = 0; q < (lone ? 0 : S); q++) {
            uint8_t a = k0[q], b = k1[q], d = k2[q];
            uint8_t l = a < b ? a : b, h = a > b ? a : b;
            vlo[q] = l < d ? l : d;
            vhi[q] = h > d ? h : d;
        }
        const uint8_t *mk = m->mark + (size_t)(y - box.y0) * (size_t)bw;
        if (lone) {
            /* aa 1, one torus and nothing else: check resolves only its
             * marked samples (no other object can be beside them) */
            for (int32_t q = 0; q < bw; q++)
                cand[q] = (uint8_t)((k1[q + 1] == 1) & (mk[q] != 0));
        } else {
            for (int32_t q = 0; q < bw; q++) {
                uint8_t l = vlo[q] < vlo[q + 1] ? vlo[q] : vlo[q + 1];
                uint8_t h = vhi[q] > vhi[q + 1] ? vhi[q] : vhi[q + 1];
                l = vlo[q + 2] < l ? vlo[q + 2] : l;
                h = vhi[q + 2] > h ? vhi[q + 2] : h;
                cand[q] = (uint8_t)((l != h) | (mk[q] != 0));
            }
        }
        memset(cand + bw, 0, 8);
        for (int32_t q = 0; q < bw; q += 8) {
            uint64_t w8;
            memcpy(&w8, cand + q, 8);
            if (w8 == 0)
                continue;
            for (int32_t t = q; t < q + 8 && t < bw; t++)
                if (cand[t])
                    delta += check_at(c, rq, box.x0 + t, y, mk[t]);
        }
    }
    free(vlo);
    return delta;
}

/* The region's border outside the box: empty itself, but a neighbour
 * outside region may hold an entry. */
static int64_t pass_border(const edge_ctx *c, rayq *rq, bt_rect box)
{
    const bt_rect region = c->region;
    int64_t delta = 0;
    for (int32_t y = region.y0; y < region.y1; y++) {
        int edge_row = y == region.y0 || y == region.y1 - 1;
        for (int32_t x = region.x0; x < region.x1; x++) {
            if (!edge_row && x != region.x0 && x != region.x1 - 1) {
                x = region.x1 - 2; /* on to the last column */
                continue;
            }
            if (in_rect(box, x, y))
                continue;
            uint64_t z9[9], all = BT_Z_EMPTY;
            for (int q = 0; q < 9; q++) {
                int32_t xx = x + q % 3 - 1, yy = y + q / 3 - 1;
                z9[q] = in_rect(region, xx, yy) ? BT_Z_EMPTY : entry_at(c, xx, yy);
                all &= z9[q];
            }
            if (all != BT_Z_EMPTY)
                delta += check(c, rq, x, y, z9, 0);
        }
    }
    return delta;
}

int64_t bt_edge_pass(const bt_view *v, const bt_zbuf *zb, bt_rect region, bt_rect live,
                     const bt_zlook *outside, const bt_edge_marks *m, const bt_shade_out *o)
{
    if (!bt_edge_wanted(&v->s) || bt_rect_is_empty(region))
        return 0;
    edge_ctx c;
    ctx_init(&c, v, zb, region, live, outside, o);
    rayq *rq = malloc(sizeof *rq);
    if (!rq)
        return 0; /* the frame keeps its entries' shading */
    rq->n = 0;
    rq->len = queue_len(c.n);
    rq->tori = 0;
    int64_t delta = 0;
    const bt_rect box = m->key ? m->box : (bt_rect){0, 0, 0, 0};
    if (!bt_rect_is_empty(box)) {
        fill_apron(&c, m, box);
        delta += pass_box(&c, rq, m, box);
    }
    delta += pass_border(&c, rq, box);
    delta += flush(&c, rq);
    free(rq);
    return delta;
}
