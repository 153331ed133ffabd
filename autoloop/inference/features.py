"""Feature ring buffers of the streaming VO and the correlation lookup over them.

Keyframe slot i keeps its features at ring position ``i % memory``: matching features at
pyramid levels 1 and 4 (channels-last storage, which the correlation kernel reads without a
transposing copy), the 3×3 matching-feature window and the context feature of each patch.
Everything is allocated once, in the precision the kernels read.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from autoloop.ops.corr import corr

__all__ = ["FeatureMemory"]

#: correlation radius (7×7 offsets) and the pyramid pooling factors, as DPVO
CORR_RADIUS = 3
PYRAMID_LEVELS = (1, 4)


def _full_batch_stride(x: torch.Tensor) -> torch.Tensor:
    """A channels-last batch of one (1, C, h, w) with its batch stride set to C·h·w.

    A batch of one may carry any batch stride (the encoder's output, sliced out of its
    (B, N, ...) view, has C), but ``avg_pool2d`` only pools a map without first copying it
    to NCHW (a transposing pass, 20 ms per 480×640 frame) when the stride is the dense one.
    The same storage, the same numbers.
    """
    if x.shape[0] != 1 or not x.is_contiguous(memory_format=torch.channels_last):
        return x
    return x.as_strided(x.shape, (x.numel(), *x.stride()[1:]))


class FeatureMemory:
    """Ring buffers of per-keyframe features.

    Args:
        memory: ring size in keyframes.
        patches_per_frame: M.
        feature_hw: (h, w) of the 1/4-resolution feature maps.
        dim: context feature size D; match_dim: matching feature size (128); patch_size: P.
        device, dtype: storage.
        match_dtype: storage of the matching features (pyramid and patch windows), when it
            differs from ``dtype``: the precision the correlation kernel reads.
    """

    def __init__(self, memory: int, patches_per_frame: int, feature_hw: tuple[int, int], dim: int,
                 match_dim: int, patch_size: int, device: torch.device, dtype: torch.dtype,
                 match_dtype: torch.dtype | None = None):
        h, w = feature_hw
        self.memory, self.M, self.P = memory, patches_per_frame, patch_size
        match = dict(device=device, dtype=dtype if match_dtype is None else match_dtype)
        self.imap_ = torch.zeros(memory, patches_per_frame, dim, device=device, dtype=dtype)
        self.gmap_ = torch.zeros(memory, patches_per_frame, match_dim, patch_size, patch_size, **match)
        # (memory, h, w, C) storage, read as (1, memory, C, h, w) channels-last views
        self.fmap1_ = torch.zeros(memory, h, w, match_dim, **match)
        self.fmap2_ = torch.zeros(memory, h // 4, w // 4, match_dim, **match)

    def pyramid(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(1, memory, C, h, w) and (1, memory, C, h/4, w/4) views (channels-last storage)."""
        return self.fmap1_.permute(0, 3, 1, 2)[None], self.fmap2_.permute(0, 3, 1, 2)[None]

    @property
    def gmap(self) -> torch.Tensor:
        """(1, memory·M, C, P, P) patch windows, indexed by ``patch id % (memory·M)``."""
        return self.gmap_.view(1, -1, *self.gmap_.shape[2:])

    @property
    def imap(self) -> torch.Tensor:
        """(memory·M, D) context features, indexed by ``patch id % (memory·M)``."""
        return self.imap_.view(-1, self.imap_.shape[-1])

    def store(self, slot: int, fmap: torch.Tensor, gmap: torch.Tensor, imap: torch.Tensor) -> None:
        """Write keyframe ``slot``'s features: fmap (1, C, h, w), gmap (M, C, P, P), imap (M, D).

        fmap is best the encoder's channels-last output as it is: both copies then read it
        in storage order, and the pooling keeps it channels-last.
        """
        r = slot % self.memory
        self.fmap1_[r] = fmap[0].permute(1, 2, 0)
        self.fmap2_[r] = F.avg_pool2d(_full_batch_stride(fmap.float()), 4, 4)[0].permute(1, 2, 0)
        self.gmap_[r] = gmap
        self.imap_[r] = imap

    def shift(self, k: int, n: int) -> None:
        """Move slots k+1..n-1 down by one (keyframe k removed), in ring positions."""
        for i in range(k, n - 1):
            a, b = i % self.memory, (i + 1) % self.memory
            for buf in (self.imap_, self.gmap_, self.fmap1_, self.fmap2_):
                buf[a] = buf[b]

    def context(self, kk: torch.Tensor) -> torch.Tensor:
        """(1, E, D) context feature of each edge's patch."""
        return self.imap[kk % (self.memory * self.M)][None]

    def correlation(self, coords: torch.Tensor, kk: torch.Tensor, jj: torch.Tensor) -> torch.Tensor:
        """(1, E, 2·49·P²) correlation features of edges (patch kk in keyframe jj) at ``coords``.

        Args:
            coords: (1, E, 2, P, P) reprojected patch pixels (1/4 resolution).
            kk, jj: (E,) patch ids and target keyframes.
        """
        patch_ids = kk % (self.memory * self.M)
        frames = jj % self.memory
        levels = [
            corr(self.gmap, fmap, coords / s, patch_ids, frames, CORR_RADIUS)
            for s, fmap in zip(PYRAMID_LEVELS, self.pyramid())
        ]
        return torch.stack(levels, dim=-1).view(1, kk.shape[0], -1)
