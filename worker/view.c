/* view.c - derive the camera and torus frames from a scene. */
#include "view.h"

#include <string.h>

int bt_view_init(bt_view *v, const bt_scene *s, const bt_limits *lim, char err[BT_ERR_LEN])
{
    if (bt_scene_validate(s, lim, err) != 0)
        return -1;
    memset(v, 0, sizeof *v);
    v->s = *s;
    v->width = s->cam.width;
    v->height = s->cam.height;
    v->eye = s->cam.eye;
    v->fwd = v3_norm(v3_sub(s->cam.target, s->cam.eye));
    v->right = v3_norm(v3_cross(v->fwd, s->cam.up));
    v->up = v3_cross(v->right, v->fwd);
    v->cx = 0.5 * (double)v->width;
    v->cy = 0.5 * (double)v->height;
    v->focal = v->cy / tan(0.5 * s->cam.fov_deg * M_PI / 180.0);
    bt_torus_basis(&s->torus, &v->b1, &v->b2, &v->b3);
    v->c = s->torus.center;
    v->R = s->torus.R;
    v->r = s->torus.r;
    v->inside = bt_torus_sdf(v, v->eye) < 0.0;
    return 0;
}

double bt_torus_sdf(const bt_view *v, bt_vec3 p)
{
    bt_vec3 q = v3_sub(p, v->c);
    double h = v3_dot(q, v->b3);                      /* height along the axis */
    double rad = sqrt(fmax(0.0, v3_dot(q, q) - h * h)); /* distance from the axis */
    double a = rad - v->R;
    return sqrt(a * a + h * h) - v->r;
}

uint32_t bt_point_bits(const bt_view *v, bt_vec3 p)
{
    bt_vec3 q = v3_sub(p, v->c);
    double x = v3_dot(q, v->b1), y = v3_dot(q, v->b2), h = v3_dot(q, v->b3);
    double theta = atan2(y, x);
    double phi = atan2(h, sqrt(x * x + y * y) - v->R);
    return bt_param_bits(theta, phi);
}
