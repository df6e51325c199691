/* sock.c - the doors' shared socket helpers (sock.h). */
#define _GNU_SOURCE /* accept4 */
#include "server/sock.h"

#include <errno.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <string.h>
#include <unistd.h>

#include "server/listen.h"
#include "server/log.h"

int bt_sock_accept(int lfd, const char *door, double now, double *paused_until,
                   struct sockaddr_storage *ss, char *peer, size_t cap)
{
    for (;;) {
        socklen_t sl = sizeof *ss;
        int fd = accept4(lfd, (struct sockaddr *)ss, &sl, SOCK_NONBLOCK | SOCK_CLOEXEC);
        if (fd >= 0) {
            bt_fmt_addr((struct sockaddr *)ss, peer, cap);
            return fd;
        }
        if (errno == EINTR || errno == ECONNABORTED)
            continue;
        if (errno == EMFILE || errno == ENFILE || errno == ENOBUFS || errno == ENOMEM) {
            bt_warn("%s accept: %s; pausing the listener for %.0f ms", door, strerror(errno),
                    BT_SOCK_ACCEPT_PAUSE_MS);
            *paused_until = now + BT_SOCK_ACCEPT_PAUSE_MS;
        } else if (errno != EAGAIN && errno != EWOULDBLOCK) {
            bt_warn("%s accept: %s", door, strerror(errno));
        }
        return -1;
    }
}

void bt_sock_nodelay(int fd)
{
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
}

bt_sock_rd bt_sock_read(int fd, uint8_t *buf, size_t *len, size_t cap, size_t *got)
{
    size_t n0 = *len;
    bt_sock_rd r = BT_SOCK_AGAIN;
    while (*len < cap) {
        ssize_t n = read(fd, buf + *len, cap - *len);
        if (n > 0) {
            *len += (size_t)n;
            continue;
        }
        if (n < 0 && errno == EINTR)
            continue;
        if (n == 0)
            r = BT_SOCK_EOF;
        else if (errno != EAGAIN && errno != EWOULDBLOCK)
            r = BT_SOCK_ERROR;
        break;
    }
    if (got)
        *got = *len - n0;
    return r;
}

bt_sock_rd bt_sock_drain(int fd)
{
    uint8_t sink[4096];
    for (;;) {
        size_t len = 0;
        bt_sock_rd r = bt_sock_read(fd, sink, &len, sizeof sink, NULL);
        if (r != BT_SOCK_AGAIN || len < sizeof sink)
            return r;
    }
}
