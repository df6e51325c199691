/* test_wake_order.c - the order the parent hands jobs to its workers in
 * (bt_pool_wake_order): workers pinned to the caller's own CPU come last,
 * the rest keep their slot order.  The test pins itself to each CPU in
 * turn; the pool is a bare struct (no processes), as the function reads
 * only the CPU plan. */
#define _GNU_SOURCE
#include <criterion/criterion.h>

#include <sched.h>
#include <string.h>

#include "server/pool.h"

static int on_cpu(int c)
{
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(c, &set);
    return sched_setaffinity(0, sizeof set, &set) == 0 && sched_getcpu() == c;
}

/* The first two CPUs we may run on, or skip. */
static void two_cpus(int *a, int *b)
{
    cpu_set_t set;
    cr_assert_eq(sched_getaffinity(0, sizeof set, &set), 0);
    *a = *b = -1;
    for (int c = 0; c < CPU_SETSIZE && *b < 0; c++)
        if (CPU_ISSET(c, &set)) {
            if (*a < 0)
                *a = c;
            else
                *b = c;
        }
    if (*b < 0)
        cr_skip_test("one CPU: nothing to order by");
}

static void expect(const bt_pool *p, const int *want)
{
    int got[BT_POOL_MAX_WORKERS];
    cr_assert_eq(bt_pool_wake_order(p, got), p->n);
    for (int k = 0; k < p->n; k++)
        cr_expect_eq(got[k], want[k], "on CPU %d, position %d: slot %d, want %d", sched_getcpu(),
                     k, got[k], want[k]);
}

Test(wake_order, the_worker_on_our_cpu_goes_last)
{
    int a, b;
    two_cpus(&a, &b);
    static bt_pool p; /* large: not on the stack */
    memset(&p, 0, sizeof p);
    p.n = 3;
    p.cpu[0] = a;
    p.cpu[1] = b;
    p.cpu[2] = -1; /* unpinned: where it runs is not known, so it keeps its place */
    cr_assert(on_cpu(a));
    expect(&p, (int[]){1, 2, 0});
    cr_assert(on_cpu(b));
    expect(&p, (int[]){0, 2, 1});
}

Test(wake_order, workers_sharing_our_cpu_go_last_in_slot_order)
{
    int a, b;
    two_cpus(&a, &b);
    static bt_pool p;
    memset(&p, 0, sizeof p);
    p.n = 5; /* round robin over two CPUs, as bt_pool_init plans it */
    for (int i = 0; i < p.n; i++)
        p.cpu[i] = i % 2 ? b : a;
    cr_assert(on_cpu(a));
    expect(&p, (int[]){1, 3, 0, 2, 4});
    cr_assert(on_cpu(b));
    expect(&p, (int[]){0, 2, 4, 1, 3});
}

Test(wake_order, unpinned_workers_keep_slot_order)
{
    int a, b;
    two_cpus(&a, &b);
    static bt_pool p;
    memset(&p, 0, sizeof p);
    p.n = 4;
    for (int i = 0; i < p.n; i++)
        p.cpu[i] = -1;
    cr_assert(on_cpu(a));
    expect(&p, (int[]){0, 1, 2, 3});
}
