"""The compiled rows of a map's distance field (vi_planner.core.field_kernel) against the
numpy FieldRows and against finite differences, on a real map."""
import gc
import types
from pathlib import Path

import numpy as np
import pytest

from vi_planner.core.field_kernel import CompiledFieldRows, compiled_field_rows, why_not_compiled
from vi_planner.core.field_rows import FieldRows
from vi_planner.core.inequalities import Circle
from vi_planner.core.systems import get_system
from vi_planner.maps import load_map
from vi_planner.maps.planning import PreparedMap

MAP = Path(__file__).parent / "data" / "maps" / "tb3_sandbox.yaml"
EPS = 1e-3

CASES = {
    "unicycle": (("unicycle", {}), [[0.0, 0.0, 0.2]]),
    "bicycle": (("bicycle", {"wheelbase": 0.3}), [[0.0, 0.0, 0.15], [0.15, 0.0, 0.15], [0.3, 0.0, 0.15]]),
    # no yaw: the footprint offsets stay fixed in the map frame
    "particle": (("particle", {}), [[0.1, -0.05, 0.1]]),
}


@pytest.fixture(scope="module")
def field():
    return PreparedMap(load_map(str(MAP))).field


def stage_inputs(system, field, S, rng):
    """S random stage inputs [q_k-1; q_k; q_k+1]: midpoints near the map's walls and over
    the lattice and beyond it (clamped, on one axis or both), steps of a few cells, any yaw."""
    n, pose = system.n, system.pose_coordinates
    xmin, xmax, ymin, ymax = field.bounds
    q = rng.normal(size=(S, 3, n))
    xy = rng.uniform((xmin - 3.0, ymin - 3.0), (xmax + 3.0, ymax + 3.0), size=(S, 2))
    # half of them near the walls, where the field bends
    (x0, y0), res = field.lattice_origin, field.resolution
    walls = np.argwhere(np.abs(field.values) < 0.3)[:, ::-1] * res + (x0, y0)
    near = rng.random(S) < 0.5
    xy[near] = walls[rng.integers(len(walls), size=near.sum())] + rng.uniform(-res, res, size=(near.sum(), 2))
    q[:, :, pose["x"]] = xy[:, :1] + rng.normal(0, 0.1, size=(S, 3))
    q[:, :, pose["y"]] = xy[:, 1:] + rng.normal(0, 0.1, size=(S, 3))
    if "yaw" in pose:
        q[:, :, pose["yaw"]] = rng.uniform(-np.pi, np.pi, size=(S, 1)) + rng.normal(0, 0.3, size=(S, 3))
    return q.reshape(S, 3 * n)


def multipliers(S, R, rng):
    mult = rng.uniform(0.1, 3.0, size=(S, R))
    mult[rng.random(size=(S, R)) < 0.25] = 0.0
    mult[::7] = 0.0  # whole stages without weight
    return mult


def close(a, b, rel):
    return np.max(np.abs(a - b), initial=0.0) <= rel * max(np.max(np.abs(b), initial=0.0), 1.0)


def centres(system, footprint, z):
    n, pose = system.n, system.pose_coordinates
    mid = 0.5 * (z[:, n : 2 * n] + z[:, 2 * n :])
    yaw = mid[:, pose["yaw"]] if "yaw" in pose else np.zeros(len(z))
    c, s = np.cos(yaw), np.sin(yaw)
    return [np.stack([mid[:, pose["x"]] + c * bx - s * by, mid[:, pose["y"]] + s * bx + c * by], axis=1)
            for bx, by, _ in footprint]


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_rows_equal_numpy_rows_and_finite_differences(field, case):
    (name, params), footprint = CASES[case]
    system = get_system(name, **params)
    footprint = np.array(footprint)
    rng = np.random.default_rng(7)
    S, n3 = 400, 3 * system.n
    z = stage_inputs(system, field, S, rng)
    compiled = compiled_field_rows(system, [field], footprint, EPS)
    assert compiled is not None, why_not_compiled([field])
    reference = FieldRows(system, [field], footprint, EPS)
    R = reference.count
    mult = multipliers(S, R, rng)
    assert compiled.labels == reference.labels and compiled.count == R
    # the inputs reach every clamping case: inside, beyond an edge on one axis, on both
    xmin, xmax, ymin, ymax = field.bounds
    P = np.concatenate(centres(system, footprint, z))
    out_x = (P[:, 0] < xmin) | (P[:, 0] > xmax)
    out_y = (P[:, 1] < ymin) | (P[:, 1] > ymax)
    for where in (~out_x & ~out_y, out_x & ~out_y, ~out_x & out_y, out_x & out_y):
        assert where.sum() >= 5
    # and obstacles close enough for the field's curvature to matter
    assert np.mean(np.abs(field.evaluate(P)) < 0.5) > 0.3

    g, J, H = compiled(z, mult)
    g0, J0, H0 = reference(z, mult)
    assert (g.shape, J.shape, H.shape) == ((S, R), (S, R, n3), (S, n3, n3))
    assert close(g, g0, 1e-12) and close(J, J0, 1e-12) and close(H, H0, 1e-12)
    assert np.max(np.abs(H0)) > 1.0  # (not all zero)

    # independently: J by central differences of g, H by central differences of mult . J
    h = 1e-6
    Jn, Hn = np.empty_like(J), np.empty_like(H)
    for i in range(n3):
        zp, zm = z.copy(), z.copy()
        zp[:, i] += h
        zm[:, i] -= h
        (gp, Jp, _), (gm, Jm, _) = compiled(zp, mult), compiled(zm, mult)
        Jn[:, :, i] = (gp - gm) / (2 * h)
        Hn[:, :, i] = np.einsum("sr,sra->sa", mult, Jp - Jm) / (2 * h)
    assert close(J, Jn, 1e-6)
    assert close(H, Hn, 1e-6)


def test_fresh_outputs_and_every_entry_written(field):
    """Each call returns new arrays, and entries FieldRows leaves zero are zero even in
    memory that held other values (np.empty outputs)."""
    system = get_system("bicycle", wheelbase=0.3)
    footprint = np.array(CASES["bicycle"][1])
    rng = np.random.default_rng(3)
    rows = CompiledFieldRows(system, field, footprint, EPS)
    reference = FieldRows(system, [field], footprint, EPS)
    outs = []
    for _ in range(3):
        z = stage_inputs(system, field, 50, rng)
        mult = multipliers(50, rows.count, rng)
        junk = [np.full(s, 1e300) for s in ((50, 3), (50, 3, 12), (50, 12, 12))]  # noqa: F841 (dirty heap)
        del junk
        out = rows(z, mult)
        for a, b in zip(out, reference(z, mult)):
            assert close(a, b, 1e-12)
        outs.append(out)
    assert not any(np.shares_memory(a, b) for a, b in zip(outs[0], outs[1]))


def test_the_rows_keep_the_field_data_alive(field):
    """The C side points at the coefficients and footprint: they live as long as the rows,
    not as long as the caller's objects."""
    system = get_system("unicycle")
    footprint = np.array([[0.05, 0.0, 0.2]])
    copy = types.SimpleNamespace(coefficients=np.array(field.coefficients), lattice_origin=field.lattice_origin,
                                 resolution=field.resolution, values=np.array(field.values))
    rows = CompiledFieldRows(system, copy, footprint.copy(), EPS)
    del copy
    gc.collect()
    _ = [np.full(field.coefficients.shape, -7.0) for _ in range(4)]
    rng = np.random.default_rng(5)
    z = stage_inputs(system, field, 60, rng)
    mult = multipliers(60, 1, rng)
    for a, b in zip(rows(z, mult), FieldRows(system, [field], footprint, EPS)(z, mult)):
        assert close(a, b, 1e-12)


def test_not_finite_centres_raise_as_numpy_does(field):
    system = get_system("unicycle")
    rows = CompiledFieldRows(system, field, np.array([[0.0, 0.0, 0.2]]), EPS)
    z = stage_inputs(system, field, 4, np.random.default_rng(1))
    z[2, 3] = np.nan  # x of q_k
    with pytest.raises(ValueError, match="points must be finite"):
        FieldRows(system, [field], rows.footprint, EPS)(z, np.ones((4, 1)))
    with pytest.raises(ValueError, match="points must be finite"):
        rows(z, np.ones((4, 1)))
    with pytest.raises(ValueError, match=r"expected \(4, 9\) and \(4, 1\)"):
        rows(z[:, :6], np.ones((4, 1)))


def test_only_one_distance_field_is_compiled(field):
    system = get_system("unicycle")
    footprint = np.array([[0.0, 0.0, 0.2]])
    circle = Circle(1.0, 0.0, 0.3)
    for fields, reason in (([], "0 fields"), ([field, field], "2 fields"), ([circle], "no B-spline distance field")):
        assert compiled_field_rows(system, fields, footprint, EPS) is None
        assert reason in why_not_compiled(fields)
    assert why_not_compiled([field]) == ""
