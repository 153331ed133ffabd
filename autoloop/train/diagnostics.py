"""What each weighted loss term alone does to the update (``diagnostics.every`` steps).

On a diagnostic step, after the step's own backward (which keeps its graph), the share of
the update that each weighted term (``flow_weight·L_flow``, ``pose_weight·L_pose``,
``w_loop·L_loop``) contributes is taken by one extra backward per term over the same graph
(``torch.autograd.grad``). DPVO's in-network gradient clip (±0.01, element-wise, on the
update operator's d and w heads) is not linear: a term's gradient clipped alone is not its
part of the clipped sum (on a tiny run the three alone missed the total by 7 %). So the
step's backward records, per clip site, the factor ``clamp(g) / g`` it applied, and the
term backwards apply that factor (``autoloop.model.blocks.replay_gradient_clip``): each
term's gradient is then its exact part of the step's gradient, and the three add up to it.
The record gets:

* ``grad_flow``, ``grad_pose``, ``grad_loop``, ``grad_total``: the norms of the per-term
  gradients and of the step's gradient (the mean over this rank's clips, before clipping);
* ``grad_cos_loop_total`` (and ``_flow_``, ``_pose_``): the cosine between a term's gradient
  and the total's; ``loop_grad_share``: ``grad_loop / grad_total``;
* ``grad_sum_residual``: ``‖g_flow + g_pose + g_loop − g_total‖ / ‖g_total‖``, round-off
  only (a check of the split).

Under torchrun the per-term gradients are this rank's clips, the total is the mean over all
ranks' (DDP has averaged it), so the residual is only meaningful for one process.
"""

from __future__ import annotations

import math
from typing import Mapping, Optional, Sequence

import torch

__all__ = ["DIAGNOSTIC_KEYS", "TermGradients"]

#: record keys a diagnostic step fills (null on the other steps)
DIAGNOSTIC_KEYS = ("grad_flow", "grad_pose", "grad_loop", "grad_total", "grad_cos_flow_total",
                   "grad_cos_pose_total", "grad_cos_loop_total", "loop_grad_share", "grad_sum_residual")

_TERMS = ("flow", "pose", "loop")


class TermGradients:
    """Sums the per-term gradients of a step's clips, then compares them with the step's gradient.

    Args:
        params: the parameters whose gradient the step computes (in a fixed order).
    """

    def __init__(self, params: Sequence[torch.Tensor]) -> None:
        self.params = [p for p in params if p.requires_grad]
        self.sums = {name: [torch.zeros_like(p) for p in self.params] for name in _TERMS}
        self.clips = 0

    def add(self, weighted_terms: Mapping[str, torch.Tensor]) -> None:
        """Accumulate one clip's per-term gradients, after its total's backward under
        ``record_gradient_clip`` with ``retain_graph=True`` (the last term frees the graph)."""
        from autoloop.model.blocks import replay_gradient_clip

        names = [name for name in _TERMS if weighted_terms[name].requires_grad]
        for k, name in enumerate(names):
            with replay_gradient_clip():
                grads = torch.autograd.grad(weighted_terms[name], self.params, retain_graph=k < len(names) - 1,
                                            allow_unused=True)
            for total, grad in zip(self.sums[name], grads):
                if grad is not None:
                    total.add_(grad)
        self.clips += 1

    def record(self, step_gradients: Sequence[Optional[torch.Tensor]]) -> dict[str, Optional[float]]:
        """The diagnostic keys, against the step's gradients (same order as ``params``; summed over
        the clips as ``.grad`` holds them after the backward, before the division by the clips)."""
        total = _flat([g if g is not None else torch.zeros_like(p) for g, p in zip(step_gradients, self.params)])
        parts = {name: _flat(self.sums[name]) for name in _TERMS}
        scale = 1.0 / max(self.clips, 1)
        total_norm = float(total.norm()) * scale
        out: dict[str, Optional[float]] = {"grad_total": total_norm}
        for name, g in parts.items():
            out[f"grad_{name}"] = float(g.norm()) * scale
            out[f"grad_cos_{name}_total"] = _cosine(g, total)
        out["loop_grad_share"] = out["grad_loop"] / total_norm if total_norm > 0 else None
        residual = float((parts["flow"] + parts["pose"] + parts["loop"] - total).norm())
        out["grad_sum_residual"] = residual / float(total.norm()) if total_norm > 0 else None
        return out


def _flat(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    return torch.cat([t.detach().reshape(-1).double() for t in tensors]) if tensors else torch.zeros(0)


def _cosine(a: torch.Tensor, b: torch.Tensor) -> Optional[float]:
    na, nb = float(a.norm()), float(b.norm())
    if na == 0.0 or nb == 0.0 or not (math.isfinite(na) and math.isfinite(nb)):
        return None
    return float(torch.dot(a, b)) / (na * nb)
