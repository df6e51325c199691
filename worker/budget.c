/* budget.c - the work budgets of budget.h and the check made before any
 * sampling. */
#include "budget.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "paper.h"
#include "sampling.h"

uint64_t bt_work_budget(const bt_view *v)
{
    return (uint64_t)BT_WORK_PER_PX * v->width * v->height + BT_WORK_BASE;
}

/* paper: a square is accepted once its corners project within one pixel,
 * and is split at most BT_PAPER_MAX_LEVEL times.  Near the eye a square of
 * surface size e projects to focal * e / d pixels at distance d; where the
 * starting squares would need more splits than that to get under a pixel,
 * the squares there never pass, are split to the last level, and fill the
 * queue: seconds to minutes of work (R = r = 1e6 seen from inside the tube:
 * 20 s).  The eye's distance to the surface is the least distance of any
 * surface point, so this refuses every such view (and a few whose nearest
 * point is behind the camera, which are as hard for the other
 * methods). */
int bt_paper_work_check(const bt_view *v, char err[BT_ERR_LEN])
{
    uint32_t nu, nv;
    bt_paper_domain(v, &nu, &nv);
    double e = fmax((fabs(v->R) + v->r) * 2.0 * M_PI / nu, v->r * 2.0 * M_PI / nv);
    double d = fabs(bt_torus_sdf(v, v->eye));
    double need = v->focal * e; /* pixels a starting square spans at distance 1 */
    if (d * ldexp(1.0, BT_PAPER_MAX_LEVEL) >= need)
        return 0;
    double levels = d > 0 ? log2(need / d) : INFINITY;
    if (err)
        snprintf(err, BT_ERR_LEN,
                 "paper: this view is %s: the eye is %.3g from the surface (squares of %.3g "
                 "near it would need %.0f splits to reach one pixel, at most %u are made); "
                 "render it with the analytic or march method",
                 BT_WORK_OVER, d, e, ceil(levels), BT_PAPER_MAX_LEVEL);
    return -1;
}

static int torus_check(const bt_view *v, char err[BT_ERR_LEN])
{
    bt_plc plc;
    char why[BT_ERR_LEN] = "";
    switch (v->s.method) {
    case BT_METHOD_PAPER:
        return bt_paper_work_check(v, err);
    case BT_METHOD_CONSTGRID:
        return bt_plc_find(v, &plc, err);
    case BT_METHOD_ITERATIVE:
        if (bt_plc_find(v, &plc, why) == 0)
            return 0;
        /* the same conditions, under this method's name */
        return bt_fail(err, "iterative: %s", strncmp(why, "constgrid: ", 11) == 0 ? why + 11 : why);
    default: /* hybrid stops at BT_HYBRID_LEVEL, march and analytic are per pixel, and
                backtrace's own bound stops it after at most its budget */
        return 0;
    }
}

int bt_work_check(const bt_view *v, char err[BT_ERR_LEN])
{
    uint32_t n = bt_scene_ntori(&v->s);
    for (uint32_t k = 0; k < n; k++) {
        bt_view vk;
        if (n == 1)
            vk = *v;
        else
            bt_view_torus(v, k, &vk);
        char why[BT_ERR_LEN] = "";
        if (torus_check(&vk, why) != 0) {
            return n == 1 ? bt_fail(err, "%s", why) : bt_fail(err, "torus %u: %s", k + 1, why);
        }
    }
    return 0;
}

int bt_work_refused(const char *err)
{
    return err && (strstr(err, BT_WORK_OVER) ||
                   (strstr(err, "condition ") && strstr(err, " fails")));
}

uint64_t bt_work_limit(const bt_view *v)
{
    uint64_t px = (uint64_t)v->width * v->height;
    switch (v->s.method) {
    case BT_METHOD_CONSTGRID: {
        double cap = fmin((double)BT_CONSTGRID_MAX_POINTS, fmax(1048576.0, 256.0 * (double)px));
        return (uint64_t)cap;
    }
    case BT_METHOD_ANALYTIC:
    case BT_METHOD_MARCH:
        return px;
    case BT_METHOD_HYBRID: { /* paper's squares to its stop level, 5 points each at most,
                                then a ray a pixel */
        uint32_t nu, nv;
        bt_paper_domain(v, &nu, &nv);
        uint64_t squares = (uint64_t)nu * nv, all = squares;
        for (uint32_t l = 0; l < BT_HYBRID_LEVEL; l++)
            all += (squares <<= 2);
        return 5 * (all + (uint64_t)nu * nv) + px;
    }
    default:
        return bt_work_budget(v);
    }
}

uint64_t bt_work_spent(const bt_view *v, const bt_stats *st)
{
    return v->s.method == BT_METHOD_PAPER ? st->cells /* squares popped */ : st->samples;
}
