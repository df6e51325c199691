/* listen.h - the TCP listening socket both of btserver's doors use (the
 * binary protocol in loop.c, Modbus in modbus.c), and socket addresses as
 * text for the log.
 */
#ifndef BT_SRV_LISTEN_H
#define BT_SRV_LISTEN_H

#include <stddef.h>
#include <sys/socket.h>
#include "worker/scene.h" /* BT_ERR_LEN */

/* A non-blocking, close-on-exec socket listening on bind:port (port 0: the
 * kernel picks one) with SO_REUSEADDR and the given backlog; the first
 * address getaddrinfo offers that binds wins.  On success returns the fd
 * and sets *bound_port and addr ("127.0.0.1:7878", "[::1]:7878").  On
 * failure returns -1, errno says why (EADDRINUSE for a taken port, EINVAL
 * for an unresolvable address) and err names the step, prefixed by `what`
 * ("", "modbus "). */
int bt_listen(const char *bind, int port, int backlog, const char *what, int *bound_port,
              char *addr, size_t addr_cap, char err[BT_ERR_LEN]);

/* "host:port" or "[host]:port" of an IPv4 / IPv6 address, else "?". */
void bt_fmt_addr(const struct sockaddr *sa, char *out, size_t cap);

#endif
