/* shm.c - shared mappings (shm.h). */
#include "server/shm.h"

#include <errno.h>
#include <string.h>
#include <sys/mman.h>

void *bt_shm_map(size_t bytes, int noreserve, const char *what, char err[BT_ERR_LEN])
{
    int flags = MAP_SHARED | MAP_ANONYMOUS | (noreserve ? MAP_NORESERVE : 0);
    void *a = mmap(NULL, bytes, PROT_READ | PROT_WRITE, flags, -1, 0);
    if (a == MAP_FAILED) {
        bt_fail(err, "mmap of %s (%zu bytes): %s", what, bytes, strerror(errno));
        return NULL;
    }
    return a;
}

void bt_shm_unmap(void *addr, size_t bytes)
{
    if (addr)
        munmap(addr, bytes);
}
