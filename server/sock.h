/* sock.h - socket helpers every door of the server shares (the binary
 * protocol, Modbus, and any door added later): accepting with a pause when
 * the process is out of descriptors, and reading what a non-blocking
 * socket has into a bounded buffer.  Like redis's anet.c: one home, no
 * policy (who may connect, how many) - that stays with each door. */
#ifndef BT_SRV_SOCK_H
#define BT_SRV_SOCK_H

#include <stddef.h>
#include <stdint.h>
#include <sys/socket.h>

#define BT_SOCK_ACCEPT_PAUSE_MS 100.0 /* out of descriptors or memory: the listener rests this long */

/* Takes one pending connection from the listening socket lfd (the new fd
 * non-blocking and close-on-exec), its address into *ss and as text into
 * peer (cap bytes).  Returns the fd, or -1 when there is none to take now:
 * nothing pending, or the process is out of descriptors or memory, in
 * which case *paused_until becomes now + BT_SOCK_ACCEPT_PAUSE_MS (the
 * caller leaves lfd out of its poll set until then; poll would otherwise
 * report it readable at once, forever) and a warning names door. */
int bt_sock_accept(int lfd, const char *door, double now, double *paused_until,
                   struct sockaddr_storage *ss, char *peer, size_t cap);

/* TCP_NODELAY on fd: replies go out as soon as they are written. */
void bt_sock_nodelay(int fd);

typedef enum bt_sock_rd {
    BT_SOCK_AGAIN = 0, /* nothing more now (or buf is full): poll again */
    BT_SOCK_EOF,       /* the peer shut down its side */
    BT_SOCK_ERROR,     /* a read failed (errno says why): the connection is gone */
} bt_sock_rd;

/* Reads what fd has into buf[*len, cap), advancing *len; *got (may be
 * NULL) gets the bytes read by this call. */
bt_sock_rd bt_sock_read(int fd, uint8_t *buf, size_t *len, size_t cap, size_t *got);

/* Reads and discards what fd has (a connection being closed): BT_SOCK_AGAIN
 * while it stays open. */
bt_sock_rd bt_sock_drain(int fd);

#endif
