"""Unusual but valid requests with inequalities, and bad ones, as a user may give them.

Every solved plan here is checked with the test's own formulas: the nodes, the bounds
written out from them, and circle clearances sampled densely on the straight segments
between the nodes.
"""
import numpy as np
import pytest

from vi_planner.core import (
    BoundaryState,
    Circle,
    Footprint,
    Inequalities,
    InequalityStructure,
    Planner,
    PlannerOptions,
    get_system,
)

DENSE = 32  # samples per interval for the clearance checks


def dense_xy(q):
    """(x, y) on the straight segments between the nodes, DENSE samples per interval."""
    s = np.linspace(0.0, 1.0, DENSE, endpoint=False)
    xy = q[:-1, None, :2] * (1 - s)[None, :, None] + q[1:, None, :2] * s[None, :, None]
    return np.vstack([xy.reshape(-1, 2), q[-1:, :2]])


@pytest.fixture(scope="module")
def unicycle_planner():
    structure = InequalityStructure(max_circles=2, max_polygons=0, max_footprint_circles=1)
    return Planner(get_system("unicycle"), 40, PlannerOptions(constraint_form="midpoint"), inequalities=structure)


def test_staying_at_rest_is_a_plan(unicycle_planner):
    """Start = goal: the plan is to stay.  At rest every term of the slip measure is
    round-off of one size, which must not read as a plan that slips between its nodes."""
    q = [-1.5, -0.5, 0.0]
    ineq = Inequalities(obstacles=[Circle(1.3, 1.0, 0.3)])
    res = unicycle_planner.solve(BoundaryState(q), BoundaryState(q), 2.0, inequalities=ineq, warm_start=False)
    assert res.success, res.message
    assert np.max(np.abs(np.asarray(res.q) - q)) <= 1e-6
    assert np.min(np.hypot(*(dense_xy(np.asarray(res.q)) - [1.3, 1.0]).T)) >= 0.3
