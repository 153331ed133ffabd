"""Fast reprojection of patches along edges for the streaming VO (no Jacobians).

The same model as ``autoloop.geometry.patch_transform`` (world-to-camera poses,
``Gij = Gj·Gi⁻¹``, back-projection with the source intrinsics, projection with the target's,
Z clamped to >= 0.1), computed with per-frame rotation matrices and one batched 3×3 product
per edge instead of quaternion algebra per pixel: the per-frame path reprojects tens of
thousands of edges, so this is where the time goes.
"""

from __future__ import annotations

import torch

from autoloop.geometry import quat_to_matrix
from autoloop.geometry.patch_transform import MIN_DEPTH

__all__ = ["reproject", "flow_magnitude"]


def reproject(poses: torch.Tensor, patches: torch.Tensor, intrinsics: torch.Tensor, ii: torch.Tensor,
              jj: torch.Tensor, kk: torch.Tensor, translation_only: bool = False) -> torch.Tensor:
    """Where every pixel of each edge's patch lands in the edge's target frame.

    Args:
        poses: (S, 7) world-to-camera SE3 data ``[t, q_xyzw]``.
        patches: (K, 3, P, P) patches (x, y, inverse depth), 1/4-res pixels.
        intrinsics: (S, 4) ``(fx, fy, cx, cy)``.
        ii, jj, kk: (E,) source frame, target frame, patch.
        translation_only: move the points by the relative translation only (DPVO's ``tonly``).

    Returns:
        (1, E, 2, P, P) pixel coordinates (x, y) in frame jj.
    """
    E, P = ii.shape[0], patches.shape[-1]
    patch = patches[kk].view(E, 3, P * P)
    k_i, k_j = intrinsics[ii], intrinsics[jj]
    ray = torch.stack([(patch[:, 0] - k_i[:, 2:3]) / k_i[:, 0:1], (patch[:, 1] - k_i[:, 3:4]) / k_i[:, 1:2],
                       torch.ones_like(patch[:, 0])], dim=1)  # (E, 3, P²)
    rotation = quat_to_matrix(poses[:, 3:])  # (S, 3, 3)
    translation = poses[:, :3]
    r_ij = rotation[jj] @ rotation[ii].transpose(1, 2)
    t_ij = translation[jj] - (r_ij @ translation[ii, :, None])[..., 0]
    rotated = ray if translation_only else r_ij @ ray
    points = rotated + t_ij[:, :, None] * patch[:, 2:3]
    z = points[:, 2].clamp_min(MIN_DEPTH)
    x = k_j[:, 0:1] * points[:, 0] / z + k_j[:, 2:3]
    y = k_j[:, 1:2] * points[:, 1] / z + k_j[:, 3:4]
    return torch.stack([x, y], dim=1).view(1, E, 2, P, P)


def flow_magnitude(poses: torch.Tensor, patches: torch.Tensor, intrinsics: torch.Tensor, ii: torch.Tensor,
                   jj: torch.Tensor, kk: torch.Tensor, beta: float = 0.5) -> torch.Tensor:
    """Per-pixel keyframe flow of edges i -> j (DPVO's ``flow_mag``).

    ``beta·|full-motion flow| + (1 − beta)·|translation-only flow|``, both measured from the
    patch's reprojection into its own frame.

    Returns:
        (E, P, P) flow magnitudes (1/4-res pixels).
    """
    coords0 = reproject(poses, patches, intrinsics, ii, ii, kk)
    full = (reproject(poses, patches, intrinsics, ii, jj, kk) - coords0).norm(dim=2)
    translation = (reproject(poses, patches, intrinsics, ii, jj, kk, translation_only=True) - coords0).norm(dim=2)
    return (beta * full + (1 - beta) * translation)[0]
