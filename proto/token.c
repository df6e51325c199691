/* token.c - reading and comparing the shared secret (token.h). */
#define _DEFAULT_SOURCE /* explicit_bzero */
#include "proto/token.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

int bt_token_read(const char *path, uint8_t out[BT_MAX_TOKEN], size_t *len, int *group_readable,
                  char err[BT_ERR_LEN])
{
    uint8_t buf[BT_MAX_TOKEN + 3]; /* room to see that it is too long */
    memset(out, 0, BT_MAX_TOKEN);
    *len = 0;
    int fd = open(path, O_RDONLY | O_CLOEXEC | O_NOCTTY);
    if (fd < 0) {
        bt_fail(err, "token file %.200s: %s", path, strerror(errno));
        return -1;
    }
    struct stat st;
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        bt_fail(err, "token file %.200s: not a regular file", path);
        close(fd);
        return -1;
    }
    if (group_readable)
        *group_readable = (st.st_mode & (S_IRGRP | S_IROTH)) != 0;
    size_t n = 0;
    while (n < sizeof buf) {
        ssize_t r = read(fd, buf + n, sizeof buf - n);
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0) {
            bt_fail(err, "token file %.200s: %s", path, strerror(errno));
            close(fd);
            explicit_bzero(buf, sizeof buf);
            return -1;
        }
        if (r == 0)
            break;
        n += (size_t)r;
    }
    close(fd);
    if (n > 0 && buf[n - 1] == '\n')
        n--;
    if (n > 0 && buf[n - 1] == '\r')
        n--;
    int bad = 0;
    if (n == 0)
        bt_fail(err, "token file %.200s is empty", path), bad = 1;
    else if (n > BT_MAX_TOKEN)
        bt_fail(err, "token file %.200s: the token is longer than %u bytes", path,
                 BT_MAX_TOKEN), bad = 1;
    else if (memchr(buf, '\0', n))
        bt_fail(err, "token file %.200s: the token has a NUL byte", path), bad = 1;
    if (!bad) {
        memcpy(out, buf, n);
        *len = n;
    }
    explicit_bzero(buf, sizeof buf);
    return bad ? -1 : 0;
}

int bt_token_equal(const uint8_t a[BT_MAX_TOKEN], size_t alen, const uint8_t b[BT_MAX_TOKEN],
                   size_t blen)
{
    /* every byte, whatever the lengths: no early exit, no length-dependent loop */
    volatile uint8_t diff = 0;
    for (size_t i = 0; i < BT_MAX_TOKEN; i++)
        diff |= (uint8_t)(a[i] ^ b[i]);
    size_t dl = alen ^ blen;
    diff |= (uint8_t)(dl | (dl >> 8) | (dl >> 16) | (dl >> 24));
    diff |= (uint8_t)((alen > BT_MAX_TOKEN) | (blen > BT_MAX_TOKEN));
    return diff == 0;
}
