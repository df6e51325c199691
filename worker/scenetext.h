/* scenetext.h - the plain-text scene format (docs/SCENE.md) and the strict
 * value syntax it shares with btclient's flags.
 *
 * Pure parsing: text in memory to a bt_scene, no files (the caller reads
 * the file, at most BT_SCENE_TEXT_MAX bytes).  Errors name the source and
 * the line: "chain.scene:7: sphere: expected X,Y,Z,RADIUS ...".
 */
#ifndef BT_SCENETEXT_H
#define BT_SCENETEXT_H

#include <stddef.h>
#include "scene.h"

#define BT_SCENE_TEXT_MAX (1u << 20) /* bytes in a scene file */
#define BT_SCENE_LINE_MAX 1024       /* bytes in one line, newline excluded */

/* What each value looks like, for messages ("expected " BT_SYN_VEC). */
#define BT_SYN_VEC "X,Y,Z (three finite numbers separated by commas)"
#define BT_SYN_TORUS "R,r (major and minor radius)"
#define BT_SYN_SPHERE "X,Y,Z,RADIUS (centre and radius)"
#define BT_SYN_PLANE "X,Y,Z,NX,NY,NZ (a point and the normal)"
#define BT_SYN_COLOR "R,G,B (three integers 0..255)"
#define BT_SYN_SIZE "WIDTHxHEIGHT in pixels (e.g. 1280x720)"

/* Strict numbers: no leading blank, no inf or nan, no sign on unsigned, no
 * wrap-around.  take_*: one number at s, *end after it.  0 or -1. */
int bt_take_double(const char *s, double *out, const char **end);
int bt_take_uint(const char *s, unsigned long max, unsigned long *out, const char **end);
/* Exactly n finite numbers separated by commas, nothing else. */
int bt_parse_doubles(const char *s, double *out, int n);
int bt_parse_color(const char *s, uint8_t out[3]);
int bt_parse_size(const char *s, uint32_t *w, uint32_t *h);

/* Default colours of the objects a scene adds (the first torus keeps the
 * paper's). */
#define BT_SPHERE_COLOR {200, 200, 200}
#define BT_PLANE_COLOR {160, 160, 160}

/* Appends a torus (R, r; centre 0, axis z, the paper's colour) to s, or -1
 * with err when the count is full. */
int bt_scene_add_torus(bt_scene *s, double R, double r, char err[BT_ERR_LEN]);
/* Parses value (BT_SYN_SPHERE, or BT_SYN_PLANE when plane) and appends the
 * sphere or plane to s with its default colour; *color (may be NULL) gets
 * where the colour is.  0, or -1 with err saying what was wrong ("expected
 * ...", "a scene holds at most ..."), for the caller to prefix. */
int bt_scene_add_prim(bt_scene *s, int plane, const char *value, uint8_t **color,
                      char err[BT_ERR_LEN]);

/* Parses text (len bytes; need not end in NUL) named `name` into *s:
 * defaults first (bt_scene_default), then every line.  The scene must hold
 * a torus line; the first one is the first torus.  The result is checked
 * with bt_scene_validate (without size caps); an object's field error is
 * reported at its line.  0, or -1 with err "name:LINE: ...". */
int bt_scene_text_parse(const char *text, size_t len, const char *name, bt_scene *s,
                        char err[BT_ERR_LEN]);

#endif
