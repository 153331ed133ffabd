"""The keyframe test's flow magnitude (DPVO's ``flow_mag``)."""

from __future__ import annotations

import torch

from autoloop.geometry import SE3
from autoloop.geometry.camera import backproject, project
from autoloop.geometry.patch_transform import MIN_DEPTH, transform_patches

__all__ = ["flow_magnitude"]


def flow_magnitude(poses: torch.Tensor, patches: torch.Tensor, intrinsics: torch.Tensor, ii: torch.Tensor,
                   jj: torch.Tensor, kk: torch.Tensor, beta: float = 0.5) -> torch.Tensor:
    """Per-pixel flow of patches from keyframe ii to jj: ``beta·|full| + (1 − beta)·|translation only|``.

    The flows are measured from the patch's own reprojection into ii; the translation-only
    flow moves the points by the relative translation with the rotation left out.

    Args:
        poses: (N, 7) world-to-camera SE3 data; patches: (K, 3, P, P); intrinsics: (N, 4).
        ii, jj, kk: (E,) edges.

    Returns:
        (E, P, P) flow magnitudes (1/4-res pixels).
    """
    world_to_camera = SE3(poses[None])
    args = (patches[None], intrinsics[None])
    coords0, _ = transform_patches(world_to_camera, *args, ii, ii, kk)
    coords1, _ = transform_patches(world_to_camera, *args, ii, jj, kk)
    gij = SE3(poses[jj]) * SE3(poses[ii]).inv()
    patch = patches[kk]  # (E, 3, P, P)
    points = backproject(patch[:, :2].permute(0, 2, 3, 1), patch[:, 2], intrinsics[ii, None, None, :])
    moved = torch.cat([points[..., :3] + points[..., 3:] * gij.translation()[:, None, None, :], points[..., 3:]], -1)
    coords2 = project(moved, intrinsics[jj, None, None, :], min_depth=MIN_DEPTH)
    full = (coords1[0] - coords0[0]).norm(dim=-1)
    translation = (coords2 - coords0[0]).norm(dim=-1)
    return beta * full + (1 - beta) * translation
