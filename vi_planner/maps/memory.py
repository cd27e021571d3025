"""The memory a map needs against what the machine has.

Reading a map and preparing it (distance field, seed search, the solver's field) takes
about :data:`PREPARE_BYTES_PER_CELL` bytes a cell.  A map too large for the machine is
refused with the numbers, before it is read or prepared, instead of ending the process
out of memory.
"""
from __future__ import annotations

#: Peak memory of preparing a map, per cell (bytes): the distance field, the seed search
#: of one radius and the map's solver (measured 149-155 on mostly free maps of 1 and 4
#: million cells, rounded up).
PREPARE_BYTES_PER_CELL = 160
#: Bytes a cell that building a car's drivable seed search takes at its peak (measured
#: 444 on a 1.7 M cell map; it keeps 150: the collision check's lower bounds and the
#: heuristic's grid graph).
DRIVE_BYTES_PER_CELL = 450


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo (bytes); None where it cannot be read."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def too_large(width: int, height: int, available: int | None, per_cell: int = PREPARE_BYTES_PER_CELL,
              what: str = "to prepare (about {per_cell} bytes a cell: distance field, seed search, solver)"
              ) -> str | None:
    """Why a map of ``width`` x ``height`` cells does not fit into ``available`` bytes
    (None: not checked) at ``per_cell`` bytes a cell, or None when it does; the caller
    adds what to change."""
    cells = int(width) * int(height)
    need = cells * per_cell
    if available is None or need <= available:
        return None
    return (f"{width}x{height} cells would need about {need / 2**30:.3g} GiB {what.format(per_cell=per_cell)}, and "
            f"{available / 2**30:.3g} GiB is available (at most about {available // per_cell} cells fit now)")
