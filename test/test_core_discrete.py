"""The generic discrete construction against hand-written formulas and finite differences."""
import casadi as ca
import numpy as np
import pytest

from vi_planner.core import DiscreteModel, get_system, make_system
from vi_planner.core.errors import InvalidSystem


def paper_particle_lbar(a, b, c, h):
    """Sec. 3.2 with the typo fixed: 1/2[(D2x + y_k+1 D2z)^2 + (D2y)^2], D2 q = (c - 2b + a)/h^2."""
    d2 = (c - 2 * b + a) / h**2
    return 0.5 * ((d2[0] + b[1] * d2[2]) ** 2 + d2[1] ** 2)


def paper_particle_phi(a, b, c, h):
    return (c[2] - a[2]) / (2 * h) - b[1] * (c[0] - a[0]) / (2 * h)


def test_generic_particle_reproduces_section_3_2():
    model = DiscreteModel(get_system("particle"), "centred")
    rng = np.random.default_rng(42)
    for _ in range(50):
        a, b, c = rng.normal(size=(3, 3))
        h = rng.uniform(0.01, 0.5)
        lbar = float(model.Lbar(a, b, c, h, [1.0, 1.0]))
        phi = float(model.Phi(a, b, c, h))
        ref_l = paper_particle_lbar(a, b, c, h)
        ref_p = paper_particle_phi(a, b, c, h)
        assert abs(lbar - ref_l) <= 1e-10 * max(1.0, abs(ref_l))
        assert abs(phi - ref_p) <= 1e-10 * max(1.0, abs(ref_p))


def test_metric_normalisation_divides_by_c_ab():
    """With C^ab (eq. 14) the particle's first control picks up 1/(1 + y^2); u2 is unchanged."""
    ident = DiscreteModel(get_system("particle"), "centred")
    metric = DiscreteModel(get_system("particle", normalization="metric"), "centred")
    rng = np.random.default_rng(1)
    a, b, c = rng.normal(size=(3, 3))
    h = 0.1
    ui = np.asarray(ident.controls(a, b, c, h)).ravel()
    um = np.asarray(metric.controls(a, b, c, h)).ravel()
    np.testing.assert_allclose(um, [ui[0] / (1 + b[1] ** 2), ui[1]], rtol=1e-12)


def test_forward_constraint_is_eq_17():
    model = DiscreteModel(get_system("unicycle"), "forward")
    rng = np.random.default_rng(3)
    a, b, c = rng.normal(size=(3, 3))
    h = 0.2
    expected = (np.sin(b[2]) * (c[0] - b[0]) - np.cos(b[2]) * (c[1] - b[1])) / h
    assert float(model.Phi(a, b, c, h)) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("name", ["particle", "unicycle", "bicycle"])
def test_discrete_lagrangian_derivatives_match_finite_differences(name):
    system = get_system(name)
    model = DiscreteModel(system)
    rng = np.random.default_rng(7)
    a, b = rng.uniform(-0.5, 0.5, size=(2, system.n))
    h, eps = 0.05, 1e-6
    d1 = np.asarray(model.D1Ld(a, b, h)).ravel()
    d2 = np.asarray(model.D2Ld(a, b, h)).ravel()
    for i in range(system.n):
        e = np.zeros(system.n)
        e[i] = eps
        fd1 = (float(model.Ld(a + e, b, h)) - float(model.Ld(a - e, b, h))) / (2 * eps)
        fd2 = (float(model.Ld(a, b + e, h)) - float(model.Ld(a, b - e, h))) / (2 * eps)
        assert fd1 == pytest.approx(d1[i], rel=1e-6, abs=1e-7)
        assert fd2 == pytest.approx(d2[i], rel=1e-6, abs=1e-7)


def test_discrete_controls_of_unicycle_are_force_and_torque():
    """On a smooth motion, eq. (16) recovers m * (acceleration along the heading) and J * thetadd,
    to O(h^2) (central differences), against the continuous controlled equations."""
    m, J = 2.0, 0.3
    model = DiscreteModel(get_system("unicycle", m=m, J=J))

    def q(t):  # a motion obeying the no-slip constraint: speed v(t) along heading theta(t)
        th = 0.3 * t + 0.2 * t**2
        # x, y from integrating v = 1 + t along the heading, by fine quadrature
        s = np.linspace(0, t, 2001)
        ths = 0.3 * s + 0.2 * s**2
        vs = 1 + s
        return np.array([np.trapezoid(vs * np.cos(ths), s), np.trapezoid(vs * np.sin(ths), s), th])

    t0 = 0.7
    errs = []
    for h in (0.02, 0.01):
        u = np.asarray(model.controls(q(t0 - h), q(t0), q(t0 + h), h)).ravel()
        exact = np.array([m * 1.0, J * 0.4])  # m * dv/dt, J * thetadd
        errs.append(np.max(np.abs(u - exact)))
    assert errs[1] < 1e-3
    assert errs[0] / errs[1] > 3.0  # second order in h


def test_inconsistent_system_is_refused():
    with pytest.raises(InvalidSystem, match="span ker mu"):
        make_system(
            "bad", ("x", "y"), ("u",),
            metric=lambda q: ca.SX.eye(2),
            constraints=lambda q: ca.horzcat(1, 0),
            controls=lambda q: ca.vertcat(1, 0),  # violates mu Y = 0
        )
    with pytest.raises(InvalidSystem, match="positive definite"):
        make_system(
            "bad", ("x", "y"), ("u",),
            metric=lambda q: ca.diag(ca.vertcat(1, -1)),
            constraints=lambda q: ca.horzcat(1, 0),
            controls=lambda q: ca.vertcat(0, 1),
        )
