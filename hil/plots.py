"""PNG plots (the only owner of matplotlib)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)
import numpy as np  # noqa: E402


def workspace_png(path: Path, points_mm: np.ndarray, *, base_x_mm: float, max_reach_mm: float, marks_mm=()) -> None:
    """Scatter of reachable tool points, the J1 axis and the max-reach circle; `marks_mm` are
    labelled (x, y, label) points such as the pick point and pallet cells."""
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    ax.scatter(points_mm[:, 0], points_mm[:, 1], s=0.3, alpha=0.25, color="tab:blue", label="reachable tool points")
    theta = np.linspace(0, 2 * np.pi, 361)
    ax.plot(base_x_mm + max_reach_mm * np.cos(theta), max_reach_mm * np.sin(theta), "k--", lw=0.8, label="max reach")
    ax.plot([base_x_mm], [0], "k+", ms=12, mew=2, label="J1 axis")
    for x, y, label in marks_mm:
        ax.plot([x], [y], "o", ms=4, color="tab:red")
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm, robot frame)")
    ax.set_ylabel("y (mm, robot frame)")
    ax.set_title(f"SCARA workspace: {len(points_mm):,} sampled poses")
    ax.grid(True, lw=0.3)
    legend = ax.legend(loc="lower left", fontsize=8)
    legend.legend_handles[0].set_sizes([20])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
