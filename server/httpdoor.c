/* httpdoor.c - the HTTP door's view of the server: its page of metrics,
 * its health, and opening it as one of the loop's doors (server.h, door.h). */
#include <errno.h>
#include <stdio.h>

#include "server/server.h"

static char *metrics(void *ctx, size_t *len) { return bt_metrics_page(ctx, len); }

/* Up while every worker is (a respawn in progress is a 503), and not stopping. */
static int healthy(void *ctx, char *why, size_t cap)
{
    const bt_server *s = ctx;
    int alive = bt_pool_alive(&s->pool);
    int up = !s->stopping && s->pool.n > 0 && alive == s->pool.n;
    snprintf(why, cap, "%s: %d of %d workers alive%s", up ? "ok" : "unavailable", alive, s->pool.n,
             s->stopping ? ", stopping" : "");
    return up;
}

/* The door's side of the loop (door.h). */
static size_t poll_max(void *ctx) { (void)ctx; return 1; }
static size_t poll_fill(void *ctx, struct pollfd *pfd, double now, double *deadline)
{
    return bt_http_poll_fill(ctx, pfd, now, deadline);
}
static void poll_done(void *ctx, const struct pollfd *pfd, size_t n, double now)
{
    bt_http_poll_done(ctx, pfd, n, now);
}
static void stop_listening(void *ctx) { bt_http_stop(ctx); }

int bt_server_open_http(bt_server *s, char err[BT_ERR_LEN])
{
    bt_http_host host = {&s->state, s->o.token, s->o.token_len, s, metrics, healthy};
    s->http = bt_http_new(&s->o.web, &host, err);
    if (!s->http)
        return -1;
    if (bt_http_listen(s->http, err) == 0) {
        bt_door d = {"http", s->http, poll_max, poll_fill, poll_done, stop_listening};
        return bt_server_add_door(s, &d);
    }
    int e = errno;
    bt_http_free(s->http);
    s->http = NULL;
    if (e == EADDRINUSE && !s->o.web.port_set) {
        bt_warn("%s: running without the HTTP door (--http-port P makes this fatal, "
                "--http-port 0 picks a free port)", err);
        return 0;
    }
    return -1;
}
