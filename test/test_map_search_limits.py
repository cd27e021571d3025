"""The seed search inside the time limit: A* asks the time left as it goes, and Dijkstra
(which cannot be interrupted) is not started without the time it needs.  The clocks are
injected (every reading costs a fixed time), so nothing asserts on the wall clock.  No ROS."""
import numpy as np
import pytest

from test_map_limits import CostlyClock
from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
from vi_planner.core.result import TIME_LIMIT
from vi_planner.maps import OccupancyGrid, SeedSearch


def trap_grid():
    """40 m x 40 m at 5 cm (640 000 cells), the goal inside a U open on the far side: the
    straight line is blocked and weighted A* fills the space in front of the U first."""
    data = np.zeros((800, 800), np.int8)
    data[100:700, 500:520] = 100     # the U's bottom, across the straight line
    data[100:120, 500:760] = 100     # its arms, open at x > 38 m
    data[680:700, 500:760] = 100
    return OccupancyGrid(data, 0.05, (0.0, 0.0))


START, GOAL = (2.0, 20.0), (30.0, 20.0)


@pytest.fixture(scope="module")
def trap():
    from vi_planner.maps.planning import PreparedMap

    return PreparedMap(trap_grid())


def test_a_seed_search_past_the_time_limit_stops_and_says_so(trap):
    """Each clock reading costs 2 ms and the limit is 0.5 s: the search runs out after
    about 250 readings.  It read no clock before, so it ran A* to its budget (32 000
    expansions, more than 15 000 here) and then Dijkstra, whatever the limit (on a
    4000 x 4000 map, 13.5 s of search under a 5 s limit); now A* stops, and the plan is a
    time limit naming the search."""
    from vi_planner.maps.planning import MapPlanner, MapSettings

    mp = MapPlanner(Planner(get_system("unicycle"), 60, PlannerOptions(time_limit=0.5)), trap)
    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.05, horizon_mode="path", cruise_speed=0.5)
    mp.plan(BoundaryState([*START, 0.0]), BoundaryState([*START, 0.5]), None, settings)  # (the search's build)
    mp.clock = CostlyClock(0.002)
    plan = mp.plan(BoundaryState([*START, 0.0]), BoundaryState([*GOAL, 0.0]), None, settings)
    assert plan.status == TIME_LIMIT, plan.message
    assert "time limit of 0.5 s reached in the seed search (A* expanded" in plan.message
    assert "solve" not in plan.timings
    assert mp.clock.readings < 400  # (it stopped at the limit: 64 expansions a reading)


def test_dijkstra_is_not_started_without_the_time_it_needs(trap):
    from vi_planner.maps.errors import SearchTimeLimit

    search = SeedSearch(trap.field, 0.25)
    search.ASTAR_SHARE = 10**6  # (A*'s budget: 64 expansions, so Dijkstra would follow)
    with pytest.raises(SearchTimeLimit) as err:
        search.find(START, GOAL, time_left=lambda: 1e-3)
    assert err.value.status == TIME_LIMIT
    assert "Dijkstra on the" in str(err.value) and "more than the 0.001 s left" in str(err.value)
    path = search.find(START, GOAL, time_left=lambda: 10.0)  # (with the time: Dijkstra's path)
    assert path.points[0].tolist() == list(START) and path.expanded > 64
    assert search.field.polyline_clearance(path.points) >= 0.25


def test_dijkstras_graph_is_built_at_its_first_use_inside_the_time_it_needs(trap):
    """A map planner's search leaves Dijkstra's graph (most of its preparation: 3.3 of
    4 s on a mostly free 4000 x 4000 map, which a first request spent past a 1 s time
    limit) to the first search that falls back to Dijkstra, and the time that fallback
    needs counts the graph's build until it is built."""
    from vi_planner.maps.errors import SearchTimeLimit

    search = trap.search(0.3)
    assert not search.graph_built
    search.ASTAR_SHARE = 10**6
    assert search.regions == 1  # (the U's inside is joined to the rest through its opening)
    cells = int(search.traversable.sum())
    dijkstra, graph = cells * search.DIJKSTRA_CELL_TIME, cells * search.GRAPH_CELL_TIME
    between = dijkstra + 0.5 * graph
    with pytest.raises(SearchTimeLimit, match="with its graph of the cells, built at its first use"):
        search.find(START, GOAL, time_left=lambda: between)
    assert not search.graph_built
    search.build_graph()
    path = search.find(START, GOAL, time_left=lambda: between)
    eager = SeedSearch(trap.field, 0.3)
    eager.ASTAR_SHARE = 10**6
    assert eager.graph_built
    np.testing.assert_array_equal(path.points, eager.find(START, GOAL).points)


def test_the_nodes_map_worker_builds_the_graph_off_the_request_path():
    pytest.importorskip("nav_msgs")
    from vi_planner.ros import maps as ros_maps
    from vi_planner.ros import params

    msg = ros_maps.message_from_grid(OccupancyGrid(np.zeros((40, 40), np.int8), 0.05, (0.0, 0.0)))
    prepared = ros_maps.prepare(msg, params.check_all({"footprint": [0.3], "clearance": 0.1}), "test")
    assert prepared.search(0.4).graph_built
