"""Figures of a plan (matplotlib, headless).  Used by the CLI and the validation study."""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.backend_bases import FigureCanvasBase  # noqa: E402

from vi_planner.core.result import PlanResult  # noqa: E402


class PlotPathError(ValueError):
    """A figure cannot be written to this path; the message says why and what to change."""


def plot_formats() -> list[str]:
    """File suffixes (without the dot) that :func:`plot_plan` can write."""
    return sorted(FigureCanvasBase.get_supported_filetypes())


def check_plot_path(path: str | os.PathLike) -> None:
    """Raise :class:`PlotPathError` unless a figure can be written to ``path``: a suffix
    matplotlib writes, an existing writable directory, and no directory at ``path``
    itself.  Meant to run before the work whose result is drawn."""
    if not str(path).strip():
        raise PlotPathError("the file name is empty; give one such as plan.png")
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    formats = plot_formats()
    if suffix not in formats:
        got = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise PlotPathError(f"{path} has {got}; give a file name ending in one of "
                            f"{', '.join('.' + f for f in formats)} (e.g. plan.png)")
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise PlotPathError(f"{path} is a directory; give a file name such as {path / 'plan.png'}")
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise PlotPathError(f"cannot write {path}: the directory {parent} {what}")
    if path.exists() and not os.access(path, os.W_OK):
        raise PlotPathError(f"cannot write {path}: permission denied")
    if not path.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise PlotPathError(f"cannot write {path}: permission denied in {parent}")


#: Margin (m) around the path and the footprint of the map area drawn by :func:`plot_plan`.
MAP_MARGIN = 1.0


def plot_plan(result: PlanResult, path: str, bounds=None, obstacles=(), footprint: float = 0.0,
              grid=None) -> None:
    """Path (x-y, with z as colour for the particle) and controls over time, as a PNG.

    ``bounds`` (name -> (lo, hi)): control bounds are drawn as dashed lines on the controls,
    bounds of the two path coordinates as a dashed box; ``obstacles``: circles (x, y, r),
    filled, with the footprint radius ``footprint`` drawn around the path's start;
    ``grid``: an occupancy grid (:class:`vi_planner.maps.OccupancyGrid`) drawn under the
    path (occupied black, unknown grey), shown MAP_MARGIN around the path."""
    fig, (ax_path, ax_u) = plt.subplots(1, 2, figsize=(11, 4.5))
    bounds = dict(bounds or {})
    if grid is not None:
        import numpy as np

        x0, x1, y0, y1 = grid.extent
        shade = np.where(grid.data < 0, 0.5, 1.0 - np.asarray(grid.data, float) / 100.0)
        ax_path.imshow(shade, origin="lower", extent=(x0, x1, y0, y1), cmap="gray", vmin=0.0, vmax=1.0,
                       interpolation="nearest")
        q = result.path_q
        if q.size and q.shape[1] >= 2:
            pad = MAP_MARGIN + footprint
            ax_path.set_xlim(max(x0, q[:, 0].min() - pad), min(x1, q[:, 0].max() + pad))
            ax_path.set_ylim(max(y0, q[:, 1].min() - pad), min(y1, q[:, 1].max() + pad))
    for x, y, r in obstacles:
        ax_path.add_patch(plt.Circle((x, y), r, color="0.5", alpha=0.5))
        if footprint > 0:
            ax_path.add_patch(plt.Circle((x, y), r + footprint, fill=False, ls=":", color="0.4"))
    q = result.path_q
    names = result.coordinate_names
    if q.size and q.shape[1] >= 2:
        if "z" in names:
            sc = ax_path.scatter(q[:, 0], q[:, 1], c=q[:, names.index("z")], s=6, cmap="viridis")
            fig.colorbar(sc, ax=ax_path, label="z")
        else:
            ax_path.plot(q[:, 0], q[:, 1], "-", lw=1.5)
        ax_path.plot(q[0, 0], q[0, 1], "go", label="start")
        ax_path.plot(q[-1, 0], q[-1, 1], "rs", label="goal")
        for axis, name in enumerate(names[:2]):
            for value in bounds.get(name, (None, None)):
                if value is not None:
                    (ax_path.axvline if axis == 0 else ax_path.axhline)(value, ls="--", color="k", lw=0.8)
        ax_path.set_xlabel(names[0])
        ax_path.set_ylabel(names[1])
        ax_path.set_aspect("equal", adjustable="datalim" if grid is None else "box")
        ax_path.legend(loc="best")
    ax_path.set_title(f"{result.system}: path ({result.status})")
    for j, name in enumerate(result.control_names):
        if result.u.size:
            line, = ax_u.plot(result.u_t, result.u[:, j], label=name)
            for value in bounds.get(name, (None, None)):
                if value is not None:
                    ax_u.axhline(value, ls="--", color=line.get_color(), lw=0.8)
    ax_u.set_xlabel("t [s]")
    ax_u.set_title(f"controls, cost {result.cost:.6g}")
    ax_u.legend(loc="best")
    ax_u.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
