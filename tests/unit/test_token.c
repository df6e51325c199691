/* test_token.c - the shared-secret file reader and the constant-time
 * comparison (proto/token.h). */
#include <criterion/criterion.h>

#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "proto/token.h"

static char dir[64];

static void setup(void)
{
    snprintf(dir, sizeof dir, "/tmp/bt-token-XXXXXX");
    cr_assert_not_null(mkdtemp(dir));
}

static void teardown(void)
{
    char cmd[128];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    cr_expect_eq(system(cmd), 0);
}

static int read_bytes(const void *data, size_t n, mode_t mode, uint8_t tok[BT_MAX_TOKEN],
                      size_t *len, int *loose, char err[BT_ERR_LEN])
{
    char path[128];
    snprintf(path, sizeof path, "%s/t", dir);
    unlink(path);
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, mode);
    cr_assert_geq(fd, 0);
    cr_assert_eq(write(fd, data, n), (ssize_t)n);
    close(fd);
    chmod(path, mode);
    return bt_token_read(path, tok, len, loose, err);
}

Test(token, file_format, .init = setup, .fini = teardown)
{
    uint8_t tok[BT_MAX_TOKEN];
    size_t len;
    int loose = -1;
    char err[BT_ERR_LEN];
    cr_assert_eq(read_bytes("s3cret\n", 7, 0600, tok, &len, &loose, err), 0, "%s", err);
    cr_expect_eq(len, 6);
    cr_expect_eq(memcmp(tok, "s3cret", 6), 0);
    cr_expect_eq(tok[6], 0, "not zero-padded");
    cr_expect_eq(loose, 0);
    cr_assert_eq(read_bytes("s3cret\r\n", 8, 0644, tok, &len, &loose, err), 0, "%s", err);
    cr_expect_eq(len, 6);
    cr_expect_eq(loose, 1, "a 0644 file is readable by others");
    cr_assert_eq(read_bytes("a b\n\n", 5, 0600, tok, &len, NULL, err), 0);
    cr_expect_eq(len, 4, "only one newline is dropped");
    uint8_t big[BT_MAX_TOKEN + 1];
    memset(big, 'x', sizeof big);
    cr_expect_eq(read_bytes(big, BT_MAX_TOKEN, 0600, tok, &len, NULL, err), 0);
    cr_expect_eq(len, BT_MAX_TOKEN);
    cr_expect_eq(read_bytes(big, BT_MAX_TOKEN + 1, 0600, tok, &len, NULL, err), -1);
    cr_expect(strstr(err, "longer than") != NULL, "%s", err);
    cr_expect_eq(read_bytes("", 0, 0600, tok, &len, NULL, err), -1);
    cr_expect(strstr(err, "empty") != NULL, "%s", err);
    cr_expect_eq(read_bytes("\r\n", 2, 0600, tok, &len, NULL, err), -1);
    cr_expect_eq(read_bytes("a\0b", 3, 0600, tok, &len, NULL, err), -1);
    cr_expect(strstr(err, "NUL") != NULL, "%s", err);
    cr_expect_eq(bt_token_read("/nonexistent/t", tok, &len, NULL, err), -1);
    cr_expect(strstr(err, "No such file") != NULL, "%s", err);
    cr_expect_eq(bt_token_read(dir, tok, &len, NULL, err), -1, "a directory was read");
    cr_expect_eq(len, 0);
}

static void pad(uint8_t out[BT_MAX_TOKEN], const char *s)
{
    memset(out, 0, BT_MAX_TOKEN);
    memcpy(out, s, strlen(s));
}

Test(token, equal)
{
    uint8_t a[BT_MAX_TOKEN], b[BT_MAX_TOKEN];
    pad(a, "s3cret");
    pad(b, "s3cret");
    cr_expect(bt_token_equal(a, 6, b, 6));
    cr_expect(!bt_token_equal(a, 6, b, 5), "a prefix matched");
    cr_expect(!bt_token_equal(a, 0, b, 6), "an empty token matched");
    pad(b, "s3creu");
    cr_expect(!bt_token_equal(a, 6, b, 6), "last byte differs");
    pad(b, "t3cret");
    cr_expect(!bt_token_equal(a, 6, b, 6), "first byte differs");
    /* lengths that differ only above the low byte must not alias */
    pad(b, "s3cret");
    cr_expect(!bt_token_equal(a, 6, b, 6 + 256));
    cr_expect(!bt_token_equal(a, 6 + 512, b, 6 + 512), "lengths over the cap matched");
    /* padding past the length takes part too: garbage there is a mismatch */
    b[100] = 1;
    cr_expect(!bt_token_equal(a, 6, b, 6));
}

/* Best of many batches, in ns per call. */
static double ns_per_call(const uint8_t *a, size_t alen, const uint8_t *b, size_t blen)
{
    double best = 1e30;
    for (int r = 0; r < 200; r++) {
        struct timespec t0, t1;
        int sink = 0;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (int i = 0; i < 2000; i++)
            sink += bt_token_equal(a, alen, b, blen);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        double ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) /
                    2000.0;
        if (ns < best)
            best = ns;
        cr_assert_geq(sink, 0);
    }
    return best;
}

/* An early exit would make a mismatch in the first byte, or a short token,
 * many times cheaper than a full match; here all cost the same within the
 * noise of a shared machine (a loose factor of 2). */
Test(token, time_does_not_depend_on_the_data)
{
    uint8_t a[BT_MAX_TOKEN], b[BT_MAX_TOKEN], c[BT_MAX_TOKEN];
    memset(a, 'k', sizeof a);
    memset(b, 'k', sizeof b);
    memset(c, 'k', sizeof c);
    c[0] = 'x';
    double same = ns_per_call(a, BT_MAX_TOKEN, b, BT_MAX_TOKEN);
    double first = ns_per_call(a, BT_MAX_TOKEN, c, BT_MAX_TOKEN);
    double shortlen = ns_per_call(a, 1, b, BT_MAX_TOKEN);
    cr_log_info("bt_token_equal: match %.1f ns, first byte differs %.1f ns, lengths 1/256 %.1f ns",
                same, first, shortlen);
    cr_expect(first > same / 2 && first < same * 2, "match %.1f ns, first byte differs %.1f ns",
              same, first);
    cr_expect(shortlen > same / 2 && shortlen < same * 2, "match %.1f ns, lengths differ %.1f ns",
              same, shortlen);
}
