/* Banded LU with partial pivoting, its solve, and banded Cholesky, for the small bands of
   the planner's KKT systems (half-bandwidth ~10, a few hundred unknowns).

   The algorithms and storage are LAPACK's unblocked dgbtf2, dgbtrs ('N', one right-hand
   side) and dpbtf2 ('L'), which dgbtrf and dpbtrf run for bands this narrow: the same
   pivots, the same fill-in rows, the same factors up to the order of round-off (LAPACK's
   BLAS kernels may fuse multiply-adds).  LAPACK reaches its inner loops through a BLAS
   call per column (dger, daxpy, dsyr), whose overhead is most of its time here; these
   loops run inline.

   Band storage, column-major with leading dimension ldab: the LU of an n x n matrix with
   kl sub- and ku super-diagonals has A(i, j) at ab[kl + ku + i - j + j ldab] (rows 0 ..
   kl - 1 hold the fill-in), piv 1-based as LAPACK's; the Cholesky's lower band has
   A(i, j), i >= j, at ab[i - j + j ldab]. */
#include "kernel_internal.h"

#include <math.h>

/* On x86-64 with glibc (ELF ifuncs), each routine is also compiled for AVX2, chosen when
   the library loads: four doubles per instruction in the column updates, the same values
   (no contraction into FMA is allowed, and the loops have no reductions to reorder). */
#if defined(__x86_64__) && defined(__ELF__) && defined(__GLIBC__) && defined(__has_attribute)
#if __has_attribute(target_clones)
#define VI_CLONES __attribute__((target_clones("avx2", "default")))
#endif
#endif
#ifndef VI_CLONES
#define VI_CLONES
#endif

VI_CLONES int vi_band_lu(int n, int kl, int ku, double *ab, int ldab, int *piv) {
    const int kv = ku + kl;
#define AB(i, j) ab[(kv + (i) - (j)) + (int64_t)(j) * ldab]
    int info = 0, ju = 0;
    for (int j = ku + 1; j < (kv < n ? kv : n); j++) /* the fill-in of the first columns */
        for (int i = kv - j; i < kl; i++) ab[i + (int64_t)j * ldab] = 0.0;
    for (int j = 0; j < n; j++) {
        if (j + kv < n)
            for (int i = 0; i < kl; i++) ab[i + (int64_t)(j + kv) * ldab] = 0.0;
        int km = kl < n - 1 - j ? kl : n - 1 - j;
        int jp = 0;
        double best = fabs(AB(j, j));
        for (int i = 1; i <= km; i++) {
            double v = fabs(AB(j + i, j));
            if (v > best) best = v, jp = i;
        }
        piv[j] = j + jp + 1;
        if (AB(j + jp, j) == 0.0) {
            if (!info) info = j + 1;
            continue;
        }
        int last = j + ku + jp < n - 1 ? j + ku + jp : n - 1;
        if (last > ju) ju = last;
        if (jp)
            for (int c = j; c <= ju; c++) {
                double t = AB(j + jp, c);
                AB(j + jp, c) = AB(j, c);
                AB(j, c) = t;
            }
        if (km > 0) {
            double r = 1.0 / AB(j, j);
            double *restrict l = &AB(j + 1, j); /* (column j; the columns updated are others) */
            for (int i = 0; i < km; i++) l[i] *= r;
            for (int c = j + 1; c <= ju; c++) {
                double t = AB(j, c);
                if (t == 0.0) continue;
                double *restrict col = &AB(j + 1, c);
                for (int i = 0; i < km; i++) col[i] -= l[i] * t;
            }
        }
    }
    return info;
#undef AB
}

VI_CLONES void vi_band_lu_solve(int n, int kl, int ku, const double *ab, int ldab, const int *piv, double *b) {
    const int kv = ku + kl;
#define AB(i, j) ab[(kv + (i) - (j)) + (int64_t)(j) * ldab]
    for (int j = 0; j < n - 1 && kl > 0; j++) {
        int lm = kl < n - 1 - j ? kl : n - 1 - j, l = piv[j] - 1;
        if (l != j) {
            double t = b[l];
            b[l] = b[j];
            b[j] = t;
        }
        double t = b[j];
        if (t == 0.0) continue;
        const double *col = &AB(j + 1, j);
        for (int i = 0; i < lm; i++) b[j + 1 + i] -= col[i] * t;
    }
    for (int j = n - 1; j >= 0; j--) {
        if (b[j] == 0.0) continue;
        b[j] /= AB(j, j);
        double t = b[j];
        int i0 = j - kv > 0 ? j - kv : 0;
        for (int i = i0; i < j; i++) b[i] -= t * AB(i, j);
    }
#undef AB
}

VI_CLONES int vi_band_cholesky(int n, int kd, double *ab, int ldab) {
    for (int j = 0; j < n; j++) {
        double *col = ab + (int64_t)j * ldab;
        double ajj = col[0];
        if (ajj <= 0.0) return j + 1;
        ajj = sqrt(ajj);
        col[0] = ajj;
        int kn = kd < n - 1 - j ? kd : n - 1 - j;
        if (kn == 0) continue;
        double r = 1.0 / ajj;
        for (int i = 1; i <= kn; i++) col[i] *= r;
        for (int c = 0; c < kn; c++) {
            double t = col[1 + c];
            if (t == 0.0) continue;
            double *dst = ab + (int64_t)(j + 1 + c) * ldab;
            for (int r2 = c; r2 < kn; r2++) dst[r2 - c] -= col[1 + r2] * t;
        }
    }
    return 0;
}

/* The same with LAPACK's Fortran interfaces (Problem's dgbsv, dgbtrs, dpbtrf, dgbtrf):
   one right-hand side, no transpose, the lower Cholesky band; info as LAPACK's. */
void vi_dgbtrf(int *m, int *n, int *kl, int *ku, double *ab, int *ldab, int *piv, int *info) {
    *info = *m == *n ? vi_band_lu(*n, *kl, *ku, ab, *ldab, piv) : -1;
}

void vi_dgbtrs(char *trans, int *n, int *kl, int *ku, int *nrhs, double *ab, int *ldab, int *piv, double *b, int *ldb,
               int *info) {
    if (*trans != 'N' || *nrhs != 1 || *ldb < *n) {
        *info = -1;
        return;
    }
    vi_band_lu_solve(*n, *kl, *ku, ab, *ldab, piv, b);
    *info = 0;
}

void vi_dgbsv(int *n, int *kl, int *ku, int *nrhs, double *ab, int *ldab, int *piv, double *b, int *ldb, int *info) {
    if (*nrhs != 1 || *ldb < *n) {
        *info = -1;
        return;
    }
    *info = vi_band_lu(*n, *kl, *ku, ab, *ldab, piv);
    if (*info == 0) vi_band_lu_solve(*n, *kl, *ku, ab, *ldab, piv, b);
}

void vi_dpbtrf(char *uplo, int *n, int *kd, double *ab, int *ldab, int *info) {
    *info = *uplo == 'L' ? vi_band_cholesky(*n, *kd, ab, *ldab) : -1;
}
