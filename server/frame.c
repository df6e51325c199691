/* frame.c - tile planning with expected costs, tile bookkeeping, and the
 * merge + shade step. */
#include "server/frame.h"
#include "proto/proto.h"

#include <assert.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define CELL_COST 2.0         /* per-cell overhead, in pixel-equivalents */
#define INSIDE_WEIGHT 3.0     /* per-pixel methods: a pixel inside the torus bbox vs outside */

/* ---- cost estimates -------------------------------------------------- */

/* Paper 2.1: p(theta, phi) = c + (R + r cos phi)(cos theta b1 + sin theta b2) + r sin phi b3. */
static bt_vec3 torus_point(const bt_view *v, double theta, double phi)
{
    double ring = v->R + v->r * cos(phi);
    bt_vec3 radial = v3_lin(v->b1, cos(theta), v->b2, sin(theta));
    return v3_add(v->c, v3_add(v3_scale(radial, ring), v3_scale(v->b3, v->r * sin(phi))));
}

/* Screen position of p; 0 if p is not in front of the eye. */
static int project(const bt_view *v, bt_vec3 p, double *sx, double *sy)
{
    bt_vec3 q = v3_sub(p, v->eye);
    double z = v3_dot(q, v->fwd);
    if (!(z > 1e-9))
        return 0;
    *sx = v->cx + v->focal * v3_dot(q, v->right) / z;
    *sy = v->cy - v->focal * v3_dot(q, v->up) / z;
    return 1;
}

/* Projected screen area (pixels, clipped to the screen) of the quad with
 * corners (x[k], y[k]) in order around it; -1 if a corner is behind the eye. */
static double quad_area(const bt_view *v, const double *x, const double *y, const int *front)
{
    if (!front[0] || !front[1] || !front[2] || !front[3])
        return -1;
    double W = v->width, H = v->height;
    double area = 0.5 * fabs((x[0] - x[2]) * (y[1] - y[3]) - (x[1] - x[3]) * (y[0] - y[2]));
    double bx0 = fmin(fmin(x[0], x[1]), fmin(x[2], x[3])), bx1 = fmax(fmax(x[0], x[1]), fmax(x[2], x[3]));
    double by0 = fmin(fmin(y[0], y[1]), fmin(y[2], y[3])), by1 = fmax(fmax(y[0], y[1]), fmax(y[2], y[3]));
    double bw = bx1 - bx0, bh = by1 - by0;
    double cw = fmin(bx1, W) - fmax(bx0, 0.0), ch = fmin(by1, H) - fmax(by0, 0.0);
    if (cw <= 0 || ch <= 0)
        return 0; /* off screen */
    if (bw > 0 && bh > 0)
        area *= (cw * ch) / (bw * bh);
    return area;
}

#define COST_GRID 48 /* cost samples along each side of the parametric domain, at most */

/* Expected cost of each of the ta x tb tiles (cost[a * tb + b]) of an
 * nu x nv cell grid: the projected area of its cells plus a per-cell
 * constant.  The area is sampled on a grid of at most COST_GRID^2 quads
 * (one trig pair per grid line, not per point); a quad counts for the tile
 * that holds its centre. */
static void param_costs(const bt_view *v, uint32_t nu, uint32_t nv, uint32_t ta, uint32_t tb,
                        double *cost)
{
    uint32_t gu = nu < COST_GRID ? nu : COST_GRID, gv = nv < COST_GRID ? nv : COST_GRID;
    double ct[COST_GRID + 1], st[COST_GRID + 1], cp[COST_GRID + 1], sp[COST_GRID + 1];
    for (uint32_t a = 0; a <= gu; a++) {
        ct[a] = cos(2 * M_PI * a / gu);
        st[a] = sin(2 * M_PI * a / gu);
    }
    for (uint32_t b = 0; b <= gv; b++) {
        cp[b] = cos(2 * M_PI * b / gv);
        sp[b] = sin(2 * M_PI * b / gv);
    }
    static double X[COST_GRID + 1][COST_GRID + 1], Y[COST_GRID + 1][COST_GRID + 1];
    static int F[COST_GRID + 1][COST_GRID + 1];
    for (uint32_t a = 0; a <= gu; a++) {
        bt_vec3 radial = v3_lin(v->b1, ct[a], v->b2, st[a]);
        for (uint32_t b = 0; b <= gv; b++) {
            /* paper 2.1: c + (R + r cos phi) u(theta) + r sin phi b3 */
            bt_vec3 p = v3_add(v->c, v3_add(v3_scale(radial, v->R + v->r * cp[b]),
                                            v3_scale(v->b3, v->r * sp[b])));
            F[a][b] = project(v, p, &X[a][b], &Y[a][b]);
        }
    }
    double cells_per_quad = (double)nu * nv / ((double)gu * gv);
    double big = (double)v->width * v->height / ((double)gu * gv) * 4.0;
    for (uint32_t k = 0; k < ta * tb; k++)
        cost[k] = 0;
    for (uint32_t a = 0; a < gu; a++)
        for (uint32_t b = 0; b < gv; b++) {
            double x[4] = {X[a][b], X[a + 1][b], X[a + 1][b + 1], X[a][b + 1]};
            double y[4] = {Y[a][b], Y[a + 1][b], Y[a + 1][b + 1], Y[a][b + 1]};
            int f[4] = {F[a][b], F[a + 1][b], F[a + 1][b + 1], F[a][b + 1]};
            double area = quad_area(v, x, y, f);
            if (area < 0) /* straddles the eye plane: assume it is big */
                area = big;
            /* the tile holding the quad's centre, in cell units */
            double uc = (a + 0.5) * nu / gu, vc = (b + 0.5) * nv / gv;
            uint32_t ti = (uint32_t)(uc * ta / nu), tj = (uint32_t)(vc * tb / nv);
            if (ti >= ta) ti = ta - 1;
            if (tj >= tb) tj = tb - 1;
            cost[ti * tb + tj] += area + CELL_COST * cells_per_quad;
        }
}

/* Screen bbox of the torus from a coarse sampling; the whole screen if any
 * sample lies behind the eye. */
static void torus_bbox(const bt_view *v, double *x0, double *y0, double *x1, double *y1)
{
    *x0 = *y0 = INFINITY;
    *x1 = *y1 = -INFINITY;
    for (int a = 0; a < 64; a++)
        for (int b = 0; b < 32; b++) {
            double sx, sy;
            if (!project(v, torus_point(v, 2 * M_PI * a / 64, 2 * M_PI * b / 32), &sx, &sy)) {
                *x0 = *y0 = 0;
                *x1 = v->width;
                *y1 = v->height;
                return;
            }
            *x0 = fmin(*x0, sx);
            *x1 = fmax(*x1, sx);
            *y0 = fmin(*y0, sy);
            *y1 = fmax(*y1, sy);
        }
    /* a margin for what the coarse samples miss (r over the sampling step) */
    double m = 2.0 + 0.1 * fmax(*x1 - *x0, *y1 - *y0);
    *x0 -= m;
    *y0 -= m;
    *x1 += m;
    *y1 += m;
}

/* ---- planning -------------------------------------------------------- */

void bt_fr_free(bt_fr *f)
{
    free(f->tiles);
    free(f->cost);
    free(f->slot);
    free(f->tries);
    free(f->map);
    f->tiles = NULL;
    f->cost = NULL;
    f->slot = NULL;
    f->tries = NULL;
    f->map = NULL;
    f->ntiles = 0;
}

int bt_fr_plan(bt_fr *f, const bt_view *v, uint32_t id, int workers, char err[BT_ERR_LEN])
{
    memset(f, 0, sizeof *f);
    f->id = id;
    f->view = *v;
    bt_stats_init(&f->st);
    if (workers < 1)
        workers = 1;

    uint32_t nu, nv;
    bt_domain(v, &nu, &nv);
    if (nu == 0 || nv == 0)
        nu = nv = 1; /* nothing to do; one empty tile keeps the flow uniform */
    bt_tiling how = bt_method_tiling(&v->s); /* the renderer says (render.h) */
    int parametric = how == BT_TILING_PARAM;
    int single = workers == 1 || how == BT_TILING_ONE;
    uint64_t want = single ? 1 : (uint64_t)workers * BT_TILES_PER_WORKER;
    if (want > BT_FR_MAX_TILES)
        want = BT_FR_MAX_TILES;

    /* Parametric: slices of theta (whole phi range), so neighbouring tiles
     * are neighbouring arcs of the ring; per-pixel: bands of whole rows. */
    uint32_t ta = 1, tb = 1; /* tiles along u and v */
    if (!single && parametric) {
        ta = want < nu ? (uint32_t)want : nu;
        tb = (uint32_t)((want + ta - 1) / ta);
        if (tb > nv)
            tb = nv;
        while ((uint64_t)ta * tb > BT_FR_MAX_TILES)
            tb--;
    } else if (!single) {
        tb = want < nv ? (uint32_t)want : nv;
    }
    uint32_t n = ta * tb;
    f->tiles = calloc(n, sizeof *f->tiles);
    f->cost = calloc(n, sizeof *f->cost);
    f->slot = calloc(n, sizeof *f->slot);
    f->tries = calloc(n, 1);
    f->map = calloc(n, sizeof *f->map);
    if (!f->tiles || !f->cost || !f->slot || !f->tries || !f->map) {
        bt_fr_free(f);
        if (err)
            bt_fail(err, "out of memory planning %u tiles", n);
        return -1;
    }
    f->ntiles = n;
    double bx0 = 0, by0 = 0, bx1 = 0, by1 = 0;
    if (!parametric && !single)
        torus_bbox(v, &bx0, &by0, &bx1, &by1);
    for (uint32_t a = 0; a < ta; a++)
        for (uint32_t b = 0; b < tb; b++) {
            uint32_t k = a * tb + b; /* neighbours in the order are neighbours in the domain */
            bt_tile t = {(uint32_t)((uint64_t)nu * a / ta), (uint32_t)((uint64_t)nu * (a + 1) / ta),
                         (uint32_t)((uint64_t)nv * b / tb), (uint32_t)((uint64_t)nv * (b + 1) / tb)};
            f->tiles[k] = t;
            f->slot[k] = -1;
            if (!bt_scene_single(&v->s)) {
                /* several objects (render.h): work units, uniformly */
                f->cost[k] = (double)(t.u1 - t.u0) * (t.v1 - t.v0);
            } else if (single || parametric) {
                f->cost[k] = 1; /* parametric costs are filled below, all at once */
            } else {
                double rows = t.v1 - t.v0;
                double iy = fmin(by1, t.v1) - fmax(by0, t.v0);
                double ix = fmin(bx1, v->width) - fmax(bx0, 0.0);
                f->cost[k] = rows * v->width;
                if (iy > 0 && ix > 0)
                    f->cost[k] += INSIDE_WEIGHT * iy * ix;
            }
        }
    if (parametric && !single && bt_scene_single(&v->s))
        param_costs(v, nu, nv, ta, tb, f->cost);
    return 0;
}

/* ---- bookkeeping ----------------------------------------------------- */

uint32_t bt_fr_round(bt_fr *f, bt_tile *tiles, double *cost)
{
    uint32_t n = 0;
    f->round++;
    for (uint32_t k = 0; k < f->ntiles; k++)
        if (f->slot[k] < 0) {
            f->map[n] = k;
            tiles[n] = f->tiles[k];
            cost[n] = f->cost[k];
            n++;
        }
    f->nmap = n;
    return n;
}

void bt_fr_took(bt_fr *f, uint32_t j, int slot)
{
    if (j >= f->nmap)
        return;
    uint32_t k = f->map[j];
    if (f->slot[k] < 0) {
        f->slot[k] = (int16_t)slot;
        f->ndone++;
    }
}

void bt_fr_add(bt_fr *f, const bt_stats *st, int rc, const char *msg)
{
    bt_stats_add(&f->st, st);
    if (rc != 0 && !f->failed) {
        f->failed = 1;
        snprintf(f->err, sizeof f->err, "%s", msg && msg[0] ? msg : "tile failed");
    }
}

void bt_fr_lost(bt_fr *f, int slot, int in_round, int (*owner)(void *, uint32_t), void *ctx)
{
    for (uint32_t k = 0; k < f->ntiles; k++)
        if (f->slot[k] == slot) { /* its samples were in the dead worker's buffer */
            f->slot[k] = -1;
            f->ndone--;
        }
    if (!in_round)
        return;
    /* what it had taken in the round it did not answer: handed out, lost */
    for (uint32_t j = 0; j < f->nmap; j++) {
        if (owner(ctx, j) != slot)
            continue;
        uint32_t k = f->map[j];
        if (++f->tries[k] >= BT_TILE_MAX_TRIES && !f->failed) {
            f->failed = 1;
            snprintf(f->err, sizeof f->err,
                     "worker lost: tile [%u,%u)x[%u,%u) killed %u workers", f->tiles[k].u0,
                     f->tiles[k].u1, f->tiles[k].v0, f->tiles[k].v1, f->tries[k]);
        }
    }
    /* the stats of lost tiles stay counted; samples is then an upper bound */
}

/* ---- merge + shade --------------------------------------------------- */

static int cmp_i32(const void *a, const void *b)
{
    int32_t x = *(const int32_t *)a, y = *(const int32_t *)b;
    return (x > y) - (x < y);
}

typedef struct span {
    int32_t x0, x1;
    int src;
} span;

static int by_x0(const void *a, const void *b)
{
    const span *p = a, *q = b;
    if (p->x0 != q->x0)
        return (p->x0 > q->x0) - (p->x0 < q->x0);
    return (p->src > q->src) - (p->src < q->src);
}

/* The merged entry of any pixel: the nearest over the sources whose
 * rectangles hold it (render.h bt_zlook), for the exact pass's neighbours
 * outside the rows or segment being shaded. */
typedef struct merged_look {
    const bt_fr_src *src;
    int n;
    uint32_t width;
} merged_look;

static uint64_t merged_at(const void *ctx, int32_t x, int32_t y)
{
    const merged_look *m = ctx;
    uint64_t best = BT_Z_EMPTY;
    for (int s = 0; s < m->n; s++)
        for (int i = 0; i < m->src[s].n; i++) {
            bt_rect r = m->src[s].rects[i];
            if (x >= r.x0 && x < r.x1 && y >= r.y0 && y < r.y1) {
                uint64_t z = m->src[s].zb.px[(size_t)y * m->width + (size_t)x];
                best = z < best ? z : best;
                break;
            }
        }
    return best;
}

static void merge_shade(const bt_view *v, const bt_fr_src *src, int n, uint64_t *scratch,
                        const bt_fr_out *o, uint32_t y0, uint32_t y1, bt_rect *shown,
                        double *merge_ms, double *shade_ms, uint64_t *covered);
static void grown_shade(const bt_view *v, const bt_fr_src *src, int n, uint64_t *scratch,
                        const bt_fr_out *o, uint32_t y0, uint32_t y1, bt_rect *shown,
                        double *merge_ms, double *shade_ms, uint64_t *covered);

void bt_fr_merge_shade(const bt_view *v, const bt_fr_src *src, int n, uint64_t *scratch,
                       const bt_fr_out *o, uint32_t y0, uint32_t y1, bt_rect *shown,
                       double *merge_ms, double *shade_ms, uint64_t *covered)
{
    if (o->linear) /* everything: the floats are scratch, the linear plane is older */
        *shown = (bt_rect){0, (int32_t)y0, (int32_t)v->width, (int32_t)y1};
    if (bt_scene_aa(&v->s) == 1)
        merge_shade(v, src, n, scratch, o, y0, y1, shown, merge_ms, shade_ms, covered);
    else
        grown_shade(v, src, n, scratch, o, y0, y1, shown, merge_ms, shade_ms, covered);
    if (o->linear && y1 > y0 && y0 < v->height) {
        double t0 = bt_now_ms();
        uint32_t ye = y1 < v->height ? y1 : v->height;
        size_t at = (size_t)y0 * v->width, px = (size_t)(ye - y0) * v->width;
        bt_enc_linear(o->linear + BT_LINEAR_PX * at, o->lin + 3 * at, o->alpha + at, px);
        *shade_ms += bt_now_ms() - t0;
    }
}

/* Anti-aliased: an edge pixel next to a source's rectangle may be partly
 * covered with no entry of its own (edge.h), so every rectangle grows by
 * one pixel: still a bound of where its source's entries are, and now of
 * what must be painted. */
static void grown_shade(const bt_view *v, const bt_fr_src *src, int n, uint64_t *scratch,
                        const bt_fr_out *o, uint32_t y0, uint32_t y1, bt_rect *shown,
                        double *merge_ms, double *shade_ms, uint64_t *covered)
{
    int nrect = 0;
    for (int s = 0; s < n; s++)
        nrect += src[s].n;
    bt_fr_src *grown = malloc((size_t)(n > 0 ? n : 1) * sizeof *grown);
    bt_rect *rects = malloc((size_t)(nrect > 0 ? nrect : 1) * sizeof *rects);
    if (!grown || !rects) { /* cannot happen in practice: edges then keep what they cover */
        free(grown);
        free(rects);
        merge_shade(v, src, n, scratch, o, y0, y1, shown, merge_ms, shade_ms, covered);
        return;
    }
    bt_zbuf frame = {NULL, v->width, v->height};
    for (int s = 0, k = 0; s < n; s++) {
        grown[s] = (bt_fr_src){src[s].zb, rects + k, src[s].n};
        for (int i = 0; i < src[s].n; i++, k++) {
            bt_rect r = src[s].rects[i];
            rects[k] = bt_rect_is_empty(r) ? r
                                           : bt_rect_clip((bt_rect){r.x0 - 1, r.y0 - 1, r.x1 + 1,
                                                                    r.y1 + 1},
                                                          bt_zbuf_full(&frame));
        }
    }
    merge_shade(v, grown, n, scratch, o, y0, y1, shown, merge_ms, shade_ms, covered);
    free(grown);
    free(rects);
}

/* One band's merge and shade: the sources, the scratch P, the rows shaded
 * and what the plane set showed there last; the time spent merging and the
 * pixels covered, added up. */
typedef struct ms_ctx {
    const bt_view *v;
    const bt_fr_src *src;
    int n;
    bt_zbuf P;
    bt_rect band, prev;
    bt_zlook look;
    bt_shade_out out;
    double tm;
    uint64_t cov;
} ms_ctx;

/* Every rectangle's top and bottom edge in the band, sorted, into cut (the
 * band's own edges first); the union of the rectangles into *live.
 * Returns the count. */
static int band_cuts(const ms_ctx *m, int32_t *cut, bt_rect *live)
{
    int ncut = 2;
    cut[0] = m->band.y0;
    cut[1] = m->band.y1;
    for (int s = 0; s < m->n; s++)
        for (int i = 0; i < m->src[s].n; i++) {
            bt_rect c = bt_rect_clip(m->src[s].rects[i], m->band);
            if (bt_rect_is_empty(c))
                continue;
            cut[ncut++] = c.y0;
            cut[ncut++] = c.y1;
            *live = bt_rect_union(*live, c);
        }
    if (!bt_rect_is_empty(m->prev)) {
        cut[ncut++] = m->prev.y0;
        cut[ncut++] = m->prev.y1;
    }
    qsort(cut, (size_t)ncut, sizeof cut[0], cmp_i32);
    return ncut;
}

/* Each source's intervals over rows [ya, yb) (where each rectangle covers
 * every row or none), merged per source, into sp.  Returns the count. */
static int band_spans(const ms_ctx *m, int32_t ya, int32_t yb, span *sp)
{
    int ns = 0;
    for (int s = 0; s < m->n; s++) {
        int first = ns;
        for (int i = 0; i < m->src[s].n; i++) {
            bt_rect r = bt_rect_clip(m->src[s].rects[i], m->band);
            if (bt_rect_is_empty(r) || r.y0 > ya || r.y1 < yb)
                continue;
            sp[ns++] = (span){r.x0, r.x1, s};
        }
        qsort(sp + first, (size_t)(ns - first), sizeof *sp, by_x0);
        int k = first;
        for (int i = first; i < ns; i++) {
            if (k > first && sp[i].x0 <= sp[k - 1].x1) {
                if (sp[i].x1 > sp[k - 1].x1)
                    sp[k - 1].x1 = sp[i].x1;
            } else {
                sp[k++] = sp[i];
            }
        }
        ns = k;
    }
    return ns;
}

/* Segment seg of a band one source alone wrote in: background (k == 0)
 * or shaded straight from that source's buffer. */
static void shade_segment(ms_ctx *m, bt_rect seg, int k, int one)
{
    if (k == 0)
        m->cov += bt_shade_region_ex(m->v, &m->P, seg, bt_rect_empty(), &m->look, &m->out);
    else
        m->cov += bt_shade_region_ex(m->v, &m->src[one].zb, seg, seg, &m->look, &m->out);
}

/* Rows [ya, yb): what must be painted (this frame's samples and whatever
 * the previous frame painted here, now background unless covered), cut
 * into elementary segments between every span edge. */
static void shade_rows_between(ms_ctx *m, int32_t ya, int32_t yb, span *sp, int32_t *xs)
{
    int ns = band_spans(m, ya, yb, sp);
    int32_t rx0 = INT32_MAX, rx1 = INT32_MIN;
    for (int i = 0; i < ns; i++) {
        if (sp[i].x0 < rx0) rx0 = sp[i].x0;
        if (sp[i].x1 > rx1) rx1 = sp[i].x1;
    }
    const bt_rect prev = m->prev;
    if (prev.y0 <= ya && yb <= prev.y1 && prev.x0 < prev.x1) {
        if (prev.x0 < rx0) rx0 = prev.x0;
        if (prev.x1 > rx1) rx1 = prev.x1;
    }
    if (rx0 >= rx1)
        return; /* background then and now */
    int nx = 0;
    xs[nx++] = rx0;
    xs[nx++] = rx1;
    for (int i = 0; i < ns; i++) {
        xs[nx++] = sp[i].x0;
        xs[nx++] = sp[i].x1;
    }
    qsort(xs, (size_t)nx, sizeof *xs, cmp_i32);
    for (int e = 0; e + 1 < nx; e++) {
        int32_t xa = xs[e], xb = xs[e + 1];
        if (xa >= xb || xa < rx0 || xb > rx1)
            continue;
        int k = 0, one = -1;
        for (int i = 0; i < ns; i++)
            if (sp[i].x0 <= xa && xb <= sp[i].x1) {
                k++;
                one = sp[i].src;
            }
        assert(k <= 1); /* shade_pieces takes the bands two sources wrote in */
        shade_segment(m, (bt_rect){xa, ya, xb, yb}, k, one);
    }
}

/* The exact pass's neighbours while a piece is shaded from the scratch:
 * rows [ya, yb) are merged there whole; any other row (the next shader's,
 * never merged by this one) from the sources. */
typedef struct piece_look {
    const bt_zbuf *P;
    int32_t ya, yb;
    const merged_look *rest;
} piece_look;

static uint64_t piece_at(const void *ctx, int32_t x, int32_t y)
{
    const piece_look *l = ctx;
    if (y >= l->ya && y < l->yb)
        return l->P->px[(size_t)y * l->P->width + (size_t)x];
    return merged_at(l->rest, x, y);
}

/* Merges (or, clear set, clears) the scratch over every source's
 * rectangles within rows r. */
static void scratch_rows(ms_ctx *m, bt_rect r, int clear)
{
    for (int s = 0; s < m->n; s++)
        for (int i = 0; i < m->src[s].n; i++) {
            bt_rect c = bt_rect_clip(m->src[s].rects[i], r);
            if (bt_rect_is_empty(c))
                continue;
            if (clear)
                bt_zbuf_clear(&m->P, c);
            else
                bt_zbuf_merge(&m->P, &m->src[s].zb, c);
        }
}

/* Two sources or more in the band: pieces of PIECE_ROWS rows, each merged
 * into the scratch with the rows just above and below it (within the band:
 * the rows beyond are another shader's), shaded whole in one call with
 * its neighbours read from there, then cleared.  Cutting the band into the
 * segments between every rectangle's edges instead gave the exact pass a
 * border to look across at every cut, through merged_at's walk over the
 * rectangles: two workers' 32 rectangles made that a fifth of the server's
 * time and the 1080p shade stage 2.5 ms, against 1.0 ms with one worker. */
#define PIECE_ROWS 32
static void shade_pieces(ms_ctx *m, const merged_look *ml, bt_rect live_all)
{
    const bt_rect band = m->band;
    for (int32_t y = band.y0; y < band.y1; y += PIECE_ROWS) {
        const int32_t ye = y + PIECE_ROWS < band.y1 ? y + PIECE_ROWS : band.y1;
        const bt_rect rows = {band.x0, y, band.x1, ye};
        const bt_rect live = bt_rect_clip(live_all, rows);
        const bt_rect region = bt_rect_union(live, bt_rect_clip(m->prev, rows));
        if (bt_rect_is_empty(region))
            continue; /* background then and now */
        const bt_rect merged = bt_rect_clip((bt_rect){band.x0, y - 1, band.x1, ye + 1}, band);
        double a = bt_now_ms();
        scratch_rows(m, merged, 0);
        double b = bt_now_ms();
        const piece_look pl = {&m->P, merged.y0, merged.y1, ml};
        const bt_zlook look = {piece_at, &pl};
        m->cov += bt_shade_region_ex(m->v, &m->P, region, live, &look, &m->out);
        double d = bt_now_ms();
        scratch_rows(m, merged, 1);
        m->tm += (b - a) + (bt_now_ms() - d);
    }
}

static void merge_shade(const bt_view *v, const bt_fr_src *src, int n, uint64_t *scratch,
                        const bt_fr_out *o, uint32_t y0, uint32_t y1, bt_rect *shown,
                        double *merge_ms, double *shade_ms, uint64_t *covered)
{
    const merged_look mlook = {src, n, v->width};
    if (y1 > v->height)
        y1 = v->height;
    if (y0 > y1)
        y0 = y1;
    /* everything below is clipped to these rows */
    const bt_rect band = {0, (int32_t)y0, (int32_t)v->width, (int32_t)y1};
    ms_ctx m = {v, src, n, {scratch, v->width, v->height}, band, bt_rect_clip(*shown, band),
                {merged_at, &mlook},
                {o->rgb, o->depth, o->linear ? o->alpha : NULL, o->linear ? o->lin : NULL}, 0, 0};
    bt_rect live_all = bt_rect_empty();

    /* Bands of rows between every rectangle's edges: within a band each
     * rectangle covers every row or none. */
    int nrect = 0;
    for (int s = 0; s < n; s++)
        nrect += src[s].n;
    int32_t *cut = malloc((size_t)(2 * nrect + 4) * sizeof *cut);
    span *sp = malloc((size_t)(nrect + 1) * sizeof *sp);
    int32_t *xs = malloc((size_t)(2 * nrect + 4) * sizeof *xs);
    if (!cut || !sp || !xs) { /* cannot happen in practice; shade everything from scratch */
        free(cut);
        free(sp);
        free(xs);
        for (int s = 0; s < n; s++)
            for (int i = 0; i < src[s].n; i++)
                bt_zbuf_merge(&m.P, &src[s].zb, bt_rect_clip(src[s].rects[i], band));
        *covered += bt_shade_region_ex(v, &m.P, band, band, &m.look, &m.out);
        bt_zbuf_clear(&m.P, band);
        *shown = band;
        return;
    }
    int ncut = band_cuts(&m, cut, &live_all);
    int nlive = 0; /* sources with a rectangle in the band */
    for (int s = 0; s < n; s++)
        for (int i = 0; i < src[s].n; i++)
            if (!bt_rect_is_empty(bt_rect_clip(src[s].rects[i], band))) {
                nlive++;
                break;
            }
    double t0 = bt_now_ms();
    if (nlive >= 2)
        shade_pieces(&m, &mlook, live_all);
    else /* one source: its segments shaded straight from its buffer */
        for (int c = 0; c + 1 < ncut; c++)
            if (cut[c] < cut[c + 1])
                shade_rows_between(&m, cut[c], cut[c + 1], sp, xs);
    free(cut);
    free(sp);
    free(xs);
    *merge_ms += m.tm;
    *shade_ms += bt_now_ms() - t0 - m.tm;
    *covered += m.cov;
    *shown = live_all;
}

/* ---- the shade stage's split ------------------------------------------ */

void bt_fr_cut_bands(const double *pre, uint32_t rows, const double *weight, int bands,
                     uint32_t *end)
{
    double sum = 0;
    int equal = 0;
    for (int k = 0; k < bands; k++) {
        if (!(weight[k] >= 0) || !isfinite(weight[k]))
            equal = 1;
        else
            sum += weight[k];
    }
    if (!(sum > 0) || !isfinite(sum))
        equal = 1;
    double acc = 0, total = equal ? bands : sum;
    uint32_t r = 0;
    for (int k = 0; k < bands; k++) {
        acc += equal ? 1.0 : weight[k];
        if (k + 1 == bands) {
            end[k] = rows;
            break;
        }
        double goal = pre[rows] * (acc / total);
        while (r < rows && pre[r] < goal)
            r++;
        end[k] = r;
    }
}

#define RATE_KEEP 0.75 /* share of the running average a new band leaves */
#define RATE_AREA 2.0  /* frames within this factor of area share a rate */

static int similar_area(double a, double b) { return a <= b * RATE_AREA && b <= a * RATE_AREA; }

void bt_shade_rate_add(bt_shade_rate *r, double start, double units, double ms, double area)
{
    double x = units / ms;
    if (!(units > 0) || !(ms > 0) || !isfinite(x) || !(start >= 0) || !isfinite(start))
        return;
    if (r->rate > 0 && similar_area(area, r->area)) {
        r->rate = RATE_KEEP * r->rate + (1 - RATE_KEEP) * x;
        r->start = RATE_KEEP * r->start + (1 - RATE_KEEP) * start;
    } else {
        r->rate = x;
        r->start = start;
    }
    r->area = area;
}

void bt_shade_split(const bt_shade_rate *const *r, int n, double units, double area,
                    double *weight)
{
    for (int k = 0; k < n; k++)
        weight[k] = 0;
    for (int k = 0; k < n; k++)
        if (!(r[k]->rate > 0) || !similar_area(area, r[k]->area))
            return;
    /* Shader k does rate_k (T - start_k) by time T; T is where that sums
     * to units.  A shader starting after T drops out, and T is found again
     * without it (the latest starters go first). */
    int live[BT_FR_MAX_SHADERS], m = n < BT_FR_MAX_SHADERS ? n : BT_FR_MAX_SHADERS;
    for (int k = 0; k < m; k++)
        live[k] = 1;
    for (;;) {
        double sr = 0, srs = 0;
        for (int k = 0; k < m; k++)
            if (live[k]) {
                sr += r[k]->rate;
                srs += r[k]->rate * r[k]->start;
            }
        double T = (units + srs) / sr;
        int late = -1;
        for (int k = 0; k < m; k++)
            if (live[k] && r[k]->start >= T && (late < 0 || r[k]->start > r[late]->start))
                late = k;
        if (late < 0) {
            for (int k = 0; k < m; k++)
                weight[k] = live[k] ? r[k]->rate * (T - r[k]->start) : 0;
            return;
        }
        live[late] = 0;
    }
}
