"""Requests against a map that the tests elsewhere have not made: a point footprint inside
an obstacle or unknown cell.  No ROS."""
import numpy as np
import pytest

from vi_planner.core import BoundaryState, InvalidRequest, Planner, get_system
from vi_planner.maps import OccupancyGrid


def test_a_point_footprint_inside_an_obstacle_or_unknown_cell_is_in_collision():
    """A point's exact clearance inside an obstacle cell is 0, which was read as "too
    close to an obstacle" (with "exact 0.000 m; the solver's interpolated distance is
    lower"); a point in an obstacle cell, or on its edge, is in collision."""
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    data = np.zeros((20, 20), np.int8)
    data[:, 8:10] = 100
    data[15:, :5] = -1
    mp = MapPlanner(Planner(get_system("unicycle"), 20), PreparedMap(OccupancyGrid(data, 0.1, (0.0, 0.0))))
    point = MapSettings(footprint=((0.0, 0.0, 0.0),), clearance=0.0)
    for where in ([0.85, 1.0], [0.2, 1.8], [0.8, 1.0]):  # (in the wall, in the unknown, on the wall's edge)
        with pytest.raises(InvalidRequest) as err:
            mp.plan(BoundaryState([*where, 0.0]), BoundaryState([1.5, 1.0, 0.0]), 5.0, point)
        assert err.value.field == "start"
        assert "is in collision" in str(err.value) and "too close" not in str(err.value), str(err.value)
    with pytest.raises(InvalidRequest) as err:  # (near the wall, clear of it: too close)
        mp.plan(BoundaryState([0.78, 1.0, 0.0]), BoundaryState([1.5, 1.0, 0.0]), 5.0, point)
    assert "is too close to an obstacle" in str(err.value)
