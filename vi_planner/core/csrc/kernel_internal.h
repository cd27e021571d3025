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
void vi_measures(const Problem *p, const double *F, const double *G0, double h, double *stat, double *cres);
double vi_convexified_hessian(const Problem *p, double scale, double delta_last, int only_zero, double delta_max);
void vi_kkt(const Problem *p, double *ab, int hessian, double delta_q, double delta_nu);
int vi_all_finite(const double *a, int64_t n);
int vi_lin_solve(const Problem *p, double *ab, int *piv, const double *F);
int vi_back_solve(const Problem *p, const double *lu, const int *piv, const double *F);

#endif
