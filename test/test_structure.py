"""Structure preservation of the discrete variational integrator (quick forms of the study).

study/figures.py produces the figures of docs/validation.md from study.validation;
these tests assert the same quantities at small sizes, against facts that do not come
from the code under test: the theorems of the paper (Upsilon_d preserves Omega_d, the
momentum maps of symmetries are constant), the conservation of the continuous energy by
the exact flow, a hand derivation of the particle's energy, the core's own flow map, and
orders measured across resolutions.  Each check also has a counterpart that must fail
(a non-variational map on the same space, a non-symmetry, a first-order treatment), so
that a measure that is trivially small cannot pass.
"""
import math

import numpy as np
import pytest

from study import validation as V
from vi_planner.core import DiscreteFlow, discrete_momentum, get_system

SYSTEMS = ("particle", "unicycle", "bicycle")


@pytest.fixture(scope="module")
def plans():
    """Optimal plans with h = 0.05 (the windows the structure is measured at)."""
    return {name: V.plan_for_structure(name, 0.05) for name in SYSTEMS}


def _maps(name, res, variant="variational"):
    return V.StepMaps(get_system(name), float(res.t[1] - res.t[0]), variant=variant)


# --------------------------------------------------------------------- the step map itself
@pytest.mark.parametrize("name", SYSTEMS)
def test_step_map_is_the_cores_discrete_flow(plans, name):
    """The map measured here is the shipped Upsilon_d: same image, and its implicit-function
    Jacobian matches central differences of DiscreteFlow.step."""
    res = plans[name]
    assert res.success, res.message
    maps = _maps(name, res)
    h = maps.h
    flow = DiscreteFlow(get_system(name), h)
    c = res.steps // 3
    x = maps.window(res.q, res.multipliers, c)

    def core_step(x):
        q4, nu2 = maps.unpack(x)
        qo, lo = flow.step(q4, nu2 / h**3)
        return maps.pack(qo, lo * h**3)

    np.testing.assert_allclose(maps.step(x), core_step(x), rtol=0, atol=1e-12)
    # the plan itself is an orbit: the next window of the plan is the image
    np.testing.assert_allclose(maps.step(x), maps.window(res.q, res.multipliers, c + 1), atol=1e-8)
    D = maps.jacobian(x)
    eps = 1e-6
    fd = np.empty_like(D)
    for j in range(maps.dim):
        e = np.zeros(maps.dim)
        e[j] = eps
        fd[:, j] = (core_step(x + e) - core_step(x - e)) / (2 * eps)
    assert np.linalg.norm(fd - D) <= 1e-6 * np.linalg.norm(D)


def test_both_maps_discretise_the_same_extremal_equations():
    """Samples of a continuous extremal (ContinuousEL, derived here from the system data)
    satisfy the step equations of Upsilon_d (the core's model) and of the finite-difference
    contrast up to O(h^2): the contrast is a genuine second-order discretisation of the
    same equations, not a strawman, and the core's discrete problem has these extremals
    as its continuum limit."""
    cel, state = V.particle_energy_state()
    system = get_system("particle")
    for variant in V.VARIANTS:
        errs = [V.truncation_error(V.StepMaps(system, h, variant=variant), cel, state) for h in (0.04, 0.02, 0.01)]
        order = V.fit_order([25, 50, 100], errs)
        assert 1.8 <= order <= 2.2, (variant, errs)
        assert errs[-1] < 1e-2


# --------------------------------------------------------------------- symplecticity
@pytest.mark.parametrize("name", SYSTEMS)
def test_upsilon_preserves_omega_to_round_off(plans, name):
    """Remark 1: (D Upsilon)^T Omega(Upsilon x) D Upsilon = Omega(x) on T(Mbar_d x R^2m),
    at every window of the plan; the finite-difference map on the same space does not."""
    res = plans[name]
    var, fd = _maps(name, res), _maps(name, res, "finite_difference")
    d_var, d_fd = [], []
    for c in range(2, res.steps - 1, 3):
        x = var.window(res.q, res.multipliers, c)
        out = V.symplectic_defect(var, x, 1)
        d_var.append(out["defect"][0])
        assert out["tangency"][0] < 1e-12  # D Upsilon maps the tangent space into itself
        d_fd.append(V.symplectic_defect(fd, x, 1)["defect"][0])
    assert max(d_var) < 1e-13, max(d_var)
    assert min(d_fd) > 1e-4, min(d_fd)
    assert min(d_fd) > 1e9 * max(d_var)


@pytest.mark.parametrize("name", SYSTEMS)
def test_omega_is_nondegenerate_on_the_tangent_space(plans, name):
    """The restricted two-form is symplectic (rank 4n of dimension 4n), so a small defect
    is not the defect of a vanishing form."""
    res = plans[name]
    maps = _maps(name, res)
    x = maps.window(res.q, res.multipliers, res.steps // 2)
    B = maps.tangent_basis(x)
    assert B.shape[1] == 4 * maps.n
    s = np.linalg.svd(B.T @ maps.omega(x) @ B, compute_uv=False)
    assert s[-1] > 1e-8 * s[0], s


def test_symplecticity_holds_for_every_step_size():
    rows = V.symplecticity_vs_h("particle", steps=(21, 41, 81))
    assert max(rows["variational"]) < 1e-13
    assert min(rows["finite_difference"]) > 1e-3
    # The contrast's defect shrinks as h -> 0 (it is consistent), measured order ~1.
    assert 0.8 <= rows["order_finite_difference"] <= 1.6, rows


def test_composite_maps_stay_at_the_round_off_scale():
    """Over k steps the defect grows only with the round-off of the products of Jacobians
    (the flow is unstable); the contrast's grows far above that scale."""
    out = V.symplecticity_composite("particle", k_max=12)
    var, fd = out["variational"], out["finite_difference"]
    assert all(d <= s for d, s in zip(var["defect"], var["roundoff_scale"])), var
    assert all(d > 1e3 * s for d, s in zip(fd["defect"], fd["roundoff_scale"])), fd


# --------------------------------------------------------------------- momentum maps
@pytest.mark.parametrize("name", SYSTEMS)
def test_symmetries_leave_the_stage_invariant(plans, name):
    """The generators used for the momentum maps are symmetries of Lbar_d + lambda Phi_d;
    a coordinate that is not cyclic (y of the particle, theta of the robots as a pure
    translation) is detected as such."""
    res = plans[name]
    system = get_system(name)
    maps = _maps(name, res)
    x = maps.window(res.q, res.multipliers, res.steps // 2)
    for label, gen in V.symmetry_generators(system).items():
        assert V.check_invariance(maps, gen, x) < 1e-9, label
    e = np.zeros(system.n)
    e[1 if name == "particle" else 2] = 1.0
    assert V.check_invariance(maps, lambda q: e, x) > 1e-4


@pytest.mark.parametrize("name", SYSTEMS)
def test_momentum_maps_are_constant_along_upsilon(name):
    """Remark 2 along the core's DiscreteFlow (translations, and the rotation of the planar
    robots), against the non-variational map from the same window, whose momenta drift."""
    out = V.momentum_run(name, max_time=3.0 if name != "bicycle" else 1.5)
    var, fd = out["runs"]["variational"], out["runs"]["finite_difference"]
    assert var["steps"] >= 70, var["stop"]
    for label, m in var["momenta"].items():
        assert abs(m["J0"]) > 1e-2, label  # a real, non-zero momentum
        assert m["max_rel_change"] < 1e-8, (label, m["max_rel_change"])
    assert max(m["max_rel_change"] for m in fd["momenta"].values()) > 1e-4
    # ... and that drift is what the discrete Noether identity says it is: the contrast's
    # residual in Upsilon_d's equations, accumulated
    for label, m in fd["momenta"].items():
        assert m["noether_identity_error"] < 1e-6, label
    # the core's momentum map gives the same numbers on the same orbit
    for coord, diff in var["core_momentum_agreement"].items():
        assert diff < 1e-10, coord


def test_core_momentum_matches_theta_on_a_plan(plans):
    res = plans["particle"]
    maps = _maps("particle", res)
    h = maps.h
    J_core = h * discrete_momentum(maps.model, res.q, res.multipliers, h, 2)
    gen = V.symmetry_generators(get_system("particle"))["translation z"]
    # core index c = 1 .. N-2 is the window (q_c-1 .. q_c+2) = StepMaps window c + 1
    mine = [V.momentum(maps, maps.window(res.q, res.multipliers, c + 1), gen) for c in range(1, res.steps - 2)]
    np.testing.assert_allclose(J_core[: len(mine)], mine, rtol=1e-10)


# --------------------------------------------------------------------- energy
def test_particle_energy_matches_the_hand_derivation():
    """CasADi's E = (dL/dqd - D dL/dqdd) qd + dL/dqdd qdd - L for the particle against the
    formula derived by hand (with the paper's typos fixed); lambda drops out identically."""
    cel = V.ContinuousEL(get_system("particle"))
    rng = np.random.default_rng(5)
    for _ in range(20):
        q, q1, q2, q3 = rng.normal(size=(4, 3))
        lam = rng.normal(size=1)
        E = float(cel.energy(q, q1, q2, q3, lam))
        assert E == pytest.approx(V.particle_energy_hand(q, q1, q2, q3), rel=1e-12, abs=1e-12)
        assert float(cel.energy(q, q1, q2, q3, lam + 3.0)) == pytest.approx(E, rel=1e-12, abs=1e-12)


def test_continuous_energy_is_a_first_integral():
    """E is conserved by the exact extremal flow (time invariance), so RK4 conserves it up to
    its own O(h^4) error: a wrong Euler-Lagrange derivation would show an O(1) drift."""
    cel, state = V.particle_energy_state()
    errs = []
    for h in (0.02, 0.01):
        S = V.rk_run(cel.rhs, state, h, int(round(4.0 / h)), "rk4")
        E = np.array(cel.state_energy.map(len(S))(S.T)).ravel()
        errs.append(np.max(np.abs(E - E[0])))
        assert max(abs(float(cel.state_phi(s))) for s in S[::20]) < 1e-6  # stays on phi = 0
    assert errs[-1] < 1e-6 * max(1.0, abs(float(cel.state_energy(state))))
    assert 3.5 <= math.log2(errs[0] / errs[1]) <= 4.5, errs


def test_discrete_energy_along_optimal_plans_varies_at_second_order():
    rows = V.energy_along_plans((41, 81, 161))
    assert 1.8 <= rows["order_variation"] <= 2.2, rows
    # the three plans agree on the energy to O(h^2)
    assert abs(rows["mean"][-1] - rows["mean"][-2]) < 2 * rows["variation"][-2]


def test_energy_along_long_runs():
    """Long runs (t = 0..30, 750 and 1500 steps) through a burst of control effort:
    every method's error scales with its order before the burst; Upsilon_d returns to
    its level afterwards, the same-order non-variational methods keep an offset."""
    res = V.energy_study(hs=(0.04, 0.02), keep_series=False)
    m = res["methods"]
    for method, p in (("variational", 2), ("finite_difference", 2), ("rk2", 2), ("rk4", 4)):
        assert p - 0.3 <= m[method]["order_quiet"] <= p + 0.3, (method, m[method]["quiet"])
    vi = m["variational"]
    for i in range(2):
        assert abs(vi["jump"][i]) < 0.1 * vi["quiet"][i], vi
        for other in ("finite_difference", "rk2"):
            assert abs(m[other]["jump"][i]) > 20 * abs(vi["jump"][i]), (other, m[other]["jump"], vi["jump"])
            assert abs(m[other]["jump"][i]) > m[other]["level_before"][i]


# --------------------------------------------------------------------- convergence, paper example
def test_convergence_study_orders():
    """Quick form of the convergence figure: centred constraint + centred boundary pairs
    converge at second order, forward boundary pairs at first order."""
    res = V.convergence_study("particle", steps=(25, 50, 100), forms=(("centred", "centred"), ("centred", "forward")),
                              ref_segments=60)
    cc, cf = res["centred/centred"], res["centred/forward"]
    assert all(s == "solved" for s in cc["status"] + cf["status"])
    for key in ("order_cost_error", "order_q_error"):
        assert 1.8 <= cc[key] <= 2.2, (key, cc)
        assert 0.8 <= cf[key] <= 1.2, (key, cf)


def test_paper_example_area_law():
    """The z gained equals the area swept, sum_k y_k (x_k+1 - x_k-1)/2, exactly (the centred
    constraint telescopes), and the loop returns to x = y = 0 at rest with z = 1."""
    examples = V.paper_examples(steps=41, ref_segments=60)
    for e in examples:
        res = e["result"]
        assert res.success, res.message
        assert e["dz_discrete"] == pytest.approx(e["area_discrete"], abs=1e-10)
        assert e["q_error"] < 0.05
    loop = examples[1]["result"]
    np.testing.assert_allclose(loop.path_q[-1], [0.0, 0.0, 1.0], atol=1e-12)
