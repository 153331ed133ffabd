"""patchify: (2r+1)×(2r+1) windows of a feature map around sub-pixel centres.

``patchify`` runs the extension's kernel (``torch.ops.autoloop.patchify_forward``) when it is
built for the input's device, else ``patchify_reference``. Both give the same values and the
same gradients: bilinear sampling with zero padding per tap, gradients to the feature map only
(the centres are treated as constants, as in DPVO, where they are integers anyway).
"""

from __future__ import annotations

import torch

from autoloop.ops._backend import HALF_DTYPES, extension_for, load_extension, log_fallback, opmath_dtype, register_op

__all__ = ["patchify", "patchify_reference"]


def _check(fmap: torch.Tensor, coords: torch.Tensor, radius: int) -> None:
    if fmap.dim() != 4:
        raise ValueError(f"patchify: fmap must be (B, C, H, W), got shape {tuple(fmap.shape)}")
    if coords.dim() != 3 or coords.shape[-1] != 2 or coords.shape[0] != fmap.shape[0]:
        raise ValueError(f"patchify: coords must be (B, M, 2) with B={fmap.shape[0]}, got {tuple(coords.shape)}")
    if radius < 0:
        raise ValueError(f"patchify: radius must be >= 0, got {radius}")


def patchify_reference(fmap: torch.Tensor, coords: torch.Tensor, radius: int) -> torch.Tensor:
    """Pure-PyTorch twin of the kernel.

    Args:
        fmap: (B, C, H, W) feature map.
        coords: (B, M, 2) window centres (x, y) in fmap pixels.
        radius: window radius r.

    Returns:
        (B, M, C, 2r+1, 2r+1): entry [b, m, c, i, j] samples fmap[b, c] bilinearly at
        (y + i − r, x + j − r), each tap outside the map reading 0. Half-precision maps are
        sampled in float32 and rounded once, as the kernels do.
    """
    _check(fmap, coords, radius)
    if fmap.dtype in HALF_DTYPES:
        return patchify_reference(fmap.float(), coords.float(), radius).to(fmap.dtype)
    B, C, H, W = fmap.shape
    M, D = coords.shape[1], 2 * radius + 1
    coords = coords.detach().to(fmap.dtype)
    origin = torch.floor(coords)
    frac = coords - origin  # (B, M, 2)
    # the (D+1)×(D+1) integer taps, starting at floor(c) − r
    steps = torch.arange(D + 1, device=fmap.device)
    cols = origin[..., 0].long()[:, :, None, None] - radius + steps[None, None, None, :]
    rows = origin[..., 1].long()[:, :, None, None] - radius + steps[None, None, :, None]
    inside = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)
    flat = (rows.clamp(0, H - 1) * W + cols.clamp(0, W - 1)).reshape(B, 1, -1).expand(B, C, -1)
    taps = fmap.reshape(B, C, H * W).gather(2, flat).reshape(B, C, M, D + 1, D + 1)
    taps = taps * inside[:, None].to(fmap.dtype)
    fx = frac[..., 0][:, None, :, None, None]
    fy = frac[..., 1][:, None, :, None, None]
    out = ((1 - fy) * (1 - fx) * taps[..., :-1, :-1] + (1 - fy) * fx * taps[..., :-1, 1:]
           + fy * (1 - fx) * taps[..., 1:, :-1] + fy * fx * taps[..., 1:, 1:])
    return out.permute(0, 2, 1, 3, 4).contiguous()


def _setup_context(ctx, inputs, output):
    fmap, coords, radius = inputs
    ctx.save_for_backward(coords)
    ctx.radius, ctx.size = radius, tuple(fmap.shape[-2:])


def _backward(ctx, grad):
    (coords,) = ctx.saved_tensors
    H, W = ctx.size
    if grad.device.type == "cpu" and ctx.radius == 0:
        # 1x1 windows of the 384-channel context map: the CPU kernel's per-channel walk over
        # all windows (strided reads) ran 3.6x slower than one scatter_add (26 vs 7 ms at
        # inference size); for the 3x3 matching windows the kernel was as fast or faster
        return patchify_backward_scatter(grad, coords, ctx.radius, H, W), None, None
    grad_fmap = torch.ops.autoloop.patchify_backward(grad.contiguous(), coords, ctx.radius, H, W)
    return grad_fmap, None, None


def patchify_backward_scatter(grad: torch.Tensor, coords: torch.Tensor, radius: int, height: int,
                              width: int) -> torch.Tensor:
    """The gradient of ``patchify`` with respect to the map, in plain PyTorch.

    Args:
        grad: (B, M, C, D, D) gradient of the windows (D = 2r + 1).
        coords: (B, M, 2) window centres (x, y).
        radius, height, width: r and the map's H, W.

    Returns:
        (B, C, H, W) in ``grad``'s dtype (half types accumulated in float32 and rounded once):
        each window pixel's gradient spread over its four bilinear taps (taps outside the map
        dropped), summed over the windows.
    """
    dtype = grad.dtype
    work = opmath_dtype(dtype)
    B, M, C, D, _ = grad.shape
    g = grad.to(work).permute(0, 2, 1, 3, 4)  # (B, C, M, D, D)
    coords = coords.detach().to(work)
    origin = torch.floor(coords)
    frac = coords - origin
    fx = frac[..., 0][:, None, :, None, None]
    fy = frac[..., 1][:, None, :, None, None]
    # window pixel (i, j) reads taps (i + a, j + b), a, b in {0, 1}, with the bilinear weights
    taps = torch.zeros(B, C, M, D + 1, D + 1, dtype=work, device=grad.device)
    taps[..., :-1, :-1] += (1 - fy) * (1 - fx) * g
    taps[..., :-1, 1:] += (1 - fy) * fx * g
    taps[..., 1:, :-1] += fy * (1 - fx) * g
    taps[..., 1:, 1:] += fy * fx * g
    steps = torch.arange(D + 1, device=grad.device)
    cols = origin[..., 0].long()[:, :, None, None] - radius + steps[None, None, None, :]
    rows = origin[..., 1].long()[:, :, None, None] - radius + steps[None, None, :, None]
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    flat = (rows.clamp(0, height - 1) * width + cols.clamp(0, width - 1)).reshape(B, 1, -1).expand(B, C, -1)
    taps = (taps * inside[:, None].to(work)).reshape(B, C, -1)
    out = torch.zeros(B, C, height * width, dtype=work, device=grad.device).scatter_add_(2, flat, taps)
    return out.reshape(B, C, height, width).to(dtype)


def _fake_forward(fmap, coords, radius):
    D = 2 * radius + 1
    return fmap.new_empty((fmap.shape[0], coords.shape[1], fmap.shape[1], D, D))


def _fake_backward(grad, coords, radius, height, width):
    return grad.new_empty((grad.shape[0], grad.shape[2], height, width))


def _kernel_ready(fmap: torch.Tensor) -> bool:
    if load_extension() is None or not extension_for(fmap, "patchify"):
        return False
    if not fmap.is_floating_point():
        log_fallback("patchify", f"dtype {fmap.dtype} has no kernel")
        return False
    register_op("patchify_forward", fake=_fake_forward, backward=_backward, setup_context=_setup_context)
    register_op("patchify_backward", fake=_fake_backward)
    return True


def patchify(fmap: torch.Tensor, coords: torch.Tensor, radius: int) -> torch.Tensor:
    """Windows of ``fmap`` around ``coords``; see ``patchify_reference`` for shapes and semantics.

    The kernel reads float64, float32, float16 and bfloat16 maps (half types: sums in float32,
    the centres passed in float32, the result rounded once).
    """
    _check(fmap, coords, radius)
    if _kernel_ready(fmap):
        coords = coords.detach().to(opmath_dtype(fmap.dtype)).contiguous()
        # the CPU kernel reads any strides: a channels-last map is not transposed whole
        return torch.ops.autoloop.patchify_forward(fmap, coords, int(radius))
    return patchify_reference(fmap, coords, int(radius))
