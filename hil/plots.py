"""PNG plots (the only owner of matplotlib)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)
import numpy as np  # noqa: E402
from matplotlib.collections import PathCollection  # noqa: E402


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
    points_handle = legend.legend_handles[0]
    assert isinstance(points_handle, PathCollection)  # the scatter's handle comes first
    points_handle.set_sizes([20])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def sweep_histogram_png(path: Path, placement_errors_mm, cycle_times_s, *, title: str) -> None:
    """Side-by-side histograms of a sweep's per-box placement error (mm) and cycle time (s)."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for ax, values, label, colour in ((axes[0], placement_errors_mm, "placement error (mm)", "tab:blue"),
                                      (axes[1], cycle_times_s, "cycle time per box (s)", "tab:orange")):
        values = np.asarray(values, dtype=float)
        if values.size:
            ax.hist(values, bins="auto", color=colour, alpha=0.8)
            ax.axvline(float(np.percentile(values, 95)), color="k", ls="--", lw=0.8, label="p95")
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no placed boxes", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.set_ylabel("boxes")
        ax.grid(True, lw=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def image_png(path: Path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image as PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(path, rgb)
