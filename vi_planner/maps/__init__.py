"""vi_planner.maps: occupancy grids, their signed distance fields and collision-free seed
paths (no ROS dependency).

Typical use::

    from vi_planner.maps import load_map, DistanceField, SeedSearch
    grid = load_map("test/data/maps/tb3_sandbox.yaml")
    field = DistanceField.build(grid)                 # once per map
    sdf = field.casadi_function()                     # sdf(x, y) for the solver
    path = SeedSearch(field, radius=0.25).find((-1.5, -0.5), (1.5, 0.5))
"""
from .distance import DistanceField
from .errors import MapError, NoPath
from .grid import OccupancyGrid
from .image import read_image, read_pgm
from .mapfile import load_map, occupancy_from_image, read_map_yaml
from .search import SeedPath, SeedSearch, find_seed_path

__all__ = [
    "MapError", "NoPath", "OccupancyGrid", "DistanceField", "load_map", "read_map_yaml",
    "occupancy_from_image", "read_image", "read_pgm", "SeedPath", "SeedSearch", "find_seed_path",
]
