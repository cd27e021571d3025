"""The occupancy grid: cell values in the nav_msgs/OccupancyGrid convention.

Values are 0 (free) .. 100 (occupied) and -1 (unknown). ``data[i, j]`` is the cell whose
lower-left corner is ``origin + (j, i) * resolution``: row 0 is the bottom of the map
(smallest y), as in the message, and each row runs along +x.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import MapError

UNKNOWN = -1
FREE = 0
OCCUPIED = 100

#: Cells at or above this value are obstacles by default (the usual 0.65 occupied
#: threshold of map_server, in the 0..100 scale).
DEFAULT_OCCUPIED_THRESHOLD = 65
#: A cell must be at least this many doubles wide where the map lies (1 % of a cell).
CELL_ULPS = 100
#: nav2_costmap_2d's LETHAL_OBSTACLE and NO_INFORMATION costs.
COSTMAP_LETHAL = 254
COSTMAP_NO_INFORMATION = 255


def _finite(source, field, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise MapError(source, field, f"{value!r} is not a number") from None
    if not math.isfinite(v):
        raise MapError(source, field, f"{value!r} is not finite")
    return v


def _origin_xy(source, position, orientation):
    pos = list(position)
    if len(pos) not in (2, 3):
        raise MapError(source, "origin.position", f"needs 2 or 3 numbers, got {len(pos)}")
    x, y = (_finite(source, "origin.position", p) for p in pos[:2])
    q = [_finite(source, "origin.orientation", v) for v in orientation]
    if len(q) != 4:
        raise MapError(source, "origin.orientation", f"needs a quaternion (x, y, z, w), got {len(q)} numbers")
    qx, qy, qz, qw = q
    norm = math.hypot(qx, qy, qz, qw)  # (no overflow: a component of 1e300 is a rotation too)
    if norm < 1e-9:
        raise MapError(source, "origin.orientation", "the zero quaternion is not a rotation")
    if max(abs(qx), abs(qy)) / norm > 1e-9:
        raise MapError(source, "origin.orientation",
                       f"the map origin's rotation (x, y, z, w) = ({qx:g}, {qy:g}, {qz:g}, {qw:g}) tilts the map out "
                       "of the x-y plane (roll or pitch); publish the map axis-aligned (identity orientation)")
    if abs(qz) / norm > 1e-9:
        yaw = 2.0 * math.atan2(qz, qw)
        raise MapError(source, "origin.orientation",
                       f"a rotated map origin (yaw {yaw:.6g} rad) is not supported; "
                       "publish the map axis-aligned (identity orientation)")
    return x, y


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """An axis-aligned occupancy grid (read-only).

    ``data`` is an int8 array of shape (height, width) with values -1 or 0..100;
    ``resolution`` is the cell size (m); ``origin`` the (x, y) of the lower-left corner
    of cell (0, 0) in ``frame_id``."""

    data: np.ndarray
    resolution: float
    origin: tuple[float, float]
    frame_id: str = "map"

    def __post_init__(self):
        src = "occupancy grid"
        data = np.asarray(self.data)
        if data.ndim != 2 or data.size == 0:
            raise MapError(src, "data", f"needs a non-empty 2-D array, got shape {data.shape}")
        if not np.issubdtype(data.dtype, np.integer):
            raise MapError(src, "data", f"needs integer cell values, got dtype {data.dtype}")
        bad = (data < UNKNOWN) | (data > OCCUPIED)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise MapError(src, "data", f"cell (row {i}, col {j}) has value {int(data[i, j])}; "
                           "values are -1 (unknown) or 0..100")
        data = data.astype(np.int8, copy=True)
        data.setflags(write=False)
        res = _finite(src, "resolution", self.resolution)
        if res <= 0:
            raise MapError(src, "resolution", f"{res} m is not positive")
        origin = tuple(_finite(src, "origin", v) for v in self.origin)
        if len(origin) != 2:
            raise MapError(src, "origin", f"needs (x, y), got {len(origin)} numbers")
        # The map's area in doubles: finite, and its cells told apart (a cell at least
        # CELL_ULPS doubles wide where the map lies), or no point of it can be planned to.
        h, w = data.shape
        corners = [origin[0] + w * res, origin[1] + h * res]
        if not all(math.isfinite(c) and math.isfinite(0.5 * (o + c)) for o, c in zip(origin, corners)):
            field = "origin" if math.isfinite(w * res) and math.isfinite(h * res) else "resolution"
            raise MapError(src, field, f"{w}x{h} cells of {res:g} m from the origin ({origin[0]:.6g}, "
                           f"{origin[1]:.6g}) reach beyond the largest number; check the resolution and the origin")
        far = max(abs(v) for v in (*origin, *corners))
        if np.spacing(far) * CELL_ULPS > res:
            raise MapError(src, "origin", f"the map lies {far:.6g} m from its frame's origin, where numbers are "
                           f"{np.spacing(far):.3g} m apart: too coarse for cells of {res:g} m; publish the map in "
                           "a frame whose origin is near it")
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "resolution", res)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "frame_id", str(self.frame_id))

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map area (m)."""
        x0, y0 = self.origin
        return x0, x0 + self.width * self.resolution, y0, y0 + self.height * self.resolution

    @classmethod
    def from_msg_fields(cls, data, width: int, height: int, resolution: float,
                        origin_position=(0.0, 0.0, 0.0), origin_orientation=(0.0, 0.0, 0.0, 1.0),
                        frame_id: str = "map") -> "OccupancyGrid":
        """From the fields of a nav_msgs/OccupancyGrid: ``data`` (row-major, width*height
        int8 values), ``info.width``, ``info.height``, ``info.resolution``,
        ``info.origin.position`` (x, y[, z]), ``info.origin.orientation`` (x, y, z, w) and
        ``header.frame_id``. A rotated origin is refused."""
        src = "occupancy grid"
        w, h = int(width), int(height)
        if w <= 0 or h <= 0:
            raise MapError(src, "info.width" if w <= 0 else "info.height",
                           f"the grid is {w}x{h} cells; both must be positive")
        arr = np.asarray(data)
        if arr.size != w * h:
            raise MapError(src, "data", f"holds {arr.size} cells, width*height is {w * h}")
        x, y = _origin_xy(src, origin_position, origin_orientation)
        return cls(arr.astype(np.int16).reshape(h, w), resolution, (x, y), frame_id)

    @classmethod
    def from_costmap(cls, data, width: int, height: int, resolution: float,
                     origin_position=(0.0, 0.0, 0.0), origin_orientation=(0.0, 0.0, 0.0, 1.0),
                     frame_id: str = "map", lethal_cost: int = COSTMAP_LETHAL) -> "OccupancyGrid":
        """From the fields of a nav2_msgs/Costmap (uint8 costs 0..255, row-major).

        Costs at or above ``lethal_cost`` become occupied (100), NO_INFORMATION (255)
        becomes unknown (-1), every other cost free (0). The default threshold is
        LETHAL_OBSTACLE (254): the planner inflates obstacles by its own footprint, so
        the costmap's inflation must not count twice; 253 (INSCRIBED) is the other choice."""
        src = "costmap"
        lethal = int(lethal_cost)
        if not 1 <= lethal <= 254:
            raise MapError(src, "lethal_cost", f"{lethal_cost} is outside 1..254")
        w, h = int(width), int(height)
        if w <= 0 or h <= 0:
            raise MapError(src, "metadata.size_x" if w <= 0 else "metadata.size_y",
                           f"the costmap is {w}x{h} cells; both must be positive")
        cost = np.asarray(data).astype(np.int64).ravel()
        if cost.size != w * h:
            raise MapError(src, "data", f"holds {cost.size} cells, size_x*size_y is {w * h}")
        if cost.size and (cost.min() < 0 or cost.max() > 255):
            raise MapError(src, "data", "costs are 0..255")
        occ = np.where(cost == COSTMAP_NO_INFORMATION, UNKNOWN,
                       np.where(cost >= lethal, OCCUPIED, FREE))
        x, y = _origin_xy(src, origin_position, origin_orientation)
        return cls(occ.reshape(h, w), resolution, (x, y), frame_id)

    def obstacle_mask(self, *, unknown_is_obstacle: bool = True,
                      occupied_threshold: int = DEFAULT_OCCUPIED_THRESHOLD) -> np.ndarray:
        """Boolean (height, width): cells with value >= ``occupied_threshold`` and, if
        ``unknown_is_obstacle``, the unknown cells."""
        t = int(occupied_threshold)
        if not 1 <= t <= 100:
            raise MapError("occupancy grid", "occupied_threshold", f"{occupied_threshold} is outside 1..100")
        mask = self.data >= t
        if unknown_is_obstacle:
            mask |= self.data == UNKNOWN
        return mask

    def cell_centres(self, rows, cols) -> np.ndarray:
        """World (x, y) of the centres of cells (rows[k], cols[k]), shape (n, 2)."""
        x0, y0 = self.origin
        r = self.resolution
        return np.column_stack([x0 + (np.asarray(cols) + 0.5) * r, y0 + (np.asarray(rows) + 0.5) * r])

    def cell_of(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the cells containing points (n, 2); may lie outside the grid."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        x0, y0 = self.origin
        return (np.floor((p[:, 1] - y0) / self.resolution).astype(np.int64),
                np.floor((p[:, 0] - x0) / self.resolution).astype(np.int64))
