"""The Newton iteration of :meth:`_Solve.newton` and the projection of
:meth:`_Solve.project`, compiled.

At the sizes a robot asks for (N ~ 100, and the 16-step problems of the multistart) a
Newton iteration in numpy is mostly interpreter overhead: ~70 numpy and LAPACK calls of
a few microseconds each around ~50 us of arithmetic.  This module runs the same
iterations in C, step for step: the same stage function (through CasADi's function
buffer, compiled or interpreted), the same banded KKT matrix, inertia test, merit
function and line search, and LAPACK from scipy (``scipy.linalg.cython_lapack``).  The
matrices and right-hand sides are assembled in numpy's order, bit for bit; only the
scalar sums and dot products of the line search (merit, squared residual norms) add
in another order, so a comparison at the round-off level could in principle come out
otherwise (the tests compare the two loops).  The numpy loop stays as the reference
and the fallback.

The compiled loop runs without the interpreter lock.  A C++ exception inside CasADi's
evaluation cannot pass through it (the process would stop); the stage functions here
are plain arithmetic and raise none.

The library is built with the C compiler and cached like the stage functions (see
:mod:`vi_planner.core.compiled`); its key is the hash of the source below.  Without a
compiler, or when the library or one of its entry points cannot be loaded, the planner
uses the numpy loop and ``library().note`` says why (the node logs it at start).
"""
from __future__ import annotations

import ctypes
import os

import casadi  # noqa: F401  (loads libcasadi, whose entry point the kernel calls)
import numpy as np

from .compiled import compile_source

SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

typedef void (*eval_t)(void *);
typedef void (*dgbsv_t)(int *, int *, int *, int *, double *, int *, int *, double *, int *, int *);
typedef void (*dgbtrs_t)(char *, int *, int *, int *, int *, double *, int *, int *, double *, int *, int *);
typedef void (*dpbtrf_t)(char *, int *, int *, double *, int *, int *);
typedef void (*dgbtrf_t)(int *, int *, int *, int *, double *, int *, int *, int *);

/* One planner's problem: sizes, index maps, stage buffers, workspace (all owned by
   Python).  Only int64, double and pointer fields, so no padding questions. */
typedef struct {
    int64_t nx, nnu, nvar, nq, bw, ab_rows, bwq, n3, m, nH_all, nJ_all, nobj;
    double *z, *nu_in;
    const int64_t *zx0, *zx1, *zx2, *nu_dst;
    eval_t eval;
    void *eval_buf;
    const double *g, *H, *c, *J, *obj, *gobj;
    int64_t ng;
    const int64_t *g_src, *g_dst, *gq_dst;
    int64_t nc;
    const int64_t *c_src, *c_dst, *free_q, *nu_pos;
    int64_t nH;
    const int64_t *H_src, *H_lin;
    const double *smooth_vals;
    int64_t nA;
    const int64_t *A_src, *A_lin1, *A_lin2, *diag_nu;
    int64_t nHq;
    const int64_t *Hq_src, *Hq_lin, *Hq_ja, *Hq_jb; /* H position, band position, J rows a, b */
    const double *smooth_band;
    dgbsv_t dgbsv;
    dgbtrs_t dgbtrs;
    dpbtrf_t dpbtrf;
    dgbtrf_t dgbtrf;
    double *F, *Ft, *G0, *cvec, *d, *qbase, *qwork, *Xt, *nut, *ferr;
} Problem;

/* One projection (see _Solve.project). */
typedef struct {
    double h, tol, reg, deadline;
    int64_t max_iter;
    double *lu;
    int *piv;
    /* outputs */
    int64_t ok, steps, has_lu;
} ProjCall;

/* One call: inputs, and what Newton reports. */
typedef struct {
    double h, tol, deadline, max_floor;
    int64_t max_iter, local;
    const double *lu_in;
    const int *piv_in;
    double *lu[2];
    int *piv[2];
    /* outputs */
    int64_t status, it, iterations, simplified, last_lu;
    double stat, cres;
    double floor_stat, floor_cres; /* NAN unless the convergence was accepted at the floor */
} Call;

enum { SOLVED = 0, SADDLE = 1, STALLED = 2, MAX_ITERATIONS = 3, TIME_LIMIT = 4,
       NO_SHIFT = 5, SINGULAR = 6, NO_DESCENT = 7, FLOOR = 8 };

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Python's max(a, b) and min(a, b), NaN cases included. */
static double pymax(double a, double b) { return b > a ? b : a; }
static double pymin(double a, double b) { return b < a ? b : a; }

/* max |a| as numpy computes it: NaN when any entry is NaN, 0 for none. */
static double amax(const double *a, int64_t n) {
    double r = 0.0;
    for (int64_t i = 0; i < n; i++) {
        double v = fabs(a[i]);
        if (isnan(v)) return NAN;
        if (v > r) r = v;
    }
    return r;
}

static void evaluate(const Problem *p, const double *X, const double *nu) {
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
    p->eval(p->eval_buf);
}

static void residual(const Problem *p, double *F) {
    memset(F, 0, sizeof(double) * p->nvar);
    for (int64_t i = 0; i < p->ng; i++) F[p->g_dst[i]] += p->g[p->g_src[i]];
    for (int64_t j = 0; j < p->nc; j++) F[p->c_dst[j]] += p->c[p->c_src[j]];
}

static void objective_gradient(const Problem *p, double *G0) {
    memset(G0, 0, sizeof(double) * p->nq);
    for (int64_t i = 0; i < p->ng; i++) G0[p->gq_dst[i]] += p->gobj[p->g_src[i]];
}

/* sum |c| over the imposed constraints, and sum of the stage objectives */
static double abs_constraints(const Problem *p) {
    double s = 0.0;
    for (int64_t j = 0; j < p->nc; j++) s += fabs(p->c[p->c_src[j]]);
    return s;
}

static double objective(const Problem *p) {
    double s = 0.0;
    for (int64_t i = 0; i < p->nobj; i++) s += p->obj[i];
    return s;
}

static void measures(const Problem *p, const double *F, const double *G0, double h,
                     double *stat, double *cres) {
    double a0 = amax(G0, p->nq), a1 = 0.0, af = 0.0;
    for (int64_t k = 0; k < p->nq; k++) {
        double fq = F[p->free_q[k]];
        double v = fabs(fq - G0[k]), w = fabs(fq);
        if (isnan(v) || isnan(a1)) a1 = NAN; else if (v > a1) a1 = v;
        if (isnan(w) || isnan(af)) af = NAN; else if (w > af) af = w;
    }
    double scale = pymax(pymax(a0, a1), h * h);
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

/* _Solve.roundoff_floor: the residuals that rounding alone can leave at the last
   evaluation (relative error eps in each stage input z: eps |H| |z| in the gradient,
   eps |J| |z| in the constraints). */
static void roundoff_floor(const Problem *p, const double *F, const double *G0, double h,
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
    double a0 = amax(G0, p->nq), a1 = 0.0, ae = 0.0;
    for (int64_t k = 0; k < p->nq; k++) {
        double v = fabs(F[p->free_q[k]] - G0[k]), w = fabs(p->ferr[p->free_q[k]]);
        if (isnan(v) || isnan(a1)) a1 = NAN; else if (v > a1) a1 = v;
        if (isnan(w) || isnan(ae)) ae = NAN; else if (w > ae) ae = w;
    }
    *fs = eps * ae / pymax(pymax(a0, a1), h * h);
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

/* _Solve.converged: 1 below the tolerance, or below the round-off floor where that is
   higher (then floor_stat, floor_cres say so); -1 below a floor above max_floor; 0
   otherwise. */
static int converged(const Problem *p, Call *call, const double *F, double stat, double cres) {
    double tol = call->tol, fs, fc;
    call->floor_stat = call->floor_cres = NAN;
    if (stat <= tol && cres <= tol) return 1;
    roundoff_floor(p, F, p->G0, call->h, &fs, &fc);
    if (stat <= pymax(tol, fs) && cres <= pymax(tol, fc)) {
        call->floor_stat = fs;
        call->floor_cres = fc;
        return fs <= call->max_floor && fc <= call->max_floor ? 1 : -1;
    }
    return 0;
}

/* The shift delta of the inertia test (see _Solve.convexified_hessian); -1 for none. */
static double convexified_hessian(const Problem *p, double delta_last, int only_zero) {
    int64_t m = p->m, rows = p->bwq + 1, len = rows * p->nq;
    double scale = pymax(amax(p->H, p->nH_all), 1e-300);
    double jm = amax(p->J, p->nJ_all);
    double rho = 1e4 * scale / pymax(jm * jm, 1e-300);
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
    const double delta_min = 1e-8;
    double delta = delta_last <= delta_min ? 0.0 : delta_last / 3;
    char uplo = 'L';
    int nq = (int)p->nq, kd = (int)p->bwq, ldab = (int)rows, info = 0;
    while (delta <= 1e6) {
        if (delta != 0.0)
            for (int64_t i = 0; i < len; i++) p->qwork[i] = p->qbase[i] + delta * p->smooth_band[i];
        else
            memcpy(p->qwork, p->qbase, sizeof(double) * len);
        p->dpbtrf(&uplo, &nq, &kd, p->qwork, &ldab, &info);
        if (info == 0) return delta;
        if (only_zero) return -1.0;
        delta = (delta_last <= delta_min && delta == 0.0) ? 1e-4 : pymax(delta, delta_min) * 8;
    }
    return -1.0;
}

/* The banded KKT matrix; hessian = 0 puts the smoothing metric in place of H. */
static void kkt(const Problem *p, double *ab, int hessian, double delta_q, double delta_nu) {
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

static int all_finite(const double *a, int64_t n) {
    for (int64_t i = 0; i < n; i++)
        if (!isfinite(a[i])) return 0;
    return 1;
}

/* d = solution of ab d = -F, factorising ab in place; 0 when singular or not finite. */
static int lin_solve(const Problem *p, double *ab, int *piv, const double *F) {
    int n = (int)p->nvar, kl = (int)p->bw, nrhs = 1, ldab = (int)p->ab_rows, info = 0;
    for (int64_t i = 0; i < p->nvar; i++) p->d[i] = -F[i];
    p->dgbsv(&n, &kl, &kl, &nrhs, ab, &ldab, piv, p->d, &n, &info);
    return info == 0 && all_finite(p->d, p->nvar);
}

static int back_solve(const Problem *p, const double *lu, const int *piv, const double *F) {
    char trans = 'N';
    int n = (int)p->nvar, kl = (int)p->bw, nrhs = 1, ldab = (int)p->ab_rows, info = 0;
    for (int64_t i = 0; i < p->nvar; i++) p->d[i] = -F[i];
    p->dgbtrs(&trans, &n, &kl, &kl, &nrhs, (double *)lu, &ldab, (int *)piv, p->d, &n, &info);
    return info == 0 && all_finite(p->d, p->nvar);
}

/* The struct sizes, checked against the Python declarations at load. */
void vi_sizes(int64_t *out) {
    out[0] = (int64_t)sizeof(Problem);
    out[1] = (int64_t)sizeof(Call);
    out[2] = (int64_t)sizeof(ProjCall);
}

/* _Solve.project, step for step: Gauss-Newton onto the constraints, chord variant. */
int64_t vi_project(const Problem *p, ProjCall *call, double *X, const double *nu0) {
    double hist[3] = {0.0, 0.0, 0.0}; /* the last three violations, newest last */
    int64_t count = 0;
    call->ok = call->steps = call->has_lu = 0;
    int n = (int)p->nvar, kl = (int)p->bw, nrhs = 1, ldab = (int)p->ab_rows, info = 0;
    char trans = 'N';
    for (int64_t k = 0; k < call->max_iter; k++) {
        if (now() > call->deadline) break;
        evaluate(p, X, nu0);
        for (int64_t j = 0; j < p->nc; j++) p->cvec[j] = p->c[p->c_src[j]];
        double camax = amax(p->cvec, p->nc), cmax = camax / call->h;
        if (cmax <= call->tol) { call->ok = 1; break; }
        hist[0] = hist[1]; hist[1] = hist[2]; hist[2] = cmax;
        count++;
        /* Not even halving over two steps: the linearisation is degenerate here. */
        if (!isfinite(cmax) || (count > 2 && cmax > 0.5 * hist[0])) break;
        int fresh = !call->has_lu || (count > 1 && cmax > 0.25 * hist[1]);
        if (fresh) {
            kkt(p, call->lu, 0, 0.0, call->reg);
            p->dgbtrf(&n, &n, &kl, &kl, call->lu, &ldab, call->piv, &info);
            if (info != 0) { call->has_lu = 0; break; }
            call->has_lu = 1;
        }
        memset(p->d, 0, sizeof(double) * p->nvar);
        for (int64_t j = 0; j < p->nc; j++) p->d[p->c_dst[j]] = -p->cvec[j];
        p->dgbtrs(&trans, &n, &kl, &kl, &nrhs, call->lu, &ldab, call->piv, p->d, &n, &info);
        if (info != 0 || !all_finite(p->d, p->nvar)) break;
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

/* _Solve.newton, step for step.  X (nx) and nu (nnu) are updated in place. */
int64_t vi_newton(const Problem *p, Call *call, double *X, double *nu) {
    const double tol = call->tol, h = call->h;
    double *F = p->F, *Ft = p->Ft;
    double hist[8]; /* the last six of max(stat, cres) */
    int64_t nhist = 0, local = call->local, it;
    int64_t last_lu = -1, next = 0;
    double pi = 0.0, delta = 0.0, stat = NAN, cres = NAN;
    call->iterations = 0;
    call->simplified = -1; /* no first step taken */
    evaluate(p, X, nu);
    residual(p, F);
    for (it = 0; it <= call->max_iter; it++) {
        objective_gradient(p, p->G0);
        measures(p, F, p->G0, h, &stat, &cres);
        call->stat = stat;
        call->cres = cres;
        call->it = it;
        int state = converged(p, call, F, stat, cres);
        if (state < 0) return call->status = FLOOR;
        if (state > 0) {
            if (convexified_hessian(p, 0.0, 1) == 0.0) {
                call->last_lu = last_lu;
                return call->status = SOLVED;
            }
            return call->status = SADDLE;
        }
        double e = pymax(stat, cres);
        if (nhist == 6) { memmove(hist, hist + 1, 5 * sizeof(double)); nhist = 5; }
        hist[nhist++] = e;
        if (nhist == 6) {
            double lo = hist[1];
            for (int k = 2; k < 6; k++) lo = pymin(lo, hist[k]);
            if (lo > 0.5 * hist[0] && hist[5] <= 1e3 * tol) return call->status = STALLED;
        }
        if (it == call->max_iter) return call->status = MAX_ITERATIONS;
        if (now() > call->deadline) return call->status = TIME_LIMIT;
        if (!local) {
            delta = convexified_hessian(p, delta, 0);
            if (delta < 0) return call->status = NO_SHIFT;
        }
        int ok = 0;
        if (call->lu_in && it == 0) {
            ok = back_solve(p, call->lu_in, call->piv_in, F);
            call->simplified = ok;
        }
        if (!ok) {
            double dnu_reg = 0.0;
            if (next == last_lu) next = 1 - next;
            for (int k = 0; k < 4; k++) {
                kkt(p, call->lu[next], 1, delta, dnu_reg);
                ok = lin_solve(p, call->lu[next], call->piv[next], F);
                if (ok) break;
                dnu_reg = dnu_reg == 0.0 ? 1e-12 : dnu_reg * 1e3;
            }
            if (!ok) return call->status = SINGULAR;
            /* Factors of the unmodified KKT matrix serve the next warm re-plan. */
            last_lu = (delta == 0.0 && dnu_reg == 0.0) ? next : -1;
        }
        const double *d = p->d;
        double f0 = objective(p), c1 = abs_constraints(p);
        double nmax = 0.0;
        for (int64_t j = 0; j < p->nnu; j++) {
            double v = fabs(nu[j] + d[p->nu_pos[j]]);
            if (isnan(v) || isnan(nmax)) nmax = NAN; else if (v > nmax) nmax = v;
        }
        pi = pymax(pi, 2.0 * nmax);
        double phi0 = f0 + pi * c1, gd = 0.0, F2 = 0.0, Ft2 = 0.0;
        for (int64_t k = 0; k < p->nq; k++) gd += p->G0[k] * d[p->free_q[k]];
        double dphi = gd - pi * c1;
        for (int64_t i = 0; i < p->nvar; i++) F2 += F[i] * F[i];
        double alpha = 1.0;
        int accepted = 0;
        for (int k = 0; k < 40; k++) {
            for (int64_t i = 0; i < p->nx; i++) p->Xt[i] = X[i] + alpha * d[p->free_q[i]];
            for (int64_t j = 0; j < p->nnu; j++) p->nut[j] = nu[j] + alpha * d[p->nu_pos[j]];
            evaluate(p, p->Xt, p->nut);
            residual(p, Ft);
            Ft2 = 0.0;
            for (int64_t i = 0; i < p->nvar; i++) Ft2 += Ft[i] * Ft[i];
            if (!isfinite(Ft2)) { alpha *= 0.5; continue; }
            if (Ft2 <= (1 - 1e-4 * alpha) * F2) { accepted = 1; break; }
            double phit = objective(p) + pi * abs_constraints(p);
            if (phit <= phi0 + 1e-4 * alpha * pymin(dphi, 0.0)) { accepted = 1; break; }
            alpha *= 0.5;
        }
        call->iterations++;
        local = accepted && alpha == 1.0 && delta == 0.0 && Ft2 <= 0.1 * F2;
        if (!accepted) {
            if (stat <= 1e3 * tol && cres <= 1e3 * tol) return call->status = STALLED;
            return call->status = NO_DESCENT;
        }
        memcpy(X, p->Xt, sizeof(double) * p->nx);
        memcpy(nu, p->nut, sizeof(double) * p->nnu);
        double *tmp = F; F = Ft; Ft = tmp;
    }
    return call->status = MAX_ITERATIONS;
}
"""

#: No fused multiply-adds (gcc's default on aarch64): the loop's arithmetic stays that
#: of numpy, which never fuses.
CFLAGS = ("-ffp-contract=off",)

#: False: every planner runs the numpy loop (the reference the tests compare with).
ENABLED = True

# Status codes of vi_newton.
SOLVED, SADDLE, STALLED, MAX_ITERATIONS, TIME_LIMIT, NO_SHIFT, SINGULAR, NO_DESCENT, FLOOR = range(9)

_I64, _F64, _PTR = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p

_PROBLEM_FIELDS = (
    [(k, _I64) for k in ("nx", "nnu", "nvar", "nq", "bw", "ab_rows", "bwq", "n3", "m", "nH_all", "nJ_all", "nobj")]
    + [(k, _PTR) for k in ("z", "nu_in", "zx0", "zx1", "zx2", "nu_dst", "eval", "eval_buf",
                           "g", "H", "c", "J", "obj", "gobj")]
    + [("ng", _I64)] + [(k, _PTR) for k in ("g_src", "g_dst", "gq_dst")]
    + [("nc", _I64)] + [(k, _PTR) for k in ("c_src", "c_dst", "free_q", "nu_pos")]
    + [("nH", _I64)] + [(k, _PTR) for k in ("H_src", "H_lin", "smooth_vals")]
    + [("nA", _I64)] + [(k, _PTR) for k in ("A_src", "A_lin1", "A_lin2", "diag_nu")]
    + [("nHq", _I64)] + [(k, _PTR) for k in ("Hq_src", "Hq_lin", "Hq_ja", "Hq_jb", "smooth_band")]
    + [(k, _PTR) for k in ("dgbsv", "dgbtrs", "dpbtrf", "dgbtrf")]
    + [(k, _PTR) for k in ("F", "Ft", "G0", "cvec", "d", "qbase", "qwork", "Xt", "nut", "ferr")]
)


class _Problem(ctypes.Structure):
    _fields_ = _PROBLEM_FIELDS


class _Call(ctypes.Structure):
    _fields_ = [
        ("h", _F64), ("tol", _F64), ("deadline", _F64), ("max_floor", _F64), ("max_iter", _I64), ("local", _I64),
        ("lu_in", _PTR), ("piv_in", _PTR), ("lu", _PTR * 2), ("piv", _PTR * 2),
        ("status", _I64), ("it", _I64), ("iterations", _I64), ("simplified", _I64), ("last_lu", _I64),
        ("stat", _F64), ("cres", _F64), ("floor_stat", _F64), ("floor_cres", _F64),
    ]


class _ProjCall(ctypes.Structure):
    _fields_ = [
        ("h", _F64), ("tol", _F64), ("reg", _F64), ("deadline", _F64), ("max_iter", _I64),
        ("lu", _PTR), ("piv", _PTR), ("ok", _I64), ("steps", _I64), ("has_lu", _I64),
    ]


def _capsule_pointer(capsule) -> int:
    get_name = ctypes.pythonapi.PyCapsule_GetName
    get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
    get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
    get_pointer.restype, get_pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    return get_pointer(capsule, get_name(capsule))


def _loaded_library(prefix: str) -> str:
    """Path of the loaded shared library whose file name starts with ``prefix``."""
    with open("/proc/self/maps") as maps:
        for line in maps:
            fields = line.split()
            if len(fields) >= 6 and os.path.basename(fields[-1]).startswith(prefix):
                return fields[-1]
    raise OSError(f"{prefix} is not loaded in this process")


class _Library:
    """The compiled kernel and the C entry points it calls (or why there is none)."""

    def __init__(self):
        self.newton = self.project = None
        self.note = ""
        try:
            path, note = compile_source("vi_newton", SOURCE.encode(), CFLAGS)
            if path is None:
                self.note = note
                return
            lib = ctypes.CDLL(str(path))
            fn = lib.vi_newton
            fn.restype = _I64
            fn.argtypes = [ctypes.POINTER(_Problem), ctypes.POINTER(_Call), _PTR, _PTR]
            proj = lib.vi_project
            proj.restype = _I64
            proj.argtypes = [ctypes.POINTER(_Problem), ctypes.POINTER(_ProjCall), _PTR, _PTR]
            sizes = (ctypes.c_int64 * 3)()
            lib.vi_sizes(sizes)
            expected = (ctypes.sizeof(_Problem), ctypes.sizeof(_Call), ctypes.sizeof(_ProjCall))
            if tuple(sizes) != expected:
                raise OSError(f"structs of the C source {tuple(sizes)} and of this module {expected} differ")
            from scipy.linalg import cython_lapack

            self.lapack = {k: _capsule_pointer(cython_lapack.__pyx_capi__[k])
                           for k in ("dgbsv", "dgbtrs", "dpbtrf", "dgbtrf")}
            # The evaluation entry point of CasADi's function buffer (what
            # ``Function.buffer()`` calls), from the libcasadi this process has loaded:
            # the wheel ships two identical copies, and loading the other would put a
            # second CasADi into the process.
            casadi_lib = ctypes.CDLL(_loaded_library("libcasadi.so"))
            self.eval = ctypes.cast(casadi_lib["_ZN6casadi21_function_buffer_evalEPv"], _PTR).value
            self.newton, self.project = fn, proj
            self.note = note
        except (OSError, AttributeError, KeyError, IndexError) as exc:
            self.newton = self.project = None
            self.note = f"numpy Newton loop (kernel unavailable: {exc})"


_LIB: _Library | None = None


def library() -> _Library:
    global _LIB
    if _LIB is None:
        _LIB = _Library()
    return _LIB


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class NewtonKernel:
    """The compiled Newton loop bound to one planner's stage buffers and index maps."""

    def __init__(self, planner, lib: _Library):
        p = planner
        sb = p._stage_eval
        S, n, m, B = p._S, p._n, p._m, p._copies
        Sc = p._chain_stages
        n3 = 3 * n
        # (No reference back to the planner, which holds this kernel: without a cycle a
        # planner is freed as soon as it is dropped, not at the next full collection.)
        self.lib = lib
        keep = []  # every array the C side points at

        def arr(a, dtype=np.float64):
            a = np.ascontiguousarray(a, dtype=dtype)
            keep.append(a)
            return a

        zi = np.arange(sb.z.size).reshape(B, Sc, 3, n)
        zx0 = arr(zi[:, 2:, 0].ravel(), np.int64)
        zx1 = arr(zi[:, 1 : Sc - 1, 1].ravel(), np.int64)
        zx2 = arr(zi[:, : Sc - 2, 2].ravel(), np.int64)
        nx = zx0.size
        nnu = len(p._nu_pos)
        nu_dst = None if p._all_active else arr(np.flatnonzero(p._mc.ravel()), np.int64)
        g_src = arr(np.flatnonzero(p._mg), np.int64)
        c_src = arr(np.flatnonzero(p._mc) if m else np.zeros(0), np.int64)
        J_raw = np.arange(S * n3 * m).reshape(S, n3, m)
        A_src = arr(J_raw.transpose(0, 2, 1)[p._mA], np.int64)
        nH, nA = len(p._iH), len(A_src)
        lin = p._lin
        rows_q = p._bwq + 1
        # _linq is the C-order (bwq + 1, nq) position; LAPACK wants Fortran order.
        lq = np.asarray(p._linq)
        Hq_lin = arr((lq // p._nq) + (lq % p._nq) * rows_q, np.int64)
        smooth_band = arr(np.asfortranarray(p._smooth_band).ravel(order="F"))
        # Rows a, b of the stage Jacobian (raw layout (S, 3n, m)) for each inertia-test
        # entry (s, a, b) of H: J_s^T J_s without divisions in the loop.
        s_, ab_ = np.divmod(np.asarray(p._iHq), n3 * n3)
        a_, b_ = np.divmod(ab_, n3)
        Hq_ja = arr((s_ * n3 + a_) * m, np.int64)
        Hq_jb = arr((s_ * n3 + b_) * m, np.int64)
        self.F, self.Ft = arr(np.zeros(p._nvar)), arr(np.zeros(p._nvar))
        self.G0, self.d = arr(np.zeros(p._nq)), arr(np.zeros(p._nvar))
        work = {k: arr(np.zeros(sz)) for k, sz in (
            ("cvec", max(nnu, 1)), ("qbase", rows_q * p._nq), ("qwork", rows_q * p._nq),
            ("Xt", nx), ("nut", max(nnu, 1)), ("ferr", p._nvar))}
        shared = dict(
            nx=nx, nnu=nnu, nvar=p._nvar, nq=p._nq, bw=p._bw, ab_rows=p._ab_rows, bwq=p._bwq, n3=n3, m=m,
            zx0=_ptr(zx0), zx1=_ptr(zx1), zx2=_ptr(zx2), nu_dst=_ptr(nu_dst) if nu_dst is not None else None,
            eval=lib.eval,
            ng=len(g_src), g_src=_ptr(g_src), g_dst=_ptr(arr(p._gz_m, np.int64)), gq_dst=_ptr(arr(p._gzq_m, np.int64)),
            nc=len(c_src), c_src=_ptr(c_src), c_dst=_ptr(arr(p._gn_m if m else np.zeros(0), np.int64)),
            free_q=_ptr(arr(p._free_q, np.int64)), nu_pos=_ptr(arr(p._nu_pos, np.int64)),
            nH=nH, H_src=_ptr(arr(p._iH, np.int64)), H_lin=_ptr(arr(lin[:nH], np.int64)),
            smooth_vals=_ptr(arr(p._smooth_vals)),
            nA=nA, A_src=_ptr(A_src), A_lin1=_ptr(arr(lin[nH : nH + nA], np.int64)),
            A_lin2=_ptr(arr(lin[nH + nA :], np.int64)), diag_nu=_ptr(arr(p._diag_nu, np.int64)),
            nHq=len(p._iHq), Hq_src=_ptr(arr(p._iHq, np.int64)), Hq_lin=_ptr(Hq_lin),
            Hq_ja=_ptr(Hq_ja), Hq_jb=_ptr(Hq_jb), smooth_band=_ptr(smooth_band),
            dgbsv=lib.lapack["dgbsv"], dgbtrs=lib.lapack["dgbtrs"], dpbtrf=lib.lapack["dpbtrf"],
            dgbtrf=lib.lapack["dgbtrf"],
            F=_ptr(self.F), Ft=_ptr(self.Ft), G0=_ptr(self.G0), d=_ptr(self.d),
            **{k: _ptr(v) for k, v in work.items()},
        )

        def buffer(sb):
            return dict(z=_ptr(sb.z), nu_in=_ptr(sb.nu), eval_buf=_capsule_pointer(sb.buf._self()))

        out = sb.out  # grad, hess, c, jac_c, obj, grad_obj, u
        prob = _Problem(
            nH_all=out[1].size, nJ_all=out[3].size, nobj=out[4].size, **buffer(sb),
            g=_ptr(out[0]), H=_ptr(out[1]), c=_ptr(out[2]), J=_ptr(out[3]), obj=_ptr(out[4]), gobj=_ptr(out[5]),
            **shared)
        sb1 = p._stage1_eval
        out1 = sb1.out  # c, jac_c, obj, grad_obj: what the projection uses
        prob1 = _Problem(
            nH_all=0, nJ_all=out1[1].size, nobj=out1[2].size, **buffer(sb1),
            c=_ptr(out1[0]), J=_ptr(out1[1]), obj=_ptr(out1[2]), gobj=_ptr(out1[3]), **shared)
        self._prob1 = prob1
        # Band buffers of the Newton loop: (LU band, LAPACK pivots), see run().
        self._bands = [(np.zeros((p._ab_rows, p._nvar), order="F"), np.zeros(p._nvar, dtype=np.int32))
                       for _ in range(3)]
        self._nu0 = arr(np.zeros(max(nnu, 1)))
        self._keep = keep
        self._prob = prob
        self._nx, self._nnu = nx, nnu

    def run(self, ctx, X, nu, max_iter, local, lu, max_floor):
        """Newton from (X, nu) for ``ctx``: (code, X, nu, it, iterations, simplified,
        LU factors of the last unmodified KKT matrix or None, (stat, cres), the round-off
        floors a convergence was accepted at or None)."""
        p = ctx.p
        p._stage_eval.prepare(ctx)
        X = np.array(X, dtype=np.float64)  # updated in place by the kernel
        nu = np.array(nu, dtype=np.float64)
        if X.shape != (self._nx,) or nu.shape != (self._nnu,):  # (C would run out of bounds)
            raise ValueError(f"nodes {X.shape} and multipliers {nu.shape}: expected ({self._nx},), ({self._nnu},)")
        # Two of the three band buffers, reused (fresh megabyte arrays at N = 1000 cost
        # their page faults at every solve), but never the one whose factors the planner
        # keeps for its next warm re-plan (they are also the ``lu`` given here, if any):
        # a solve that fails must leave them intact.
        kept = p._kept_factors()
        held = [f[0] for f in (kept, lu) if f is not None]
        lus = [b for b in self._bands if not any(b[0] is a for a in held)][:2]
        # (An infinite deadline is fine: the C side compares, now() > inf is false.)
        call = _Call(h=ctx.h, tol=p.options.tolerance, deadline=ctx.deadline, max_floor=max_floor,
                     max_iter=max_iter, local=int(bool(local)))
        if lu is not None:
            # Factors as scipy keeps them: pivots 0-based, LAPACK's are 1-based.
            # (Both kept in locals: the C side only has their addresses.)
            lu_in, piv_in = np.asfortranarray(lu[0], dtype=np.float64), np.ascontiguousarray(lu[1], dtype=np.int32) + 1
            call.lu_in, call.piv_in = _ptr(lu_in), _ptr(piv_in)
        for k in range(2):
            call.lu[k], call.piv[k] = _ptr(lus[k][0]), _ptr(lus[k][1])
        self.lib.newton(ctypes.byref(self._prob), ctypes.byref(call), _ptr(X), _ptr(nu if nu.size else self._nu0))
        factors = None
        if call.status == SOLVED and call.last_lu >= 0:
            band, piv = lus[call.last_lu]
            factors = (band, piv - 1)  # (scipy's 0-based pivots)
        simplified = None if call.simplified < 0 else bool(call.simplified)
        floor = None if np.isnan(call.floor_stat) else (call.floor_stat, call.floor_cres)
        return (call.status, X, nu, call.it, call.iterations, simplified, factors, (call.stat, call.cres),
                floor if call.status in (SOLVED, FLOOR) else None)

    def project(self, ctx, X, max_iter, tol, reg):
        """:meth:`_Solve.project` from X for ``ctx``: (X, converged, steps, LU factors of
        the last factorisation or None)."""
        p = ctx.p
        p._stage1_eval.prepare(ctx)
        X = np.array(X, dtype=np.float64)
        if X.shape != (self._nx,):
            raise ValueError(f"nodes {X.shape}: expected ({self._nx},)")
        lu = np.empty((p._ab_rows, p._nvar), order="F")
        piv = np.empty(p._nvar, dtype=np.int32)
        call = _ProjCall(h=ctx.h, tol=tol, reg=reg, deadline=ctx.deadline, max_iter=max_iter, lu=_ptr(lu),
                         piv=_ptr(piv))
        self.lib.project(ctypes.byref(self._prob1), ctypes.byref(call), _ptr(X), _ptr(self._nu0))
        return X, bool(call.ok), call.steps, ((lu, piv - 1) if call.has_lu else None)  # (0-based, as scipy)
