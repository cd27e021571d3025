/* The primal-dual interior point of vi_planner's numpy reference
   (vi_planner/core/interior_point.py: InteriorPoint.solve), step for step, in C.

   The same barrier KKT system on the planner's band (stage Hessian blocks
   H + sum z grad^2 g + J^T diag(z/s) J, gradient g + J^T (z + (mu + z g)/s)), inertia
   test, fraction to the boundary, merit, filter and second-order corrections, and the
   same barrier updates.  Sums and dot products add in another order than numpy's, so
   the iterates agree to round-off, not bit for bit (the tests compare the two loops).

   Rows: the R rows a request imposes of the Rg rows of the generated stage functions
   (bounds, circles, polygons, a CasADi distance field, a path constraint; the others
   are left out, and a group of rows without an imposed one is not evaluated) and the nf
   rows of a numerically evaluated distance field (vi_fieldrows_t).  Rows
   not imposed at a stage (mask 0) carry g = -1, J = 0, s = 1, z = 0, where every sum and
   step bound below is unchanged by them. */
#include "kernel_internal.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define TAU 0.99
#define MU_INITIAL 1e-1
#define KAPPA 10.0
#define MU_FACTOR 0.2
#define MU_POWER 1.5
#define SOC_STEPS 4
#define SOC_KAPPA 0.99
#define FILTER_GAMMA 1e-5
#define FILTER_THETA_MAX 1e4
#define FILTER_THETA_MIN 1e-4
#define CENTRING 10.0
#define SLACK_FLOOR 1e-2
#define LINE_SEARCH_STEPS 30
#define CONVEXIFY_MAX 1e8 /* the largest shift of the inertia test (Newton's is 1e6) */
#define PROGRESS 0.9      /* the adaptive barrier's fallback: no error below PROGRESS x best ... */
#define STALL 3           /* ... for STALL iterations in a row */
#define SAFEGUARD 100.0   /* its mu is at least max(stationarity, constraints, |g + s|) / SAFEGUARD */

/* IPCall.barrier: the strategy the solve ended with */
enum { BARRIER_MONOTONE = 0, BARRIER_ADAPTIVE = 1, BARRIER_STALLED = 2 };

/* Rows at one point: g (S, Rt), J (S, Rt, n3), Hessian of z . g (S, n3, n3). */
typedef struct {
    double *g, *J, *H;
} Rows;

/* The measures of a point (InteriorPoint.measures). */
typedef struct {
    double stat, cres, rp, viol, cerr, sz;
} Measures;

typedef struct {
    const Problem *p; /* live stage buffers: the last evaluation */
    Problem cur;      /* the same problem on copies of the current point's stage outputs */
    const IPProblem *ip;
    int64_t S, Rt, n3, nx, nnu, nvar, nq;
    double h, h4, floor, mu, mu_s; /* h4: h^4 sigma, the barrier's scale; floor: h^2 sigma */
    const double *mask;
    /* rows work: the generated functions' outputs of one stage (the groups' rows in
       their order, a group's Hessian), the field's outputs */
    const double **rarg;
    double **rres, *rw, *rg, *rJ, *rz, *rH, *fg, *fJ, *fH, *fmult;
    long long *riw;
    int64_t *jbase, *jstride; /* imposed row r: its Jacobian entries at rJ[jbase + a * jstride] */
    Rows rows_cur, rows_try;
    double *gl;  /* (S, n3) stage gradients with the inequality forces */
    double *G0;  /* (nq) objective gradient */
    /* the current point and its step */
    double *X, *nu, *s, *z, *Fcur;
    Measures mcur;
    double *dq, *dnu, *ds, *dz, *dst, *dg, *w;
    double *sdq, *sdnu, *sds, *sdz; /* the Newton step, kept through the corrections */
    /* the trial point */
    double *Xt, *nut, *st, *zt, *Ftry;
    Measures mtry;
    /* line search */
    double E0, phi0, f0, dphi, dbar, infeas, pi, theta_max;
    int f_type;
    double *filt_t, *filt_b;
    int64_t nfilt;
    int64_t evaluations; /* trial points evaluated */
    /* second-order corrections */
    double *csoc, *rsoc, *rhs;
    double *target; /* the rows' complementarity targets of the adaptive barrier's corrector */
    double *d0;     /* the barrier step, kept while the predictor's back-solve uses p->d */
    double *ab;
    int *piv;
} Ctx;

static void rows_eval(Ctx *c, const double *zm, Rows *out) {
    const Problem *p = c->p;
    const IPProblem *ip = c->ip;
    int64_t S = c->S, Rt = c->Rt, R = ip->R, Rg = ip->Rg, n3 = c->n3, nf = ip->nf;
    const double *mask = c->mask;
    const int64_t *pos = ip->rpos;
    if (R == 0) memset(out->H, 0, sizeof(double) * S * n3 * n3); /* (no generated rows) */
    else memset(c->rz, 0, sizeof(double) * Rg);
    for (int64_t s = 0; s < S && R > 0; s++) {
        for (int64_t r = 0; r < R; r++) c->rz[pos[r]] = zm[s * Rt + r]; /* (the other rows': 0) */
        double *H = out->H + s * n3 * n3;
        c->rarg[0] = p->z + s * n3;
        c->rarg[1] = &c->h;
        c->rarg[2] = ip->where + 3 * s;
        c->rarg[3] = ip->params + s * ip->np;
        for (int64_t k = 0; k < ip->ngroups; k++) {
            int64_t g = ip->groups[k], at = ip->gstart[g];
            c->rarg[4] = c->rz + at;
            c->rres[0] = c->rg + at;
            c->rres[1] = c->rJ + n3 * at;
            c->rres[2] = k == 0 ? H : c->rH; /* (the first group's Hessian in place, the others added) */
            ip->gfn[g](c->rarg, c->rres, c->riw, c->rw, 0);
            if (k > 0)
                for (int64_t a = 0; a < n3 * n3; a++) H[a] += c->rH[a];
        }
        for (int64_t r = 0; r < R; r++) {
            double m = mask[s * Rt + r];
            out->g[s * Rt + r] = c->rg[pos[r]] * m - (1.0 - m);
            double *Jr = out->J + (s * Rt + r) * n3;
            const double *Jg = c->rJ + c->jbase[r]; /* (the row's group's Jacobian, column-major) */
            for (int64_t a = 0; a < n3; a++) Jr[a] = Jg[a * c->jstride[r]] * m;
        }
    }
    if (nf) {
        for (int64_t s = 0; s < S; s++)
            for (int64_t j = 0; j < nf; j++) c->fmult[s * nf + j] = zm[s * Rt + R + j];
        ip->field_rows(ip->field, S, p->z, c->fmult, c->fg, c->fJ, c->fH);
        for (int64_t s = 0; s < S; s++) {
            for (int64_t j = 0; j < nf; j++) {
                double m = mask[s * Rt + R + j];
                out->g[s * Rt + R + j] = c->fg[s * nf + j] * m - (1.0 - m);
                double *Jr = out->J + (s * Rt + R + j) * n3;
                const double *Jf = c->fJ + (s * nf + j) * n3;
                for (int64_t a = 0; a < n3; a++) Jr[a] = Jf[a] * m;
            }
            double *H = out->H + s * n3 * n3;
            const double *Hf = c->fH + s * n3 * n3;
            for (int64_t k = 0; k < n3 * n3; k++) H[k] += Hf[k];
        }
    }
}

/* out (S, n3) = base + sum_r v[s, r] J[s, r, :] */
static void add_JTv(const Ctx *c, const double *base, const double *J, const double *v, double *out) {
    int64_t S = c->S, Rt = c->Rt, n3 = c->n3;
    for (int64_t s = 0; s < S; s++) {
        double *o = out + s * n3;
        for (int64_t a = 0; a < n3; a++) o[a] = base[s * n3 + a];
        for (int64_t r = 0; r < Rt; r++) {
            double vr = v[s * Rt + r];
            if (vr == 0.0) continue;
            const double *Jr = J + (s * Rt + r) * n3;
            for (int64_t a = 0; a < n3; a++) o[a] += vr * Jr[a];
        }
    }
}

/* The stages' steps of (q_k-1, q_k, q_k+1) for the free nodes' step dq, then J of it. */
static void row_steps(const Ctx *c, const double *J, const double *dq, double *dg) {
    const Problem *p = c->p;
    int64_t S = c->S, Rt = c->Rt, n3 = c->n3;
    double *dst = c->dst;
    memset(dst, 0, sizeof(double) * S * n3);
    for (int64_t i = 0; i < c->nx; i++) {
        dst[p->zx0[i]] = dq[i];
        dst[p->zx1[i]] = dq[i];
        dst[p->zx2[i]] = dq[i];
    }
    for (int64_t s = 0; s < S; s++)
        for (int64_t r = 0; r < Rt; r++) {
            const double *Jr = J + (s * Rt + r) * n3;
            double v = 0.0;
            for (int64_t a = 0; a < n3; a++) v += Jr[a] * dst[s * n3 + a];
            dg[s * Rt + r] = v;
        }
}

/* InteriorPoint.measures of the point whose stage evaluation is q and rows rw. */
static void measures(Ctx *c, const Problem *q, const Rows *rw, const double *s, const double *z, double *F,
                     Measures *out) {
    int64_t n = c->S * c->Rt;
    add_JTv(c, q->g, rw->J, z, c->gl);
    Problem t = *q;
    t.g = c->gl;
    vi_residual(&t, F);
    vi_objective_gradient(q, c->G0);
    vi_measures(&t, F, c->G0, c->h, c->floor, &out->stat, &out->cres);
    double rp = 0.0, viol = 0.0, cerr = 0.0, sz = 0.0;
    for (int64_t i = 0; i < n; i++) {
        double v = fabs(rw->g[i] + s[i]);
        if (isnan(v) || isnan(rp)) rp = NAN; else if (v > rp) rp = v;
        double g = rw->g[i];
        if (isnan(g) || isnan(viol)) viol = NAN; else if (g > viol) viol = g;
        if (c->mask[i] == 0.0) continue;
        double q2 = s[i] * z[i] / c->h4;
        double e = fabs(q2 - c->mu), a = fabs(q2);
        if (isnan(e) || isnan(cerr)) cerr = NAN; else if (e > cerr) cerr = e;
        if (isnan(a) || isnan(sz)) sz = NAN; else if (a > sz) sz = a;
    }
    out->rp = rp;
    out->viol = viol;
    out->cerr = cerr;
    out->sz = sz;
}

/* |F|^2 + |g + s|^2 + |s z - mu_s|^2 (imposed rows) */
static double norm2(const Ctx *c, const double *F, const Rows *rw, const double *s, const double *z) {
    double a = 0.0, b = 0.0, d = 0.0;
    for (int64_t i = 0; i < c->nvar; i++) a += F[i] * F[i];
    for (int64_t i = 0; i < c->S * c->Rt; i++) {
        double r = rw->g[i] + s[i];
        b += r * r;
        if (c->mask[i] != 0.0) {
            double e = s[i] * z[i] - c->mu_s;
            d += e * e;
        }
    }
    return a + b + d;
}

/* Largest alpha in (0, 1] with v + alpha dv >= (1 - tau) v on the imposed rows. */
static double max_step_tau(const Ctx *c, const double *v, const double *dv, double tau) {
    double lo = 0.0;
    for (int64_t i = 0; i < c->S * c->Rt; i++) {
        if (c->mask[i] == 0.0) continue;
        double r = dv[i] / v[i];
        if (isnan(r)) return NAN;
        if (r < lo) lo = r;
    }
    return lo >= -tau ? 1.0 : -tau / lo;
}

static double max_step(const Ctx *c, const double *v, const double *dv) { return max_step_tau(c, v, dv, TAU); }

/* max |s z / h4 - mu| over the imposed rows (NaN when any term is). */
static double complementarity_error(const Ctx *c, double mu) {
    double cerr = 0.0;
    for (int64_t i = 0; i < c->S * c->Rt; i++) {
        if (c->mask[i] == 0.0) continue;
        double e = fabs(c->s[i] * c->z[i] / c->h4 - mu);
        if (isnan(e) || isnan(cerr)) cerr = NAN; else if (e > cerr) cerr = e;
    }
    return cerr;
}

/* InteriorPoint.corrected_mu: Mehrotra's predictor on the factorisation in c->ab, for
   the step problem whose gradient base is c->cur.g.  Sets *mu and c->target (the
   corrector's per-row targets, solver scale); 0 when the affine step cannot be taken. */
static int corrected_mu(Ctx *c, const Problem *step, double mu_min, double floor, double *mu) {
    const Problem *p = c->p;
    const Rows *rc = &c->rows_cur;
    int64_t n = c->S * c->Rt;
    const double *s = c->s, *z = c->z, *g = rc->g, *mask = c->mask;
    double *ds = c->ds, *dz = c->dz;
    for (int64_t i = 0; i < n; i++) c->w[i] = mask[i] != 0.0 ? z[i] + z[i] * g[i] / s[i] : 0.0;
    add_JTv(c, c->cur.g, rc->J, c->w, c->gl);
    Problem t = *step;
    t.g = c->gl;
    vi_residual(&t, c->rhs);
    if (!vi_back_solve(p, c->ab, c->piv, c->rhs)) return 0;
    for (int64_t i = 0; i < c->nx; i++) c->dq[i] = p->d[p->free_q[i]];
    row_steps(c, rc->J, c->dq, c->dg);
    for (int64_t i = 0; i < n; i++) {
        ds[i] = mask[i] != 0.0 ? -(g[i] + s[i]) - c->dg[i] : 0.0;
        dz[i] = mask[i] != 0.0 ? -z[i] - z[i] * ds[i] / s[i] : 0.0;
    }
    double a_p = max_step_tau(c, s, ds, 1.0), a_d = max_step_tau(c, z, dz, 1.0);
    double sum = 0.0, sum_aff = 0.0;
    int64_t count = 0;
    for (int64_t i = 0; i < n; i++) {
        if (mask[i] == 0.0) continue;
        sum += s[i] * z[i];
        sum_aff += (s[i] + a_p * ds[i]) * (z[i] + a_d * dz[i]);
        count++;
    }
    double mu_avg = sum / (double)count / c->h4, mu_aff = sum_aff / (double)count / c->h4;
    double ratio = mu_aff / mu_avg;
    if (!isfinite(ratio)) return 0;
    *mu = vi_pymax(mu_min, vi_pymin(mu_avg, vi_pymax(vi_pymin(1.0, ratio * ratio * ratio) * mu_avg, floor)));
    double mu_s = *mu * c->h4;
    for (int64_t i = 0; i < n; i++) c->target[i] = mask[i] != 0.0 ? mu_s - ds[i] * dz[i] : 0.0;
    return 1;
}

/* The barrier objective sum obj - mu_s sum log s, and sum |c| + sum |g + s|, of q. */
static double barrier(const Ctx *c, const Problem *q, const double *s) {
    double l = 0.0;
    for (int64_t i = 0; i < c->S * c->Rt; i++) l += log(s[i]);
    return vi_objective(q) - c->mu_s * l;
}

static double infeasibility(const Ctx *c, const Problem *q, const Rows *rw, const double *s) {
    double a = 0.0;
    for (int64_t i = 0; i < c->S * c->Rt; i++) a += fabs(rw->g[i] + s[i]);
    return vi_abs_constraints(q) + a;
}

/* The point a along the step (dq, dnu, ds, dz), its evaluation into the live buffers
   and rows_try, and whether it is accepted (see InteriorPoint.solve's trial); alpha is
   the line search's step, *theta the point's infeasibility. */
static int trial(Ctx *c, double a, const double *dq, const double *dnu, const double *ds, const double *dz,
                 double a_z, double alpha, double *theta) {
    int64_t n = c->S * c->Rt;
    for (int64_t i = 0; i < c->nx; i++) c->Xt[i] = c->X[i] + a * dq[i];
    for (int64_t j = 0; j < c->nnu; j++) c->nut[j] = c->nu[j] + a * dnu[j];
    double az = vi_pymin(a, a_z);
    for (int64_t i = 0; i < n; i++) {
        c->st[i] = c->s[i] + a * ds[i];
        c->zt[i] = c->mask[i] != 0.0 ? vi_pymax(c->z[i] + az * dz[i], 1e-300) : 0.0;
    }
    vi_evaluate(c->p, c->Xt, c->nut);
    rows_eval(c, c->zt, &c->rows_try);
    c->evaluations++;
    measures(c, c->p, &c->rows_try, c->st, c->zt, c->Ftry, &c->mtry);
    double Et = norm2(c, c->Ftry, &c->rows_try, c->st, c->zt);
    *theta = INFINITY;
    if (!isfinite(Et)) return 0;
    double th = infeasibility(c, c->p, &c->rows_try, c->st);
    *theta = th;
    int ok = Et <= (1 - 1e-4 * alpha) * c->E0;
    double bar = barrier(c, c->p, c->st);
    if (!ok) ok = bar + c->pi * th <= c->phi0 + 1e-4 * alpha * vi_pymin(c->dphi, 0.0);
    if (!ok && th <= c->theta_max) {
        int taken = 1;
        for (int64_t k = 0; k < c->nfilt; k++)
            if (!(th < c->filt_t[k] || bar < c->filt_b[k])) { taken = 0; break; }
        if (taken) {
            if (c->f_type)
                ok = bar <= c->f0 + 1e-4 * alpha * c->dbar;
            else
                ok = th <= (1 - FILTER_GAMMA) * c->infeas || bar <= c->f0 - FILTER_GAMMA * c->infeas;
        }
    }
    return ok;
}

/* InteriorPoint.second_order_correction: the rejected first trial (in the live buffers,
   rows_try, st) at step alpha with infeasibility theta. */
static int second_order_correction(Ctx *c, double alpha, double theta) {
    const double alpha_ls = alpha; /* the trials' merit tests use the line search's step */
    const Problem *p = c->p;
    const Problem *cur = &c->cur;
    int64_t n = c->S * c->Rt, ncs = c->S * p->m;
    const double *s = c->s, *z = c->z, *mask = c->mask, *g = c->rows_cur.g;
    double *ds = c->ds, *dz = c->dz; /* (the first step's are not needed again) */
    for (int64_t i = 0; i < ncs; i++) c->csoc[i] = alpha * cur->c[i];
    for (int64_t i = 0; i < n; i++) c->rsoc[i] = alpha * (g[i] + s[i]);
    for (int k = 0; k < SOC_STEPS; k++) {
        for (int64_t i = 0; i < ncs; i++) c->csoc[i] += p->c[i];
        for (int64_t i = 0; i < n; i++) {
            c->rsoc[i] = mask[i] != 0.0 ? c->rsoc[i] + c->rows_try.g[i] + c->st[i] : 0.0;
            c->w[i] = mask[i] != 0.0 ? (c->mu_s + z[i] * c->rsoc[i]) / s[i] : 0.0;
        }
        add_JTv(c, cur->g, c->rows_cur.J, c->w, c->gl);
        Problem t = *cur;
        t.g = c->gl;
        t.c = c->csoc;
        vi_residual(&t, c->rhs);
        if (!vi_back_solve(p, c->ab, c->piv, c->rhs)) return 0;
        for (int64_t i = 0; i < c->nx; i++) c->dq[i] = p->d[p->free_q[i]];
        for (int64_t j = 0; j < c->nnu; j++) c->dnu[j] = p->d[p->nu_pos[j]];
        row_steps(c, c->rows_cur.J, c->dq, c->dg);
        for (int64_t i = 0; i < n; i++) {
            ds[i] = mask[i] != 0.0 ? -c->rsoc[i] - c->dg[i] : 0.0;
            dz[i] = mask[i] != 0.0 ? (c->mu_s - s[i] * z[i] - z[i] * ds[i]) / s[i] : 0.0;
        }
        double a = max_step(c, s, ds), theta_new;
        if (trial(c, a, c->dq, c->dnu, ds, dz, max_step(c, z, dz), alpha_ls, &theta_new)) return 1;
        if (!(theta_new <= SOC_KAPPA * theta)) return 0;
        theta = theta_new;
        alpha = a;
        for (int64_t i = 0; i < ncs; i++) c->csoc[i] *= alpha;
        for (int64_t i = 0; i < n; i++) c->rsoc[i] *= alpha;
    }
    return 0;
}

static void save_current(Ctx *c) {
    const Problem *p = c->p;
    int64_t S = c->S, n3 = c->n3;
    memcpy((double *)c->cur.g, p->g, sizeof(double) * S * n3);
    memcpy((double *)c->cur.H, p->H, sizeof(double) * p->nH_all);
    memcpy((double *)c->cur.c, p->c, sizeof(double) * S * p->m);
    memcpy((double *)c->cur.J, p->J, sizeof(double) * p->nJ_all);
    memcpy((double *)c->cur.obj, p->obj, sizeof(double) * p->nobj);
    memcpy((double *)c->cur.gobj, p->gobj, sizeof(double) * S * n3);
}

/* Carve n doubles from the block. */
static double *take(double **at, int64_t n) {
    double *r = *at;
    *at += n > 0 ? n : 1;
    return r;
}

typedef struct {
    double *block;
    int *piv;
    void **ptrs;
    long long *iw;
    int64_t *rows;
} Memory;

static int64_t finish(IPCall *call, const Ctx *c, int64_t status, int64_t its, Memory *mem) {
    call->status = status;
    call->iterations = its;
    call->evaluations = c->evaluations;
    call->stat = c->mcur.stat;
    call->cres = c->mcur.cres;
    call->viol = c->mcur.viol;
    call->sz = c->mcur.sz;
    call->mu = c->mu;
    free(mem->block);
    free(mem->piv);
    free(mem->ptrs);
    free(mem->iw);
    free(mem->rows);
    return status;
}

int64_t vi_interior_point(const Problem *p, const IPProblem *ip, IPCall *call, double *X, double *nu) {
    Ctx c;
    memset(&c, 0, sizeof c);
    c.p = p;
    c.ip = ip;
    int64_t S = p->stages, n3 = p->n3, Rt = ip->R + ip->nf, n = S * Rt;
    c.S = S, c.Rt = Rt, c.n3 = n3, c.nx = p->nx, c.nnu = p->nnu, c.nvar = p->nvar, c.nq = p->nq;
    c.h = call->h;
    c.h4 = call->h * call->h * call->h * call->h * call->sigma;
    c.floor = call->h * call->h * call->sigma;
    c.mask = ip->mask;
    c.X = X, c.nu = nu, c.s = call->s, c.z = call->z;
    const double tol = call->tol, h4 = c.h4;
    int64_t nf = ip->nf > 0 ? ip->nf : 0;
    int64_t Hsize = p->nH_all > S * n3 * n3 ? p->nH_all : S * n3 * n3;
    int64_t doubles = 2 * S * n3 + p->nH_all + S * p->m + p->nJ_all + p->nobj /* current point */
                      + 2 * ip->Rg + n3 * ip->Rg + n3 * n3 + ip->rsz_w + nf * S * (2 + n3) + S * n3 * n3 /* rows work */
                      + 2 * (n + n * n3 + S * n3 * n3) /* rows at two points */
                      + S * n3 + p->nq + p->nvar + 2 * p->nx + 2 * p->nnu + 4 * n + S * n3 + Hsize /* step */
                      + p->nx + p->nnu + 2 * n /* kept step */
                      + p->nvar + 3 * n /* trial, ratio */ + 2 * (call->max_iter + 1) /* filter */
                      + S * p->m + n + p->nvar + p->ab_rows * p->nvar /* corrections, band */
                      + n + p->nvar /* corrector targets, kept step */ + 64;
    double *block = malloc(sizeof(double) * (size_t)doubles);
    int *piv = malloc(sizeof(int) * (size_t)(p->nvar + 1));
    void **ptrs = malloc(sizeof(void *) * (size_t)(ip->rsz_arg + ip->rsz_res + 10));
    long long *iw = malloc(sizeof(long long) * (size_t)(ip->rsz_iw + 1));
    int64_t *rows = malloc(sizeof(int64_t) * (size_t)(2 * ip->R + 1));
    Memory mem = {block, piv, ptrs, iw, rows};
    if (!block || !piv || !ptrs || !iw || !rows) return finish(call, &c, VI_NO_MEMORY, 0, &mem);
    double *at = block;
    c.cur = *p;
    c.cur.g = take(&at, S * n3);
    c.cur.H = take(&at, p->nH_all);
    c.cur.c = take(&at, S * p->m);
    c.cur.J = take(&at, p->nJ_all);
    c.cur.obj = take(&at, p->nobj);
    c.cur.gobj = take(&at, S * n3);
    c.rg = take(&at, ip->Rg);
    c.rz = take(&at, ip->Rg);
    c.rJ = take(&at, n3 * ip->Rg);
    c.rH = take(&at, n3 * n3);
    c.rw = take(&at, ip->rsz_w);
    c.fg = take(&at, nf * S);
    c.fmult = take(&at, nf * S);
    c.fJ = take(&at, nf * S * n3);
    c.fH = take(&at, S * n3 * n3);
    c.rows_cur.g = take(&at, n), c.rows_cur.J = take(&at, n * n3), c.rows_cur.H = take(&at, S * n3 * n3);
    c.rows_try.g = take(&at, n), c.rows_try.J = take(&at, n * n3), c.rows_try.H = take(&at, S * n3 * n3);
    c.gl = take(&at, S * n3);
    c.G0 = take(&at, p->nq);
    c.Fcur = take(&at, p->nvar);
    c.dq = take(&at, p->nx), c.Xt = take(&at, p->nx);
    c.dnu = take(&at, p->nnu), c.nut = take(&at, p->nnu);
    c.ds = take(&at, n), c.dz = take(&at, n), c.dg = take(&at, n), c.w = take(&at, n);
    c.dst = take(&at, S * n3);
    double *Hb = take(&at, Hsize);
    c.sdq = take(&at, p->nx), c.sdnu = take(&at, p->nnu), c.sds = take(&at, n), c.sdz = take(&at, n);
    c.Ftry = take(&at, p->nvar);
    c.st = take(&at, n), c.zt = take(&at, n);
    double *ratio = take(&at, n);
    c.filt_t = take(&at, call->max_iter + 1), c.filt_b = take(&at, call->max_iter + 1);
    c.csoc = take(&at, S * p->m), c.rsoc = take(&at, n), c.rhs = take(&at, p->nvar);
    c.ab = take(&at, p->ab_rows * p->nvar);
    c.target = take(&at, n);
    c.d0 = take(&at, p->nvar);
    c.piv = piv;
    c.rarg = (const double **)ptrs;
    c.rres = (double **)(ptrs + ip->rsz_arg + 5);
    c.riw = iw;
    c.jbase = rows, c.jstride = rows + ip->R;
    for (int64_t r = 0; r < ip->R; r++) { /* the group of imposed row r, and its place in it */
        int64_t g = 0;
        while (ip->gstart[g + 1] <= ip->rpos[r]) g++;
        c.jstride[r] = ip->gstart[g + 1] - ip->gstart[g];
        c.jbase[r] = n3 * ip->gstart[g] + (ip->rpos[r] - ip->gstart[g]);
    }

    double mu_min = 1e-2 * tol, mu;
    int warm = call->warm != 0;
    double *s = c.s, *z = c.z;
    const double *mask = c.mask;
    mu = warm ? vi_pymax(mu_min, vi_pymin(MU_INITIAL, call->mu_warm * 10)) : MU_INITIAL;
    /* warm: the given s, z are the warm values s0, z0 (kept in ds, dz meanwhile) */
    if (warm) {
        memcpy(c.ds, s, sizeof(double) * n);
        memcpy(c.dz, z, sizeof(double) * n);
    }
    memset(z, 0, sizeof(double) * n);
    c.mu = mu;
    vi_evaluate(p, X, nu);
    rows_eval(&c, z, &c.rows_cur);
    const double *g = c.rows_cur.g;
    if (!warm) {
        double jmax = 0.0;
        for (int64_t i = 0; i < n; i++) {
            s[i] = mask[i] != 0.0 ? vi_pymax(fabs(g[i]), SLACK_FLOOR) : 1.0;
            if (mask[i] == 0.0) continue;
            const double *Jr = c.rows_cur.J + i * n3;
            double a = 0.0;
            for (int64_t k = 0; k < n3; k++) a += fabs(Jr[k]);
            jmax = vi_pymax(jmax, a);
        }
        jmax = vi_pymax(jmax, 1e-300);
        vi_objective_gradient(p, c.G0);
        double z0 = 0.1 * vi_pymax(vi_amax(c.G0, p->nq), c.floor) / jmax, sum = 0.0;
        int64_t count = 0;
        for (int64_t i = 0; i < n; i++) {
            z[i] = mask[i] != 0.0 ? z0 : 0.0;
            if (mask[i] != 0.0) { sum += s[i] * z[i]; count++; }
        }
        mu = vi_pymin(MU_INITIAL, vi_pymax(mu_min, (count ? sum / (double)count : NAN) / h4));
        for (int64_t i = 0; i < n; i++)
            z[i] = mask[i] != 0.0 ? vi_pymin(vi_pymax(z[i], mu * h4 / (CENTRING * s[i])), CENTRING * mu * h4 / s[i])
                                  : 0.0;
    } else {
        double floor_s = 1e-3 * sqrt(mu);
        for (int64_t i = 0; i < n; i++) {
            s[i] = mask[i] != 0.0 ? vi_pymax(vi_pymax(-g[i], c.ds[i]), floor_s) : 1.0;
            z[i] = mask[i] != 0.0 ? vi_pymax(c.dz[i], mu * h4 / s[i]) : 0.0;
        }
    }
    c.mu = mu;
    vi_evaluate(p, X, nu);
    rows_eval(&c, z, &c.rows_cur);
    double delta = 0.0;
    c.pi = 0.0;
    int64_t its = 0;
    double filt_mu = NAN;
    int have_theta_max = 0;
    measures(&c, p, &c.rows_cur, s, z, c.Fcur, &c.mcur);
    int64_t imposed = 0;
    for (int64_t i = 0; i < n; i++) imposed += mask[i] != 0.0;
    int adaptive = call->adaptive != 0 && imposed > 0 && !warm; /* (warm: the monotone barrier) */
    call->barrier = adaptive ? BARRIER_ADAPTIVE : BARRIER_MONOTONE;
    double best = INFINITY;
    int stalled = 0;
    for (int64_t it = 0; it <= call->max_iter; it++) {
        Measures *m = &c.mcur;
        if (m->stat <= tol && m->cres <= tol && m->rp <= tol && m->viol <= tol && m->sz <= tol)
            return finish(call, &c, VI_SOLVED, its, &mem);
        if (adaptive) { /* no progress for STALL iterations: on with the monotone strategy */
            double err = vi_pymax(vi_pymax(vi_pymax(m->stat, m->cres), m->rp), m->sz);
            if (err <= PROGRESS * best) {
                best = err;
                stalled = 0;
            } else {
                stalled++;
            }
            if (stalled >= STALL) {
                adaptive = 0;
                call->barrier = BARRIER_STALLED;
                double sum = 0.0;
                for (int64_t i = 0; i < n; i++)
                    if (mask[i] != 0.0) sum += s[i] * z[i];
                mu = vi_pymax(mu_min, vi_pymin(MU_INITIAL, sum / (double)imposed / h4));
                m->cerr = complementarity_error(&c, mu);
            }
        }
        while (!adaptive && mu > mu_min && vi_pymax(vi_pymax(m->stat, m->cres), vi_pymax(m->rp, m->cerr)) <= KAPPA * mu) {
            mu = vi_pymax(mu_min, vi_pymin(MU_FACTOR * mu, pow(mu, MU_POWER)));
            m->cerr = complementarity_error(&c, mu);
        }
        c.mu = mu;
        if (it == call->max_iter) return finish(call, &c, VI_MAX_ITERATIONS, its, &mem);
        if (vi_now() > call->deadline) return finish(call, &c, VI_TIME_LIMIT, its, &mem);
        double mu_s = c.mu_s = mu * h4;
        save_current(&c);
        const Problem *cur = &c.cur;
        const Rows *rc = &c.rows_cur;
        g = rc->g;
        /* barrier Hessian blocks, and the gradient with the barrier forces */
        for (int64_t i = 0; i < n; i++) {
            ratio[i] = mask[i] != 0.0 ? z[i] / s[i] : 0.0;
            c.w[i] = mask[i] != 0.0 ? z[i] + (mu_s + z[i] * g[i]) / s[i] : 0.0;
        }
        double scale = 0.0;
        for (int64_t sg = 0; sg < S; sg++) {
            double *restrict Hs = Hb + sg * n3 * n3;
            const double *restrict H0 = cur->H + sg * n3 * n3, *restrict Hg = rc->H + sg * n3 * n3;
            for (int64_t k = 0; k < n3 * n3; k++) {
                Hs[k] = H0[k] + Hg[k];
                double v = fabs(Hs[k]);
                if (isnan(v) || isnan(scale)) scale = NAN; else if (v > scale) scale = v;
            }
            for (int64_t r = 0; r < Rt; r++) {
                double q = ratio[sg * Rt + r];
                if (q == 0.0) continue;
                const double *restrict Jr = rc->J + (sg * Rt + r) * n3;
                for (int64_t a = 0; a < n3; a++) { /* (a row's Jacobian touches a few of the 3n inputs) */
                    if (Jr[a] == 0.0) continue;
                    double qa = q * Jr[a];
                    double *restrict Ha = Hs + a * n3;
                    for (int64_t b = 0; b < n3; b++) Ha[b] += qa * Jr[b];
                }
            }
        }
        Problem step = *cur;
        step.H = Hb;
        add_JTv(&c, cur->g, rc->J, c.w, c.gl);
        step.g = c.gl;
        vi_residual(&step, p->Ft); /* Fs */
        delta = vi_convexified_hessian(&step, scale, delta, 0, CONVEXIFY_MAX, call->sigma);
        if (delta < 0) return finish(call, &c, VI_NO_SHIFT, its, &mem);
        int ok = 0;
        double reg = 0.0;
        for (int k = 0; k < 4; k++) {
            vi_kkt(&step, c.ab, 1, delta, reg);
            ok = vi_lin_solve(p, c.ab, c.piv, p->Ft);
            if (ok) break;
            reg = reg == 0.0 ? 1e-12 : reg * 1e3;
        }
        if (!ok) return finish(call, &c, VI_SINGULAR, its, &mem);
        int corrected = 0;
        if (adaptive) {
            memcpy(c.d0, p->d, sizeof(double) * p->nvar);
            double floor = vi_pymax(vi_pymax(c.mcur.stat, c.mcur.cres), c.mcur.rp) / SAFEGUARD;
            corrected = corrected_mu(&c, &step, mu_min, floor, &mu);
            if (!corrected) memcpy(p->d, c.d0, sizeof(double) * p->nvar);
        }
        if (corrected) { /* the corrector: the same factorisation, the rows' targets */
            c.mu = mu;
            mu_s = c.mu_s = mu * h4;
            for (int64_t i = 0; i < n; i++)
                c.w[i] = mask[i] != 0.0 ? z[i] + (c.target[i] + z[i] * g[i]) / s[i] : 0.0;
            add_JTv(&c, cur->g, rc->J, c.w, c.gl);
            step.g = c.gl;
            vi_residual(&step, c.rhs);
            if (!vi_back_solve(p, c.ab, c.piv, c.rhs)) return finish(call, &c, VI_SINGULAR, its, &mem);
        }
        if (!(filt_mu == mu)) { /* a new barrier problem: a new filter */
            c.nfilt = 0;
            filt_mu = mu;
        }
        for (int64_t i = 0; i < c.nx; i++) c.dq[i] = p->d[p->free_q[i]];
        for (int64_t j = 0; j < c.nnu; j++) c.dnu[j] = p->d[p->nu_pos[j]];
        row_steps(&c, rc->J, c.dq, c.dg);
        double *ds = c.ds, *dz = c.dz;
        for (int64_t i = 0; i < n; i++) {
            double target = corrected ? c.target[i] : mu_s;
            ds[i] = mask[i] != 0.0 ? -(g[i] + s[i]) - c.dg[i] : 0.0;
            dz[i] = mask[i] != 0.0 ? (target - s[i] * z[i] - z[i] * ds[i]) / s[i] : 0.0;
        }
        double a_s = max_step(&c, s, ds), a_z = max_step(&c, z, dz);
        double nmax = 0.0, zmax = 0.0;
        for (int64_t j = 0; j < c.nnu; j++) nmax = vi_pymax(nmax, fabs(nu[j] + c.dnu[j]));
        for (int64_t i = 0; i < n; i++) zmax = vi_pymax(zmax, fabs(z[i] + dz[i]));
        c.pi = vi_pymax(vi_pymax(c.pi, 2.0 * nmax), 2.0 * zmax);
        c.infeas = infeasibility(&c, cur, rc, s);
        c.f0 = barrier(&c, cur, s);
        c.phi0 = c.f0 + c.pi * c.infeas;
        vi_objective_gradient(cur, c.G0);
        double gd = 0.0, dss = 0.0;
        for (int64_t k = 0; k < p->nq; k++) gd += c.G0[k] * c.dq[k];
        for (int64_t i = 0; i < n; i++) dss += ds[i] / s[i];
        c.dphi = gd - mu_s * dss - c.pi * c.infeas;
        c.E0 = norm2(&c, c.Fcur, rc, s, z);
        c.dbar = c.dphi + c.pi * c.infeas;
        if (!have_theta_max) {
            c.theta_max = FILTER_THETA_MAX * vi_pymax(1.0, c.infeas);
            have_theta_max = 1;
        }
        c.f_type = c.infeas <= FILTER_THETA_MIN * c.theta_max && c.dbar < 0;
        double alpha = a_s, theta;
        int accepted = 0;
        /* the Newton step's (dq, dnu, ds, dz), kept: corrections overwrite c.dq .. c.dz */
        double *sdq = c.sdq, *sdnu = c.sdnu, *sds = c.sds, *sdz = c.sdz;
        memcpy(sdq, c.dq, sizeof(double) * c.nx);
        memcpy(sdnu, c.dnu, sizeof(double) * c.nnu);
        memcpy(sds, ds, sizeof(double) * n);
        memcpy(sdz, dz, sizeof(double) * n);
        for (int ls = 0; ls < LINE_SEARCH_STEPS; ls++) {
            accepted = trial(&c, alpha, sdq, sdnu, sds, sdz, a_z, alpha, &theta);
            if (accepted) break;
            if (ls == 0 && isfinite(theta) && theta >= c.infeas) {
                accepted = second_order_correction(&c, alpha, theta);
                if (accepted) break;
            }
            alpha *= 0.5;
        }
        its++;
        if (!accepted) return finish(call, &c, VI_NO_DESCENT, its, &mem);
        if (!c.f_type) {
            c.filt_t[c.nfilt] = (1 - FILTER_GAMMA) * c.infeas;
            c.filt_b[c.nfilt] = c.f0 - FILTER_GAMMA * c.infeas;
            c.nfilt++;
        }
        memcpy(X, c.Xt, sizeof(double) * c.nx);
        memcpy(nu, c.nut, sizeof(double) * c.nnu);
        memcpy(s, c.st, sizeof(double) * n);
        memcpy(z, c.zt, sizeof(double) * n);
        Rows tmp = c.rows_cur;
        c.rows_cur = c.rows_try;
        c.rows_try = tmp;
        double *tf = c.Fcur;
        c.Fcur = c.Ftry;
        c.Ftry = tf;
        c.mcur = c.mtry;
        for (int64_t i = 0; i < n; i++) {
            if (mask[i] == 0.0) { z[i] = 0.0; continue; }
            double lo = mu_s / (1e10 * s[i]), hi = 1e10 * mu_s / s[i];
            z[i] = vi_pymin(vi_pymax(z[i], lo), hi);
        }
    }
    return finish(call, &c, VI_MAX_ITERATIONS, its, &mem);
}
