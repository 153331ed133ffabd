"""Ground truth for loop pairs: relative poses, depth overlap, and *the* loop definition.

Conventions (the project's internal ones): camera optical frame x right, y down, z forward;
poses ``[tx, ty, tz, qx, qy, qz, qw]`` (Hamilton, scalar last); sequences give
``camera_to_world`` poses ``T_w_c`` (a point in camera coordinates maps to the world as
``X_w = T_w_c X_c``).

**Relative pose of a pair (what the loop loss reads).** For a pair (i, j)::

    T_ij = (T_w_ci)^-1 · T_w_cj

the pose of camera j expressed in camera i's frame: ``X_i = T_ij X_j`` maps a point from
camera-j to camera-i coordinates. In the world-to-camera poses the model uses
(``G = T_w_c^-1``, as in DPVO), ``T_ij = G_i · G_j^-1``, the inverse of DPVO's
``G_ij = G_j · G_i^-1``. The verified relative pose in the database uses the same
convention (with a unit-norm translation).

**Overlap of a pair.** The fraction of frame i's pixels (a grid of stride
``overlap_stride``, pixels with finite positive depth) that, back-projected with i's depth,
moved to camera j and projected, land inside j's image in front of the camera, with a
depth that agrees with j's depth map there (nearest pixel) within ``depth_tolerance``
relative error. Occluded and out-of-view pixels do not count.

**Ground-truth loop** (``is_ground_truth_loop``, the one definition used everywhere, printed
by the report as ``GT_LOOP_DEFINITION``): a pair (i, j), i < j, with
``j - i >= min_frame_gap`` and ``overlap(i -> j) >= min_overlap`` (0.5 by default).
"""

from __future__ import annotations

import collections
from typing import Optional, Sequence

import numpy as np

from autoloop.geometry.pose_rows import matrices_to_pose_rows, pose_rows_to_matrices

__all__ = [
    "DepthCache",
    "GT_LOOP_DEFINITION",
    "is_ground_truth_loop",
    "relative_pose",
    "pixel_grid",
    "overlap",
]

GT_LOOP_DEFINITION = (
    "a ground-truth loop is a pair (i, j), i < j, with frame gap j - i >= min_frame_gap and "
    "ground-truth overlap >= min_overlap, where overlap = fraction of frame i's pixels (grid of stride "
    "overlap_stride with valid depth) that, moved into camera j with i's depth and the ground-truth poses, "
    "land inside image j in front of the camera with |z - depth_j| <= depth_tolerance * depth_j"
)


def is_ground_truth_loop(i: int, j: int, overlap_ij: Optional[float], min_frame_gap: int,
                         min_overlap: float) -> bool:
    """The ground-truth loop definition (see module docstring); False without an overlap."""
    if overlap_ij is None or not np.isfinite(overlap_ij):
        return False
    return (j - i) >= min_frame_gap and overlap_ij >= min_overlap


def relative_pose(T_w_ci: np.ndarray, T_w_cj: np.ndarray) -> np.ndarray:
    """``T_ij = (T_w_ci)^-1 · T_w_cj`` as ``(..., 7)``, from camera_to_world ``(..., 7)`` poses."""
    Mi, Mj = pose_rows_to_matrices(T_w_ci), pose_rows_to_matrices(T_w_cj)
    return matrices_to_pose_rows(np.linalg.inv(Mi) @ Mj)


def pixel_grid(height: int, width: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """``(v, u)`` integer pixel coordinates of a grid with the given stride (centred)."""
    off = stride // 2
    v, u = np.meshgrid(np.arange(off, height, stride), np.arange(off, width, stride), indexing="ij")
    return v.ravel(), u.ravel()


def overlap(depth_i: np.ndarray, depth_j: np.ndarray, T_w_ci: np.ndarray, T_w_cj: np.ndarray,
            intrinsics: Sequence[float], stride: int = 4, depth_tolerance: float = 0.05) -> float:
    """Ground-truth overlap of frame i in frame j (see module docstring).

    Args:
        depth_i: ``(H, W)`` metric z-depth of frame i.
        depth_j: ``(H, W)`` metric z-depth of frame j.
        T_w_ci: ``(7,)`` camera_to_world pose of i.
        T_w_cj: ``(7,)`` camera_to_world pose of j.
        intrinsics: ``(fx, fy, cx, cy)`` of both frames.
        stride: pixel stride of the grid over i.
        depth_tolerance: relative depth agreement.

    Returns:
        Overlap in [0, 1] (0 when i has no valid depth).
    """
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    height, width = depth_i.shape
    v, u = pixel_grid(height, width, stride)
    z = depth_i[v, u].astype(np.float64)
    valid = np.isfinite(z) & (z > 0)
    if not valid.any():
        return 0.0
    n_valid = int(valid.sum())
    u, v, z = u[valid], v[valid], z[valid]
    pts_i = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=1)
    T_ji = np.linalg.inv(pose_rows_to_matrices(T_w_cj)) @ pose_rows_to_matrices(T_w_ci)  # camera i -> camera j
    pts_j = pts_i @ T_ji[:3, :3].T + T_ji[:3, 3]
    zj = pts_j[:, 2]
    front = zj > 1e-6
    uj = np.full_like(zj, -1.0)
    vj = np.full_like(zj, -1.0)
    uj[front] = fx * pts_j[front, 0] / zj[front] + cx
    vj[front] = fy * pts_j[front, 1] / zj[front] + cy
    hj, wj = depth_j.shape
    col, row = np.rint(uj).astype(np.int64), np.rint(vj).astype(np.int64)
    inside = front & (col >= 0) & (col < wj) & (row >= 0) & (row < hj)
    if not inside.any():
        return 0.0
    observed = depth_j[row[inside], col[inside]].astype(np.float64)
    agree = np.isfinite(observed) & (np.abs(zj[inside] - observed) <= depth_tolerance * observed)
    return float(agree.sum()) / n_valid


class DepthCache:
    """Small LRU of full-resolution depth maps read from disk (``seq.load_depth(frame)``)."""

    def __init__(self, seq, size: int = 8):
        self.seq, self.size = seq, size
        self._items: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()

    def get(self, frame: int) -> np.ndarray:
        if frame in self._items:
            self._items.move_to_end(frame)
            return self._items[frame]
        depth = self.seq.load_depth(frame)
        self._items[frame] = depth
        if len(self._items) > self.size:
            self._items.popitem(last=False)
        return depth
