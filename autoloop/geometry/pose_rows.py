"""Pose rows ``[tx, ty, tz, qx, qy, qz, qw]`` and 4x4 matrices in numpy: the one place they convert.

Every file format here (TUM, KITTI, TartanAir, EuRoC, the loop database) stores a pose as a row
of translation and Hamilton quaternion, scalar last; readers, the generator and the loop
database turn them into homogeneous matrices and back through these functions. The torch
twins are ``autoloop.geometry.quat_to_matrix`` / ``matrix_to_quat``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["quaternion_to_matrix", "matrix_to_quaternion", "pose_rows_to_matrices", "matrices_to_pose_rows"]


def quaternion_to_matrix(quaternions: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions ``[qx, qy, qz, qw]``.

    Args:
        quaternions: ``(..., 4)`` Hamilton quaternions, scalar last (normalised here).

    Returns:
        ``(..., 3, 3)`` rotation matrices (float64).
    """
    q = np.asarray(quaternions, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quaternion(matrices: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[qx, qy, qz, qw]`` (with ``qw >= 0``) of rotation matrices.

    Uses the largest of the four diagonal combinations for each matrix (Shepperd's method), so it
    is stable for every angle including pi.

    Args:
        matrices: ``(..., 3, 3)`` rotation matrices.

    Returns:
        ``(..., 4)`` float64 quaternions.
    """
    m = np.asarray(matrices, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # 4*w^2, 4*x^2, 4*y^2, 4*z^2 up to the common offset; pick the largest for stability
    candidates = np.stack([trace, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11], axis=-1)
    best = np.argmax(candidates, axis=-1)
    s = np.sqrt(np.maximum(1.0 + np.take_along_axis(candidates, best[..., None], -1)[..., 0], 1e-300)) * 2.0
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    quarter = 0.25 * s
    # (4 cases, ..., 4 components): the quaternion computed assuming w, x, y or z is the largest
    cases = np.stack([
        np.stack([d21 / s, d02 / s, d10 / s, quarter], axis=-1),
        np.stack([quarter, s01 / s, s02 / s, d21 / s], axis=-1),
        np.stack([s01 / s, quarter, s12 / s, d02 / s], axis=-1),
        np.stack([s02 / s, s12 / s, quarter, d10 / s], axis=-1),
    ])
    q = np.take_along_axis(cases, best[None, ..., None], axis=0)[0]
    q = np.where(q[..., 3:4] < 0, -q, q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def pose_rows_to_matrices(rows: np.ndarray) -> np.ndarray:
    """``(..., 7)`` ``[t, q_xyzw]`` (quaternion normalised here) -> ``(..., 4, 4)`` float64."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.shape[-1] != 7:
        raise ValueError(f"pose rows must be (..., 7) [t, q_xyzw], got shape {rows.shape}")
    out = np.zeros(rows.shape[:-1] + (4, 4))
    out[..., :3, :3] = quaternion_to_matrix(rows[..., 3:])
    out[..., :3, 3] = rows[..., :3]
    out[..., 3, 3] = 1.0
    return out


def matrices_to_pose_rows(matrices: np.ndarray) -> np.ndarray:
    """``(..., 4, 4)`` (or ``(..., 3, 4)``) -> ``(..., 7)`` ``[t, q_xyzw]`` float64, ``qw >= 0``."""
    m = np.asarray(matrices, dtype=np.float64)
    if m.shape[-2:] not in ((4, 4), (3, 4)):
        raise ValueError(f"pose matrices must be (..., 4, 4) or (..., 3, 4), got shape {m.shape}")
    return np.concatenate([m[..., :3, 3], matrix_to_quaternion(m[..., :3, :3])], axis=-1)
