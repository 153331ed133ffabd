"""The motion model that predicts a new keyframe's pose (DPVO's ``MOTION_MODEL``)."""

from __future__ import annotations

from typing import Sequence

import torch

from autoloop.geometry import SE3

__all__ = ["predict_pose", "timestamp_ratio"]


def timestamp_ratio(timestamps: Sequence[float]) -> float:
    """``(c − b) / (b − a)`` of the last three timestamps (padded in front with 1s, as upstream).

    The timestamps are those of every tracked frame (skipped ones included), the last being
    the new frame's, so a camera with a varying rate extrapolates over the right interval.
    """
    a, b, c = ([1.0] * 3 + [float(t) for t in timestamps])[-3:]
    return (c - b) / (b - a)


def predict_pose(previous: torch.Tensor, before_previous: torch.Tensor, timestamps: Sequence[float],
                 model: str = "DAMPED_LINEAR", damping: float = 0.5) -> torch.Tensor:
    """World-to-camera pose (7,) of the new keyframe.

    ``DAMPED_LINEAR``: ``Exp(damping · f · Log(P1 · P2⁻¹)) · P1`` with P1, P2 the last two
    keyframes' poses and f = :func:`timestamp_ratio`; ``CONSTANT_POSE``: a copy of P1.

    Args:
        previous: (7,) pose P1 of keyframe n − 1; before_previous: (7,) pose P2 of n − 2.
        timestamps: timestamps of all tracked frames, the new one last.
        model: ``"DAMPED_LINEAR"`` or ``"CONSTANT_POSE"``.
        damping: fraction of the last motion extrapolated.
    """
    p1 = SE3(previous)
    if model == "CONSTANT_POSE":
        return p1.data.clone()
    if model != "DAMPED_LINEAR":
        raise ValueError(f"motion model must be DAMPED_LINEAR or CONSTANT_POSE, got {model!r}")
    xi = damping * timestamp_ratio(timestamps) * (p1 * SE3(before_previous).inv()).log()
    return (SE3.exp(xi) * p1).data
