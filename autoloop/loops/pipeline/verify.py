"""Geometric verification of a candidate pair: SIFT matching, then RANSAC.

1. Matching on RootSIFT (unit vectors, so squared distance = 2 - 2 * dot): one matrix
   product ``(N_i, 128) @ (128, N_j)``; a match is a mutual nearest neighbour that also passes
   Lowe's ratio test in both directions.
2. RANSAC on the essential matrix with the sequence's intrinsics (OpenCV five-point
   solver), then the relative pose from ``cv2.recoverPose``; without intrinsics, RANSAC on the
   fundamental matrix (no pose).
3. The pair is verified with at least ``min_inliers`` RANSAC inliers and when the inliers'
   homography carries at least ``min_overlap_estimate`` of frame i into frame j (a pair that
   shares only a corner of i is the same place, but not a loop by the overlap definition).

The relative pose is stored in the same convention as the ground truth
(``autoloop.loops.truth.groundtruth.relative_pose``): ``T_ij``, the pose of camera j in camera i's
frame, ``[tx, ty, tz, qx, qy, qz, qw]``; its translation has unit norm (scale is unknown
from two views).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from autoloop.geometry.pose_rows import matrices_to_pose_rows
from autoloop.loops.config import VerificationConfig
from autoloop.loops.features import FrameFeatures, root_sift

__all__ = ["Verification", "match_descriptors", "verify_pair", "estimate_overlap"]


@dataclass(frozen=True)
class Verification:
    """Outcome of verifying one pair.

    Attributes:
        verified: at least ``min_inliers`` RANSAC inliers.
        num_matches: tentative matches (mutual NN + ratio test).
        num_inliers: RANSAC inliers.
        inlier_ratio: ``num_inliers / num_matches`` (0 when there are no matches).
        relative_pose: ``(7,)`` float64 ``T_ij`` with unit translation, or None (fundamental
            matrix, or RANSAC failed).
        model: 'essential' or 'fundamental'.
        overlap_estimate: share of i that lands in j under the inliers' homography (a GT-free
            estimate of the overlap; see ``estimate_overlap``).
        geometric: enough RANSAC inliers (the same place), whether or not the overlap estimate
            passed.
    """

    verified: bool
    num_matches: int
    num_inliers: int
    inlier_ratio: float
    relative_pose: Optional[np.ndarray]
    model: str
    overlap_estimate: float = 0.0
    geometric: bool = False


def _best_two(sim, dim: int):
    """Best index, best and second-best value of a torch matrix along ``dim``."""
    best, idx = sim.max(dim=dim)
    masked = sim.scatter(dim, idx.unsqueeze(dim), float("-inf"))
    second = masked.max(dim=dim).values
    return idx, best, second


def match_descriptors(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float) -> np.ndarray:
    """Mutual nearest neighbours that pass the ratio test both ways.

    Args:
        desc_a: ``(N, 128)`` unit-norm descriptors (RootSIFT).
        desc_b: ``(M, 128)`` unit-norm descriptors.
        ratio: Lowe ratio on Euclidean distances.

    Returns:
        ``(K, 2)`` int64 index pairs ``(a, b)``, sorted by a.
    """
    import torch

    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    a = torch.from_numpy(np.ascontiguousarray(desc_a, np.float32))
    b = torch.from_numpy(np.ascontiguousarray(desc_b, np.float32))
    sim = a @ b.T  # (N, M): torch's CPU GEMM is ~2x numpy's here
    best_ab, s1_ab, s2_ab = _best_two(sim, 1)
    best_ba, s1_ba, s2_ba = _best_two(sim, 0)

    def dist(s):
        return torch.sqrt(torch.clamp(2.0 - 2.0 * s, min=0.0))

    rows = torch.arange(len(desc_a))
    mutual = best_ba[best_ab] == rows
    ratio_ab = dist(s1_ab) < ratio * dist(s2_ab)
    ratio_ba = (dist(s1_ba) < ratio * dist(s2_ba))[best_ab]
    keep = mutual & ratio_ab & ratio_ba
    return torch.stack([rows[keep], best_ab[keep]], dim=1).numpy().astype(np.int64)


def estimate_overlap(inliers_i: np.ndarray, inliers_j: np.ndarray, image_size: tuple[int, int],
                     grid: int = 16, threshold: float = 8.0) -> float:
    """Share of frame i that lands inside frame j under the homography of the inliers.

    A GT-free estimate of the ground-truth overlap (fraction of i's pixels seen in j): a
    homography fitted (RANSAC, loose ``threshold`` in pixels, since the scene is not a plane)
    to the verified correspondences carries a ``grid x grid`` lattice of i's pixels into j.
    Unlike the spread of the inliers, it follows scale changes: when j sees i's content from
    farther away, all of i maps inside j even though only coarse features match. On synthetic
    revisits it correlates with the true overlap at 0.93.

    Args:
        inliers_i: ``(M, 2)`` inlier keypoints in i.
        inliers_j: ``(M, 2)`` the matching keypoints in j.
        image_size: ``(width, height)`` of both frames.
        grid: lattice points per side.
        threshold: RANSAC threshold of the homography, pixels.

    Returns:
        Estimate in [0, 1] (0 with fewer than 4 correspondences or no homography).
    """
    import cv2

    if len(inliers_i) < 4:
        return 0.0
    H, _ = cv2.findHomography(np.ascontiguousarray(inliers_i, np.float32), np.ascontiguousarray(inliers_j, np.float32),
                              cv2.RANSAC, threshold)
    if H is None:
        return 0.0
    width, height = image_size
    u, v = np.meshgrid((np.arange(grid) + 0.5) * width / grid, (np.arange(grid) + 0.5) * height / grid)
    pts = np.stack([u.ravel(), v.ravel(), np.ones(grid * grid)], axis=1) @ H.T
    w = pts[:, 2]
    front = w > 1e-9
    x = np.where(front, pts[:, 0] / np.where(front, w, 1.0), -1.0)
    y = np.where(front, pts[:, 1] / np.where(front, w, 1.0), -1.0)
    inside = front & (x >= 0) & (x < width) & (y >= 0) & (y < height)
    return float(inside.mean())


def verify_pair(feat_i: FrameFeatures, feat_j: FrameFeatures, intrinsics: Optional[Sequence[float]],
                cfg: VerificationConfig, root_i: Optional[np.ndarray] = None,
                root_j: Optional[np.ndarray] = None) -> Verification:
    """Verify one pair of frames.

    Args:
        feat_i: features of the earlier frame i.
        feat_j: features of the later frame j.
        intrinsics: ``(fx, fy, cx, cy)`` or None (fundamental matrix then).
        cfg: the ``verification`` section of the config.
        root_i: RootSIFT of ``feat_i`` if already computed (saves a conversion).
        root_j: RootSIFT of ``feat_j`` if already computed.

    Returns:
        The verification result.
    """
    import cv2

    model = "essential" if intrinsics is not None else "fundamental"
    ri = root_sift(feat_i.descriptors) if root_i is None else root_i
    rj = root_sift(feat_j.descriptors) if root_j is None else root_j
    matches = match_descriptors(ri, rj, cfg.ratio)
    n = len(matches)
    need = 5 if model == "essential" else 8
    if n < max(need, cfg.min_inliers):
        return Verification(False, n, 0, 0.0, None, model)
    pts_i = feat_i.keypoints[matches[:, 0]].astype(np.float64)
    pts_j = feat_j.keypoints[matches[:, 1]].astype(np.float64)
    pose = None
    if model == "essential":
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
        E, mask = cv2.findEssentialMat(pts_i, pts_j, K, method=cv2.RANSAC,
                                       prob=cfg.ransac_confidence, threshold=cfg.ransac_threshold)
        if E is None or mask is None or E.shape[0] < 3:
            return Verification(False, n, 0, 0.0, None, model)
        E = E[:3]
        sel = mask.ravel().astype(bool)
        inliers = int(sel.sum())
        if inliers >= cfg.min_inliers:
            # only inliers: recoverPose triangulates every point it is given
            _, R, t, _ = cv2.recoverPose(E, pts_i[sel], pts_j[sel], K)
            # recoverPose gives x_j = R x_i + t (camera i -> camera j); store T_ij, its inverse
            t = t.reshape(3)
            t_ij = -R.T @ t
            norm = np.linalg.norm(t_ij)
            unit_t = (t_ij / norm if norm > 0 else t_ij).reshape(3, 1)
            pose = matrices_to_pose_rows(np.concatenate([R.T, unit_t], axis=1))
    else:
        F, mask = cv2.findFundamentalMat(pts_i, pts_j, cv2.FM_RANSAC, cfg.ransac_threshold, cfg.ransac_confidence)
        if F is None or mask is None:
            return Verification(False, n, 0, 0.0, None, model)
        sel = mask.ravel().astype(bool)
        inliers = int(sel.sum())
    geometric = inliers >= cfg.min_inliers
    estimate = estimate_overlap(pts_i[sel], pts_j[sel], feat_i.image_size) if geometric else 0.0
    return Verification(geometric and estimate >= cfg.min_overlap_estimate, n, inliers, inliers / n, pose, model,
                        estimate, geometric)
