"""Instance normalisation of channels-last feature maps: public op and pure-PyTorch twin.

Per image and channel, ``(x - mean) / sqrt(var + eps)`` over the H × W pixels (biased
variance), i.e. ``nn.InstanceNorm2d`` without affine parameters or running statistics, the
norm of DPVO's matching encoder.

The inference encoders run channels-last, where PyTorch's CPU instance norm makes two
transposing copies (4× the time of the normalisation itself) and its channels-last group
norm sums in float32 in one pass (errors of 1e-5 where float32 round-off gives 1e-6). The
extension's CPU kernel reads and writes channels-last in three streaming passes, with
float64 totals (half types widened to float32). It is forward-only: with autograd recording,
on CUDA (where PyTorch's own kernel is already one fused pass) and for contiguous maps the
reference runs.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from autoloop.ops._backend import HALF_DTYPES, extension_for, log_fallback, register_op

__all__ = ["instance_norm", "instance_norm_reference"]


def instance_norm(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Instance norm (see the module docstring) of an (N, C, H, W) map; same layout out.

    Runs ``torch.ops.autoloop.instance_norm`` for float32 / float64 channels-last CPU input
    that needs no gradient (float16 / bfloat16 input widened to float32, the result rounded
    once, as PyTorch's own half instance norm computes), else :func:`instance_norm_reference`.
    """
    if x.dim() != 4:
        raise ValueError(f"instance_norm: x must be (N, C, H, W), got shape {tuple(x.shape)}")
    if (x.device.type != "cpu" or (torch.is_grad_enabled() and x.requires_grad)
            or not x.is_contiguous(memory_format=torch.channels_last) or x.is_contiguous()):
        return instance_norm_reference(x, eps)  # the intended path there, not a fallback
    if x.dtype in HALF_DTYPES:  # autocast encoders: normalise in float32, round once
        return instance_norm(x.float(), eps).to(x.dtype)
    if x.dtype not in (torch.float32, torch.float64):
        log_fallback("instance_norm", f"dtype {x.dtype} has no kernel")
        return instance_norm_reference(x, eps)
    if not extension_for(x, "instance_norm"):
        return instance_norm_reference(x, eps)
    register_op("instance_norm", fake=_fake)
    return torch.ops.autoloop.instance_norm(x, float(eps))


def _fake(x, eps):
    return torch.empty_like(x, memory_format=torch.channels_last)


def instance_norm_reference(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Pure PyTorch: ``F.instance_norm`` (no running stats, no affine), differentiable."""
    return F.instance_norm(x, eps=eps)
