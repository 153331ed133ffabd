"""Loop consistency: how well an estimated trajectory agrees with itself where the camera comes back.

The quantity the loop loss targets. Revisit pairs ``(i, j)`` come from the ground truth alone:
frames at least ``min_gap`` apart in time whose cameras are within ``max_distance`` × the
trajectory's extent of each other and look within ``max_angle`` degrees of the same
direction. For each, the relative pose ``T̂_i⁻¹ T̂_j`` of the estimate (after the Sim(3)
alignment that the ATE uses, so its translation is in the ground truth's units) is compared
with the true one: the rotation error in degrees and the translation error relative to the
extent (the RMS distance of the true positions from their centroid). Reported: the median of
each over the pairs, and their number.
"""

from __future__ import annotations

import numpy as np
import torch

from autoloop.geometry import SE3
from autoloop.eval.metrics import trajectory_extent
from autoloop.geometry.align import align_trajectories

__all__ = ["revisit_pairs", "loop_consistency"]


def revisit_pairs(camera_to_world: np.ndarray, min_gap: int = 50, max_distance: float = 0.1,
                  max_angle: float = 30.0) -> np.ndarray:
    """(P, 2) frame pairs ``i < j`` where the camera returns (see the module doc).

    Args:
        camera_to_world: (N, 7) ground-truth rows ``[t, q_xyzw]``.
        min_gap: smallest ``j - i``.
        max_distance: largest camera distance, as a fraction of the trajectory's extent.
        max_angle: largest angle between the optical axes, degrees.
    """
    poses = SE3(torch.as_tensor(np.asarray(camera_to_world, dtype=np.float64)))
    positions = poses.translation().numpy()
    axes = poses.matrix()[:, :3, 2].numpy()  # optical axis (z) in the world
    limit = max_distance * trajectory_extent(positions)
    dist = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    cos = np.clip(axes @ axes.T, -1.0, 1.0)
    i, j = np.nonzero((dist <= limit) & (cos >= np.cos(np.radians(max_angle))))
    keep = j - i >= min_gap
    return np.stack([i[keep], j[keep]], axis=1).astype(np.int64)


def loop_consistency(estimate: np.ndarray, reference: np.ndarray, pairs: np.ndarray) -> dict:
    """Relative-pose errors of the revisit ``pairs`` after Sim(3) alignment.

    Args:
        estimate, reference: (N, 7) camera-to-world rows of the same frames.
        pairs: (P, 2) frame pairs (``revisit_pairs``).

    Returns:
        ``{"pairs", "rotation_deg", "translation_rel"}`` (medians; None without pairs).
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return {"pairs": 0, "rotation_deg": None, "translation_rel": None}
    est = SE3(torch.as_tensor(np.asarray(estimate, dtype=np.float64)))
    ref = SE3(torch.as_tensor(np.asarray(reference, dtype=np.float64)))
    aligned, _ = align_trajectories(est, ref, with_scale=True)
    a, b = torch.as_tensor(pairs[:, 0]), torch.as_tensor(pairs[:, 1])
    rel_est = aligned[a].inv() * aligned[b]
    rel_ref = ref[a].inv() * ref[b]
    error = rel_ref.inv() * rel_est
    rotation = torch.linalg.vector_norm(error.log()[:, 3:], dim=-1).numpy()
    translation = torch.linalg.vector_norm(rel_est.translation() - rel_ref.translation(), dim=-1).numpy()
    extent = trajectory_extent(ref.translation().numpy())
    return {"pairs": int(len(pairs)), "rotation_deg": float(np.degrees(np.median(rotation))),
            "translation_rel": float(np.median(translation) / extent) if extent > 0 else None}
