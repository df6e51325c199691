/* shm.h - memory the parent and its workers share: anonymous mappings made
 * before the workers fork, shared across fork (as nginx's ngx_shmem.c).
 * Nothing is named, so nothing outlives the processes (no /dev/shm entry). */
#ifndef BT_SRV_SHM_H
#define BT_SRV_SHM_H

#include <stddef.h>
#include "worker/err.h"

/* bytes of zeroed shared memory; lazy: pages are only backed once touched
 * (noreserve: not counted against the commit limit either, for buffers
 * sized to the largest frame).  NULL with err naming what on failure. */
void *bt_shm_map(size_t bytes, int noreserve, const char *what, char err[BT_ERR_LEN]);
/* Unmaps addr (bytes long; NULL: nothing). */
void bt_shm_unmap(void *addr, size_t bytes);

#endif
