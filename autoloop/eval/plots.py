"""Top-view PNG plots of trajectories (aligned estimate against ground truth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from autoloop.utils.io import atomic_save_with

__all__ = ["top_view_axes", "plot_top_view"]

_AXIS_NAMES = ("x", "y", "z")


def top_view_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two coordinate axes of largest spread: the view from above, whichever axis is "up".

    (z is up in EuRoC and TUM worlds, -y in camera-axis worlds such as KITTI and TartanAir.)
    """
    spread = np.ptp(np.asarray(positions, dtype=np.float64).reshape(-1, 3), axis=0)
    a, b = sorted(np.argsort(spread)[1:])
    return int(a), int(b)


def plot_top_view(path: str | Path, estimate: np.ndarray, reference: np.ndarray | None = None,
                  title: str = "", estimate_label: str = "estimate", reference_label: str = "ground truth") -> Path:
    """Write a top-view PNG of ``estimate`` ``(N, 3)`` (and ``reference`` ``(M, 3)``) positions.

    The view axes are those of largest spread of the reference (or of the estimate without one);
    both paths share them, with equal axis scales, so the picture is undistorted.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    estimate = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    a, b = top_view_axes(reference if reference is not None and len(reference) else estimate)
    fig, ax = plt.subplots(figsize=(6, 6), dpi=100)
    try:
        if reference is not None and len(reference):
            reference = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
            ax.plot(reference[:, a], reference[:, b], "-", color="0.3", lw=1.5, label=reference_label)
            ax.plot(reference[0, a], reference[0, b], "o", color="0.3", ms=5)
        ax.plot(estimate[:, a], estimate[:, b], "-", color="tab:red", lw=1.2, label=estimate_label)
        ax.plot(estimate[0, a], estimate[0, b], "o", color="tab:red", ms=4, label="start")
        ax.set_xlabel(f"{_AXIS_NAMES[a]} [m]")
        ax.set_ylabel(f"{_AXIS_NAMES[b]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
        ax.legend(loc="best", fontsize=8)
        if title:
            ax.set_title(title, fontsize=9)
        fig.tight_layout()
        return atomic_save_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        plt.close(fig)
