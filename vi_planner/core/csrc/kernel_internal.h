/* What newton.c shares with interior_point.c (not part of the library's interface). */
#ifndef VI_PLANNER_KERNEL_INTERNAL_H
#define VI_PLANNER_KERNEL_INTERNAL_H

#include "newton.h"

double vi_now(void);
double vi_pymax(double a, double b);
double vi_pymin(double a, double b);
double vi_amax(const double *a, int64_t n);
void vi_evaluate(const Problem *p, const double *X, const double *nu);
void vi_residual(const Problem *p, double *F);
void vi_objective_gradient(const Problem *p, double *G0);
double vi_abs_constraints(const Problem *p);
double vi_objective(const Problem *p);
void vi_measures(const Problem *p, const double *F, const double *G0, double h, double floor, double *stat,
                 double *cres);
double vi_convexified_hessian(const Problem *p, double scale, double delta_last, int only_zero, double delta_max,
                              double unit);
void vi_kkt(const Problem *p, double *ab, int hessian, double delta_q, double delta_nu);
int vi_all_finite(const double *a, int64_t n);
int vi_lin_solve(const Problem *p, double *ab, int *piv, const double *F);
int vi_back_solve(const Problem *p, const double *lu, const int *piv, const double *F);

/* band.c: LAPACK's unblocked banded LU, its solve and the banded Cholesky, inline. */
int vi_band_lu(int n, int kl, int ku, double *ab, int ldab, int *piv);
void vi_band_lu_solve(int n, int kl, int ku, const double *ab, int ldab, const int *piv, double *b);
int vi_band_cholesky(int n, int kd, double *ab, int ldab);
void vi_dgbtrf(int *m, int *n, int *kl, int *ku, double *ab, int *ldab, int *piv, int *info);
void vi_dgbtrs(char *trans, int *n, int *kl, int *ku, int *nrhs, double *ab, int *ldab, int *piv, double *b, int *ldb,
               int *info);
void vi_dgbsv(int *n, int *kl, int *ku, int *nrhs, double *ab, int *ldab, int *piv, double *b, int *ldb, int *info);
void vi_dpbtrf(char *uplo, int *n, int *kd, double *ab, int *ldab, int *info);

#endif
