"""The loop pairs of a training clip, as the sampler hands them to the loss.

A clip keeps the database's ``G_ab`` in metric units together with the factor its loader
applied to the clip's translations; :func:`loop_targets_in_clip_units` is the one place the
two meet (``autoloop.losses.loop.clip_loop_loss`` calls it). The loss reads these objects; the
sampler makes them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from autoloop.geometry import SE3

__all__ = ["LoopTargets", "loop_targets_in_clip_units"]


@dataclass(frozen=True)
class LoopTargets:
    """The loop pairs of one clip.

    Attributes:
        pairs: (N, 2) integer clip-local frame indices (a, b); N may be 0.
        gt_rel: SE3 (N,) ground-truth ``G_ab = C_a^-1 C_b`` (camera-to-world C), database units.
        clip_scale: factor the loader multiplied the clip's translations by.
    """

    pairs: torch.Tensor
    gt_rel: SE3
    clip_scale: float | torch.Tensor

    @classmethod
    def empty(cls, device=None, dtype=torch.float32) -> "LoopTargets":
        """No loop pairs (a clip sampled for plain VO)."""
        return cls(torch.zeros(0, 2, dtype=torch.long, device=device), SE3.identity(0, device=device, dtype=dtype), 1.0)

    def to(self, device) -> "LoopTargets":
        """The same targets on ``device``."""
        return LoopTargets(self.pairs.to(device), self.gt_rel.to(device), self.clip_scale)


def loop_targets_in_clip_units(gt_rel: SE3, clip_scale: float | torch.Tensor) -> SE3:
    """The loss targets of a clip's loop pairs: ``G_ab`` with its translation in clip units.

    This is the one place where the database's metric ``G_ab`` is scaled: clips
    (``autoloop.sampling.Clip``) keep ``G_ab`` metric together with their ``metric_to_clip``
    factor, ``clip_loop_loss`` calls this, and ``Clip.loop_relative_gt`` shows its result.

    Args:
        gt_rel: SE3 (N,) ground-truth ``G_ab = C_a^-1 C_b`` in the database's metric units.
        clip_scale: the factor the loader multiplied the clip's metric translations by.

    Returns:
        SE3 (N,) in clip units.
    """
    if isinstance(clip_scale, torch.Tensor):
        clip_scale = clip_scale.to(gt_rel.data)
    return gt_rel.scale(clip_scale)
