/* priv.c - dropping root for --user (priv.h). */
#define _GNU_SOURCE
#include "server/priv.h"

#include <errno.h>
#include <grp.h>
#include <pwd.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

int bt_priv_lookup(const char *user, uid_t *uid, gid_t *gid, char err[BT_ERR_LEN])
{
    errno = 0;
    struct passwd *pw = getpwnam(user);
    if (!pw) {
        if (errno)
            bt_fail(err, "--user %.64s: user lookup: %s", user, strerror(errno));
        else
            bt_fail(err, "--user %.64s: no such user", user);
        return -1;
    }
    *uid = pw->pw_uid;
    *gid = pw->pw_gid;
    return 0;
}

int bt_priv_drop(const char *user, char err[BT_ERR_LEN])
{
    uid_t uid;
    gid_t gid;
    if (bt_priv_lookup(user, &uid, &gid, err) != 0)
        return -1;
    if (uid == 0) {
        bt_fail(err, "--user %.64s: that user is root; name an unprivileged one",
                 user);
        return -1;
    }
    /* groups first: after setuid we could no longer change them */
    if (initgroups(user, gid) != 0) {
        bt_fail(err, "initgroups(%.64s): %s", user, strerror(errno));
        return -1;
    }
    if (setgid(gid) != 0) {
        bt_fail(err, "setgid(%u): %s", (unsigned)gid, strerror(errno));
        return -1;
    }
    if (setuid(uid) != 0) {
        bt_fail(err, "setuid(%u): %s", (unsigned)uid, strerror(errno));
        return -1;
    }
    uid_t ru, eu, su;
    gid_t rg, eg, sg;
    if (getresuid(&ru, &eu, &su) != 0 || getresgid(&rg, &eg, &sg) != 0 || ru != uid ||
        eu != uid || su != uid || rg != gid || eg != gid || sg != gid) {
        bt_fail(err, "after dropping to %.64s the ids are not all %u:%u", user,
                 (unsigned)uid, (unsigned)gid);
        return -1;
    }
    if (setuid(0) == 0 || seteuid(0) == 0) {
        bt_fail(err, "after dropping to %.64s, root could be regained", user);
        return -1;
    }
    return 0;
}
