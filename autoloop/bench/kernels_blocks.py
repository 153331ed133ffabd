"""The network-block kernels of ``bench.py kernels``: soft_agg and instance_norm vs their twins.

* soft_agg: the update operator's two poolings on a graph's edges (384 channels): over the
  edges of each patch and over the edges of each frame pair, forward and backward (the
  gradients of values and scores), extension vs ``soft_agg_reference``;
* instance_norm: the matching encoder's maps at 480 x 640 (32 channels at 240 x 320, 64 at
  120 x 160), channels-last, forward, extension vs ``F.instance_norm`` on the same
  channels-last map and on a contiguous copy (what an NCHW encoder pays).

Median times over the repeats, each pair run alternately so both see the same load.
"""

from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F

__all__ = ["bench_soft_agg", "bench_instance_norm"]


def bench_soft_agg(graph, repeats: int, paired: Callable, rounded: Callable, dim: int = 384) -> dict:
    """Times of both poolings of ``graph = (ii, jj, kk)``; see the module docstring."""
    from autoloop.model.blocks import group_inverse
    from autoloop.ops.soft_agg import soft_agg, soft_agg_reference

    ii, jj, kk = graph
    g = torch.Generator().manual_seed(0)
    values = torch.randn(1, kk.shape[0], dim, generator=g).requires_grad_(True)
    scores = torch.randn(1, kk.shape[0], dim, generator=g).requires_grad_(True)
    out = {"edges": int(kk.shape[0]), "channels": dim}
    for name, keys in (("by_patch", (kk,)), ("by_frame_pair", (ii, jj))):
        group, count = group_inverse(*keys)
        entry = {"groups": count}

        def forward(op):
            with torch.no_grad():
                return op(values, scores, group, count)

        entry["ext_forward_s"], entry["reference_forward_s"] = paired(
            lambda: forward(soft_agg), lambda: forward(soft_agg_reference), repeats)
        grads = {}
        for op_name, op in (("ext", soft_agg), ("reference", soft_agg_reference)):
            result = op(values, scores, group, count)
            upstream = torch.randn_like(result)
            grads[op_name] = lambda result=result, upstream=upstream: torch.autograd.grad(
                result, [values, scores], upstream, retain_graph=True)
        entry["ext_backward_s"], entry["reference_backward_s"] = paired(grads["ext"], grads["reference"], repeats)
        for key in list(entry):
            if key.endswith("_s"):
                entry[key] = rounded(entry[key])
        entry["speedup_forward"] = rounded(entry["reference_forward_s"] / entry["ext_forward_s"])
        entry["speedup_backward"] = rounded(entry["reference_backward_s"] / entry["ext_backward_s"])
        out[name] = entry
    return out


def bench_instance_norm(repeats: int, paired: Callable, rounded: Callable) -> dict:
    """Times of the channels-last norm on the matching encoder's maps; see the module docstring."""
    from autoloop.ops.instance_norm import instance_norm

    g = torch.Generator().manual_seed(0)
    out = {}
    for channels, height, width in ((32, 240, 320), (64, 120, 160)):
        x = torch.randn(1, channels, height, width, generator=g).contiguous(memory_format=torch.channels_last)
        nchw = x.contiguous()
        with torch.no_grad():
            ext, same_layout = paired(lambda: instance_norm(x), lambda: F.instance_norm(x), repeats)
            _, contiguous = paired(lambda: instance_norm(x), lambda: F.instance_norm(nchw), repeats)
        out[f"{channels}x{height}x{width}"] = {
            "ext_s": rounded(ext), "reference_channels_last_s": rounded(same_layout),
            "reference_contiguous_s": rounded(contiguous),
            "speedup_channels_last": rounded(same_layout / ext), "speedup_contiguous": rounded(contiguous / ext)}
    return out
