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
    bt_view_torus(v, 0, v);
    return 0;
}

void bt_view_torus(const bt_view *v, uint32_t k, bt_view *out)
{
    if (out != v)
        *out = *v;
    const bt_torus *t = &v->s.tori[k];
    bt_torus_basis(t, &out->b1, &out->b2, &out->b3);
    out->c = t->center;
    out->R = t->R;
    out->r = t->r;
    out->inside = bt_torus_sdf(out, out->eye) < 0.0;
    out->zobj = bt_obj_bits(k);
}

double bt_torus_sdf(const bt_view *v, bt_vec3 p)
{
    bt_vec3 q = v3_sub(p, v->c);
    double h = v3_dot(q, v->b3);                      /* height along the axis */
    double rad = sqrt(fmax(0.0, v3_dot(q, q) - h * h)); /* distance from the axis */
    double a = rad - v->R;
    return sqrt(a * a + h * h) - v->r;
}

void bt_view_local_cam(const bt_view *v, bt_local_cam *lc)
{
#define TO_LOCAL(a) v3(v3_dot((a), v->b1), v3_dot((a), v->b2), v3_dot((a), v->b3))
    lc->fwd = TO_LOCAL(v->fwd);
    lc->right = TO_LOCAL(v->right);
    lc->up = TO_LOCAL(v->up);
    lc->eye = TO_LOCAL(v3_sub(v->eye, v->c));
#undef TO_LOCAL
}

uint32_t bt_local_point_bits(bt_vec3 p, double R, double r)
{
    double rho = sqrt(p.x * p.x + p.y * p.y);
    if (r > R && v3_dot(p, p) < r * r - R * R) /* inside the sphere through the tips */
        return bt_param_bits(atan2(-p.y, -p.x), atan2(p.z, -rho - R));
    return bt_param_bits(atan2(p.y, p.x), atan2(p.z, rho - R));
}

static int32_t clamp_px(double a, uint32_t n)
{
    return a <= 0.0 ? 0 : a >= (double)n ? (int32_t)n : (int32_t)a;
}

bt_rect bt_view_screen_box(const bt_view *v, double x0, double x1, double y0, double y1)
{
    bt_rect r = {clamp_px(floor(x0) - 1.0, v->width), clamp_px(floor(y0) - 1.0, v->height),
                 clamp_px(ceil(x1) + 1.0, v->width), clamp_px(ceil(y1) + 1.0, v->height)};
    return r;
}

void bt_view_exr_matrices(const bt_view *v, float world_to_camera[16], float world_to_ndc[16])
{
    /* camera: rows 0..2 hold each world axis's coordinates in (right, up,
     * fwd), row 3 the translation -eye in that frame */
    double M[4][4] = {{0}}, P[4][4] = {{0}}, N[4][4] = {{0}};
    const bt_vec3 ax[3] = {v->right, v->up, v->fwd};
    for (int j = 0; j < 3; j++) {
        M[0][j] = ax[j].x;
        M[1][j] = ax[j].y;
        M[2][j] = ax[j].z;
        M[3][j] = -v3_dot(v->eye, ax[j]);
    }
    M[3][3] = 1.0;
    /* camera to NDC (view.h): sx = cx + focal x / z, sy = cy - focal y / z,
     * over the width and height; w = z */
    P[0][0] = v->focal / v->width;
    P[2][0] = v->cx / v->width;
    P[1][1] = -v->focal / v->height;
    P[2][1] = v->cy / v->height;
    P[2][2] = 1.0;
    P[2][3] = 1.0;
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++)
            for (int k = 0; k < 4; k++)
                N[i][j] += M[i][k] * P[k][j];
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) {
            world_to_camera[4 * i + j] = (float)M[i][j];
            world_to_ndc[4 * i + j] = (float)N[i][j];
        }
}
