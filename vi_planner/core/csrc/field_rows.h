/* The obstacle rows of a map's distance field, compiled (see vi_planner/core/field_kernel.py
   and the numpy reference vi_planner/core/field_rows.py, FieldRows.__call__).

   The struct is defined once, by its X-macro field list (as in newton.h); the library
   exports a table of its fields (name, kind, offset) from the same list, from which
   field_kernel.py builds its ctypes structure and checks every offset. */
#ifndef VI_PLANNER_FIELD_ROWS_H
#define VI_PLANNER_FIELD_ROWS_H

#include <stdint.h>

#include "newton.h" /* vi_field, VI_KIND_*, VI_DECLARE_* */

/* One field (a uniform cubic B-spline of the signed distance, DistanceField) and one
   system's footprint rows:
   - coeffs: the B-spline coefficients, C order (coeff_rows, coeff_cols) = (ny + 2, nx + 2),
     the lattice plus one mirrored ring, rows = y (DistanceField.coefficients);
   - ny, nx: the lattice shape (DistanceField.values.shape); x0, y0: the lattice origin;
     resolution: the lattice spacing (m);
   - n: the system's configuration size; ix, iy, iyaw: the indices of x, y and yaw in a
     configuration (iyaw = -1: no yaw);
   - count: footprint circles, footprint: (count, 3) doubles (bx, by, r), C order;
   - eps: the smoothing of the reach term. */
#define VI_FIELDROWS_FIELDS(I64, F64, PTR, PTR2) \
    PTR(const double *, coeffs) I64(coeff_rows) I64(coeff_cols) \
    I64(ny) I64(nx) F64(x0) F64(y0) F64(resolution) \
    I64(n) I64(ix) I64(iy) I64(iyaw) \
    I64(count) PTR(const double *, footprint) \
    F64(eps)

typedef struct {
    VI_FIELDROWS_FIELDS(VI_DECLARE_I64, VI_DECLARE_F64, VI_DECLARE_PTR, VI_DECLARE_PTR2)
} FieldRowsData;

/* The fields of FieldRowsData (*count of them) and its size. */
const vi_field *vi_fieldrows_fields(int64_t *count, int64_t *size);

/* The rows of FieldRows.__call__ at S stage inputs z (S, 3n), rows [q_k-1; q_k; q_k+1],
   with the multipliers mult (S, count).  Writes every entry of
   g (S, count):           g[s, j] = r_j + delta_j - d(c_j),
   J (S, count, 3n):       dg[s, j] / dz[s],
   H (S, 3n, 3n):          the Hessian of sum_j mult[s, j] g[s, j] in z[s],
   all C order (entries of q_k-1 and of the coordinates other than x, y, yaw are 0).
   A stage whose footprint centre is not finite gets NaN in g, J and H of that circle
   (FieldRows raises ValueError there). */
void vi_field_rows(const FieldRowsData *f, int64_t S, const double *z, const double *mult,
                   double *g, double *J, double *H);

/* DistanceField.evaluate's value at n points P (n, 2): d (n), NaN where a point is not
   finite (only the field's spline entries of f are read). */
void vi_field_values(const FieldRowsData *f, int64_t n, const double *P, double *d);

#endif
