"""Zero-copy evaluation of the mapped stage function: every stage's scaled quantities
(gradient, Hessian, discrete constraints Phi_d and their Jacobian, stage objective, and
the discrete controls u_k of paper eq. 16) in one call, into preallocated numpy arrays.

The stage function itself is built by :mod:`.discrete`; the arrays here are also what
the compiled loop (:mod:`.kernel`) writes its inputs to and reads its outputs from, so
that both loops evaluate at the same places.
"""
from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from .layout import BandedKKTLayout


class _Constants(NamedTuple):
    """What :meth:`StageBuffers.prepare` last wrote."""
    fixed: tuple
    h: float
    w: np.ndarray


class StageBuffers:
    """Zero-copy evaluation of the mapped stage function into preallocated numpy arrays.

    Converting CasADi DM outputs to numpy took most of a Newton iteration at N = 100;
    ``Function.buffer`` writes straight into these arrays (CasADi's column-major layout
    is the C layout of the reversed shape)."""

    #: names of the outputs, in the stage function's order
    FULL = ("g", "H", "c", "J", "obj", "g_obj", "u")
    FIRST_ORDER = ("c", "J", "obj", "g_obj")

    def __init__(self, fmap: ca.Function, layout: BandedKKTLayout, k: int, first_order=False):
        S, n, m = layout.stages, layout.n, layout.m
        self.layout = layout
        self.first_order = first_order
        self.z = np.zeros((S, 3 * n))
        self.nu = np.zeros((S, m))
        self.h = np.zeros(S)
        self.w = np.zeros((S, k))
        self.active = np.zeros(S)
        if first_order:  # c, jac_c, obj, grad_obj
            shapes = [(S, m), (S, 3 * n, m), (S,), (S, 3 * n)]
        else:  # grad, hess, c, jac_c, obj, grad_obj, u
            shapes = [(S, 3 * n), (S, 3 * n, 3 * n), (S, m), (S, 3 * n, m), (S,), (S, 3 * n), (S, k)]
        self.out = [np.zeros(sh) for sh in shapes]
        self._constants = None
        self.buf, self.run = fmap.buffer()
        for i, a in enumerate(self.inputs):
            self.buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.out):
            self.buf.set_res(i, memoryview(a))

    @property
    def inputs(self) -> tuple:
        """The stage function's inputs (z, nu, h, w, active), one row per stage."""
        return (self.z, self.nu, self.h, self.w, self.active)

    def output(self, name: str) -> np.ndarray:
        """The output array ``name`` (one of FULL or FIRST_ORDER)."""
        return self.out[(self.FIRST_ORDER if self.first_order else self.FULL).index(name)]

    def prepare(self, fixed, h: float, w: np.ndarray):
        """Write what stays the same through a solve: fixed nodes, step, weights and
        active flags (``fixed`` and ``w`` are a solve's own objects, never changed in
        place: the same objects mean the same values)."""
        L = self.layout
        S, n = L.chain_stages, L.n
        c = self._constants
        if c is None or fixed is not c.fixed or h != c.h or w is not c.w:
            z = self.z.reshape(L.copies, S, 3, n)  # stage s: (q_s, q_s+1, q_s+2)
            q0, q1, qa, qb = fixed
            z[:, 0, 0], z[:, 1, 0], z[:, 0, 1] = q0, q1, q1
            z[:, S - 1, 1], z[:, S - 2, 2], z[:, S - 1, 2] = qa, qa, qb
            self.h[...] = h
            self.w[...] = w
            self.active[...] = L.stage_active
            self._constants = _Constants(fixed, h, w)

    def __call__(self, X, NU, fixed, h, w):
        """Evaluate at the free nodes X (all copies), multipliers NU (S, m)."""
        L = self.layout
        S, n = L.chain_stages, L.n
        self.prepare(fixed, h, w)
        z = self.z.reshape(L.copies, S, 3, n)
        Xr = X.reshape(L.copies, S - 2, n)
        z[:, 2:, 0] = Xr
        z[:, 1 : S - 1, 1] = Xr
        z[:, : S - 2, 2] = Xr
        self.nu[...] = NU
        self.run()
        return self.snapshot()

    def snapshot(self, derivatives=True) -> dict:
        """Copies of the outputs of the last evaluation (``derivatives=False``: without
        the Hessian and the constraint Jacobian of the full evaluation, the largest)."""
        if not derivatives and not self.first_order:
            g, _, c, _, obj, g_obj, u = self.out
            return {"g": g.copy(), "c": c.copy(), "obj": obj.copy(), "g_obj": g_obj.copy(), "u": u.copy()}
        if self.first_order:
            c, J, obj, g_obj = (a.copy() for a in self.out)
            return {"c": c, "J": J.transpose(0, 2, 1), "obj": obj, "g_obj": g_obj}
        g, H, c, J, obj, g_obj, u = (a.copy() for a in self.out)
        # H_s is symmetric, so its column-major block reads the same transposed.
        return {"g": g, "H": H, "c": c, "J": J.transpose(0, 2, 1), "obj": obj, "g_obj": g_obj, "u": u}


class DenseMap:
    """``function`` (inputs and outputs of any sparsity) at ``count`` points at once,
    written by ``Function.buffer`` into preallocated arrays: a plain call converts
    through CasADi's DM, ~0.1 ms per call.  Input i is a (count, numel_in(i)) array
    (a row per point), output j a (count, size2_out(j), size1_out(j)) array: entry
    [k, b, a] is output j's (a, b) at point k (CasADi's column-major layout)."""

    def __init__(self, function: ca.Function, count: int):
        self.function = function
        self.count = int(count)
        ins = [ca.SX.sym(function.name_in(i), function.numel_in(i)) for i in range(function.n_in())]
        shaped = [ca.reshape(x, function.size1_in(i), function.size2_in(i)) for i, x in enumerate(ins)]
        outs = [ca.densify(o) for o in function.call(shaped)]
        dense = ca.Function(f"{function.name()}_dense", ins, outs).map(self.count)
        self.inputs = [np.zeros((self.count, function.numel_in(i))) for i in range(function.n_in())]
        self.outputs = [np.zeros((self.count, function.size2_out(j), function.size1_out(j)))
                        for j in range(function.n_out())]
        self._buf, self._run = dense.buffer()
        for i, a in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(a))
        for j, a in enumerate(self.outputs):
            self._buf.set_res(j, memoryview(a))

    def __call__(self, *args) -> list[np.ndarray]:
        """The outputs at the points ``args`` (input i broadcast to (count, numel_in(i)));
        the arrays are overwritten by the next call."""
        for a, x in zip(self.inputs, args):
            a[...] = x
        self._run()
        return self.outputs


_DENSE_MAPS: dict = {}  #: (function id, count) -> DenseMap


def dense_map(function: ca.Function, count: int) -> DenseMap:
    """The :class:`DenseMap` of ``function`` over ``count`` points, built once per
    function and count (a few dozen kept)."""
    key = (id(function), int(count))
    found = _DENSE_MAPS.get(key)
    if found is None or found.function is not function:
        if len(_DENSE_MAPS) > 64:
            _DENSE_MAPS.clear()
        found = _DENSE_MAPS[key] = DenseMap(function, count)
    return found
