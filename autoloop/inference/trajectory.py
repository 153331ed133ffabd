"""``Trajectory``: what a VO run returns — timestamps and camera-to-world poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from autoloop.data.trajectory_io import write_kitti, write_tum
from autoloop.geometry import SE3

__all__ = ["Trajectory"]


class Trajectory:
    """Estimated poses of every tracked frame (keyframes and removed frames alike).

    Args:
        timestamps: (N,) float64 the caller's timestamps, in track() order.
        camera_to_world: SE3 of batch shape (N,): camera axes x right, y down, z forward.
    """

    def __init__(self, timestamps: np.ndarray, camera_to_world: SE3):
        timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
        if not isinstance(camera_to_world, SE3) or len(camera_to_world.shape) != 1:
            raise TypeError("Trajectory: camera_to_world must be an SE3 of batch shape (N,)")
        if camera_to_world.shape[0] != timestamps.shape[0]:
            raise ValueError(f"Trajectory: {timestamps.shape[0]} timestamps for {camera_to_world.shape[0]} poses")
        self.timestamps = timestamps
        self.camera_to_world = camera_to_world

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    def __repr__(self) -> str:
        return f"Trajectory({len(self)} poses)"

    @property
    def world_to_camera(self) -> SE3:
        """SE3 (N,) inverse poses."""
        return self.camera_to_world.inv()

    def positions(self) -> np.ndarray:
        """(N, 3) float64 camera centres in the world frame."""
        return self.camera_to_world.data[:, :3].detach().cpu().double().numpy()

    def pose_rows(self) -> np.ndarray:
        """(N, 7) float64 rows ``[tx ty tz qx qy qz qw]`` (camera to world)."""
        return self.camera_to_world.data.detach().cpu().double().numpy()

    def to_tum(self, path: str | Path) -> Path:
        """Write ``timestamp tx ty tz qx qy qz qw`` lines (what ``evo_ape tum`` reads; atomic)."""
        return write_tum(path, self.pose_rows(), self.timestamps)

    def to_kitti(self, path: str | Path) -> Path:
        """Write KITTI rows (12 numbers of the 3x4 camera-to-world matrix per line; atomic)."""
        return write_kitti(path, self.pose_rows())

    def to_evo(self):
        """``evo.core.trajectory.PoseTrajectory3D`` (quaternions reordered to evo's wxyz)."""
        from evo.core.trajectory import PoseTrajectory3D

        rows = self.pose_rows()
        return PoseTrajectory3D(positions_xyz=rows[:, :3], orientations_quat_wxyz=rows[:, [6, 3, 4, 5]],
                                timestamps=self.timestamps.copy())

    @classmethod
    def from_rows(cls, timestamps: np.ndarray, rows: np.ndarray) -> "Trajectory":
        """From (N, 7) camera-to-world rows ``[t, q_xyzw]``."""
        return cls(timestamps, SE3(torch.as_tensor(np.asarray(rows, dtype=np.float64))))
