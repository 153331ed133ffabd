"""The patch graph of the streaming VO: frame buffers, edges and their bookkeeping.

A *keyframe* is a frame kept in the graph; its slot is its position among the keyframes
(0..n-1). Patch k belongs to keyframe ``k // M`` (M patches per frame) and an edge
``(ii, jj, kk)`` says: patch ``kk`` of keyframe ``ii`` is observed in keyframe ``jj``; every
edge carries a hidden state of the update operator.

Edge rules (DPVO's ``__edges_forw`` / ``__edges_back``), applied when keyframe ``n - 1`` has
just been added (``n`` keyframes, patch lifetime L):

* forward edges: every patch of keyframes ``[max(n - L, 0), n - 1)`` observed in ``n - 1``;
* backward edges: every patch of keyframe ``n - 1`` observed in keyframes ``[max(n - L, 0), n)``
  (itself included);

each block patch-major (patch outer, target frame inner), appended at the END of the edge
list, forward block first. Removing keyframe k drops every edge touching it and renumbers:
patches of later keyframes move down by M, later keyframes by one.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["PatchGraph", "forward_edges", "backward_edges", "shift_after_removal"]


def _mesh(patches: torch.Tensor, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Patch-major meshgrid -> flat (kk, jj)."""
    kk = patches.repeat_interleave(frames.numel())
    jj = frames.repeat(patches.numel())
    return kk, jj


def forward_edges(n: int, M: int, lifetime: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(kk, jj) of the edges from older patches into the newest keyframe ``n - 1``."""
    patches = torch.arange(M * max(n - lifetime, 0), M * max(n - 1, 0), device=device)
    return _mesh(patches, torch.arange(n - 1, n, device=device))


def backward_edges(n: int, M: int, lifetime: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(kk, jj) of the edges from the newest keyframe's patches into the last ``lifetime`` keyframes."""
    patches = torch.arange(M * max(n - 1, 0), M * n, device=device)
    return _mesh(patches, torch.arange(max(n - lifetime, 0), n, device=device))


def shift_after_removal(ii: torch.Tensor, jj: torch.Tensor, kk: torch.Tensor, k: int, M: int) -> None:
    """Renumber edges (in place) once keyframe ``k`` and its edges are gone."""
    later = ii > k
    kk[later] -= M
    ii[later] -= 1
    jj[jj > k] -= 1


class PatchGraph:
    """Per-keyframe buffers (allocated once) and the edge lists.

    Args:
        capacity: keyframe slots (``VOConfig.buffer_size``).
        patches_per_frame: M.
        patch_size: P.
        hidden_dim: D of the per-edge hidden state.
        device: where everything lives.
        hidden_dtype: dtype of the hidden state.

    Attributes:
        poses_: (capacity, 7) float32 world-to-camera SE3 data, identity initially.
        patches_: (capacity, M, 3, P, P) float32 patches (x, y, inverse depth), 1/4-res pixels.
        intrinsics_: (capacity, 4) float32 1/4-res intrinsics.
        frame_index_: (capacity,) int64 track()-call index of the frame in each slot.
        n, m: keyframes and patches in use.
        ii, jj, kk: (E,) int64 edges; net: (1, E, D) their hidden states.
        removed: {frame index t: (frame index of its predecessor, SE3 relative pose)} of
            frames dropped from the graph (removed keyframes and frames the motion probe skipped).
    """

    def __init__(self, capacity: int, patches_per_frame: int, patch_size: int, hidden_dim: int,
                 device: torch.device, hidden_dtype: torch.dtype = torch.float32):
        self.capacity, self.M, self.P, self.D = capacity, patches_per_frame, patch_size, hidden_dim
        self.device = device
        f32 = dict(device=device, dtype=torch.float32)
        self.poses_ = torch.zeros(capacity, 7, **f32)
        self.poses_[:, 6] = 1.0
        self.patches_ = torch.zeros(capacity, patches_per_frame, 3, patch_size, patch_size, **f32)
        self.intrinsics_ = torch.zeros(capacity, 4, **f32)
        self.frame_index_ = torch.zeros(capacity, dtype=torch.long, device=device)
        self.frame_index_np = np.zeros(capacity, dtype=np.int64)  # host copy: no syncs to read it
        self.n = 0
        self.m = 0
        self.ii = torch.zeros(0, dtype=torch.long, device=device)
        self.jj = torch.zeros(0, dtype=torch.long, device=device)
        self.kk = torch.zeros(0, dtype=torch.long, device=device)
        self.net = torch.zeros(1, 0, hidden_dim, device=device, dtype=hidden_dtype)
        self.removed: dict[int, tuple[int, torch.Tensor]] = {}

    @property
    def num_edges(self) -> int:
        return int(self.ii.shape[0])

    @property
    def patches(self) -> torch.Tensor:
        """(capacity·M, 3, P, P) flat view of the patch buffer (patch id = slot·M + p)."""
        return self.patches_.view(-1, 3, self.P, self.P)

    def append_edges(self, kk: torch.Tensor, jj: torch.Tensor) -> None:
        """Append edges with zero hidden states (source frame = ``kk // M``)."""
        self.kk = torch.cat([self.kk, kk])
        self.jj = torch.cat([self.jj, jj])
        self.ii = torch.cat([self.ii, torch.div(kk, self.M, rounding_mode="floor")])
        zeros = self.net.new_zeros(1, kk.shape[0], self.D)
        self.net = torch.cat([self.net, zeros], dim=1)

    def remove_edges(self, remove: torch.Tensor) -> None:
        """Drop the edges where the (E,) bool mask ``remove`` is set (order of the rest kept)."""
        keep = ~remove
        self.ii, self.jj, self.kk = self.ii[keep], self.jj[keep], self.kk[keep]
        self.net = self.net[:, keep]

    def shift_slots(self, k: int) -> None:
        """Move the buffers of keyframes k+1..n-1 down by one slot (keyframe k is overwritten)."""
        n = self.n
        for buf in (self.poses_, self.patches_, self.intrinsics_, self.frame_index_):
            buf[k:n - 1] = buf[k + 1:n].clone()
        self.frame_index_np[k:n - 1] = self.frame_index_np[k + 1:n].copy()
