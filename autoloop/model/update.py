"""DPVO's update operator: one recurrent step over the edges of the patch graph.

Each edge (patch ``kk`` from frame ``ii`` seen in frame ``jj``) carries a hidden state. One
step mixes in the context feature and the correlation, exchanges messages with the
neighbouring edges of the same patch (previous and next target frame), pools softly over the
edges of the same patch and of the same frame pair, applies two gated residual layers and
reads out a 2-D flow correction and a 2-D confidence.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from autoloop.model.blocks import GatedResidual, GradientClip, SoftAgg, clip_gradient, fused_linear, group_inverse
from autoloop.ops.neighbors import neighbors

__all__ = ["Update", "EdgeIndex"]


class EdgeIndex(NamedTuple):
    """The graph bookkeeping of one edge set: compute once per graph change, reuse per step.

    Attributes:
        prev_edge, next_edge: (E,) int64 neighbouring edge of the same patch by target frame
            (``autoloop.ops.neighbors``), −1 where there is none.
        has_prev, has_next: (E,) bool.
        patch_group: (E,) dense id of each edge's patch; n_patch_groups: their count.
        pair_group: (E,) dense id of each edge's (ii, jj) frame pair; n_pair_groups: count.
    """

    prev_edge: torch.Tensor
    next_edge: torch.Tensor
    has_prev: torch.Tensor
    has_next: torch.Tensor
    patch_group: torch.Tensor
    n_patch_groups: int
    pair_group: torch.Tensor
    n_pair_groups: int

    @classmethod
    def build(cls, ii: torch.Tensor, jj: torch.Tensor, kk: torch.Tensor) -> "EdgeIndex":
        """From the (E,) source frame, target frame and patch of every edge."""
        prev_edge, next_edge = neighbors(kk, jj)
        patch_group, n_patch = group_inverse(kk)
        pair_group, n_pair = group_inverse(ii, jj)
        return cls(prev_edge, next_edge, prev_edge >= 0, next_edge >= 0, patch_group, n_patch, pair_group, n_pair)

#: LayerNorm epsilon of every normalisation in the operator (upstream's value).
LAYER_NORM_EPS = 1e-3


class Update(nn.Module):
    """The update operator (module name ``update`` in DPVO's state dict).

    Args:
        patch_size: P, side of the square patches (3).
        dim: hidden size D (384).
        corr_levels: pyramid levels in the correlation feature (2).
        corr_radius: correlation radius r (3), giving (2r+1)² offsets per level and pixel.
    """

    def __init__(self, patch_size: int = 3, dim: int = 384, corr_levels: int = 2, corr_radius: int = 3):
        super().__init__()
        corr_dim = corr_levels * (2 * corr_radius + 1) ** 2 * patch_size**2
        self.corr_dim = corr_dim
        self.c1 = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))
        self.c2 = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))
        self.norm = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.agg_kk = SoftAgg(dim)
        self.agg_ij = SoftAgg(dim)
        self.gru = nn.Sequential(
            nn.LayerNorm(dim, eps=LAYER_NORM_EPS),
            GatedResidual(dim),
            nn.LayerNorm(dim, eps=LAYER_NORM_EPS),
            GatedResidual(dim),
        )
        self.corr = nn.Sequential(
            nn.Linear(corr_dim, dim),
            nn.ReLU(inplace=True),
            nn.Linear(dim, dim),
            nn.LayerNorm(dim, eps=LAYER_NORM_EPS),
            nn.ReLU(inplace=True),
            nn.Linear(dim, dim),
        )
        # the heads read a ReLU of the state; the clip bounds the gradient reaching the state
        self.d = nn.Sequential(nn.ReLU(inplace=False), nn.Linear(dim, 2), GradientClip())
        self.w = nn.Sequential(nn.ReLU(inplace=False), nn.Linear(dim, 2), GradientClip(), nn.Sigmoid())

    def forward(
        self,
        net: torch.Tensor,
        inp: torch.Tensor,
        corr: torch.Tensor,
        ii: torch.Tensor,
        jj: torch.Tensor,
        kk: torch.Tensor,
        edges: EdgeIndex | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One update step.

        Args:
            net: (B, E, D) hidden state of each edge (not modified in place).
            inp: (B, E, D) context feature of each edge's patch (``imap[:, kk]``).
            corr: (B, E, corr_dim) correlation feature (882 for the defaults).
            ii: (E,) source frame of each edge's patch.
            jj: (E,) target frame.
            kk: (E,) patch id.
            edges: :meth:`EdgeIndex.build` of ``(ii, jj, kk)`` when the caller keeps it
                between steps (computed here when omitted).

        Returns:
            ``(net, delta, weight)``: the new hidden state (B, E, D), the flow correction
            (B, E, 2) in 1/4-resolution pixels and the confidence (B, E, 2) in (0, 1).
        """
        if corr.shape[-1] != self.corr_dim:
            raise ValueError(f"Update: corr must have {self.corr_dim} features, got {tuple(corr.shape)}")
        if edges is None:
            edges = EdgeIndex.build(ii, jj, kk)
        # Without autograd every sum goes in place into a tensor made here: the same numbers
        # (same operands, same order), no fresh (E, D) buffer per step. At DPVO's edge
        # counts each buffer is ~10 MB, and first-touching new memory cost more than the sum.
        add = torch.Tensor.add_ if not torch.is_grad_enabled() else torch.add
        net = self.norm(add(net + inp, self.corr(corr)))

        has_prev = edges.has_prev.to(net.dtype).view(1, -1, 1)
        has_next = edges.has_next.to(net.dtype).view(1, -1, 1)
        # the mask multiplies the gathered INPUT: an edge without a neighbour still gets c(0)
        net = add(net, self.c1(has_prev * net.index_select(1, edges.prev_edge.clamp(min=0))))
        net = add(net, self.c2(has_next * net.index_select(1, edges.next_edge.clamp(min=0))))

        net = add(net, self.agg_kk(net, edges.patch_group, edges.n_patch_groups))
        net = add(net, self.agg_ij(net, edges.pair_group, edges.n_pair_groups))

        net = self.gru(net)
        return (net, *self.heads(net))

    def heads(self, net: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(self.d(net), self.w(net))`` with the two 384 -> 2 products batched into one."""
        delta, logits = fused_linear(torch.relu(net), self.d[1], self.w[1])
        return clip_gradient(delta, self.d[2].bound), torch.sigmoid(clip_gradient(logits, self.w[2].bound))
