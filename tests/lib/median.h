/* median.h - the median the benchmarks report (sorts the values in place). */
#ifndef BT_TESTS_MEDIAN_H
#define BT_TESTS_MEDIAN_H

#include <stdlib.h>

static inline int bt_cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The median of t[0..n), n > 0; t ends up sorted. */
static inline double bt_median(double *t, int n)
{
    qsort(t, (size_t)n, sizeof *t, bt_cmp_double);
    return n % 2 ? t[n / 2] : 0.5 * (t[n / 2 - 1] + t[n / 2]);
}

#endif
