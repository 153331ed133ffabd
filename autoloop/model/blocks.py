"""Small building blocks shared by DPVO's encoders and update operator.

Parameter names (``conv1``, ``downsample.0``, ``gate.0``, ``res.2``, ``f``/``g``/``h``) follow
upstream DPVO exactly, so that an upstream state dict loads with strict key checking.
"""

from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as F
from torch import nn

from autoloop.ops.instance_norm import instance_norm
from autoloop.ops.soft_agg import soft_agg

__all__ = [
    "GatedResidual",
    "GradientClip",
    "record_gradient_clip",
    "replay_gradient_clip",
    "InstanceNorm",
    "ResidualBlock",
    "SoftAgg",
    "clip_gradient",
    "fused_linear",
    "group_inverse",
    "make_norm",
]


class ResidualBlock(nn.Module):
    """Two 3×3 convolutions with a (possibly projected) shortcut, as in DPVO's encoders.

    ``y = relu(n2(conv2(relu(n1(conv1(x))))))``, ``out = relu(shortcut(x) + y)``: there is a
    ReLU both before and after the sum. The shortcut is the identity at stride 1, else a
    strided 1×1 convolution followed by the norm (``downsample.0`` / ``downsample.1``).

    Args:
        in_planes: input channels.
        planes: output channels.
        norm: ``"instance"`` (:class:`InstanceNorm`: no affine parameters or running stats,
            so it owns no state-dict keys) or ``"none"``.
        stride: stride of the first convolution and of the shortcut projection.
    """

    def __init__(self, in_planes: int, planes: int, norm: str = "none", stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, kernel_size=3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.norm1 = make_norm(norm, planes)
        self.norm2 = make_norm(norm, planes)
        if stride == 1 and in_planes == planes:
            self.downsample = None
        else:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_planes, planes, kernel_size=1, stride=stride), make_norm(norm, planes)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_planes, H, W) -> (B, planes, H / stride, W / stride)."""
        y = self.relu(self.norm1(self.conv1(x)))
        y = self.relu(self.norm2(self.conv2(y)))
        shortcut = x if self.downsample is None else self.downsample(x)
        return self.relu(shortcut + y)


def make_norm(norm: str, channels: int) -> nn.Module:
    """The parameter-free normalisation layers DPVO's encoders use."""
    if norm == "instance":
        return InstanceNorm(channels)
    if norm == "none":
        return nn.Identity()
    raise ValueError(f"norm must be 'instance' or 'none', got {norm!r}")


class InstanceNorm(nn.Module):
    """Per-image, per-channel normalisation without affine parameters or running statistics.

    The numbers of ``nn.InstanceNorm2d(channels)`` (eps 1e-5, no state-dict keys), through
    :func:`autoloop.ops.instance_norm.instance_norm`, which keeps channels-last inference
    maps channels-last without transposing copies.
    """

    def __init__(self, channels: int, eps: float = 1e-5):
        super().__init__()
        self.channels, self.eps = channels, eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) -> (N, C, H, W), in the input's memory format."""
        return instance_norm(x, self.eps)

    def extra_repr(self) -> str:
        return f"{self.channels}, eps={self.eps}"


class _ClipState:
    """Mode of the gradient clip: ``record`` its factors, or ``replay`` them. Process-wide, not
    per thread: on CUDA the autograd engine runs backwards on its own device threads."""

    record = False
    replay = False


_CLIP_STATE = _ClipState()


@contextlib.contextmanager
def record_gradient_clip():
    """Backwards inside keep, per clip site, the factor ``clamp(g) / g`` their clip applied."""
    previous, _CLIP_STATE.record = _CLIP_STATE.record, True
    try:
        yield
    finally:
        _CLIP_STATE.record = previous


@contextlib.contextmanager
def replay_gradient_clip():
    """Backwards inside (over a graph a recorded backward kept) scale each clip site's
    gradient by the recorded factor instead of clamping it: linear in the loss, so the
    gradients of the parts of a loss add up to the recorded backward's gradient exactly
    (``autoloop.train.diagnostics`` splits the update by loss term this way)."""
    previous, _CLIP_STATE.replay = _CLIP_STATE.replay, True
    try:
        yield
    finally:
        _CLIP_STATE.replay = previous


class _ClipGradient(torch.autograd.Function):
    """Identity forward; backward replaces NaN by 0 and clamps to [-bound, bound]."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, bound: float) -> torch.Tensor:
        ctx.bound = bound
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        grad = torch.nan_to_num(grad, nan=0.0, posinf=ctx.bound, neginf=-ctx.bound)
        if _CLIP_STATE.replay and getattr(ctx, "factor", None) is not None:
            return grad * ctx.factor, None
        clipped = grad.clamp(-ctx.bound, ctx.bound)
        if _CLIP_STATE.record:
            ctx.factor = torch.where(grad != 0, clipped / torch.where(grad != 0, grad, 1.0), 1.0)
        return clipped, None


def clip_gradient(x: torch.Tensor, bound: float = 0.01) -> torch.Tensor:
    """Return ``x`` unchanged; its gradient is NaN-cleaned and clamped element-wise to ±bound."""
    return _ClipGradient.apply(x, bound)


class GradientClip(nn.Module):
    """Module form of :func:`clip_gradient` (DPVO puts one on each of the d and w heads)."""

    def __init__(self, bound: float = 0.01):
        super().__init__()
        self.bound = bound

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return clip_gradient(x, self.bound)


class GatedResidual(nn.Module):
    """``x + sigmoid(gate(x)) * res(x)`` with ``res`` = Linear → ReLU → Linear.

    Args:
        dim: feature size D; input and output are (..., D).
    """

    def __init__(self, dim: int):
        super().__init__()
        self.gate = nn.Sequential(nn.Linear(dim, dim), nn.Sigmoid())
        self.res = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(inplace=True), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # gate.0 and res.0 read the same x: one (D -> 2D) product instead of two
        gate_in, res_in = fused_linear(x, self.gate[0], self.res[0])
        if torch.is_grad_enabled():
            return x + torch.sigmoid(gate_in) * self.res[2](torch.relu(res_in))
        # inference: the gate's operations in place in the fused product's output (x is the
        # caller's, so the sum is not); the numbers are identical. The ReLU stays out of
        # place: its contiguous result is what res.2 reads in training, and a product over
        # the strided split rounds differently on some CPUs (AVX2 without AVX-512)
        res = self.res[2](torch.relu(res_in))
        return x + gate_in.sigmoid_().mul_(res)


def fused_linear(x: torch.Tensor, *layers: nn.Linear) -> tuple[torch.Tensor, ...]:
    """``tuple(layer(x) for layer in layers)`` as one matrix product over the stacked weights.

    Layers that read the same input are batched so the CPU runs one wider product (better
    blocking, one pass over ``x``) instead of several; the parameters stay separate modules
    (names unchanged for the state dict), the results agree with the separate calls to
    float round-off.
    """
    weight = torch.cat([layer.weight for layer in layers], dim=0)
    bias = torch.cat([layer.bias for layer in layers], dim=0)
    return torch.split(F.linear(x, weight, bias), [layer.out_features for layer in layers], dim=-1)


def group_inverse(*keys: torch.Tensor) -> tuple[torch.Tensor, int]:
    """Dense group ids for edges sharing equal key tuples.

    Args:
        *keys: one or more (E,) integer tensors; edges with equal values in all of them form
            one group.

    Returns:
        ``(inverse (E,) int64 in [0, G), G)``; group ids follow the lexicographic order of
        the key tuples (as ``torch.unique(..., dim=0)`` numbers them).

    The tuples are packed into one int64 (mixed radix: each later key shifted to start at 0
    and scaled by its span), which is collision-free and keeps the lexicographic order, and
    a 1-D ``torch.unique`` (one sort) numbers them; ``unique(dim=0)`` compares rows one by
    one on CPU and cost tens of milliseconds per graph at DPVO's edge counts. Spans must
    keep the packed value below 2**63 (frame and patch ids are far below that).
    """
    packed = keys[0].reshape(-1).long()
    for key in keys[1:]:
        key = key.reshape(-1).long()
        if key.numel() == 0:
            break
        low = key.min()
        packed = packed * (key.max() - low + 1) + (key - low)
    uniq, inverse = torch.unique(packed, return_inverse=True)
    return inverse, uniq.shape[0]


class SoftAgg(nn.Module):
    """Soft aggregation over groups of edges (DPVO's ``SoftAgg``).

    Per group and per channel, ``y = Σ softmax(g(x)) · f(x)`` over the group's edges; the
    output ``h(y)`` is copied back to every member edge.

    Args:
        dim: feature size D.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.f = nn.Linear(dim, dim)
        self.g = nn.Linear(dim, dim)
        self.h = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, group: torch.Tensor, num_groups: int | None = None) -> torch.Tensor:
        """Aggregate.

        Args:
            x: (B, E, D) edge features.
            group: (E,) dense group ids in [0, G) (see :func:`group_inverse`).
            num_groups: G; computed from ``group`` when omitted.

        Returns:
            (B, E, D) the aggregated feature of each edge's group.
        """
        if num_groups is None:
            num_groups = int(group.max().item()) + 1 if group.numel() else 0
        values, scores = fused_linear(x, self.f, self.g)  # f and g read the same x
        pooled = soft_agg(values, scores, group, num_groups)  # under autocast in the products' dtype
        return self.h(pooled).index_select(1, group)
