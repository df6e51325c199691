/* budget.h - bounded work for every method: how much one tile of a frame
 * may cost, a cheap check made before any sampling, and the phrase by which
 * a refusal is told from a failure.
 *
 * The budget is counted in each method's own unit of work, per pixel of the
 * frame plus a base (so that tiny frames still render):
 *   backtrace  samples, a cell visited counting BT_CELL_COST  16 / px + 4M, per tile
 *   paper      squares popped from the queue                  16 / px + 4M, per tile
 *   iterative  points walked                                  16 / px + 4M
 *   constgrid  grid points                                    max(2^20, 256 / px), at most 2^28
 *   hybrid     paper's squares down to BT_HYBRID_LEVEL, then one ray per pixel at most
 *   march      one ray per pixel, at most 256 steps each (MARCH_MAX_STEPS)
 *   analytic   one ray per pixel
 * A method that would pass its budget stops as soon as it knows and
 * refuses the scene, naming what makes it expensive; paper's refusal of a
 * view that needs squares split past BT_PAPER_MAX_LEVEL, and constgrid's
 * and iterative's view condition, come before any sampling
 * (bt_work_check), so the server answers them at once.
 */
#ifndef BT_BUDGET_H
#define BT_BUDGET_H

#include <stdint.h>
#include "render.h"

#define BT_WORK_PER_PX 16u          /* units of work a tile may spend per pixel of the frame */
#define BT_WORK_BASE (1u << 22)     /* ... plus this many */
/* Every refusal over a budget says this, and bt_work_refused looks for it. */
#define BT_WORK_OVER "over its work budget"

/* BT_WORK_PER_PX * width * height + BT_WORK_BASE. */
uint64_t bt_work_budget(const bt_view *v);

/* Checks that every torus of v's scene can be rendered by its method
 * without passing the budget, as far as can be told before sampling:
 * paper's split depth at the eye's distance to the surface, constgrid's and
 * iterative's view condition and grid size.  0, or -1 with err naming the
 * cause (and BT_WORK_OVER when it is the budget).  Cheap: no sampling. */
int bt_work_check(const bt_view *v, char err[BT_ERR_LEN]);

/* paper's part of it: the split depth its squares need at the eye's
 * distance to the surface (also checked by bt_paper_tile). */
int bt_paper_work_check(const bt_view *v, char err[BT_ERR_LEN]);

/* 1 if err (from a method) is a refusal of the scene: over a work budget
 * or outside a method's condition.  0 for failures such as out of memory. */
int bt_work_refused(const char *err);

/* The most work one tile of v's method may report in *st (single-torus
 * scenes), in the unit bt_work_spent counts: what the fuzz harness
 * checks. */
uint64_t bt_work_limit(const bt_view *v);
uint64_t bt_work_spent(const bt_view *v, const bt_stats *st);

#endif
