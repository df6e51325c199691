/* door.h - a door of the server: a listener of its own with its own
 * connections and protocol (the Modbus door, modbus.h; an HTTP door), run
 * by the loop beside the binary protocol's.  The loop (loop.c) asks each
 * registered door, every turn:
 *   poll_max   how many pollfd entries it may want at most;
 *   poll_fill  its entries (listener, connections) and its next deadline
 *              (lowering *deadline, ms on the bt_now_ms clock);
 *   poll_done  after poll: its entries with their revents (all zero when
 *              poll returned nothing), to accept, read, answer and close,
 *              and to run its timers;
 * and on SIGTERM stop_listening (close the listener, keep serving what is
 * connected).  A door's requests that need a frame go through the
 * server's own services (the Modbus door raises a flag the loop reads), so
 * a door never touches the pool or the frame in flight.  sock.h has the
 * accept and read helpers every door uses.
 *
 * Plugging one in: create it (listening) in bt_server_run, fill a bt_door
 * with its callbacks and context, bt_server_add_door(); free it after the
 * loop.  Nothing else in the loop changes.
 */
#ifndef BT_SRV_DOOR_H
#define BT_SRV_DOOR_H

#include <poll.h>
#include <stddef.h>

#define BT_SRV_MAX_DOORS 4

typedef struct bt_door {
    const char *name;
    void *ctx;
    size_t (*poll_max)(void *ctx);
    size_t (*poll_fill)(void *ctx, struct pollfd *pfd, double now, double *deadline);
    void (*poll_done)(void *ctx, const struct pollfd *pfd, size_t n, double now);
    void (*stop_listening)(void *ctx);
} bt_door;

#endif
