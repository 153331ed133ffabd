"""``OracleUpdate``: a drop-in for the update operator that knows the ground truth.

For every edge (patch k of keyframe i seen in keyframe j) it returns the flow correction that
moves the patch centre from its current reprojection onto the reprojection of the TRUE
3-D point (ground-truth depth at the centre pixel in frame i, ground-truth poses of i and j),
with confidence 1 (0 where the true point lies behind camera j or the depth is invalid), and
leaves the hidden state alone. Optional Gaussian noise on the flow, from its own seeded
generator. It proves the VO machinery (graph, BA, keyframes, motion model) without weights.
"""

from __future__ import annotations

import numpy as np
import torch

from autoloop.geometry import SE3, quat_to_matrix

__all__ = ["OracleUpdate"]


class OracleUpdate:
    """Ground-truth flow for every edge.

    Frames are identified by the order of the ``track()`` calls: row t of the depths and poses
    belongs to the t-th tracked frame.

    Args:
        depths: (N, H, W) metric z-depth per frame (or give ``inverse_depths``).
        camera_to_world: SE3 (N,) ground-truth poses (or (N, 7) rows ``[t, q_xyzw]``).
        intrinsics: (4,) ``(fx, fy, cx, cy)`` of the depth maps (full resolution).
        inverse_depths: (N, H, W) instead of ``depths``.
        noise: standard deviation of Gaussian noise added to each flow component (1/4-res px).
        seed: seed of the noise generator.
    """

    needs_correlation = False
    needs_features = False

    def __init__(self, depths=None, camera_to_world=None, intrinsics=None, *, inverse_depths=None,
                 noise: float = 0.0, seed: int = 0):
        if (depths is None) == (inverse_depths is None):
            raise ValueError("OracleUpdate: give exactly one of depths and inverse_depths")
        if depths is not None:
            depth = torch.as_tensor(np.asarray(depths), dtype=torch.float64)
        else:
            inv = torch.as_tensor(np.asarray(inverse_depths), dtype=torch.float64)
            depth = torch.where(inv > 0, 1.0 / inv.clamp_min(1e-12), torch.full_like(inv, float("inf")))
        if depth.dim() != 3:
            raise ValueError(f"OracleUpdate: depth maps must be (N, H, W), got {tuple(depth.shape)}")
        if camera_to_world is None or intrinsics is None:
            raise ValueError("OracleUpdate: camera_to_world and intrinsics are required")
        poses = camera_to_world.data if isinstance(camera_to_world, SE3) else torch.as_tensor(np.asarray(camera_to_world))
        poses = poses.detach().to(torch.float64).cpu()
        if tuple(poses.shape) != (depth.shape[0], 7):
            raise ValueError(f"OracleUpdate: camera_to_world must be ({depth.shape[0]}, 7) (one pose per depth "
                             f"map), got {tuple(poses.shape)}")
        if len(intrinsics) != 4:
            raise ValueError(f"OracleUpdate: intrinsics must be (fx, fy, cx, cy), got {intrinsics!r}")
        self.depth = depth
        self.camera_to_world = SE3(poses)
        # rotation matrices and translations: one batched product per edge, no quaternion algebra
        self._c2w_r, self._c2w_t = quat_to_matrix(poses[:, 3:]), poses[:, :3]
        self._w2c_r = self._c2w_r.transpose(1, 2)
        self._w2c_t = -(self._w2c_r @ self._c2w_t[:, :, None])[..., 0]
        self.intrinsics = torch.as_tensor([float(v) for v in intrinsics], dtype=torch.float64)
        self.noise = float(noise)
        self.seed = int(seed)
        self._generator: torch.Generator | None = None
        self._device: torch.device | None = None

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    def _to(self, device: torch.device) -> None:
        if self._device != device:
            for name in ("depth", "intrinsics", "_c2w_r", "_c2w_t", "_w2c_r", "_w2c_t"):
                setattr(self, name, getattr(self, name).to(device))
            self._device = device
        if self._generator is None:
            self._generator = torch.Generator(device=device).manual_seed(self.seed)

    def true_targets(self, inputs) -> tuple[torch.Tensor, torch.Tensor]:
        """(E, 2) true reprojection of each edge's patch centre (1/4 res) and (E,) validity."""
        device = inputs.coords.device
        self._to(device)
        # the true world point of every patch in the buffer (S·M of them, far fewer than edges)
        S = inputs.frame_index.shape[0]
        c = inputs.patches.shape[-1] // 2
        centre = inputs.patches[:, :2, c, c].to(torch.float64)  # (S·M, 2), 1/4-res pixels
        M = centre.shape[0] // S
        frame_of_patch = inputs.frame_index.repeat_interleave(M)
        if S and int(inputs.frame_index.max()) >= len(self):
            raise IndexError(f"OracleUpdate: a frame beyond the {len(self)} ground-truth frames was tracked")
        fq, cq = inputs.intrinsics[:2].to(torch.float64), inputs.intrinsics[2:].to(torch.float64)
        ray = (centre - cq) / fq  # normalised image coordinates
        H, W = self.depth.shape[1:]
        pixel = torch.round(ray * self.intrinsics[:2] + self.intrinsics[2:]).long()
        inside = (pixel[:, 0] >= 0) & (pixel[:, 0] < W) & (pixel[:, 1] >= 0) & (pixel[:, 1] < H)
        z = self.depth[frame_of_patch, pixel[:, 1].clamp(0, H - 1), pixel[:, 0].clamp(0, W - 1)]
        good = inside & torch.isfinite(z) & (z > 0)
        z = torch.where(good, z, torch.ones_like(z))
        point = torch.cat([ray * z[:, None], z[:, None]], dim=1)
        world = (self._c2w_r[frame_of_patch] @ point[:, :, None])[..., 0] + self._c2w_t[frame_of_patch]
        # per edge: one rigid transform and a projection
        frame_j = inputs.frame_index[inputs.jj]
        point_j = (self._w2c_r[frame_j] @ world[inputs.kk, :, None])[..., 0] + self._w2c_t[frame_j]
        depth_j = point_j[:, 2]
        valid = good[inputs.kk] & (depth_j > 1e-6)
        target = point_j[:, :2] / torch.where(valid, depth_j, torch.ones_like(depth_j))[:, None] * fq + cq
        return target, valid

    def __call__(self, inputs):
        """``(net, delta (1, E, 2), weight (1, E, 2))`` for :class:`~autoloop.inference.vo.UpdateInputs`."""
        c = inputs.coords.shape[-1] // 2
        target, valid = self.true_targets(inputs)
        current = inputs.coords[0, :, :, c, c].to(torch.float64)
        delta = torch.where(valid[:, None], target - current, torch.zeros_like(target))
        if self.noise > 0:
            delta = delta + self.noise * torch.randn(delta.shape, generator=self._generator, device=delta.device,
                                                     dtype=delta.dtype)
        weight = valid[:, None].to(torch.float32).expand(-1, 2)
        return inputs.net, delta.to(torch.float32)[None], weight[None]
