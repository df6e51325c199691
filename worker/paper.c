/* paper.c - recursive sampling, literally as the paper's section 2.5 has it.
 *
 * A FIFO queue of parametric squares, each carrying its representative
 * corner (theta0, phi0) and its three other corners, already evaluated.  Pop
 * a square; if its corners satisfy the adjacency condition it is done;
 * otherwise evaluate the five new points (four edge midpoints and the centre),
 * enter them in the per-pixel table and push the four sub-squares at the back.
 * Points cost libm sin/cos each and shared edge midpoints are evaluated once
 * per square that splits: this is the literal method, slow on purpose.
 *
 * Decisions the paper leaves open (PAPER-NOTES items 1-8), as taken here:
 *   - adjacency: all four corners are in front of the eye and their
 *     projections span less than one pixel in x and in y (max - min < 1).  A
 *     square that small is a near-parallelogram on screen, and a convex cell
 *     under one pixel in x and y that covers a pixel centre has a corner in
 *     that pixel, so no covered pixel is left without a sample.  Only
 *     squares BT_PAPER_MIN_LEVEL levels below the starting grid may pass:
 *     a big square is too curved for its corners to bound it (the four
 *     corners of a 45 degree square can project close together while its
 *     middle bulges away);
 *   - facing: per point against its own view ray, f = (x - e) . n, which for
 *     the torus reduces to q . n + R cos(phi) + r with q = c - e; hidden when
 *     f >= 0 (the sense flips when the eye is inside the solid);
 *   - the table keeps the nearest sample by default (policy depth);
 *   - a point whose depth along fwd is <= a tiny epsilon is never projected;
 *   - r >= R needs nothing special: the z-test sorts out self-intersection.
 */
#include "paper.h"
#include "budget.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

#define TWO_PI (2.0 * M_PI)
#define START_NV 8u        /* starting squares around the tube (phi) */
#define START_K_MAX 64u    /* cap on the theta:phi ratio of the starting grid */

/* One corner as the queue keeps it: the point minus the eye in camera
 * coordinates (X along right, Y along up, Z along fwd) and its facing g
 * (g < 0: faces the eye).  Floats, because the queue is the method's memory. */
typedef struct corner {
    float X, Y, Z, g;
} corner;

/* A parametric square at `level` below the starting grid: theta0 = i *
 * dtheta(level), phi0 = j * dphi(level).  Corners: 0 is the representative
 * (theta0, phi0), 1 is (theta1, phi0), 2 is (theta0, phi1), 3 is (theta1, phi1). */
typedef struct square {
    uint32_t i, j, level;
    corner k[4];
} square;

/* The FIFO: a chain of fixed-size blocks.  Pushing fills the tail block and
 * links a new one when it is full; popping empties the head block, which then
 * goes to a spare list for the tail to reuse.  Memory thus follows the queue's
 * peak length, nothing is ever copied, and a block once faulted in stays
 * warm: a growing ring buffer would copy and re-fault a large array at every
 * doubling, and on this method that was most of the run time. */
#define QBLOCK_BYTES (2u << 20) /* one transparent huge page */
#define QBLOCK ((QBLOCK_BYTES - sizeof(void *)) / sizeof(square))
typedef struct qblock {
    struct qblock *next;
    square a[QBLOCK];
} qblock;

typedef struct queue {
    qblock *head, *tail, *spare;
    size_t hpos, tpos;   /* next square to pop in head, next free slot in tail */
    size_t len;          /* squares queued */
    size_t cap;          /* hard cap on len */
    size_t blocks, max_blocks;
    int oom;             /* a block could not be allocated */
} queue;

/* A freshly evaluated point, in double. */
typedef struct point {
    double X, Y, Z; /* x - e in camera coordinates */
    double g;       /* facing: sign * (x - e) . n */
    double theta, phi;
} point;

typedef struct ctx {
    const bt_view *v;
    bt_zbuf *zb;
    bt_stats *st;
    bt_paper_trace *tr;
    bt_policy policy;
    uint64_t *tab;      /* center/first: the run's own table; depth: NULL */
    float *tabd;        /* center: squared distance of the kept sample to the pixel centre */
    bt_vec3 b1c, b2c, b3c, qc; /* torus frame and q = c - e in camera coordinates */
    double R, r, qlen, sign, zeps;
    double a_theta, a_phi;     /* starting steps 2 pi / nu, 2 pi / nv */
    double plane[4][3];        /* unit outward normals of the frustum's side planes */
    double inv_pow2[BT_PAPER_MAX_LEVEL + 1]; /* 2^-level, exact */
    uint64_t table;            /* pixels turned from empty to filled */
    bt_rect bbox;
} ctx;

void bt_paper_domain(const bt_view *v, uint32_t *nu, uint32_t *nv)
{
    /* Every split quarters a square, so a starting square's shape on the
     * surface is the shape of all its leaves.  Give the starting grid about
     * the ratio of the outer theta circle (R + r) to the tube circle (r), so
     * the leaves are near-square on the surface and neither direction is
     * sampled much finer than the other; 8 squares around the tube keep each
     * one well short of a half turn. */
    double ratio = (v->R + v->r) / v->r;
    uint32_t k = ratio >= (double)START_K_MAX ? START_K_MAX : (uint32_t)lround(ratio);
    if (k < 2)
        k = 2;
    *nu = START_NV * k;
    *nv = START_NV;
}

static int fail(char *err, const char *msg, const bt_tile *t, uint32_t nu, uint32_t nv)
{
    if (err)
        snprintf(err, BT_ERR_LEN, "paper: %s (tile [%u,%u)x[%u,%u), domain %ux%u)", msg, t->u0,
                 t->u1, t->v0, t->v1, nu, nv);
    return -1;
}

static bt_vec3 to_cam(const bt_view *v, bt_vec3 w)
{
    return v3(v3_dot(w, v->right), v3_dot(w, v->up), v3_dot(w, v->fwd));
}

static void ctx_init(ctx *c, const bt_view *v)
{
    c->v = v;
    c->b1c = to_cam(v, v->b1);
    c->b2c = to_cam(v, v->b2);
    c->b3c = to_cam(v, v->b3);
    c->qc = to_cam(v, v3_sub(v->c, v->eye));
    c->R = v->R;
    c->r = v->r;
    c->qlen = v3_len(c->qc);
    c->sign = v->inside ? -1.0 : 1.0;
    /* "at or behind the eye": a depth this close to 0 would project to
     * coordinates that mean nothing (PAPER-NOTES item 6) */
    c->zeps = 1e-9 * (c->qlen + v->R + v->r);
    uint32_t nu, nv;
    bt_paper_domain(v, &nu, &nv);
    c->a_theta = TWO_PI / nu;
    c->a_phi = TWO_PI / nv;
    /* A point is right of the image when sx >= W, i.e. focal X - cx Z >= 0
     * (cx = W / 2); likewise for the other three sides. */
    double f = v->focal, hx = v->cx, hy = v->cy;
    double nx = sqrt(f * f + hx * hx), ny = sqrt(f * f + hy * hy);
    double pl[4][3] = {{f / nx, 0, -hx / nx},
                       {-f / nx, 0, -hx / nx},
                       {0, f / ny, -hy / ny},
                       {0, -f / ny, -hy / ny}};
    memcpy(c->plane, pl, sizeof pl);
    for (int L = 0; L <= BT_PAPER_MAX_LEVEL; L++)
        c->inv_pow2[L] = ldexp(1.0, -L);
    c->table = 0;
    c->bbox = bt_rect_empty();
}

/* The angle at index i of a level.  Scaling by a power of two is exact, so
 * a point gets bit-identical angles whichever level names it, and squares of
 * any tiling agree on the points they share. */
static inline double angle(const ctx *c, double step0, uint32_t i, uint32_t level)
{
    return (double)i * step0 * c->inv_pow2[level];
}

/* x(theta, phi) - e and the facing of the point (paper 2.1). */
static void eval_point(const ctx *c, double theta, double phi, point *p)
{
    double ct = cos(theta), st = sin(theta), cp = cos(phi), sp = sin(phi);
    bt_vec3 u = v3_lin(c->b1c, ct, c->b2c, st);
    bt_vec3 x = v3_add(c->qc, v3_lin(u, c->R + c->r * cp, c->b3c, c->r * sp));
    bt_vec3 n = v3_lin(u, cp, c->b3c, sp);
    p->theta = theta;
    p->phi = phi;
    p->X = x.x;
    p->Y = x.y;
    p->Z = x.z;
    /* (x - e) . n = q . n + R cos(phi) + r: the tube terms collapse (paper 2.1) */
    p->g = c->sign * (v3_dot(c->qc, n) + c->R * cp + c->r);
    c->st->samples++;
}

static inline corner keep(const point *p)
{
    corner k = {(float)p->X, (float)p->Y, (float)p->Z, (float)p->g};
    return k;
}

/* Enters p in the table (paper 3.1) if it may be visible, is in front of the
 * eye and lands on the image.  tau: how far past the silhouette a point may
 * face away and still be entered.  Every point of a square lies within half
 * a square (in theta and in phi) of its nearest corner, and over that
 * distance f changes by at most tau = (|q| dtheta + (|q| + R) dphi) / 2,
 * since |df/dtheta| <= |q| and |df/dphi| <= |q| + R.  Taking tau of the
 * squares p is created a corner of (every later square it is a corner of is
 * smaller), the nearest corner of any visible point is entered, even where
 * that corner itself just faces away: no holes along the silhouette. */
static void enter(ctx *c, const point *p, double tau)
{
    const bt_view *v = c->v;
    if (!(p->g < tau) || !(p->Z > c->zeps))
        return;
    double sx = v->cx + v->focal * p->X / p->Z;
    double sy = v->cy - v->focal * p->Y / p->Z;
    if (!(sx >= 0.0 && sx < (double)v->width && sy >= 0.0 && sy < (double)v->height))
        return;
    uint32_t px = (uint32_t)sx, py = (uint32_t)sy;
    size_t idx = (size_t)py * v->width + px;

    /* depth: distance from the eye to the sample (PAPER-NOTES item 8); the
     * low bits name the sample's (theta, phi), from which shading derives the
     * parametric unit normal (paper 2.1, zbuf.h) */
    float dist = (float)sqrt(p->X * p->X + p->Y * p->Y + p->Z * p->Z);
    uint64_t z = bt_z_pack(dist, bt_param_bits(p->theta, p->phi) | v->zobj);

    switch (c->policy) {
    case BT_POLICY_CENTER: {
        double dx = sx - ((double)px + 0.5), dy = sy - ((double)py + 0.5);
        float d2 = (float)(dx * dx + dy * dy);
        if (c->tab[idx] == BT_Z_EMPTY) {
            c->table++;
            c->tab[idx] = z;
            c->tabd[idx] = d2;
        } else if (d2 < c->tabd[idx]) { /* ties: the earlier sample stays */
            c->tab[idx] = z;
            c->tabd[idx] = d2;
        }
        break;
    }
    case BT_POLICY_FIRST:
        if (c->tab[idx] == BT_Z_EMPTY) {
            c->table++;
            c->tab[idx] = z;
        }
        break;
    default:
        if (c->zb->px[idx] == BT_Z_EMPTY)
            c->table++;
        bt_z_put(&c->zb->px[idx], z);
        break;
    }
    c->st->written++;
    bt_rect one = {(int32_t)px, (int32_t)py, (int32_t)px + 1, (int32_t)py + 1};
    c->bbox = bt_rect_union(c->bbox, one);
}

/* A block aligned to and as large as a huge page, which the kernel is asked
 * to back with one: a page fault per 4 KB was the largest single cost. */
static qblock *block_alloc(void)
{
    void *p = NULL;
    if (posix_memalign(&p, QBLOCK_BYTES, QBLOCK_BYTES) != 0)
        return NULL;
#ifdef MADV_HUGEPAGE
    (void)madvise(p, QBLOCK_BYTES, MADV_HUGEPAGE); /* advice only: fine if refused */
#endif
    return p;
}

static void queue_init(queue *q, size_t cap)
{
    memset(q, 0, sizeof *q);
    q->cap = cap;
    /* one block more than the cap needs: the head block may be part-empty */
    q->max_blocks = (cap + QBLOCK - 1) / QBLOCK + 1;
}

static void queue_free(queue *q)
{
    qblock *lists[2] = {q->head, q->spare};
    for (int k = 0; k < 2; k++)
        for (qblock *b = lists[k], *nx; b; b = nx) {
            nx = b->next;
            free(b);
        }
    memset(q, 0, sizeof *q);
}

/* Pushes s at the back; returns -1 when the queue is at its cap or out of
 * memory (q->oom), and the square is then not queued. */
static int queue_push(queue *q, const square *s)
{
    if (q->len >= q->cap)
        return -1;
    if (!q->tail || q->tpos == QBLOCK) {
        qblock *b = q->spare;
        if (b) {
            q->spare = b->next;
        } else {
            if (q->blocks >= q->max_blocks)
                return -1;
            if (!(b = block_alloc())) {
                q->oom = 1;
                return -1;
            }
            q->blocks++;
        }
        b->next = NULL;
        if (q->tail)
            q->tail->next = b;
        else
            q->head = b;
        q->tail = b;
        q->tpos = 0;
    }
    q->tail->a[q->tpos++] = *s;
    q->len++;
    return 0;
}

/* Pops the front square; the queue must not be empty. */
static void queue_pop(queue *q, square *s)
{
    *s = q->head->a[q->hpos++];
    q->len--;
    if (q->hpos == QBLOCK || q->len == 0) {
        qblock *b = q->head;
        q->head = b->next;
        q->hpos = 0;
        if (!q->head) {
            q->tail = NULL;
            q->tpos = 0;
        }
        b->next = q->spare;
        q->spare = b;
    }
}

/* Records (pop, queue, table) every `stride` pops; when the array is full,
 * keeps every other point and doubles the stride, so a run of any length
 * fits in BT_PAPER_TRACE_POINTS. */
static void trace_step(ctx *c, uint64_t pop, uint64_t qlen)
{
    bt_paper_trace *tr = c->tr;
    if (!tr)
        return;
    if (qlen > tr->peak_queue) {
        tr->peak_queue = qlen;
        tr->peak_pop = pop;
        tr->peak_table = c->table;
    }
    if (pop % tr->stride != 0)
        return;
    if (tr->n == BT_PAPER_TRACE_POINTS) {
        for (uint32_t m = 0; m < BT_PAPER_TRACE_POINTS / 2; m++)
            tr->pt[m] = tr->pt[2 * m];
        tr->n = BT_PAPER_TRACE_POINTS / 2;
        tr->stride *= 2;
        if (pop % tr->stride != 0)
            return;
    }
    bt_paper_trace_point p = {pop, qlen, c->table};
    tr->pt[tr->n++] = p;
}

/* True when the bulge-padded square lies wholly beyond one side of the view
 * frustum (or behind the near plane), so no point of it can land in a pixel.
 * rho bounds the distance from any point of the square to its nearest corner;
 * the slack covers the float rounding of the stored corners. */
static int outside_view(const ctx *c, const square *s, double rho)
{
    double slack[4];
    for (int k = 0; k < 4; k++)
        slack[k] = rho + 1e-6 * (fabs(s->k[k].X) + fabs(s->k[k].Y) + fabs(s->k[k].Z));
    int behind = 1;
    for (int k = 0; k < 4 && behind; k++)
        behind = (double)s->k[k].Z + slack[k] <= c->zeps;
    if (behind)
        return 1;
    for (int side = 0; side < 4; side++) {
        const double *n = c->plane[side];
        int out = 1;
        for (int k = 0; k < 4 && out; k++)
            out = n[0] * s->k[k].X + n[1] * s->k[k].Y + n[2] * s->k[k].Z > slack[k];
        if (out)
            return 1;
    }
    return 0;
}

/* The adjacency condition (paper 2.2, 2.5), strict form (PAPER-NOTES item 1):
 * every corner is in front of the eye and the four projections span less
 * than one pixel in x and in y. */
static int adjacent(const ctx *c, const square *s)
{
    const bt_view *v = c->v;
    double xmin = INFINITY, xmax = -INFINITY, ymin = INFINITY, ymax = -INFINITY;
    for (int k = 0; k < 4; k++) {
        double Z = s->k[k].Z;
        if (!(Z > c->zeps))
            return 0;
        double sx = v->focal * s->k[k].X / Z, sy = -v->focal * s->k[k].Y / Z;
        xmin = sx < xmin ? sx : xmin;
        xmax = sx > xmax ? sx : xmax;
        ymin = sy < ymin ? sy : ymin;
        ymax = sy > ymax ? sy : ymax;
    }
    return xmax - xmin < 1.0 && ymax - ymin < 1.0;
}

/* The hybrid's hand-over: drains the queue, marking in `pending` every pixel
 * that a square which may still be visible can project to.  A point of a
 * square lies within rho of its nearest corner (X, Y, Z); it then projects
 * within focal rho (Z + |X|) / (Z (Z - rho)) of that corner's projection in
 * x (likewise in y), so the corners' box grown by the largest such bound
 * holds the square's image.  A square reaching the eye plane marks all. */
static void mark_pending(ctx *c, queue *q, uint8_t *pending, double gslack)
{
    const bt_view *v = c->v;
    while (q->len > 0) {
        square s;
        queue_pop(q, &s);
        double dth = c->a_theta * c->inv_pow2[s.level], dph = c->a_phi * c->inv_pow2[s.level];
        double tau = 0.5 * (c->qlen * dth + (c->qlen + c->R) * dph);
        double rho = 0.5 * ((c->R + c->r) * dth + c->r * dph);
        int back = 1;
        for (int k = 0; k < 4 && back; k++)
            back = (double)s.k[k].g >= tau + gslack;
        if (back || outside_view(c, &s, rho))
            continue;
        double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY, e = 0.0;
        int all = 0;
        for (int k = 0; k < 4; k++) {
            double X = s.k[k].X, Y = s.k[k].Y, Z = s.k[k].Z;
            double slack = rho + 1e-6 * (fabs(X) + fabs(Y) + Z);
            if (!(Z - slack > c->zeps)) {
                all = 1;
                break;
            }
            double sx = v->cx + v->focal * X / Z, sy = v->cy - v->focal * Y / Z;
            double ek = v->focal * slack * (Z + fmax(fabs(X), fabs(Y))) / (Z * (Z - slack));
            x0 = fmin(x0, sx), x1 = fmax(x1, sx), y0 = fmin(y0, sy), y1 = fmax(y1, sy);
            e = fmax(e, ek);
        }
        bt_rect r = all ? bt_zbuf_full(c->zb)
                        : bt_view_screen_box(v, x0 - e, x1 + e, y0 - e, y1 + e);
        for (int32_t y = r.y0; y < r.y1; y++)
            memset(pending + (size_t)y * v->width + (size_t)r.x0, 1, (size_t)(r.x1 - r.x0));
    }
}

/* Cuts s into four: evaluates and enters the five new points and pushes the
 * sub-squares at the back of the queue (paper 2.5). */
static void subdivide(ctx *c, queue *q, const square *s, double tau_child)
{
    uint32_t L = s->level + 1, i = 2 * s->i, j = 2 * s->j;
    double t0 = angle(c, c->a_theta, i, L), t1 = angle(c, c->a_theta, i + 1, L);
    double t2 = angle(c, c->a_theta, i + 2, L);
    double p0 = angle(c, c->a_phi, j, L), p1 = angle(c, c->a_phi, j + 1, L);
    double p2 = angle(c, c->a_phi, j + 2, L);
    point m[5]; /* bottom, left, centre, right, top: the five new points */
    eval_point(c, t1, p0, &m[0]);
    eval_point(c, t0, p1, &m[1]);
    eval_point(c, t1, p1, &m[2]);
    eval_point(c, t2, p1, &m[3]);
    eval_point(c, t1, p2, &m[4]);
    for (int k = 0; k < 5; k++)
        enter(c, &m[k], tau_child);

    corner b = keep(&m[0]), l = keep(&m[1]), ce = keep(&m[2]), rt = keep(&m[3]),
           tp = keep(&m[4]);
    square ch[4] = {
        {i, j, L, {s->k[0], b, l, ce}},
        {i + 1, j, L, {b, s->k[1], ce, rt}},
        {i, j + 1, L, {l, ce, s->k[2], tp}},
        {i + 1, j + 1, L, {ce, rt, tp, s->k[3]}},
    };
    for (int k = 0; k < 4; k++)
        if (queue_push(q, &ch[k]) != 0 && c->tr)
            c->tr->cap_drops++;
}

/* The per-pixel table of the order-dependent policies (center, first);
 * none for depth.  -1 when out of memory. */
static int tables_init(ctx *c, size_t npx)
{
    if (c->policy != BT_POLICY_CENTER && c->policy != BT_POLICY_FIRST)
        return 0;
    c->tab = malloc(npx * sizeof *c->tab);
    if (c->policy == BT_POLICY_CENTER)
        c->tabd = malloc(npx * sizeof *c->tabd);
    if (!c->tab || (c->policy == BT_POLICY_CENTER && !c->tabd)) {
        free(c->tab);
        free(c->tabd);
        c->tab = NULL;
        c->tabd = NULL;
        return -1;
    }
    for (size_t k = 0; k < npx; k++)
        c->tab[k] = BT_Z_EMPTY;
    return 0;
}

/* The starting grid: each square goes in with its corners evaluated; its
 * representative (the (theta0, phi0) corner) is entered in the table.
 * The other three corners are the representatives of the neighbouring
 * squares, entered by whichever tile holds those. */
static void seed_grid(ctx *c, queue *q, const bt_tile *t)
{
    double tau0 = 0.5 * (c->qlen * c->a_theta + (c->qlen + c->R) * c->a_phi);
    for (uint32_t jj = t->v0; jj < t->v1; jj++)
        for (uint32_t ii = t->u0; ii < t->u1; ii++) {
            point p[4];
            double th0 = angle(c, c->a_theta, ii, 0), th1 = angle(c, c->a_theta, ii + 1, 0);
            double ph0 = angle(c, c->a_phi, jj, 0), ph1 = angle(c, c->a_phi, jj + 1, 0);
            eval_point(c, th0, ph0, &p[0]);
            eval_point(c, th1, ph0, &p[1]);
            eval_point(c, th0, ph1, &p[2]);
            eval_point(c, th1, ph1, &p[3]);
            enter(c, &p[0], tau0);
            square s = {ii, jj, 0, {keep(&p[0]), keep(&p[1]), keep(&p[2]), keep(&p[3])}};
            if (queue_push(q, &s) != 0 && c->tr)
                c->tr->cap_drops++;
        }
}

/* One square off the queue: culled (back-facing, outside the view),
 * accepted (its corners are adjacent on screen), left at the deepest
 * level, or subdivided. */
static void visit(ctx *c, queue *q, const square *s, uint32_t max_level, double gslack)
{
    bt_paper_trace *tr = c->tr;
    double dth = c->a_theta * c->inv_pow2[s->level], dph = c->a_phi * c->inv_pow2[s->level];
    /* how much f can change from a point of the square to its nearest corner */
    double tau = 0.5 * (c->qlen * dth + (c->qlen + c->R) * dph);
    /* how far (in space) a point of the square can be from its nearest corner */
    double rho = 0.5 * ((c->R + c->r) * dth + c->r * dph);
    if (tr && s->level > tr->deepest)
        tr->deepest = s->level;
    int back = 1;
    for (int k = 0; k < 4 && back; k++)
        back = (double)s->k[k].g >= tau + gslack;
    if (back) {
        if (tr)
            tr->culled_back++;
    } else if (outside_view(c, s, rho)) {
        if (tr)
            tr->culled_off++;
    } else if (s->level >= BT_PAPER_MIN_LEVEL && adjacent(c, s)) {
        if (tr)
            tr->accepted++;
    } else if (s->level >= max_level) {
        if (tr)
            tr->max_level++;
    } else {
        subdivide(c, q, s, 0.5 * tau);
    }
}

/* The recursion, square by square until the queue is empty, the budget is
 * spent (returns 1), or (the hybrid's run) the stop level or drop is
 * reached.  *pops counts the squares taken. */
static int run_queue(ctx *c, queue *q, const bt_paper_opts *opt, uint32_t max_level,
                     uint64_t budget, double gslack, uint64_t *pops)
{
    double stop_drop = opt && opt->pending ? opt->stop_drop : 0.0;
    uint32_t stop_level = opt && opt->pending ? opt->stop_level : 0;
    size_t peak = q->len;
    trace_step(c, 0, q->len);
    while (q->len > 0 && !q->oom) {
        if (*pops >= budget)
            return 1;
        if (stop_level && q->head->a[q->hpos].level >= stop_level)
            break;
        square s;
        queue_pop(q, &s);
        (*pops)++;
        visit(c, q, &s, max_level, gslack);
        trace_step(c, *pops, q->len);
        if (q->len > peak)
            peak = q->len;
        else if (stop_drop > 0.0 && (double)q->len <= stop_drop * (double)peak && q->len < peak)
            break;
    }
    return 0;
}

/* center/first are order-dependent (paper 3.1): the run keeps its own
 * table and then fills only the pixels zb does not hold yet, so an earlier
 * tile's sample stays as "first" would have it. */
static void tables_flush(ctx *c, const bt_view *v, bt_zbuf *zb)
{
    if (!c->tab)
        return;
    if (!bt_rect_is_empty(c->bbox))
        for (int32_t y = c->bbox.y0; y < c->bbox.y1; y++)
            for (int32_t x = c->bbox.x0; x < c->bbox.x1; x++) {
                size_t k = (size_t)y * v->width + (size_t)x;
                if (c->tab[k] != BT_Z_EMPTY && zb->px[k] == BT_Z_EMPTY)
                    zb->px[k] = c->tab[k];
            }
    free(c->tab);
    free(c->tabd);
}

/* The trace's last word: the end state. */
static void trace_end(bt_paper_trace *tr, uint64_t pops, uint64_t table)
{
    if (!tr)
        return;
    tr->pops = pops;
    tr->final_table = table;
    if (tr->n == 0 || tr->pt[tr->n - 1].pop != pops) {
        if (tr->n == BT_PAPER_TRACE_POINTS)
            tr->n--; /* the last word goes to the end state */
        bt_paper_trace_point p = {pops, 0, table};
        tr->pt[tr->n++] = p;
    }
}

int bt_paper_render_ex(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                       const bt_paper_opts *opt, bt_paper_trace *tr, char err[BT_ERR_LEN])
{
    uint32_t nu, nv;
    bt_paper_domain(v, &nu, &nv);
    if (t->u0 > t->u1 || t->v0 > t->v1 || t->u1 > nu || t->v1 > nv)
        return fail(err, "tile outside the domain", t, nu, nv);
    if (zb->width != v->width || zb->height != v->height || !zb->px)
        return fail(err, "depth buffer does not match the frame size", t, nu, nv);

    uint32_t max_level = BT_PAPER_MAX_LEVEL;
    size_t hard_cap = BT_PAPER_QUEUE_CAP;
    if (opt && opt->max_level && opt->max_level < max_level)
        max_level = opt->max_level;
    if (opt && opt->queue_cap)
        hard_cap = opt->queue_cap;

    ctx c;
    memset(&c, 0, sizeof c);
    ctx_init(&c, v);
    c.zb = zb;
    c.st = st;
    c.tr = tr;
    c.policy = v->s.policy;
    if (tr) {
        memset(tr, 0, sizeof *tr);
        tr->stride = 1;
    }
    if (tables_init(&c, (size_t)v->width * v->height) != 0)
        return fail(err, "out of memory for the per-pixel table", t, nu, nv);
    queue q;
    queue_init(&q, hard_cap);
    seed_grid(&c, &q, t);

    int stopping = opt && opt->pending && (opt->stop_drop > 0.0 || opt->stop_level > 0);
    /* g is stored as float: widen the back-face test by its rounding */
    double gslack = 1e-6 * (c.qlen + c.R + c.r);
    /* the work budget (budget.h); the hybrid's run stops at its level long before */
    uint64_t budget = stopping ? UINT64_MAX : bt_work_budget(v);
    uint64_t pops = 0;
    int over = run_queue(&c, &q, opt, max_level, budget, gslack, &pops);
    if (stopping)
        mark_pending(&c, &q, opt->pending, gslack);
    int oom = q.oom;
    queue_free(&q);
    tables_flush(&c, v, zb);
    st->cells += pops;
    st->bbox = bt_rect_union(st->bbox, c.bbox);
    trace_end(tr, pops, c.table);
    if (oom)
        return fail(err, "out of memory for the queue", t, nu, nv);
    if (over) {
        if (err)
            snprintf(err, BT_ERR_LEN,
                     "paper: this view is %s: more than %llu squares in one tile (%u per pixel "
                     "and %u); the eye is %.3g from the surface; render it with the analytic "
                     "or march method",
                     BT_WORK_OVER, (unsigned long long)budget, BT_WORK_PER_PX, BT_WORK_BASE,
                     fabs(bt_torus_sdf(v, v->eye)));
        return -1;
    }
    return 0;
}

int bt_paper_render_traced(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st,
                           bt_paper_trace *tr, char err[BT_ERR_LEN])
{
    return bt_paper_render_ex(v, t, zb, st, NULL, tr, err);
}

int bt_paper_tile(const bt_view *v, const bt_tile *t, bt_zbuf *zb, bt_stats *st, char *err)
{
    if (bt_paper_work_check(v, err) != 0) /* refused before any square is split */
        return -1;
    return bt_paper_render_ex(v, t, zb, st, NULL, NULL, err);
}
