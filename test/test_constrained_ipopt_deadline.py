"""The constrained IPOPT stops at the request's deadline, not after a time limit of its
own counted from its start.

Its max_wall_time is fixed when it is built and starts when IPOPT starts, so a request
whose interior point failed first (or whose map built the fallback's distance function
first) ran up to the whole time limit again in IPOPT: 9.2 s for time_limit 5 s on the
AWS bookstore map, reported solved.  The deadlines here are injected (one already past),
so nothing depends on the machine's speed."""
import time

import pytest

from vi_planner.core import BoundaryState, Circle, Inequalities, InequalityStructure, Planner, PlannerOptions
from vi_planner.core import get_system
from vi_planner.core.result import SOLVED, TIME_LIMIT

REQUEST = (BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.2, 0.0]), 6.0)
AROUND = Inequalities(obstacles=[Circle(1.0, 0.1, 0.3)])


@pytest.fixture(scope="module")
def planner():
    return Planner(get_system("unicycle"), 40, PlannerOptions(method="ipopt", max_iterations=500, time_limit=60.0),
                   inequalities=InequalityStructure(max_circles=1, max_polygons=0, max_footprint_circles=1))


def test_a_past_deadline_stops_ipopt_at_its_first_iteration(planner):
    ipopt = planner.inequality_planning.ipopt()
    free = ipopt.solve(*REQUEST, AROUND)
    assert free.status == SOLVED and free.iterations > 3, free.message
    stopped = ipopt.solve(*REQUEST, AROUND, deadline=time.monotonic() - 1.0)
    assert stopped.status == TIME_LIMIT and stopped.iterations <= 1, stopped.message
    assert "IPOPT reached the time limit" in stopped.message


def test_a_request_passes_its_deadline_to_ipopt(planner, monkeypatch):
    ipopt = planner.inequality_planning.ipopt()
    seen = []
    solve = ipopt.solve

    def spy(*args, **kwargs):
        seen.append(kwargs.get("deadline"))
        return solve(*args, **kwargs)

    monkeypatch.setattr(ipopt, "solve", spy)
    deadline = time.monotonic() + 30.0   # (before the planner's own 60 s)
    res = planner.solve(*REQUEST, inequalities=AROUND, deadline=deadline)
    assert res.success, res.message
    assert seen == [deadline]
