/* The Newton loop and the projection of vi_planner's numpy reference
   (vi_planner/core/newton.py: Solve.newton, Solve.project), step for step, in C.

   Newton on the KKT conditions of the discrete second-order problem (paper eqs. 7-8):
   the banded KKT matrix of vi_planner/core/layout.py, the inertia test by banded
   Cholesky, the l1 merit function and its line search.  The matrices and right-hand
   sides are assembled in numpy's order, bit for bit; see kernel.py for what may add
   in another order. */
#define _POSIX_C_SOURCE 200809L /* clock_gettime */
#include "kernel_internal.h"

#include <math.h>
#include <stddef.h>
#include <string.h>
#include <time.h>

#define VI_ROW_I64(name) {#name, VI_KIND_I64, (int64_t)offsetof(VI_STRUCT, name)},
#define VI_ROW_F64(name) {#name, VI_KIND_F64, (int64_t)offsetof(VI_STRUCT, name)},
#define VI_ROW_PTR(type, name) {#name, VI_KIND_PTR, (int64_t)offsetof(VI_STRUCT, name)},
#define VI_ROW_PTR2(type, name) {#name, VI_KIND_PTR2, (int64_t)offsetof(VI_STRUCT, name)},

#define VI_STRUCT Problem
static const vi_field problem_fields[] = {VI_PROBLEM_FIELDS(VI_ROW_I64, VI_ROW_F64, VI_ROW_PTR, VI_ROW_PTR2)};
#undef VI_STRUCT
#define VI_STRUCT Call
static const vi_field call_fields[] = {VI_CALL_FIELDS(VI_ROW_I64, VI_ROW_F64, VI_ROW_PTR, VI_ROW_PTR2)};
#undef VI_STRUCT
#define VI_STRUCT ProjCall
static const vi_field projcall_fields[] = {VI_PROJCALL_FIELDS(VI_ROW_I64, VI_ROW_F64, VI_ROW_PTR, VI_ROW_PTR2)};
#undef VI_STRUCT
#define VI_STRUCT IPProblem
static const vi_field ipproblem_fields[] = {VI_IPPROBLEM_FIELDS(VI_ROW_I64, VI_ROW_F64, VI_ROW_PTR, VI_ROW_PTR2)};
#undef VI_STRUCT
#define VI_STRUCT IPCall
static const vi_field ipcall_fields[] = {VI_IPCALL_FIELDS(VI_ROW_I64, VI_ROW_F64, VI_ROW_PTR, VI_ROW_PTR2)};
#undef VI_STRUCT

const vi_field *vi_struct_fields(int64_t which, int64_t *count, int64_t *size) {
    switch (which) {
    case VI_STRUCT_PROBLEM:
        *count = (int64_t)(sizeof problem_fields / sizeof problem_fields[0]);
        *size = (int64_t)sizeof(Problem);
        return problem_fields;
    case VI_STRUCT_CALL:
        *count = (int64_t)(sizeof call_fields / sizeof call_fields[0]);
        *size = (int64_t)sizeof(Call);
        return call_fields;
    case VI_STRUCT_PROJCALL:
        *count = (int64_t)(sizeof projcall_fields / sizeof projcall_fields[0]);
        *size = (int64_t)sizeof(ProjCall);
        return projcall_fields;
    case VI_STRUCT_IPPROBLEM:
        *count = (int64_t)(sizeof ipproblem_fields / sizeof ipproblem_fields[0]);
        *size = (int64_t)sizeof(IPProblem);
        return ipproblem_fields;
    case VI_STRUCT_IPCALL:
        *count = (int64_t)(sizeof ipcall_fields / sizeof ipcall_fields[0]);
        *size = (int64_t)sizeof(IPCall);
        return ipcall_fields;
    default:
        *count = *size = 0;
        return NULL;
    }
}

double vi_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Python's max(a, b) and min(a, b), NaN cases included. */
double vi_pymax(double a, double b) { return b > a ? b : a; }
double vi_pymin(double a, double b) { return b < a ? b : a; }

/* max |a| as numpy computes it: NaN when any entry is NaN, 0 for none. */
double vi_amax(const double *a, int64_t n) {
    double r = 0.0;
    for (int64_t i = 0; i < n; i++) {
        double v = fabs(a[i]);
        if (isnan(v)) return NAN;
        if (v > r) r = v;
    }
    return r;
}

void vi_evaluate(const Problem *p, const double *X, const double *nu) {
    for (int64_t i = 0; i < p->nx; i++) {
        double v = X[i];
        p->z[p->zx0[i]] = v;
        p->z[p->zx1[i]] = v;
        p->z[p->zx2[i]] = v;
    }
    if (p->nu_dst)
        for (int64_t j = 0; j < p->nnu; j++) p->nu_in[p->nu_dst[j]] = nu[j];
    else if (p->nnu)
        memcpy(p->nu_in, nu, sizeof(double) * p->nnu);
    for (int64_t s = 0; s < p->stages; s++) {
        for (int64_t i = 0; i < p->n_in; i++) p->arg[i] = p->in_base[i] + s * p->in_stride[i];
        for (int64_t j = 0; j < p->n_out; j++) p->res[j] = p->out_base[j] + s * p->out_stride[j];
        p->stage(p->arg, p->res, p->iw, p->w, 0); /* (SX code: no memory, returns 0) */
    }
}

void vi_residual(const Problem *p, double *F) {
    memset(F, 0, sizeof(double) * p->nvar);
    for (int64_t i = 0; i < p->ng; i++) F[p->g_dst[i]] += p->g[p->g_src[i]];
    for (int64_t j = 0; j < p->nc; j++) F[p->c_dst[j]] += p->c[p->c_src[j]];
}

void vi_objective_gradient(const Problem *p, double *G0) {
    memset(G0, 0, sizeof(double) * p->nq);
    for (int64_t i = 0; i < p->ng; i++) G0[p->gq_dst[i]] += p->gobj[p->g_src[i]];
}

/* sum |c| over the imposed constraints, and sum of the stage objectives */
double vi_abs_constraints(const Problem *p) {
    double s = 0.0;
    for (int64_t j = 0; j < p->nc; j++) s += fabs(p->c[p->c_src[j]]);
    return s;
}

double vi_objective(const Problem *p) {
    double s = 0.0;
    for (int64_t i = 0; i < p->nobj; i++) s += p->obj[i];
    return s;
}

void vi_measures(const Problem *p, const double *F, const double *G0, double h, double floor, double *stat,
                 double *cres) {
    double a0 = vi_amax(G0, p->nq), a1 = 0.0, af = 0.0;
    for (int64_t k = 0; k < p->nq; k++) {
        double fq = F[p->free_q[k]];
        double v = fabs(fq - G0[k]), w = fabs(fq);
        if (isnan(v) || isnan(a1)) a1 = NAN; else if (v > a1) a1 = v;
        if (isnan(w) || isnan(af)) af = NAN; else if (w > af) af = w;
    }
    double scale = vi_pymax(vi_pymax(a0, a1), floor);
    *stat = af / scale;
    if (p->m) {
        double cm = 0.0;
        for (int64_t j = 0; j < p->nc; j++) {
            double v = fabs(p->c[p->c_src[j]]);
            if (isnan(v) || isnan(cm)) cm = NAN; else if (v > cm) cm = v;
        }
        *cres = cm / h;
    } else {
        *cres = 0.0;
    }
}

/* Solve.roundoff_floor: the residuals that rounding alone can leave at the last
   evaluation (relative error eps in each stage input z: eps |H| |z| in the gradient,
   eps |J| |z| in the constraints). */
static void roundoff_floor(const Problem *p, const double *F, const double *G0, double h, double floor,
                           double *fs, double *fc) {
    const double eps = 2.220446049250313e-16;
    int64_t n3 = p->n3, m = p->m;
    memset(p->ferr, 0, sizeof(double) * p->nvar);
    for (int64_t i = 0; i < p->ng; i++) {
        int64_t sa = p->g_src[i], s = sa / n3, a = sa % n3;
        const double *H = p->H + (s * n3 + a) * n3, *z = p->z + s * n3;
        double e = 0.0;
        for (int64_t b = 0; b < n3; b++) e += fabs(H[b]) * fabs(z[b]);
        p->ferr[p->g_dst[i]] += e;
    }
    double a0 = vi_amax(G0, p->nq), a1 = 0.0, ae = 0.0;
    for (int64_t k = 0; k < p->nq; k++) {
        double v = fabs(F[p->free_q[k]] - G0[k]), w = fabs(p->ferr[p->free_q[k]]);
        if (isnan(v) || isnan(a1)) a1 = NAN; else if (v > a1) a1 = v;
        if (isnan(w) || isnan(ae)) ae = NAN; else if (w > ae) ae = w;
    }
    *fs = eps * ae / vi_pymax(vi_pymax(a0, a1), floor);
    double ce = 0.0;
    for (int64_t j = 0; j < p->nc; j++) {
        int64_t sr = p->c_src[j], s = sr / m, r = sr % m;
        const double *z = p->z + s * n3;
        double e = 0.0;
        for (int64_t b = 0; b < n3; b++) e += fabs(p->J[(s * n3 + b) * m + r]) * fabs(z[b]);
        if (isnan(e) || isnan(ce)) ce = NAN; else if (e > ce) ce = e;
    }
    *fc = m ? eps * ce / h : 0.0;
}

/* Solve.converged: 1 below the tolerance, or below the round-off floor where that is
   higher (then floor_stat, floor_cres say so); -1 below a floor above max_floor; 0
   otherwise. */
static int converged(const Problem *p, Call *call, const double *F, double stat, double cres) {
    double tol = call->tol, fs, fc;
    call->floor_stat = call->floor_cres = NAN;
    if (stat <= tol && cres <= tol) return 1;
    roundoff_floor(p, F, p->G0, call->h, call->h * call->h * call->sigma, &fs, &fc);
    if (stat <= vi_pymax(tol, fs) && cres <= vi_pymax(tol, fc)) {
        call->floor_stat = fs;
        call->floor_cres = fc;
        return fs <= call->max_floor && fc <= call->max_floor ? 1 : -1;
    }
    return 0;
}

/* The shift delta of the inertia test (see Solve.convexified_hessian) of p->H, rho from
   the Hessian scale ``scale`` (amax of H for Newton), shifts in units of ``unit`` (the
   cost's scale sigma) up to delta_max of them; -1 for none. */
double vi_convexified_hessian(const Problem *p, double scale, double delta_last, int only_zero, double delta_max,
                              double unit) {
    int64_t m = p->m, rows = p->bwq + 1, len = rows * p->nq;
    scale = vi_pymax(scale, 1e-300);
    double jm = vi_amax(p->J, p->nJ_all);
    double rho = 1e4 * scale / vi_pymax(jm * jm, 1e-300);
    memset(p->qbase, 0, sizeof(double) * len);
    for (int64_t k = 0; k < p->nHq; k++) {
        double v = p->H[p->Hq_src[k]];
        if (m) {
            const double *Ja = p->J + p->Hq_ja[k], *Jb = p->J + p->Hq_jb[k];
            double jj = 0.0;
            for (int64_t r = 0; r < m; r++) jj += Ja[r] * Jb[r];
            v += rho * jj;
        }
        p->qbase[p->Hq_lin[k]] += v;
    }
    const double delta_min = 1e-8 * unit;
    delta_max *= unit;
    double delta = delta_last <= delta_min ? 0.0 : delta_last / 3;
    char uplo = 'L';
    int nq = (int)p->nq, kd = (int)p->bwq, ldab = (int)rows, info = 0;
    while (delta <= delta_max) {
        if (delta != 0.0)
            for (int64_t i = 0; i < len; i++) p->qwork[i] = p->qbase[i] + delta * p->smooth_band[i];
        else
            memcpy(p->qwork, p->qbase, sizeof(double) * len);
        p->dpbtrf(&uplo, &nq, &kd, p->qwork, &ldab, &info);
        if (info == 0) return delta;
        if (only_zero) return -1.0;
        delta = (delta_last <= delta_min && delta == 0.0) ? 1e-4 * unit : vi_pymax(delta, delta_min) * 8;
    }
    return -1.0;
}

/* The banded KKT matrix; hessian = 0 puts the smoothing metric in place of H. */
void vi_kkt(const Problem *p, double *ab, int hessian, double delta_q, double delta_nu) {
    memset(ab, 0, sizeof(double) * p->ab_rows * p->nvar);
    if (!hessian)
        for (int64_t i = 0; i < p->nH; i++) ab[p->H_lin[i]] += p->smooth_vals[i];
    else if (delta_q != 0.0)
        for (int64_t i = 0; i < p->nH; i++) ab[p->H_lin[i]] += p->H[p->H_src[i]] + delta_q * p->smooth_vals[i];
    else
        for (int64_t i = 0; i < p->nH; i++) ab[p->H_lin[i]] += p->H[p->H_src[i]];
    for (int64_t i = 0; i < p->nA; i++) ab[p->A_lin1[i]] += p->J[p->A_src[i]];
    for (int64_t i = 0; i < p->nA; i++) ab[p->A_lin2[i]] += p->J[p->A_src[i]];
    if (delta_nu != 0.0)
        for (int64_t j = 0; j < p->nnu; j++) ab[p->diag_nu[j]] -= delta_nu;
}

int vi_all_finite(const double *a, int64_t n) {
    for (int64_t i = 0; i < n; i++)
        if (!isfinite(a[i])) return 0;
    return 1;
}

/* d = solution of ab d = -F, factorising ab in place; 0 when singular or not finite. */
int vi_lin_solve(const Problem *p, double *ab, int *piv, const double *F) {
    int n = (int)p->nvar, kl = (int)p->bw, nrhs = 1, ldab = (int)p->ab_rows, info = 0;
    for (int64_t i = 0; i < p->nvar; i++) p->d[i] = -F[i];
    p->dgbsv(&n, &kl, &kl, &nrhs, ab, &ldab, piv, p->d, &n, &info);
    return info == 0 && vi_all_finite(p->d, p->nvar);
}

int vi_back_solve(const Problem *p, const double *lu, const int *piv, const double *F) {
    char trans = 'N';
    int n = (int)p->nvar, kl = (int)p->bw, nrhs = 1, ldab = (int)p->ab_rows, info = 0;
    for (int64_t i = 0; i < p->nvar; i++) p->d[i] = -F[i];
    p->dgbtrs(&trans, &n, &kl, &kl, &nrhs, (double *)lu, &ldab, (int *)piv, p->d, &n, &info);
    return info == 0 && vi_all_finite(p->d, p->nvar);
}

/* Solve.project, step for step: Gauss-Newton onto the constraints, chord variant. */
int64_t vi_project(const Problem *p, ProjCall *call, double *X, const double *nu0) {
    double hist[3] = {0.0, 0.0, 0.0}; /* the last three violations, newest last */
    int64_t count = 0;
    call->ok = call->steps = call->has_lu = 0;
    int n = (int)p->nvar, kl = (int)p->bw, nrhs = 1, ldab = (int)p->ab_rows, info = 0;
    char trans = 'N';
    for (int64_t k = 0; k < call->max_iter; k++) {
        if (vi_now() > call->deadline) break;
        vi_evaluate(p, X, nu0);
        for (int64_t j = 0; j < p->nc; j++) p->cvec[j] = p->c[p->c_src[j]];
        double camax = vi_amax(p->cvec, p->nc), cmax = camax / call->h;
        if (cmax <= call->tol) { call->ok = 1; break; }
        hist[0] = hist[1]; hist[1] = hist[2]; hist[2] = cmax;
        count++;
        /* Not even halving over two steps: the linearisation is degenerate here. */
        if (!isfinite(cmax) || (count > 2 && cmax > 0.5 * hist[0])) break;
        int fresh = !call->has_lu || (count > 1 && cmax > 0.25 * hist[1]);
        if (fresh) {
            vi_kkt(p, call->lu, 0, 0.0, call->reg);
            p->dgbtrf(&n, &n, &kl, &kl, call->lu, &ldab, call->piv, &info);
            if (info != 0) { call->has_lu = 0; break; }
            call->has_lu = 1;
        }
        memset(p->d, 0, sizeof(double) * p->nvar);
        for (int64_t j = 0; j < p->nc; j++) p->d[p->c_dst[j]] = -p->cvec[j];
        p->dgbtrs(&trans, &n, &kl, &kl, &nrhs, call->lu, &ldab, call->piv, p->d, &n, &info);
        if (info != 0 || !vi_all_finite(p->d, p->nvar)) break;
        /* eps |dnu| is what the linearisation leaves of the violation (see project). */
        double dnu = 0.0;
        for (int64_t j = 0; j < p->nnu; j++) {
            double v = fabs(p->d[p->nu_pos[j]]);
            if (v > dnu) dnu = v;
        }
        if (fresh && call->reg * dnu > 0.5 * camax) break;
        call->steps++;
        for (int64_t i = 0; i < p->nx; i++) X[i] += p->d[p->free_q[i]];
    }
    return call->ok;
}

/* Solve.newton, step for step.  X (nx) and nu (nnu) are updated in place. */
int64_t vi_newton(const Problem *p, Call *call, double *X, double *nu) {
    const double tol = call->tol, h = call->h;
    double *F = p->F, *Ft = p->Ft;
    double hist[8]; /* the last six of max(stat, cres) */
    int64_t nhist = 0, local = call->local, it;
    int64_t last_lu = -1, next = 0;
    double pi = 0.0, delta = 0.0, stat = NAN, cres = NAN;
    call->iterations = 0;
    call->simplified = -1; /* no first step taken */
    vi_evaluate(p, X, nu);
    vi_residual(p, F);
    for (it = 0; it <= call->max_iter; it++) {
        vi_objective_gradient(p, p->G0);
        vi_measures(p, F, p->G0, h, h * h * call->sigma, &stat, &cres);
        call->stat = stat;
        call->cres = cres;
        call->it = it;
        int state = converged(p, call, F, stat, cres);
        if (state < 0) return call->status = VI_FLOOR;
        if (state > 0) {
            if (vi_convexified_hessian(p, vi_amax(p->H, p->nH_all), 0.0, 1, 1e6, call->sigma) == 0.0) {
                call->last_lu = last_lu;
                return call->status = VI_SOLVED;
            }
            return call->status = VI_SADDLE;
        }
        double e = vi_pymax(stat, cres);
        if (nhist == 6) { memmove(hist, hist + 1, 5 * sizeof(double)); nhist = 5; }
        hist[nhist++] = e;
        if (nhist == 6) {
            double lo = hist[1];
            for (int k = 2; k < 6; k++) lo = vi_pymin(lo, hist[k]);
            if (lo > 0.5 * hist[0] && hist[5] <= 1e3 * tol) return call->status = VI_STALLED;
        }
        if (it == call->max_iter) return call->status = VI_MAX_ITERATIONS;
        if (vi_now() > call->deadline) return call->status = VI_TIME_LIMIT;
        if (!local) {
            delta = vi_convexified_hessian(p, vi_amax(p->H, p->nH_all), delta, 0, 1e6, call->sigma);
            if (delta < 0) return call->status = VI_NO_SHIFT;
        }
        int ok = 0;
        if (call->lu_in && it == 0) {
            ok = vi_back_solve(p, call->lu_in, call->piv_in, F);
            call->simplified = ok;
        }
        if (!ok) {
            double dnu_reg = 0.0;
            if (next == last_lu) next = 1 - next;
            for (int k = 0; k < 4; k++) {
                vi_kkt(p, call->lu[next], 1, delta, dnu_reg);
                ok = vi_lin_solve(p, call->lu[next], call->piv[next], F);
                if (ok) break;
                dnu_reg = dnu_reg == 0.0 ? 1e-12 : dnu_reg * 1e3;
            }
            if (!ok) return call->status = VI_SINGULAR;
            /* Factors of the unmodified KKT matrix serve the next warm re-plan. */
            last_lu = (delta == 0.0 && dnu_reg == 0.0) ? next : -1;
        }
        const double *d = p->d;
        double f0 = vi_objective(p), c1 = vi_abs_constraints(p);
        double nmax = 0.0;
        for (int64_t j = 0; j < p->nnu; j++) {
            double v = fabs(nu[j] + d[p->nu_pos[j]]);
            if (isnan(v) || isnan(nmax)) nmax = NAN; else if (v > nmax) nmax = v;
        }
        pi = vi_pymax(pi, 2.0 * nmax);
        double phi0 = f0 + pi * c1, gd = 0.0, F2 = 0.0, Ft2 = 0.0;
        for (int64_t k = 0; k < p->nq; k++) gd += p->G0[k] * d[p->free_q[k]];
        double dphi = gd - pi * c1;
        for (int64_t i = 0; i < p->nvar; i++) F2 += F[i] * F[i];
        double alpha = 1.0;
        int accepted = 0;
        for (int k = 0; k < 40; k++) {
            for (int64_t i = 0; i < p->nx; i++) p->Xt[i] = X[i] + alpha * d[p->free_q[i]];
            for (int64_t j = 0; j < p->nnu; j++) p->nut[j] = nu[j] + alpha * d[p->nu_pos[j]];
            vi_evaluate(p, p->Xt, p->nut);
            vi_residual(p, Ft);
            Ft2 = 0.0;
            for (int64_t i = 0; i < p->nvar; i++) Ft2 += Ft[i] * Ft[i];
            if (!isfinite(Ft2)) { alpha *= 0.5; continue; }
            if (Ft2 <= (1 - 1e-4 * alpha) * F2) { accepted = 1; break; }
            double phit = vi_objective(p) + pi * vi_abs_constraints(p);
            if (phit <= phi0 + 1e-4 * alpha * vi_pymin(dphi, 0.0)) { accepted = 1; break; }
            alpha *= 0.5;
        }
        call->iterations++;
        local = accepted && alpha == 1.0 && delta == 0.0 && Ft2 <= 0.1 * F2;
        if (!accepted) {
            if (stat <= 1e3 * tol && cres <= 1e3 * tol) return call->status = VI_STALLED;
            return call->status = VI_NO_DESCENT;
        }
        memcpy(X, p->Xt, sizeof(double) * p->nx);
        memcpy(nu, p->nut, sizeof(double) * p->nnu);
        double *tmp = F; F = Ft; Ft = tmp;
    }
    return call->status = VI_MAX_ITERATIONS;
}
