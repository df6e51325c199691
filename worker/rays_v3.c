/* rays_v3.c - rays.c built for x86-64-v3 (AVX2, FMA): a generic build
 * (ARCH= empty) calls it where the processor has them (rays.c). */
#define BT_RAYS_FN bt_torus_rays_v3
#include "rays.c"
