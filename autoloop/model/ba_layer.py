"""The differentiable bundle-adjustment step of the training forward (DPVO's ``BA`` call).

The network works with a batch dimension (B, usually 1, as upstream); the BA op has none.
This layer runs the op once per batch element with the training settings (one Gauss–Newton
iteration per call, pose damping 10, depth damping 1e-4, bounds ``(−64, −64, w+64, h+64)``,
residuals up to 250 px, inverse depth clamped to [1e-3, 10]) and keeps the autograd graph,
so the loss gradients reach the update operator's ``delta`` (through the targets) and
``weight``.

Which build runs is a choice (:attr:`TrainingBA.no_grad_kernel`), not an accident of autograd:
with gradients, always the differentiable ``ba_reference`` in the inputs' dtype (float32 in
training). Without gradients (validation under ``torch.no_grad``) the default runs the
extension kernel, which is faster and computes in float64 inside, so validation numbers can
differ from a training-mode forward at float32 round-off (poses by ≈6e-6, inverse depths
by ≈7e-5 after three iterations of a random-weight network, ``tests/model/test_network.py``); ``no_grad_kernel=False`` runs the reference there too, so validation computes
exactly as training does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from autoloop.geometry import SE3
from autoloop.geometry.patch_transform import transform_patches
from autoloop.ops.ba import ba, ba_reference

__all__ = ["TrainingBA", "reproject"]


def reproject(
    poses: SE3,
    patches: torch.Tensor,
    intrinsics: torch.Tensor,
    ii: torch.Tensor,
    jj: torch.Tensor,
    kk: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reproject every pixel of each edge's patch into the edge's target frame.

    Args:
        poses: SE3 (B, N) world-to-camera poses.
        patches: (B, K, 3, P, P) patches (x, y, inverse depth), 1/4-res pixels.
        intrinsics: (B, N, 4) ``(fx, fy, cx, cy)`` at 1/4 resolution.
        ii, jj, kk: (E,) source frame, target frame and patch of each edge.

    Returns:
        ``(coords (B, E, P, P, 2), valid (B, E, P, P))``: projected (x, y) and whether the
        homogeneous depth in the target frame exceeds 0.2.
    """
    return transform_patches(poses, patches, intrinsics, ii, jj, kk)


@dataclass(frozen=True)
class TrainingBA:
    """One BA call of the training forward, batched.

    Attributes are DPVO's training values.
    """

    #: Gauss–Newton iterations per call (upstream calls a one-step BA twice).
    iterations: int = 1
    #: damping of the inverse-depth diagonal
    lmbda: float = 1e-4
    #: additive pose damping
    ep: float = 10.0
    #: margin of the bounds box around the 1/4-res image, in pixels
    margin: float = 64.0
    #: residual cut-off (1/4-res pixels)
    max_residual: float = 250.0
    #: inverse-depth bounding rule (see ``autoloop.ops.ba.DEPTH_UPDATES``)
    depth_update: str = "clamp"
    #: without gradients (``no_grad`` validation): True runs the extension kernel (float64
    #: inside, faster) where it is built, False the float32 reference as in training. With
    #: gradients the differentiable reference always runs.
    no_grad_kernel: bool = True

    def bounds(self, feature_hw: tuple[int, int]) -> tuple[float, float, float, float]:
        """``(−margin, −margin, w + margin, h + margin)`` for a (h, w) feature map."""
        h, w = feature_hw
        return (-self.margin, -self.margin, w + self.margin, h + self.margin)

    def __call__(
        self,
        poses: SE3,
        patches: torch.Tensor,
        intrinsics: torch.Tensor,
        targets: torch.Tensor,
        weights: torch.Tensor,
        ii: torch.Tensor,
        jj: torch.Tensor,
        kk: torch.Tensor,
        t0: int,
        t1: int,
        feature_hw: tuple[int, int],
        structure_only: bool = False,
    ) -> tuple[SE3, torch.Tensor]:
        """Run the BA on each batch element.

        Args:
            poses: SE3 (B, N) world-to-camera poses.
            patches: (B, K, 3, P, P) patches.
            intrinsics: (B, N, 4) 1/4-res intrinsics.
            targets: (B, E, 2) target centre positions; weights: (B, E, 2) confidences.
            ii, jj, kk: (E,) edges (shared by the batch).
            t0, t1: free-pose window ``[t0, t1)``.
            feature_hw: (h, w) of the 1/4-res images, for the bounds box.
            structure_only: keep the poses, move only the depths.

        Returns:
            ``(poses SE3 (B, N), patches (B, K, 3, P, P))``.
        """
        bounds = self.bounds(feature_hw)
        solve = ba if self.no_grad_kernel else ba_reference
        new_poses, new_patches = [], []
        for b in range(poses.data.shape[0]):
            g, p = solve(
                poses.data[b], patches[b], intrinsics[b], targets[b], weights[b], ii, jj, kk, t0, t1,
                iterations=self.iterations, lmbda=self.lmbda, ep=self.ep, bounds=bounds,
                max_residual=self.max_residual, depth_update=self.depth_update,
                structure_only=structure_only,
            )
            new_poses.append(g)
            new_patches.append(p)
        return SE3(torch.stack(new_poses)), torch.stack(new_patches)
