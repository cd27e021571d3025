"""The banded KKT layout: where every stage quantity goes in the Newton system.

The discrete problem (paper eq. 7, solved through its Lagrangian, eq. 8) couples three
consecutive nodes per stage: stage k (k = 1 .. N-1) sees (q_k-1, q_k, q_k+1) and
imposes one discrete constraint vector Phi_d(q_k-1, q_k, q_k+1) with multiplier nu_k.
With the unknowns ordered node by node,

    [nu_1, q_2, nu_2, q_3, ..., q_N-2, nu_N-2, nu_N-1]

the KKT matrix of eq. (8) is banded, so a Newton step is one banded LU (LAPACK gbsv),
O(N).  This module computes, once per planner, every index map that moves the stage
outputs (gradient, Hessian, constraints, Jacobian; see :mod:`.discrete`) into that
system: the numpy loop (:mod:`.newton`) and the compiled loop (:mod:`.kernel`) both read
this one object.  ``copies`` > 1 lays out that many independent problems one after the
other (a block-diagonal matrix of the same bandwidth), solved as one.

Array shapes use S = copies x (N - 1) stage rows and n3 = 3n stage coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True, eq=False)
class BandedKKTLayout:
    """Index maps of the banded KKT system of one planner (see the module docstring)."""

    n: int  #: coordinates per node
    m: int  #: constraints per stage
    steps: int  #: N
    copies: int  #: independent problems laid out one after the other
    chain_stages: int  #: stages of one copy, N - 1
    stages: int  #: stage rows of all copies, copies x (N - 1)
    stage_active: np.ndarray  #: (S,) 1.0 where the stage's constraint is imposed
    n_unknowns: int  #: size of the KKT system
    n_free_q: int  #: free node coordinates (all copies)
    free_q: np.ndarray  #: (n_free_q,) position of each free node coordinate in the system
    multiplier_positions: np.ndarray  #: (n_multipliers,) position of each multiplier
    stage_node_index: np.ndarray  #: (S, n3) system position of each stage coordinate, -1 if fixed
    stage_multiplier_index: np.ndarray  #: (S, m) system position of each multiplier, -1 if not imposed
    free_coordinate: np.ndarray  #: (S, n3) bool, stage_node_index >= 0
    imposed: np.ndarray  #: (S, m) bool, stage_multiplier_index >= 0
    every_stage_imposed: bool  #: one multiplier vector per stage (imposed all True)
    gradient_rows: np.ndarray  #: system row of each stage gradient entry with free_coordinate
    gradient_free_q: np.ndarray  #: free-q index of the same entries
    constraint_rows: np.ndarray  #: system row of each imposed constraint
    hessian_mask: np.ndarray  #: (S, n3, n3) bool, both coordinates free
    hessian_entries: np.ndarray  #: flat indices of hessian_mask's True entries
    jacobian_mask: np.ndarray  #: (S, m, n3) bool, constraint imposed and coordinate free
    bandwidth: int  #: half-bandwidth of the KKT matrix (kl = ku)
    band_rows: int  #: 3 bandwidth + 1: LAPACK gbsv storage with room for pivoting fill-in
    #: flat (Fortran-order, band_rows x n_unknowns) band position of every matrix entry:
    #: first the Hessian entries (hessian_entries), then the Jacobian's (jacobian_mask),
    #: then the transposed Jacobian's
    band_position: np.ndarray
    multiplier_diagonal: np.ndarray  #: flat band position of each multiplier's diagonal
    #: free-q-only lower band storage (reduced_bandwidth + 1, n_free_q), C order, of the
    #: lower triangle of sum_s (H_s + rho A_s^T A_s): the inertia test's matrix
    reduced_hessian_mask: np.ndarray  #: (S, n3, n3) bool, both free and row >= column
    reduced_hessian_entries: np.ndarray  #: flat indices of reduced_hessian_mask's True entries
    reduced_bandwidth: int
    reduced_band_position: np.ndarray  #: C-order flat position in that storage
    #: the smoothing metric S (Hessian of sum_k 1/2 |q_k+1 - 2 q_k + q_k-1|^2): its values
    #: at hessian_entries, and its reduced band (reduced_bandwidth + 1, n_free_q)
    smoothing_values: np.ndarray
    smoothing_band: np.ndarray

    @property
    def n_multipliers(self) -> int:
        return len(self.multiplier_positions)

    @classmethod
    def build(cls, n: int, m: int, steps: int, copies: int, active: np.ndarray) -> "BandedKKTLayout":
        """The layout of ``copies`` problems with ``steps`` steps; ``active`` (N - 1,) is 1
        where a stage's constraint is imposed (0 where it involves fixed nodes only)."""
        N, B = int(steps), int(copies)
        S = N - 1
        qidx = -np.ones((N + 1, n), dtype=np.int64)
        nuidx = -np.ones((N + 1, m), dtype=np.int64)
        pos = 0
        for t in range(1, N):
            if 2 <= t <= N - 2:
                qidx[t] = np.arange(pos, pos + n)
                pos += n
            if m and active[t - 1]:
                nuidx[t] = np.arange(pos, pos + m)
                pos += m
        free_q = qidx[2 : N - 1].ravel()  # global indices of the free q, node-major
        nu_pos = nuidx[1:N].ravel()[nuidx[1:N].ravel() >= 0]
        gz = np.concatenate([qidx[0 : N - 1], qidx[1:N], qidx[2 : N + 1]], axis=1)  # (S, 3n)
        gn = nuidx[1:N]  # (S, m)
        stage_active = np.asarray(active, float)
        if B > 1:
            # Copies one after the other: a block-diagonal KKT matrix, same bandwidth.
            def tile(idx):
                return np.concatenate([np.where(idx >= 0, idx + b * pos, -1) for b in range(B)])

            gz, gn = tile(gz), tile(gn)
            free_q = np.concatenate([free_q + b * pos for b in range(B)])
            nu_pos = np.concatenate([nu_pos + b * pos for b in range(B)])
            stage_active = np.tile(stage_active, B)
            S = B * S
        nvar = B * pos

        rH = np.broadcast_to(gz[:, :, None], (S, 3 * n, 3 * n))
        cH = np.broadcast_to(gz[:, None, :], (S, 3 * n, 3 * n))
        mH = (rH >= 0) & (cH >= 0)
        rA = np.broadcast_to(gn[:, :, None], (S, m, 3 * n))
        cA = np.broadcast_to(gz[:, None, :], (S, m, 3 * n))
        mA = (rA >= 0) & (cA >= 0)
        rows = np.concatenate([rH[mH], rA[mA], cA[mA]])
        cols = np.concatenate([cH[mH], cA[mA], rA[mA]])
        bw = int(np.max(np.abs(rows - cols))) if rows.size else 0
        # LAPACK gbsv band storage, Fortran order: A[i, j] -> AB[2 bw + i - j, j], with bw
        # extra rows for the fill-in of partial pivoting.
        ab_rows = 3 * bw + 1
        mg, mc = gz >= 0, gn >= 0
        # Free-q-only banded (lower) storage of sum_s (H_s + rho A_s^T A_s): a Cholesky
        # factorisation of it tells whether the reduced Hessian is positive definite
        # (Debreu), i.e. whether the KKT matrix has the inertia of a minimiser.
        nq = len(free_q)
        qpos = -np.ones(nvar, dtype=np.int64)
        qpos[free_q] = np.arange(nq)
        gzq = np.where(gz >= 0, qpos[np.maximum(gz, 0)], -1)
        rq = np.broadcast_to(gzq[:, :, None], (S, 3 * n, 3 * n))
        cq = np.broadcast_to(gzq[:, None, :], (S, 3 * n, 3 * n))
        mHq = (rq >= 0) & (cq >= 0) & (rq >= cq)
        bwq = int(np.max(rq[mHq] - cq[mHq])) if np.any(mHq) else 0
        linq = (rq[mHq] - cq[mHq]) * nq + cq[mHq]
        # The smoothing metric: positive definite on the free nodes, it spreads the initial
        # guess's constraint corrections smoothly instead of as spikes next to the fixed
        # nodes, and it is the shift of the inertia correction.
        d2 = np.array([1.0, -2.0, 1.0])
        smooth_stage = np.broadcast_to(np.kron(np.outer(d2, d2), np.eye(n)), (S, 3 * n, 3 * n))
        smooth_band = np.bincount(
            linq, weights=smooth_stage[mHq], minlength=(bwq + 1) * nq
        ).reshape(bwq + 1, nq)
        return cls(
            n=n, m=m, steps=N, copies=B, chain_stages=N - 1, stages=S,
            stage_active=stage_active, n_unknowns=nvar, n_free_q=nq, free_q=free_q,
            multiplier_positions=nu_pos, stage_node_index=gz, stage_multiplier_index=gn,
            free_coordinate=mg, imposed=mc, every_stage_imposed=bool(np.all(mc)),
            gradient_rows=gz[mg], gradient_free_q=gzq[mg], constraint_rows=gn[mc],
            hessian_mask=mH, hessian_entries=np.flatnonzero(mH), jacobian_mask=mA,
            bandwidth=bw, band_rows=ab_rows,
            band_position=cols * ab_rows + (2 * bw + rows - cols),
            multiplier_diagonal=nu_pos * ab_rows + 2 * bw,
            reduced_hessian_mask=mHq,
            reduced_hessian_entries=np.flatnonzero(mHq),  # (take is faster than the mask)
            reduced_bandwidth=bwq, reduced_band_position=linq,
            smoothing_values=smooth_stage[mH], smoothing_band=smooth_band,
        )


class BandLU(NamedTuple):
    """LU factors of a banded KKT matrix as scipy's ``dgbtrf`` returns them: the band in
    LAPACK gbsv storage (band_rows, n_unknowns), Fortran order, and 0-based pivots."""

    band: np.ndarray
    pivots: np.ndarray
