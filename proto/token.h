/* token.h - the binary protocol's shared secret (PROTOCOL.md 6.1): read
 * from a file by btserver --token-file and btclient --token-file, compared
 * by the server in constant time.
 *
 * File format: the token's bytes, 1..BT_MAX_TOKEN of them, optionally
 * followed by one "\n" or "\r\n" (which is not part of it); no NUL byte.
 * Anything else (unreadable, empty, too long) is refused with a message.
 */
#ifndef BT_PROTO_TOKEN_H
#define BT_PROTO_TOKEN_H

#include <stddef.h>
#include <stdint.h>
#include "proto/proto.h"

/* Reads the token in path into out (BT_MAX_TOKEN bytes, zero-padded),
 * *len its length.  0, or -1 with err.  *group_readable (may be NULL) is
 * set when others than the owner may read the file (worth a warning). */
int bt_token_read(const char *path, uint8_t out[BT_MAX_TOKEN], size_t *len, int *group_readable,
                  char err[BT_ERR_LEN]);

/* 1 if (a, alen) and (b, blen) are the same token.  Both are read over all
 * BT_MAX_TOKEN bytes (zero-padded buffers) and the lengths folded in, so
 * the time taken says nothing about where they differ or how long either
 * is.  A length over BT_MAX_TOKEN never matches. */
int bt_token_equal(const uint8_t a[BT_MAX_TOKEN], size_t alen, const uint8_t b[BT_MAX_TOKEN],
                   size_t blen);

#endif
