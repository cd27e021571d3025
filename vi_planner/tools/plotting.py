"""Figures of a plan (matplotlib, headless).  Used by the CLI and the validation study."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from vi_planner.core.result import PlanResult  # noqa: E402


def plot_plan(result: PlanResult, path: str) -> None:
    """Path (x-y, with z as colour for the particle) and controls over time, as a PNG."""
    fig, (ax_path, ax_u) = plt.subplots(1, 2, figsize=(11, 4.5))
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
        ax_path.set_xlabel(names[0])
        ax_path.set_ylabel(names[1])
        ax_path.set_aspect("equal", adjustable="datalim")
        ax_path.legend(loc="best")
    ax_path.set_title(f"{result.system}: path ({result.status})")
    for j, name in enumerate(result.control_names):
        if result.u.size:
            ax_u.plot(result.u_t, result.u[:, j], label=name)
    ax_u.set_xlabel("t [s]")
    ax_u.set_title(f"controls, cost {result.cost:.6g}")
    ax_u.legend(loc="best")
    ax_u.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
