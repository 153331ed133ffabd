"""Multi-level correlation lookups of patch features in frame features (DPVO's ``CorrBlock``)."""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F

from autoloop.ops.corr import corr

__all__ = ["CorrBlock", "feature_pyramid", "to_channels_last"]


def to_channels_last(x: torch.Tensor) -> torch.Tensor:
    """(B, N, C, H, W) with (B, N, H, W, C) storage (a differentiable copy; a view if already so)."""
    return x.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)


def feature_pyramid(fmap: torch.Tensor, levels: Sequence[int]) -> list[torch.Tensor]:
    """Average-pooled copies of a frame feature map.

    Args:
        fmap: (B, N, C, H, W) frame features.
        levels: pooling factors s; level s = ``avg_pool2d(kernel s, stride s)`` (floor size).

    Returns:
        One (B, N, C, H // s, W // s) tensor per level (level 1 is ``fmap`` itself).
    """
    B, N, C, H, W = fmap.shape
    pyramid = []
    for s in levels:
        if s == 1:
            pyramid.append(fmap)
            continue
        pooled = F.avg_pool2d(fmap.reshape(B * N, C, H, W), s, stride=s)
        pyramid.append(pooled.view(B, N, C, *pooled.shape[-2:]))
    return pyramid


class CorrBlock:
    """Correlation features of edges over a feature pyramid.

    Holds no parameters (upstream's is not an ``nn.Module`` either).

    Args:
        fmap: (B, N, C, H, W) frame features (already divided by 4 by the patchifier).
        gmap: (B, K, C, P, P) patch features.
        radius: correlation radius r (3): (2r+1)² offsets per level and patch pixel.
        dropout: keep probability of an edge's feature gradient (0.2 in training; only the
            backward pass is affected).
        levels: pyramid pooling factors (1, 4); coordinates for level s are ``coords / s``.
    """

    def __init__(
        self,
        fmap: torch.Tensor,
        gmap: torch.Tensor,
        radius: int = 3,
        dropout: float = 0.2,
        levels: Sequence[int] = (1, 4),
    ):
        self.gmap = gmap
        self.radius = radius
        self.dropout = dropout
        self.levels = tuple(levels)
        # stored channels-last ((B, N, H, W, C) memory, same (B, N, C, H, W) shape) once per
        # clip: the kernels read taps as contiguous C-vectors and would otherwise transpose
        # every level on every call, forward and backward
        self.pyramid = [to_channels_last(level) for level in feature_pyramid(fmap, self.levels)]

    def __call__(
        self,
        kk: torch.Tensor,
        jj: torch.Tensor,
        coords: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Look up every edge.

        Args:
            kk: (E,) patch index of each edge (into ``gmap``).
            jj: (E,) target frame of each edge (into ``fmap``).
            coords: (B, E, 2, P, P) reprojected patch pixels (x, y) at level-1 resolution.
            generator: random generator for the gradient dropout (global one when omitted).

        Returns:
            (B, E, L·(2r+1)²·P²) features (882 for the defaults), flattened in the order
            (x-offset, y-offset, patch row, patch col, level) with the level fastest.
        """
        per_level = [
            corr(self.gmap, level_fmap, coords / s, kk, jj, self.radius, self.dropout, generator)
            for s, level_fmap in zip(self.levels, self.pyramid)
        ]
        B, E = coords.shape[:2]
        return torch.stack(per_level, dim=-1).view(B, E, -1)
