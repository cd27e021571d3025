"""Order of convergence of the discrete optimum to the continuous one.

The continuous optimum comes from study.reference: Gauss-Legendre collocation of the
first-order system obtained by eliminating the constraint (state (q, w), qdot = Y(q) w),
a transcription that shares no code with the discrete variational planner."""
import math

import numpy as np
import pytest

from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
from study.reference import continuous_reference

CASES = {
    "particle": ([0, 0, 0], [1, 0.5, 0.8], 2.0),
    "unicycle": ([0, 0, 0], [0, 0.5, 0], 3.0),  # parallel parking
    "bicycle": ([0, 0, 0, 0], [1.0, 0.5, 0, 0], 3.0),  # lane change
}


@pytest.fixture(scope="module")
def references():
    out = {}
    for name, (p0, pT, T) in CASES.items():
        system = get_system(name)
        z = np.zeros(system.n)
        ref = continuous_reference(system, p0, z, pT, z, T, segments=120, degree=3)
        assert ref.success, ref.status
        out[name] = ref
    return out


def plans(name, steps, **options):
    p0, pT, T = CASES[name]
    system = get_system(name)
    results = []
    for N in steps:
        res = Planner(system, N, PlannerOptions(tolerance=1e-10, **options)).solve(
            BoundaryState(p0), BoundaryState(pT), T
        )
        assert res.success, (N, res.message)
        results.append(res)
    return results


def orders(errors):
    return [math.log2(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]


def test_particle_cost_converges_at_second_order(references):
    ref = references["particle"]
    steps = (25, 50, 100, 200)
    errs = [abs(r.cost - ref.cost) for r in plans("particle", steps)]
    obs = orders(errs)
    assert all(1.8 <= o <= 2.2 for o in obs), (errs, obs)
    assert errs[-1] < 1e-3 * ref.cost


def test_particle_trajectory_converges_at_second_order(references):
    """Max error of q over the uniform samples on [0, T] against the interpolated reference."""
    ref = references["particle"]
    errs = []
    for r in plans("particle", (25, 50, 100, 200)):
        errs.append(np.max(np.abs(r.path_q - ref.q_at(r.path_t))))
    obs = orders(errs)
    assert all(1.7 <= o <= 2.3 for o in obs), (errs, obs)


def test_forward_boundary_pairs_are_only_first_order(references):
    """q0 = p0, q1 = p0 + h v0 with h = T/N costs an order (docs/core.md, "Grid")."""
    ref = references["particle"]
    errs = [abs(r.cost - ref.cost) for r in plans("particle", (50, 100, 200), boundary="forward")]
    obs = orders(errs)
    assert all(0.8 <= o <= 1.3 for o in obs), (errs, obs)


@pytest.mark.parametrize("name", ["unicycle", "bicycle"])
def test_robot_costs_converge_to_the_continuous_optimum(references, name):
    ref = references[name]
    errs = [abs(r.cost - ref.cost) for r in plans(name, (40, 80, 160))]
    obs = orders(errs)
    assert all(1.7 <= o <= 2.3 for o in obs), (errs, obs)
    assert errs[-1] < 1e-2 * ref.cost


def test_forward_constraint_of_eq_17_is_only_first_order(references):
    """The one-sided constraint mu(q_k)(q_k+1 - q_k)/h of eq. (17) is O(h) consistent; the
    centred form of sec. 3.2 is what gives second order."""
    ref = references["particle"]
    errs = [abs(r.cost - ref.cost) for r in plans("particle", (50, 100, 200), constraint_form="forward")]
    obs = orders(errs)
    assert all(0.8 <= o <= 1.3 for o in obs), (errs, obs)
