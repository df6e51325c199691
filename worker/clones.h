/* clones.h - BT_CLONES marks a hot function of the renderer to be built
 * for x86-64-v4 (AVX-512) and v3 (AVX2, FMA) besides a generic build's
 * own SSE2, the widest the processor runs chosen when the program loads
 * (GCC's target_clones: an ifunc).  Only in a generic build (ARCH= empty,
 * as in the Docker image): a native build is compiled for its machine
 * already, and its own tuning beats the clones' generic one.  The clones
 * keep the vector widths the preprocessor chose for SSE2 where the code
 * names them (worker/rays.c, which does, is built per level instead);
 * loops the compiler vectorises itself get the wide registers. */
#ifndef BT_CLONES_H
#define BT_CLONES_H

#if !defined(__AVX__) && defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define BT_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define BT_CLONES
#endif

#endif
