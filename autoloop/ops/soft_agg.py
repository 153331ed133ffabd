"""Softmax-weighted pooling over groups of edges (the core of DPVO's ``SoftAgg``).

For every group g of edges and every channel d::

    y[b, g, d] = Σ_{e in g} softmax_g(scores[b, :, d])_e · values[b, e, d]

with the softmax taken over the group's edges. The update operator pools this way over the
edges of one patch and over the edges of one frame pair; a group without edges gives 0.

The extension's CPU kernel does it in one walk over each group's rows, forward and backward
(``grad_values = w · grad_y``, ``grad_scores = w · grad_y · (values − y)``), where PyTorch
needs nine passes over the whole (E, D) block. Other devices and dtypes run the reference.
"""

from __future__ import annotations

import torch

from autoloop.ops._backend import HALF_DTYPES, extension_for, log_fallback, register_op

__all__ = ["soft_agg", "soft_agg_reference", "scatter_softmax"]


def soft_agg(values: torch.Tensor, scores: torch.Tensor, group: torch.Tensor, num_groups: int) -> torch.Tensor:
    """Pooled (B, G, D) features (see the module docstring).

    Args:
        values, scores: (B, E, D); strided rows are read in place (e.g. the two halves of one
            fused (B, E, 2D) product).
        group: (E,) int64 group id of each edge, in [0, num_groups).
        num_groups: G.

    Runs ``torch.ops.autoloop.soft_agg_forward`` (differentiable) for float32 / float64 CPU
    tensors and for float16 / bfloat16 ones widened to float32 (the result rounded once to
    their dtype), else :func:`soft_agg_reference`.
    """
    if values.dim() != 3 or scores.shape != values.shape or group.shape != (values.shape[1],):
        raise ValueError(f"soft_agg: values and scores must be (B, E, D) and group (E,), got "
                         f"{tuple(values.shape)}, {tuple(scores.shape)}, {tuple(group.shape)}")
    if values.device.type != "cpu":
        log_fallback("soft_agg", f"no {values.device.type} kernel", level=20)
        return soft_agg_reference(values, scores, group, num_groups)
    if values.dtype in HALF_DTYPES and scores.dtype == values.dtype:
        # half products (autocast): pool in float32 (the softmax wants it anyway), round once
        return soft_agg(values.float(), scores.float(), group, num_groups).to(values.dtype)
    if values.dtype not in (torch.float32, torch.float64) or scores.dtype != values.dtype:
        log_fallback("soft_agg", f"dtype {values.dtype} has no kernel")
        return soft_agg_reference(values, scores, group, num_groups)
    if not extension_for(values, "soft_agg"):
        return soft_agg_reference(values, scores, group, num_groups)
    register_op("soft_agg_forward", fake=_fake_forward, backward=_backward, setup_context=_setup_context)
    register_op("soft_agg_backward", fake=_fake_backward)
    return torch.ops.autoloop.soft_agg_forward(values, scores, group.long(), int(num_groups))


def _fake_forward(values, scores, group, num_groups):
    return values.new_empty((values.shape[0], num_groups, values.shape[2]))


def _fake_backward(grad, values, scores, group, pooled):
    return values.new_empty(values.shape), values.new_empty(values.shape)


def _setup_context(ctx, inputs, output):
    values, scores, group, _ = inputs
    ctx.save_for_backward(values, scores, group, output)


def _backward(ctx, grad):
    values, scores, group, pooled = ctx.saved_tensors
    grad_values, grad_scores = torch.ops.autoloop.soft_agg_backward(grad, values, scores, group, pooled)
    need_values, need_scores = ctx.needs_input_grad[:2]
    return grad_values if need_values else None, grad_scores if need_scores else None, None, None


def scatter_softmax(scores: torch.Tensor, group: torch.Tensor, num_groups: int) -> torch.Tensor:
    """Softmax over the members of each group, independently per channel.

    Args:
        scores: (B, E, D).
        group: (E,) int64 group id of each edge, in [0, num_groups).
        num_groups: G.

    Returns:
        (B, E, D) weights that sum to 1 over each group's edges, for every (batch, channel).
    """
    B, E, D = scores.shape
    index = group.view(1, E, 1).expand(B, E, D)
    # the max only stabilises exp(); softmax does not depend on it, so it carries no gradient
    shift = scores.new_full((B, num_groups, D), float("-inf"))
    shift = shift.scatter_reduce(1, index, scores.detach(), reduce="amax", include_self=False)
    # index_select copies whole (D,) rows (gather with the expanded index reads the same
    # values element by element, and its backward is a contended scatter on CPU)
    expo = torch.exp(scores - shift.index_select(1, group))
    total = expo.new_zeros((B, num_groups, D)).index_add(1, group, expo)
    return expo / total.index_select(1, group)


def soft_agg_reference(values: torch.Tensor, scores: torch.Tensor, group: torch.Tensor,
                       num_groups: int) -> torch.Tensor:
    """Pure PyTorch (differentiable): :func:`scatter_softmax`, product, scatter-add."""
    weighted = values * scatter_softmax(scores, group, num_groups)  # in the products' dtype
    return weighted.new_zeros((values.shape[0], num_groups, values.shape[2])).index_add(1, group, weighted)
