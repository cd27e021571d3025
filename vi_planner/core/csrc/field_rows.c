/* The obstacle rows of a map's distance field (see field_rows.h): FieldRows.__call__ of
   vi_planner/core/field_rows.py, step for step, and DistanceField.evaluate of
   vi_planner/maps/distance.py for the field's value, gradient and Hessian. */
#include "field_rows.h"

#include <math.h>
#include <stddef.h>

#define VI_FR_ROW_I64(name) {#name, VI_KIND_I64, (int64_t)offsetof(FieldRowsData, name)},
#define VI_FR_ROW_F64(name) {#name, VI_KIND_F64, (int64_t)offsetof(FieldRowsData, name)},
#define VI_FR_ROW_PTR(type, name) {#name, VI_KIND_PTR, (int64_t)offsetof(FieldRowsData, name)},
#define VI_FR_ROW_PTR2(type, name) {#name, VI_KIND_PTR2, (int64_t)offsetof(FieldRowsData, name)},

static const vi_field fieldrows_fields[] = {
    VI_FIELDROWS_FIELDS(VI_FR_ROW_I64, VI_FR_ROW_F64, VI_FR_ROW_PTR, VI_FR_ROW_PTR2)};

const vi_field *vi_fieldrows_fields(int64_t *count, int64_t *size) {
    *count = (int64_t)(sizeof fieldrows_fields / sizeof fieldrows_fields[0]);
    *size = (int64_t)sizeof(FieldRowsData);
    return fieldrows_fields;
}

/* Uniform cubic B-spline weights, first and second derivatives at t in [0, 1]
   (_bspline_weights). */
static void bspline_weights(double t, double w[4], double dw[4], double ddw[4]) {
    double s = 1.0 - t;
    double t2 = t * t;
    double t3 = t2 * t;
    w[0] = s * s * s / 6.0;
    w[1] = (3 * t3 - 6 * t2 + 4) / 6.0;
    w[2] = (-3 * t3 + 3 * t2 + 3 * t + 1) / 6.0;
    w[3] = t3 / 6.0;
    dw[0] = -s * s / 2.0;
    dw[1] = (3 * t2 - 4 * t) / 2.0;
    dw[2] = (-3 * t2 + 2 * t + 1) / 2.0;
    dw[3] = t2 / 2.0;
    ddw[0] = s;
    ddw[1] = 3 * t - 2;
    ddw[2] = -3 * t + 1;
    ddw[3] = t;
}

/* The lattice coordinate of a point along one axis, clamped (_locate): the cell index
   (at most size - 2), the offset in it, and whether the point was inside. */
static void locate(double p, double origin, double res, int64_t size, int64_t *i, double *t, int *inside) {
    double u = (p - origin) / res;
    double top = (double)(size - 1);
    *inside = (u >= 0) && (u <= top);
    if (u < 0) u = 0;
    else if (u > top) u = top;
    int64_t k = (int64_t)floor(u);
    if (k > size - 2) k = size - 2;
    *i = k;
    *t = u - (double)k;
}

/* DistanceField.evaluate at (px, py): value, gradient (gx, gy), Hessian (hxx, hxy, hyy);
   derivatives along a clamped axis are 0.  NaN for a point that is not finite. */
static void evaluate(const FieldRowsData *f, double px, double py, double *d, double gd[2], double Hd[3]) {
    if (!(isfinite(px) && isfinite(py))) {
        *d = gd[0] = gd[1] = Hd[0] = Hd[1] = Hd[2] = NAN;
        return;
    }
    int64_t iu, iv;
    double tu, tv;
    int inu, inv;
    locate(px, f->x0, f->resolution, f->nx, &iu, &tu, &inu);
    locate(py, f->y0, f->resolution, f->ny, &iv, &tv, &inv);
    double wu[4], dwu[4], ddwu[4], wv[4], dwv[4], ddwv[4];
    bspline_weights(tu, wu, dwu, ddwu);
    bspline_weights(tv, wv, dwv, ddwv);
    double val = 0, gx = 0, gy = 0, hxx = 0, hyy = 0, hxy = 0;
    for (int a = 0; a < 4; a++) {
        const double *row = f->coeffs + (iv + a) * f->coeff_cols + iu;
        for (int b = 0; b < 4; b++) {
            double c = row[b];
            val += wv[a] * wu[b] * c;
            gx += wv[a] * dwu[b] * c;
            gy += dwv[a] * wu[b] * c;
            hxx += wv[a] * ddwu[b] * c;
            hyy += ddwv[a] * wu[b] * c;
            hxy += dwv[a] * dwu[b] * c;
        }
    }
    double r = f->resolution;
    double r2 = r * r;
    *d = val;
    gd[0] = gx / r * inu;
    gd[1] = gy / r * inv;
    Hd[0] = hxx / r2 * inu;
    Hd[1] = hxy / r2 * inu * inv;
    Hd[2] = hyy / r2 * inv;
}

void vi_field_values(const FieldRowsData *f, int64_t n, const double *P, double *d) {
    double gd[2], Hd[3];
    for (int64_t k = 0; k < n; k++) evaluate(f, P[2 * k], P[2 * k + 1], d + k, gd, Hd);
}

void vi_field_rows(const FieldRowsData *f, int64_t S, const double *z, const double *mult,
                   double *g, double *J, double *H) {
    const int64_t n = f->n, n3 = 3 * n, R = f->count;
    const int yaw_on = f->iyaw >= 0;
    const int k = yaw_on ? 3 : 2;
    const double eps = f->eps;
    /* (x, y, yaw) of q_k and of q_k+1 in z = [q_k-1; q_k; q_k+1] */
    int64_t zb[3], zc[3];
    const int64_t mi[3] = {f->ix, f->iy, yaw_on ? f->iyaw : 0};
    for (int a = 0; a < k; a++) {
        zb[a] = n + mi[a];
        zc[a] = 2 * n + mi[a];
    }
    for (int64_t s = 0; s < S; s++) {
        const double *b = z + s * n3 + n, *c = z + s * n3 + 2 * n;
        const double *ws = mult + s * R;
        double *gs_out = g + s * R, *Js = J + s * R * n3, *Hs_out = H + s * n3 * n3;
        for (int64_t i = 0; i < R * n3; i++) Js[i] = 0.0;
        for (int64_t i = 0; i < n3 * n3; i++) Hs_out[i] = 0.0;
        double mx = 0.5 * (b[f->ix] + c[f->ix]), my = 0.5 * (b[f->iy] + c[f->iy]);
        double yaw = yaw_on ? 0.5 * (b[f->iyaw] + c[f->iyaw]) : 0.0;
        double cy = cos(yaw), sy = sin(yaw);
        double dp[2] = {c[f->ix] - b[f->ix], c[f->iy] - b[f->iy]};
        double dyaw = yaw_on ? c[f->iyaw] - b[f->iyaw] : 0.0;
        double rho1 = sqrt((dp[0] * dp[0] + dp[1] * dp[1]) + eps * eps);
        double rho1_3 = pow(rho1, 3.0);
        for (int64_t j = 0; j < R; j++) {
            const double bx = f->footprint[3 * j], by = f->footprint[3 * j + 1], r = f->footprint[3 * j + 2];
            const double t[2] = {-sy * bx - cy * by, cy * bx - sy * by};   /* dc/dyaw */
            const double t2[2] = {-cy * bx + sy * by, -sy * bx - cy * by}; /* d2c/dyaw2 */
            double d, gd[2], Hd3[3];
            evaluate(f, mx + (cy * bx - sy * by), my + (sy * bx + cy * by), &d, gd, Hd3);
            const double Hd[2][2] = {{Hd3[0], Hd3[1]}, {Hd3[1], Hd3[2]}};
            double beta2 = bx * bx + by * by;
            double rho2 = sqrt(beta2 * (dyaw * dyaw) + eps * eps);
            gs_out[j] = r + 0.5 * rho1 + 0.5 * rho2 - d;
            /* gradient in m = (x, y, yaw) of the midpoint and in the steps (dp, dyaw) */
            double gm[3] = {-gd[0], -gd[1], -(gd[0] * t[0] + gd[1] * t[1])};
            double gst[3] = {0.5 * dp[0] / rho1, 0.5 * dp[1] / rho1, 0.5 * beta2 * dyaw / rho2};
            double *Jr = Js + j * n3;
            for (int a = 0; a < k; a++) {
                Jr[zb[a]] = 0.5 * gm[a] - gst[a];
                Jr[zc[a]] = 0.5 * gm[a] + gst[a];
            }
            /* Hessians (negated for -d) and of the reach, weighted by the multiplier */
            double w = ws[j];
            double Hm[3][3], Hst[3][3];
            for (int a = 0; a < 2; a++)
                for (int e = 0; e < 2; e++) {
                    Hm[a][e] = -Hd[a][e];
                    Hst[a][e] = 0.5 * ((a == e ? 1.0 : 0.0) / rho1 - dp[a] * dp[e] / rho1_3);
                }
            if (yaw_on) {
                double Ht[2] = {Hd[0][0] * t[0] + Hd[0][1] * t[1], Hd[1][0] * t[0] + Hd[1][1] * t[1]};
                Hm[0][2] = Hm[2][0] = -Ht[0];
                Hm[1][2] = Hm[2][1] = -Ht[1];
                Hm[2][2] = -((t[0] * Ht[0] + t[1] * Ht[1]) + (gd[0] * t2[0] + gd[1] * t2[1]));
                Hst[0][2] = Hst[2][0] = Hst[1][2] = Hst[2][1] = 0.0;
                Hst[2][2] = 0.5 * beta2 * (eps * eps) / pow(rho2, 3.0);
            }
            /* d/dz of (m, step): q_k -> (1/2, -1), q_k+1 -> (1/2, +1) */
            for (int a = 0; a < k; a++)
                for (int e = 0; e < k; e++) {
                    double hm = 0.25 * (Hm[a][e] * w), hs = Hst[a][e] * w;
                    Hs_out[zb[a] * n3 + zb[e]] += hm + hs;
                    Hs_out[zb[a] * n3 + zc[e]] += hm - hs;
                    Hs_out[zc[a] * n3 + zb[e]] += hm - hs;
                    Hs_out[zc[a] * n3 + zc[e]] += hm + hs;
                }
        }
    }
}
