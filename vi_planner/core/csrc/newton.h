/* The compiled Newton loop of vi_planner (see vi_planner/core/kernel.py).

   The structs below are defined once, by the X-macro field lists: the C structs come
   from them here, and the library exports a table of every field (name, kind, offset)
   from the same lists, from which kernel.py builds its ctypes structures and checks
   every offset.  Fields are int64, double or pointers only. */
#ifndef VI_PLANNER_NEWTON_H
#define VI_PLANNER_NEWTON_H

#include <stdint.h>

/* A stage function as CasADi's code generator emits it (casadi_int is long long there):
   <name>(arg, res, iw, w, mem), with the work sizes of <name>_work. */
typedef int (*vi_stage_t)(const double **arg, double **res, long long *iw, double *w, int mem);
typedef void (*vi_dgbsv_t)(int *, int *, int *, int *, double *, int *, int *, double *, int *, int *);
typedef void (*vi_dgbtrs_t)(char *, int *, int *, int *, int *, double *, int *, int *, double *, int *, int *);
typedef void (*vi_dpbtrf_t)(char *, int *, int *, double *, int *, int *);
typedef void (*vi_dgbtrf_t)(int *, int *, int *, int *, double *, int *, int *, int *);

/* One planner's problem: sizes, index maps, stage buffers, workspace (all owned by
   Python).  The stage function is evaluated stage by stage: stage s reads input i at
   in_base[i] + s in_stride[i] and writes output j at out_base[j] + s out_stride[j]
   (what CasADi's map of the function does), with the work arrays arg, res, iw, w.  I64(name), F64(name), PTR(type, name), PTR2(type, name) (two pointers). */
#define VI_PROBLEM_FIELDS(I64, F64, PTR, PTR2) \
    I64(nx) I64(nnu) I64(nvar) I64(nq) I64(bw) I64(ab_rows) I64(bwq) I64(n3) I64(m) \
    I64(nH_all) I64(nJ_all) I64(nobj) \
    PTR(double *, z) PTR(double *, nu_in) \
    PTR(const int64_t *, zx0) PTR(const int64_t *, zx1) PTR(const int64_t *, zx2) \
    PTR(const int64_t *, nu_dst) \
    PTR(vi_stage_t, stage) I64(stages) I64(n_in) I64(n_out) \
    PTR(double *const *, in_base) PTR(const int64_t *, in_stride) \
    PTR(double *const *, out_base) PTR(const int64_t *, out_stride) \
    PTR(const double **, arg) PTR(double **, res) PTR(long long *, iw) PTR(double *, w) \
    PTR(const double *, g) PTR(const double *, H) PTR(const double *, c) PTR(const double *, J) \
    PTR(const double *, obj) PTR(const double *, gobj) \
    I64(ng) PTR(const int64_t *, g_src) PTR(const int64_t *, g_dst) PTR(const int64_t *, gq_dst) \
    I64(nc) PTR(const int64_t *, c_src) PTR(const int64_t *, c_dst) PTR(const int64_t *, free_q) \
    PTR(const int64_t *, nu_pos) \
    I64(nH) PTR(const int64_t *, H_src) PTR(const int64_t *, H_lin) PTR(const double *, smooth_vals) \
    I64(nA) PTR(const int64_t *, A_src) PTR(const int64_t *, A_lin1) PTR(const int64_t *, A_lin2) \
    PTR(const int64_t *, diag_nu) \
    I64(nHq) PTR(const int64_t *, Hq_src) PTR(const int64_t *, Hq_lin) \
    PTR(const int64_t *, Hq_ja) PTR(const int64_t *, Hq_jb) PTR(const double *, smooth_band) \
    PTR(vi_dgbsv_t, dgbsv) PTR(vi_dgbtrs_t, dgbtrs) PTR(vi_dpbtrf_t, dpbtrf) PTR(vi_dgbtrf_t, dgbtrf) \
    PTR(double *, F) PTR(double *, Ft) PTR(double *, G0) PTR(double *, cvec) PTR(double *, d) \
    PTR(double *, qbase) PTR(double *, qwork) PTR(double *, Xt) PTR(double *, nut) PTR(double *, ferr)

/* One projection (see Solve.project): inputs, then outputs (ok, steps, has_lu). */
#define VI_PROJCALL_FIELDS(I64, F64, PTR, PTR2) \
    F64(h) F64(tol) F64(reg) F64(deadline) I64(max_iter) \
    PTR(double *, lu) PTR(int *, piv) \
    I64(ok) I64(steps) I64(has_lu)

/* One Newton call: inputs (sigma: the cost's scale, Solve.sigma, which scales the
   stationarity's floor h^2), then what Newton reports (status .. floor_cres; floor_stat
   and floor_cres are NAN unless the residuals were accepted at, or stopped at, the
   round-off floor, see Solve.converged). */
#define VI_CALL_FIELDS(I64, F64, PTR, PTR2) \
    F64(h) F64(sigma) F64(tol) F64(deadline) F64(max_floor) I64(max_iter) I64(local) \
    PTR(const double *, lu_in) PTR(const int *, piv_in) PTR2(double *, lu) PTR2(int *, piv) \
    I64(status) I64(it) I64(iterations) I64(simplified) I64(last_lu) \
    F64(stat) F64(cres) F64(floor_stat) F64(floor_cres)

/* The distance-field rows of a map (csrc/field_rows.c): for stages 0 .. S-1 with inputs
   z (S, 3n) and multipliers mult (S, count), the rows g (S, count), their Jacobians
   J (S, count, 3n) and the Hessian of mult . g, H (S, 3n, 3n), every entry written. */
typedef void (*vi_fieldrows_t)(const void *data, int64_t S, const double *z, const double *mult,
                               double *g, double *J, double *H);

/* The inequality rows of one interior-point solve (see interior_point.py): R of the Rg
   rows of the generated stage functions, those the request imposes somewhere (R = 0:
   none is called), and nf rows of a distance field (field_rows on field; nf = 0
   without).  The Rg rows come in G groups, each a generated stage function gfn[g]
   (inputs z, h, where, p, mult; outputs g, dg/dz column-major, Hessian of mult . g
   (3n x 3n)) of rows gstart[g] .. gstart[g+1]-1 of the group order; the loop calls the
   ngroups groups listed in groups (those with an imposed row), with work sizes at least
   rsz_*.  Imposed row r is at rpos[r] of the group order.  where (S, 3), params (S, np)
   and mask (S, R + nf: 1 imposed, 0 not) are fixed for the solve. */
#define VI_IPPROBLEM_FIELDS(I64, F64, PTR, PTR2) \
    I64(R) I64(Rg) PTR(const int64_t *, rpos) I64(nf) I64(np) \
    I64(ngroups) PTR(const int64_t *, groups) PTR(const int64_t *, gstart) PTR(const vi_stage_t *, gfn) \
    I64(rsz_arg) I64(rsz_res) I64(rsz_iw) I64(rsz_w) \
    PTR(const double *, where) PTR(const double *, params) PTR(const double *, mask) \
    PTR(vi_fieldrows_t, field_rows) PTR(const void *, field)

/* One interior-point call: inputs (sigma: the cost's scale, as Call's; warm: s and z
   hold the warm slacks and multipliers, mu_warm the last barrier parameter), then what it
   reports; s and z (S, R + nf) hold the final slacks and multipliers. */
#define VI_IPCALL_FIELDS(I64, F64, PTR, PTR2) \
    F64(h) F64(sigma) F64(tol) F64(deadline) I64(max_iter) I64(warm) F64(mu_warm) I64(adaptive) \
    PTR(double *, s) PTR(double *, z) \
    I64(status) I64(iterations) I64(evaluations) F64(stat) F64(cres) F64(viol) F64(sz) F64(mu) I64(barrier)

#define VI_DECLARE_I64(name) int64_t name;
#define VI_DECLARE_F64(name) double name;
#define VI_DECLARE_PTR(type, name) type name;
#define VI_DECLARE_PTR2(type, name) type name[2];

typedef struct {
    VI_PROBLEM_FIELDS(VI_DECLARE_I64, VI_DECLARE_F64, VI_DECLARE_PTR, VI_DECLARE_PTR2)
} Problem;

typedef struct {
    VI_PROJCALL_FIELDS(VI_DECLARE_I64, VI_DECLARE_F64, VI_DECLARE_PTR, VI_DECLARE_PTR2)
} ProjCall;

typedef struct {
    VI_CALL_FIELDS(VI_DECLARE_I64, VI_DECLARE_F64, VI_DECLARE_PTR, VI_DECLARE_PTR2)
} Call;

typedef struct {
    VI_IPPROBLEM_FIELDS(VI_DECLARE_I64, VI_DECLARE_F64, VI_DECLARE_PTR, VI_DECLARE_PTR2)
} IPProblem;

typedef struct {
    VI_IPCALL_FIELDS(VI_DECLARE_I64, VI_DECLARE_F64, VI_DECLARE_PTR, VI_DECLARE_PTR2)
} IPCall;

/* The field table: kinds as kernel.py maps them to ctypes. */
enum { VI_KIND_I64 = 0, VI_KIND_F64 = 1, VI_KIND_PTR = 2, VI_KIND_PTR2 = 3 };

typedef struct {
    const char *name;
    int64_t kind;
    int64_t offset;
} vi_field;

/* Which struct vi_struct_fields describes. */
enum { VI_STRUCT_PROBLEM = 0, VI_STRUCT_CALL = 1, VI_STRUCT_PROJCALL = 2, VI_STRUCT_IPPROBLEM = 3,
       VI_STRUCT_IPCALL = 4 };

/* Status codes of vi_newton (VI_FLOOR: the residuals are down to a round-off floor above
   max_floor). */
enum { VI_SOLVED = 0, VI_SADDLE = 1, VI_STALLED = 2, VI_MAX_ITERATIONS = 3, VI_TIME_LIMIT = 4,
       VI_NO_SHIFT = 5, VI_SINGULAR = 6, VI_NO_DESCENT = 7, VI_FLOOR = 8, VI_NO_MEMORY = 9 };

/* The fields of struct `which` (*count of them) and its size; NULL for an unknown one. */
const vi_field *vi_struct_fields(int64_t which, int64_t *count, int64_t *size);

/* Solve.project, step for step: Gauss-Newton onto the constraints, chord variant. */
int64_t vi_project(const Problem *p, ProjCall *call, double *X, const double *nu0);

/* Solve.newton, step for step.  X (nx) and nu (nnu) are updated in place. */
int64_t vi_newton(const Problem *p, Call *call, double *X, double *nu);

/* InteriorPoint.solve (interior_point.py), step for step, on the stage functions of p and
   the rows of ip.  X (nx), nu (nnu), call->s and call->z are updated in place. */
int64_t vi_interior_point(const Problem *p, const IPProblem *ip, IPCall *call, double *X, double *nu);

#endif
