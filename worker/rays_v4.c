/* rays_v4.c - rays.c built for x86-64-v4 (AVX-512 F, VL, DQ, BW, CD): a
 * generic build (ARCH= empty) calls it where the processor has them
 * (rays.c). */
#define BT_RAYS_FN bt_torus_rays_v4
#include "rays.c"
