"""The Newton iteration of :meth:`Solve.newton` and the projection of
:meth:`Solve.project` (:mod:`.newton`), compiled.

At the sizes a robot asks for (N ~ 100, and the 16-step problems of the multistart) a
Newton iteration in numpy is mostly interpreter overhead: ~70 numpy and band-solver calls of
a few microseconds each around ~50 us of arithmetic.  This module runs the same
iterations in C, step for step: the same banded KKT matrix (:mod:`.layout`), inertia
test, merit function and line search of paper eq. (8)'s KKT conditions.  The matrices
and right-hand sides are assembled in numpy's order, bit for bit; only the scalar sums
and dot products of the line search (merit, squared residual norms) add in another
order, so a comparison at the round-off level could in principle come out otherwise
(the tests compare the two loops).  The numpy loop stays as the reference and the
fallback.

What the C loop calls:

- the stage functions through the C code CasADi generates for them (entry points
  ``<name>`` and ``<name>_work``), linked into the kernel's own library and compiled with
  the flags of the stage functions the numpy loop calls: the same machine code, so the
  same stage values.  One library per pair of stage functions (system, constraint form).
- the banded LU, its solve and the banded Cholesky of ``csrc/band.c`` (LAPACK's
  unblocked algorithms, inline; the numpy loop calls the same routines through
  :mod:`.band` while this library is built).

The compiled loop runs without the interpreter lock (ctypes releases it); the generated
stage code is plain arithmetic.

The C source is ``csrc/newton.c`` and ``csrc/newton.h`` (package data).  The header
defines the shared structs once, as X-macro field lists; the library exports a table of
every field (name, kind, offset by the C compiler) from the same lists, and this module
builds its ctypes structures from that table and checks every offset at load.

The library is built with the C compiler and cached like the stage functions (see
:mod:`vi_planner.core.compiled`); its key is the hash of the sources and flags.  It is
compiled with ``-Wall -Wextra``, and ``-Werror`` when VI_PLANNER_REQUIRE_KERNEL=1 (CI),
which also turns a kernel that cannot be built into :class:`KernelUnavailable` instead
of the numpy loop.  Otherwise, without a compiler, or when the library or one of its
entry points cannot be loaded, the planner uses the numpy loop and
``Planner.loop_note`` says why (with the compiler's error output).
"""
from __future__ import annotations

import ctypes
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .compiled import Unit, compile_library
from .layout import BandedKKTLayout, BandLU

#: The C sources, shipped with the package (``csrc/``).
SOURCE_DIR = Path(__file__).parent / "csrc"
SOURCES = ("newton.c", "interior_point.c", "band.c")
#: Flags of single units, after CFLAGS: band.c's inner loops are vectorised at -O3 (the
#: same values: no reassociation or contraction is allowed without -ffast-math and FMA).
UNIT_FLAGS = {"band.c": ("-O3",)}
#: The band routines of band.c, named after the LAPACK routines whose interfaces they have.
BAND_ROUTINES = ("dgbsv", "dgbtrs", "dpbtrf", "dgbtrf")
HEADERS = ("newton.h", "kernel_internal.h")

#: No fused multiply-adds (gcc's default on aarch64): the loop's arithmetic stays that
#: of numpy, which never fuses.  Warnings on; with VI_PLANNER_REQUIRE_KERNEL=1 (CI) they
#: are errors.
CFLAGS = ("-ffp-contract=off", "-Wall", "-Wextra")
#: Set to 1: a kernel that cannot be built raises :class:`KernelUnavailable` instead of
#: falling back to the numpy loop, and the kernel is compiled with -Werror.
REQUIRE_ENV = "VI_PLANNER_REQUIRE_KERNEL"

#: False: every planner runs the numpy loop (the reference the tests compare with).
ENABLED = True

# Status codes of vi_newton (the VI_SOLVED .. VI_FLOOR of newton.h).
SOLVED, SADDLE, STALLED, MAX_ITERATIONS, TIME_LIMIT, NO_SHIFT, SINGULAR, NO_DESCENT, FLOOR, NO_MEMORY = range(10)

_I64, _F64, _PTR = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p
#: ctypes types of the field kinds of newton.h (VI_KIND_I64 .. VI_KIND_PTR2)
_KINDS = {0: _I64, 1: _F64, 2: _PTR, 3: _PTR * 2}
#: the structs of newton.h (VI_STRUCT_PROBLEM ..) and the fields this module sets or reads
_STRUCTS = {
    "Problem": (0, {
        "nx", "nnu", "nvar", "nq", "bw", "ab_rows", "bwq", "n3", "m", "nH_all", "nJ_all", "nobj",
        "z", "nu_in", "zx0", "zx1", "zx2", "nu_dst", "stage", "stages", "n_in", "n_out", "in_base", "in_stride",
        "out_base", "out_stride", "arg", "res", "iw", "w", "g", "H", "c", "J", "obj", "gobj",
        "ng", "g_src", "g_dst", "gq_dst", "nc", "c_src", "c_dst", "free_q", "nu_pos",
        "nH", "H_src", "H_lin", "smooth_vals", "nA", "A_src", "A_lin1", "A_lin2", "diag_nu",
        "nHq", "Hq_src", "Hq_lin", "Hq_ja", "Hq_jb", "smooth_band", "dgbsv", "dgbtrs", "dpbtrf", "dgbtrf",
        "F", "Ft", "G0", "cvec", "d", "qbase", "qwork", "Xt", "nut", "ferr"}),
    "Call": (1, {
        "h", "sigma", "tol", "deadline", "max_floor", "max_iter", "local", "lu_in", "piv_in", "lu", "piv",
        "status", "it", "iterations", "simplified", "last_lu", "stat", "cres", "floor_stat", "floor_cres"}),
    "ProjCall": (2, {"h", "tol", "reg", "deadline", "max_iter", "lu", "piv", "ok", "steps", "has_lu"}),
    "IPProblem": (3, {"R", "Rg", "rpos", "nf", "np", "ngroups", "groups", "gstart", "gfn", "rsz_arg", "rsz_res",
                      "rsz_iw", "rsz_w", "where", "params", "mask", "field_rows", "field"}),
    "IPCall": (4, {"h", "sigma", "tol", "deadline", "max_iter", "warm", "mu_warm", "adaptive", "s", "z", "status",
                   "iterations", "evaluations", "stat", "cres", "viol", "sz", "mu", "barrier"}),
}


class KernelUnavailable(RuntimeError):
    """The compiled loop was required (VI_PLANNER_REQUIRE_KERNEL=1) and cannot be built."""


def required() -> bool:
    return os.environ.get(REQUIRE_ENV) == "1"


class _FieldRow(ctypes.Structure):
    """One row of newton.h's vi_field table."""
    _fields_ = [("name", ctypes.c_char_p), ("kind", _I64), ("offset", _I64)]


def struct_fields(lib, which: int) -> tuple[list[tuple[str, int, int]], int]:
    """The C library's description of struct ``which``: [(name, kind, offset)], size."""
    fn = lib.vi_struct_fields
    fn.restype = ctypes.POINTER(_FieldRow)
    fn.argtypes = [_I64, ctypes.POINTER(_I64), ctypes.POINTER(_I64)]
    count, size = _I64(), _I64()
    rows = fn(which, ctypes.byref(count), ctypes.byref(size))
    if not rows:
        raise OSError(f"the kernel library does not describe struct {which}")
    return [(rows[i].name.decode(), rows[i].kind, rows[i].offset) for i in range(count.value)], size.value


def ctypes_struct(name: str, rows, size: int, uses: set) -> type:
    """The ctypes structure of the C struct described by ``rows`` and ``size``, with every
    field's offset checked (an ABI where ctypes lays the fields out otherwise than the C
    compiler is refused), and the fields ``uses`` (what this module reads and sets)
    checked to be exactly those of the C struct."""
    names = [r[0] for r in rows]
    if set(names) != uses:
        raise OSError(f"struct {name} of the C source and of kernel.py differ: C only "
                      f"{sorted(set(names) - uses)}, Python only {sorted(uses - set(names))}")
    cls = type(name, (ctypes.Structure,), {"_fields_": [(n, _KINDS[kind]) for n, kind, _ in rows]})
    for n, _, offset in rows:
        if getattr(cls, n).offset != offset:
            raise OSError(f"field {name}.{n}: offset {offset} in C, {getattr(cls, n).offset} in ctypes")
    if ctypes.sizeof(cls) != size:
        raise OSError(f"struct {name}: {size} bytes in C, {ctypes.sizeof(cls)} in ctypes")
    return cls


def sources() -> tuple[list[Unit], list[tuple[str, bytes]]]:
    """The kernel's C units (with their flags) and headers, read from the package."""
    flags = (*CFLAGS, "-Werror") if required() else CFLAGS
    units = [Unit(f, (SOURCE_DIR / f).read_bytes(), (*flags, *UNIT_FLAGS.get(f, ()))) for f in SOURCES]
    headers = [(f, (SOURCE_DIR / f).read_bytes()) for f in HEADERS]
    return units, headers


class StageEntry(NamedTuple):
    """A generated stage function in the kernel library: its entry point and the sizes
    of its work arrays (from ``<name>_work``)."""

    address: int
    n_in: int
    n_out: int
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int


class _Library:
    """The compiled kernel, linked with the generated code of the stage functions
    ``codes`` (:class:`~.compiled.StageCode`), and the C entry points it calls (or why
    there is none)."""

    def __init__(self, codes=()):
        self.newton = self.project = self.interior_point = None
        self.note = ""
        self.path = None
        self.stages: dict[str, StageEntry] = {}
        try:
            units, headers = sources()
            # The stage code with the flags of the stage functions the numpy loop calls
            # (compile_function): the same machine code, so the same stage values.
            units += [Unit(f"{code.name}.c", code.source) for code in codes]
            path, note = compile_library("vi_newton", units, headers)
            if path is None:
                self.note = note
                return
            lib = ctypes.CDLL(str(path))
            self.path = path
            for name, (which, uses) in _STRUCTS.items():
                setattr(self, name, ctypes_struct(name, *struct_fields(lib, which), uses))
            fn = lib.vi_newton
            fn.restype = _I64
            fn.argtypes = [ctypes.POINTER(self.Problem), ctypes.POINTER(self.Call), _PTR, _PTR]
            proj = lib.vi_project
            proj.restype = _I64
            proj.argtypes = [ctypes.POINTER(self.Problem), ctypes.POINTER(self.ProjCall), _PTR, _PTR]
            ipm = lib.vi_interior_point
            ipm.restype = _I64
            ipm.argtypes = [ctypes.POINTER(self.Problem), ctypes.POINTER(self.IPProblem),
                            ctypes.POINTER(self.IPCall), _PTR, _PTR]
            #: band.c's routines with LAPACK's Fortran interfaces (name -> address)
            self.band = {name: ctypes.cast(getattr(lib, f"vi_{name}"), _PTR).value for name in BAND_ROUTINES}
            self.stages = {code.name: _stage_entry(lib, code.name) for code in codes}
            self.newton, self.project, self.interior_point = fn, proj, ipm
            self.note = note
        except (OSError, AttributeError, ValueError) as exc:
            self.newton = self.project = self.interior_point = None
            self.note = f"loading the kernel failed: {exc}"


def _stage_entry(lib, name: str) -> StageEntry:
    """The entry points CasADi's code generator gives the function ``name``."""
    ll = ctypes.c_longlong  # (casadi_int of the generated code)
    for suffix, restype in (("_n_in", ll), ("_n_out", ll), ("_work", ctypes.c_int)):
        getattr(lib, name + suffix).restype = restype
    sizes = [ll() for _ in range(4)]
    work = getattr(lib, name + "_work")
    work.argtypes = [ctypes.POINTER(ll)] * 4
    if work(*(ctypes.byref(s) for s in sizes)) != 0:
        raise OSError(f"{name}_work failed")
    address = ctypes.cast(getattr(lib, name), _PTR).value
    return StageEntry(address, getattr(lib, name + "_n_in")(), getattr(lib, name + "_n_out")(),
                      *(s.value for s in sizes))


_LIBS: dict[tuple, _Library] = {}


def library(codes=()) -> _Library:
    """The kernel library with the stage functions ``codes`` (built on first use, once per
    process and set of stage functions; ``codes=()``: the kernel alone).  Raises
    :class:`KernelUnavailable` when VI_PLANNER_REQUIRE_KERNEL=1 and there is none."""
    key = tuple(code.name for code in codes)
    lib = _LIBS.get(key)
    if lib is None:
        lib = _LIBS[key] = _Library(codes)
    if lib.newton is None and required():
        raise KernelUnavailable(f"{REQUIRE_ENV}=1, but the compiled Newton loop is unavailable: {lib.note}")
    return lib


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class KernelNewton(NamedTuple):
    """What one run of the compiled Newton loop reports."""
    code: int  #: one of the status codes SOLVED .. FLOOR
    X: np.ndarray
    nu: np.ndarray
    iteration: int  #: the loop index it stopped at (as the numpy loop returns it)
    steps: int  #: Newton steps taken
    simplified: bool | None  #: the first step used the given factors; None: no first step
    factors: BandLU | None  #: of the last unmodified KKT matrix, when SOLVED
    stationarity: float
    constraint_residual: float
    #: (stationarity, constraints) round-off floors a convergence was accepted at (SOLVED)
    #: or stopped at (FLOOR), else None (see :meth:`Solve.converged`)
    floor: tuple[float, float] | None


class KernelProjection(NamedTuple):
    X: np.ndarray
    converged: bool
    steps: int
    factors: BandLU | None  #: of the last factorisation


class NewtonKernel:
    """The compiled Newton loop bound to one planner's layout and stage buffers."""

    def __init__(self, layout: BandedKKTLayout, stage_eval, first_order_eval, lib: _Library,
                 stage_name: str, first_order_name: str):
        L = layout
        sb = stage_eval
        S, n, m, B = L.stages, L.n, L.m, L.copies
        Sc = L.chain_stages
        n3 = 3 * n
        self.lib, self.layout = lib, L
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
        nnu = L.n_multipliers
        nu_dst = None if L.every_stage_imposed else arr(np.flatnonzero(L.imposed.ravel()), np.int64)
        g_src = arr(np.flatnonzero(L.free_coordinate), np.int64)
        c_src = arr(np.flatnonzero(L.imposed) if m else np.zeros(0), np.int64)
        J_raw = np.arange(S * n3 * m).reshape(S, n3, m)
        A_src = arr(J_raw.transpose(0, 2, 1)[L.jacobian_mask], np.int64)
        nH, nA = len(L.hessian_entries), len(A_src)
        lin = L.band_position
        rows_q = L.reduced_bandwidth + 1
        nq = L.n_free_q
        # reduced_band_position is the C-order (bwq + 1, nq) position; LAPACK wants Fortran order.
        lq = np.asarray(L.reduced_band_position)
        Hq_lin = arr((lq // nq) + (lq % nq) * rows_q, np.int64)
        smooth_band = arr(np.asfortranarray(L.smoothing_band).ravel(order="F"))
        # Rows a, b of the stage Jacobian (raw layout (S, 3n, m)) for each inertia-test
        # entry (s, a, b) of H: J_s^T J_s without divisions in the loop.
        s_, ab_ = np.divmod(np.asarray(L.reduced_hessian_entries), n3 * n3)
        a_, b_ = np.divmod(ab_, n3)
        Hq_ja = arr((s_ * n3 + a_) * m, np.int64)
        Hq_jb = arr((s_ * n3 + b_) * m, np.int64)
        nvar = L.n_unknowns
        self.F, self.Ft = arr(np.zeros(nvar)), arr(np.zeros(nvar))
        self.G0, self.d = arr(np.zeros(nq)), arr(np.zeros(nvar))
        work = {k: arr(np.zeros(sz)) for k, sz in (
            ("cvec", max(nnu, 1)), ("qbase", rows_q * nq), ("qwork", rows_q * nq),
            ("Xt", nx), ("nut", max(nnu, 1)), ("ferr", nvar))}
        shared = dict(
            nx=nx, nnu=nnu, nvar=nvar, nq=nq, bw=L.bandwidth, ab_rows=L.band_rows, bwq=L.reduced_bandwidth,
            n3=n3, m=m,
            zx0=_ptr(zx0), zx1=_ptr(zx1), zx2=_ptr(zx2), nu_dst=_ptr(nu_dst) if nu_dst is not None else None,
            ng=len(g_src), g_src=_ptr(g_src), g_dst=_ptr(arr(L.gradient_rows, np.int64)),
            gq_dst=_ptr(arr(L.gradient_free_q, np.int64)),
            nc=len(c_src), c_src=_ptr(c_src), c_dst=_ptr(arr(L.constraint_rows if m else np.zeros(0), np.int64)),
            free_q=_ptr(arr(L.free_q, np.int64)), nu_pos=_ptr(arr(L.multiplier_positions, np.int64)),
            nH=nH, H_src=_ptr(arr(L.hessian_entries, np.int64)), H_lin=_ptr(arr(lin[:nH], np.int64)),
            smooth_vals=_ptr(arr(L.smoothing_values)),
            nA=nA, A_src=_ptr(A_src), A_lin1=_ptr(arr(lin[nH : nH + nA], np.int64)),
            A_lin2=_ptr(arr(lin[nH + nA :], np.int64)), diag_nu=_ptr(arr(L.multiplier_diagonal, np.int64)),
            nHq=len(L.reduced_hessian_entries), Hq_src=_ptr(arr(L.reduced_hessian_entries, np.int64)),
            Hq_lin=_ptr(Hq_lin), Hq_ja=_ptr(Hq_ja), Hq_jb=_ptr(Hq_jb), smooth_band=_ptr(smooth_band),
            **lib.band,
            F=_ptr(self.F), Ft=_ptr(self.Ft), G0=_ptr(self.G0), d=_ptr(self.d),
            **{k: _ptr(v) for k, v in work.items()},
        )

        def buffer(sb, name):
            """The stage function ``name`` of the library on the arrays of ``sb``."""
            entry = lib.stages[name]
            ins, outs = sb.inputs, sb.out
            if (entry.n_in, entry.n_out) != (len(ins), len(outs)):
                raise ValueError(f"{name} has {entry.n_in} inputs and {entry.n_out} outputs, "
                                 f"the stage buffers {len(ins)} and {len(outs)}")
            return dict(
                z=_ptr(sb.z), nu_in=_ptr(sb.nu), stage=entry.address, stages=S, n_in=len(ins), n_out=len(outs),
                in_base=_ptr(arr([_ptr(a) for a in ins], np.uint64)),
                in_stride=_ptr(arr([a.size // S for a in ins], np.int64)),
                out_base=_ptr(arr([_ptr(a) for a in outs], np.uint64)),
                out_stride=_ptr(arr([a.size // S for a in outs], np.int64)),
                arg=_ptr(arr(np.zeros(max(entry.sz_arg, len(ins))), np.uint64)),
                res=_ptr(arr(np.zeros(max(entry.sz_res, len(outs))), np.uint64)),
                iw=_ptr(arr(np.zeros(max(entry.sz_iw, 1)), np.int64)),
                w=_ptr(arr(np.zeros(max(entry.sz_w, 1)))))

        o = sb.output
        prob = lib.Problem(
            nH_all=o("H").size, nJ_all=o("J").size, nobj=o("obj").size, **buffer(sb, stage_name),
            g=_ptr(o("g")), H=_ptr(o("H")), c=_ptr(o("c")), J=_ptr(o("J")), obj=_ptr(o("obj")),
            gobj=_ptr(o("g_obj")), **shared)
        sb1 = first_order_eval
        o1 = sb1.output  # c, jac_c, obj, grad_obj: what the projection uses
        prob1 = lib.Problem(
            nH_all=0, nJ_all=o1("J").size, nobj=o1("obj").size, **buffer(sb1, first_order_name),
            c=_ptr(o1("c")), J=_ptr(o1("J")), obj=_ptr(o1("obj")), gobj=_ptr(o1("g_obj")), **shared)
        self._prob1 = prob1
        # Band buffers of the Newton loop: (LU band, LAPACK pivots), see newton().
        # (pivots 1-based, as LAPACK writes them)
        self._bands = [BandLU(np.zeros((L.band_rows, nvar), order="F"), np.zeros(nvar, dtype=np.int32))
                       for _ in range(3)]
        self._nu0 = arr(np.zeros(max(nnu, 1)))
        self._keep = keep
        self._prob = prob
        self._nx, self._nnu = nx, nnu

    def newton(self, X, nu, *, h: float, tolerance: float, deadline: float, max_iter: int, local: bool,
               lu: BandLU | None, keep: BandLU | None, max_floor: float, sigma: float = 1.0) -> KernelNewton:
        """Newton from (X, nu) (:meth:`Solve.newton`), on the stage buffers as prepared
        for this solve.  ``lu``: factors for a simplified first step; ``keep``: factors
        held elsewhere (the planner's, for its next warm re-plan) that must survive;
        ``max_floor``: the highest round-off floor a convergence is accepted at."""
        X = np.array(X, dtype=np.float64)  # updated in place by the kernel
        nu = np.array(nu, dtype=np.float64)
        if X.shape != (self._nx,) or nu.shape != (self._nnu,):  # (C would run out of bounds)
            raise ValueError(f"nodes {X.shape} and multipliers {nu.shape}: expected ({self._nx},), ({self._nnu},)")
        # Two of the three band buffers, reused (fresh megabyte arrays at N = 1000 cost
        # their page faults at every solve), but never the one whose factors are kept for
        # the next warm re-plan (they are also the ``lu`` given here, if any): a solve
        # that fails must leave them intact.
        held = [f.band for f in (keep, lu) if f is not None]
        lus = [b for b in self._bands if not any(b.band is a for a in held)][:2]
        # (An infinite deadline is fine: the C side compares, now() > inf is false.)
        call = self.lib.Call(h=h, sigma=sigma, tol=tolerance, deadline=deadline, max_floor=max_floor, max_iter=max_iter,
                             local=int(bool(local)))
        if lu is not None:
            # Factors as scipy keeps them: pivots 0-based, LAPACK's are 1-based.
            # (Both kept in locals: the C side only has their addresses.)
            lu_in = np.asfortranarray(lu.band, dtype=np.float64)
            piv_in = np.ascontiguousarray(lu.pivots, dtype=np.int32) + 1
            call.lu_in, call.piv_in = _ptr(lu_in), _ptr(piv_in)
        for k in range(2):
            call.lu[k], call.piv[k] = _ptr(lus[k].band), _ptr(lus[k].pivots)
        self.lib.newton(ctypes.byref(self._prob), ctypes.byref(call), _ptr(X), _ptr(nu if nu.size else self._nu0))
        factors = None
        if call.status == SOLVED and call.last_lu >= 0:
            kept = lus[call.last_lu]
            factors = BandLU(kept.band, kept.pivots - 1)  # (scipy's 0-based pivots)
        simplified = None if call.simplified < 0 else bool(call.simplified)
        floor = None
        if call.status in (SOLVED, FLOOR) and not np.isnan(call.floor_stat):
            floor = (call.floor_stat, call.floor_cres)
        return KernelNewton(call.status, X, nu, call.it, call.iterations, simplified, factors, call.stat, call.cres,
                            floor)

    def project(self, X, *, h: float, deadline: float, max_iter: int, tolerance: float,
                regularisation: float) -> KernelProjection:
        """:meth:`Solve.project` from X, on the first-order stage buffers as prepared
        for this solve."""
        L = self.layout
        X = np.array(X, dtype=np.float64)
        if X.shape != (self._nx,):
            raise ValueError(f"nodes {X.shape}: expected ({self._nx},)")
        lu = np.empty((L.band_rows, L.n_unknowns), order="F")
        piv = np.empty(L.n_unknowns, dtype=np.int32)
        call = self.lib.ProjCall(h=h, tol=tolerance, reg=regularisation, deadline=deadline, max_iter=max_iter,
                         lu=_ptr(lu), piv=_ptr(piv))
        self.lib.project(ctypes.byref(self._prob1), ctypes.byref(call), _ptr(X), _ptr(self._nu0))
        factors = BandLU(lu, piv - 1) if call.has_lu else None  # (0-based, as scipy)
        return KernelProjection(X, bool(call.ok), call.steps, factors)
