"""Baselines a learned VO must beat, scored exactly like a VO run.

``constant_velocity``: the motion model alone. A monocular VO whose network predicts no flow
never moves (its poses stay at the identity it starts from), so a motion-only baseline
needs a start: here the ground-truth poses of the first ``init_frames`` frames (DPVO
initialises on 8), after which each new pose extrapolates the last relative motion with no
measurement at all, ``P_n = Exp(f · Log(P_{n-1} · P_{n-2}⁻¹)) · P_{n-1}`` (world-to-camera,
``f`` the timestamp-gap ratio: ``autoloop.inference.motion.predict_pose`` with damping 1).
DPVO's own damping of 0.5 would halve the velocity at every frame and stop the camera within
a few frames, which is why the baseline is undamped: a camera that keeps its speed and turn
rate. Its ATE (Sim(3)-aligned, like any trial) says how far the scene's motion is from a
steady one, the floor a VO that learned nothing beyond its motion model would sit at.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from autoloop.geometry import SE3
from autoloop.inference.motion import predict_pose

__all__ = ["BASELINES", "constant_velocity"]

#: the baselines ``eval.py --baseline`` offers
BASELINES = ("constant-velocity",)


def constant_velocity(timestamps: Sequence[float], start_camera_to_world: np.ndarray,
                      num_frames: int) -> np.ndarray:
    """(num_frames, 7) camera-to-world rows: the start poses, then undamped extrapolation.

    Args:
        timestamps: (num_frames,) times of the frames (what the VO's motion model sees).
        start_camera_to_world: (K, 7) ground-truth rows of the first K >= 2 frames.
        num_frames: frames to produce (>= K).
    """
    start = np.asarray(start_camera_to_world, dtype=np.float64)
    if start.ndim != 2 or start.shape[1] != 7 or len(start) < 2:
        raise ValueError(f"constant_velocity: expected (K >= 2, 7) start poses, got shape {start.shape}")
    if num_frames < len(start) or len(timestamps) < num_frames:
        raise ValueError(f"constant_velocity: {num_frames} frames for {len(start)} start poses and "
                         f"{len(timestamps)} timestamps")
    stamps = [float(t) for t in timestamps]
    world_to_camera = list(SE3(torch.from_numpy(start)).inv().data)
    for n in range(len(start), num_frames):
        world_to_camera.append(predict_pose(world_to_camera[-1], world_to_camera[-2], stamps[: n + 1],
                                            model="DAMPED_LINEAR", damping=1.0))
    return SE3(torch.stack(world_to_camera)).inv().data.numpy()
