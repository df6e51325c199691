/* priv.h - giving up root after the ports are bound (btserver --user).
 *
 * Like nginx's and Redis's: the parent binds its listeners as root, then
 * becomes the named user for good (supplementary groups, gid, uid, in that
 * order) before it forks a worker, so every process of the server runs as
 * that user.  Afterwards regaining root must fail; if it does not, the drop
 * is treated as failed.
 */
#ifndef BT_SRV_PRIV_H
#define BT_SRV_PRIV_H

#include <sys/types.h>
#include "worker/render.h"

/* Looks the user up.  0 with *uid, *gid (its primary group), or -1 with err
 * (unknown user, or the lookup failed). */
int bt_priv_lookup(const char *user, uid_t *uid, gid_t *gid, char err[BT_ERR_LEN]);

/* Becomes user: initgroups, setgid, setuid, then checks that uid and gid
 * (real, effective, saved) are the user's and setuid(0) fails.  Only
 * meaningful as root.  0, or -1 with err. */
int bt_priv_drop(const char *user, char err[BT_ERR_LEN]);

#endif
