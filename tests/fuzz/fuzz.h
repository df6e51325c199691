/* fuzz.h - what every fuzz target shares: CHECK, an invariant that aborts
 * with its text (libFuzzer then keeps the input), and BT_FUZZ_ENTRY, which
 * makes a target's one-input function libFuzzer's entry point.  A target
 * is built two ways: by `make fuzz` with libFuzzer, and into
 * tests/unit/test_fuzz_regress.c (BT_FUZZ_NO_MAIN), which replays the
 * seeds and past crashes through the same one-input functions. */
#ifndef BT_FUZZ_H
#define BT_FUZZ_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#ifndef CHECK /* (the replay defines its own, a Criterion assertion) */
#define CHECK(c)                                                                         \
    do {                                                                                 \
        if (!(c)) {                                                                      \
            fprintf(stderr, "%s:%d: invariant failed: %s\n", __FILE__, __LINE__, #c);    \
            abort();                                                                     \
        }                                                                                \
    } while (0)
#endif

#ifndef BT_FUZZ_NO_MAIN
#define BT_FUZZ_ENTRY(one)                                                               \
    int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);                        \
    int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) { return one(data, size); }
#else
#define BT_FUZZ_ENTRY(one)
#endif

#endif
