"""Patch-to-frame correlation (DPVO's ``altcorr.corr``): public op and pure-PyTorch twin.

For every edge e (patch ``ii[e]`` seen in frame ``jj[e]``) and every pixel (u, v) of the
P×P patch, the patch feature ``fmap1[ii[e], :, u, v]`` is correlated with the frame features
``fmap2[jj[e]]`` around the reprojected position ``coords[e, :, u, v] = (x, y)``:

* an integer window of (2r+2)² taps at rows ``floor(y) − r + a`` and columns
  ``floor(x) − r + b`` (a, b = 0..2r+1); each tap is a dot product over channels, 0 when the
  tap lies outside the map (zero padding per tap);
* the four shifted (2r+1)² sub-windows are blended bilinearly with the fractional parts of
  (x, y), which equals bilinear sampling of the correlation at ``(x + o_x, y + o_y)``,
  o = −r..r;
* the output is laid out (B, E, 2r+1, 2r+1, P, P) with axis 2 = x-offset, axis 3 = y-offset.

Gradients flow to the two feature maps only, never to ``coords``. ``dropout < 1`` is the
training-time thinning of upstream: each edge is kept with probability ``dropout`` and only
the kept edges propagate feature gradients (no rescaling); the forward is unchanged.
"""

from __future__ import annotations

import torch

from autoloop.ops._backend import HALF_DTYPES, extension_for, log_fallback, needs_range_check, opmath_dtype, register_op

__all__ = ["corr", "corr_reference"]

#: Upper bound on the elements of one gathered (rows, taps, C) block, to bound memory.
_CHUNK_ELEMENTS = 1 << 24


def corr(
    fmap1: torch.Tensor,
    fmap2: torch.Tensor,
    coords: torch.Tensor,
    ii: torch.Tensor,
    jj: torch.Tensor,
    radius: int = 3,
    dropout: float = 1.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Correlation of patch features with frame features (see the module docstring).

    Runs the extension's kernel (``torch.ops.autoloop.corr_forward`` / ``corr_backward``) when
    it is built for the inputs' device, for float64, float32, float16 and bfloat16 maps (the
    half types are read as stored and summed in float32; the result and the gradients are
    rounded once to the maps' dtype), else :func:`corr_reference` (logged once per reason). The kept-edge draw uses ``generator`` exactly as the reference does,
    so both give the same values and gradients for the same generator state. Arguments and
    result as in :func:`corr_reference`. Passing ``fmap2`` with channels-last storage
    (``x.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)``) saves the kernel a
    transposing copy.
    """
    _check_inputs(fmap1, fmap2, coords, ii, jj, radius, dropout)
    if not _kernel_ready(fmap1):
        return corr_reference(fmap1, fmap2, coords, ii, jj, radius, dropout, generator)
    kept_edges = None
    needs_grad = torch.is_grad_enabled() and (fmap1.requires_grad or fmap2.requires_grad)
    if dropout < 1.0 and needs_grad:
        keep = torch.rand(ii.shape[0], generator=generator, device=fmap1.device) < dropout
        kept_edges = keep.nonzero().view(-1)
    coords = coords.detach().to(opmath_dtype(fmap1.dtype))  # half coordinates would lose sub-pixels
    return torch.ops.autoloop.corr_forward(fmap1, fmap2, coords, ii.long(), jj.long(), int(radius), kept_edges)


#: Largest patch side the CPU half supports (kMaxPatch in include/corr_cpu_kernels.h).
_CPU_MAX_PATCH = 8


def _kernel_ready(fmap1: torch.Tensor) -> bool:
    if not fmap1.is_floating_point():
        log_fallback("corr", f"dtype {fmap1.dtype} has no kernel")
        return False
    if not extension_for(fmap1, "corr"):
        return False
    if fmap1.device.type == "cpu" and fmap1.shape[-1] > _CPU_MAX_PATCH:
        log_fallback("corr", f"patch side {fmap1.shape[-1]} > {_CPU_MAX_PATCH} on CPU")
        return False
    register_op("corr_forward", fake=_fake_forward, backward=_backward, setup_context=_setup_context)
    register_op("corr_backward", fake=_fake_backward)
    return True


def _setup_context(ctx, inputs, output):
    fmap1, fmap2, coords, ii, jj, radius, kept_edges = inputs
    ctx.save_for_backward(fmap1, fmap2, coords, ii, jj, kept_edges)
    ctx.radius = radius


def _backward(ctx, grad):
    fmap1, fmap2, coords, ii, jj, kept_edges = ctx.saved_tensors
    need1, need2 = ctx.needs_input_grad[:2]
    if not (need1 or need2):
        return None, None, None, None, None, None, None
    grad1, grad2 = torch.ops.autoloop.corr_backward(grad, fmap1, fmap2, coords, ii, jj, ctx.radius, kept_edges)
    return grad1 if need1 else None, grad2 if need2 else None, None, None, None, None, None


def _fake_forward(fmap1, fmap2, coords, ii, jj, radius, kept_edges=None):
    D, P = 2 * radius + 1, fmap1.shape[-1]
    return fmap1.new_empty((fmap1.shape[0], ii.shape[0], D, D, P, P))


def _fake_backward(grad, fmap1, fmap2, coords, ii, jj, radius, kept_edges=None):
    # the kernels return channels-last storage viewed in the (B, M, C, X, Y) shape
    B, K, C, P, _ = fmap1.shape
    _, N, _, H, W = fmap2.shape
    return (fmap1.new_empty((B, K, P, P, C)).permute(0, 1, 4, 2, 3),
            fmap2.new_empty((B, N, H, W, C)).permute(0, 1, 4, 2, 3))


def corr_reference(
    fmap1: torch.Tensor,
    fmap2: torch.Tensor,
    coords: torch.Tensor,
    ii: torch.Tensor,
    jj: torch.Tensor,
    radius: int = 3,
    dropout: float = 1.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Pure-PyTorch correlation, the oracle for the compiled kernels.

    Args:
        fmap1: (B, K, C, P, P) patch features.
        fmap2: (B, N, C, H, W) frame features of one pyramid level.
        coords: (B, E, 2, P, P) reprojected patch pixels in that level's pixel units,
            channel 0 = x (column), 1 = y (row). Never receives a gradient.
        ii: (E,) int patch index into ``fmap1`` (DPVO passes ``kk`` here).
        jj: (E,) int frame index into ``fmap2``.
        radius: r; the output window is (2r+1)².
        dropout: probability of keeping an edge's feature gradient (1 keeps all).
        generator: random generator for the kept-edge draw (on the inputs' device);
            the global generator when omitted. Drawn only when a gradient is recorded.

    Returns:
        (B, E, 2r+1, 2r+1, P, P) correlation, dtype of ``fmap1``; axis 2 = x-offset,
        axis 3 = y-offset. Half-precision maps are computed in float32 and rounded once (as
        the kernels do); their gradients likewise.
    """
    _check_inputs(fmap1, fmap2, coords, ii, jj, radius, dropout)
    if fmap1.dtype in HALF_DTYPES:
        return corr_reference(fmap1.float(), fmap2.float(), coords.float(), ii, jj, radius, dropout,
                              generator).to(fmap1.dtype)
    E = ii.shape[0]
    keep = None
    needs_grad = torch.is_grad_enabled() and (fmap1.requires_grad or fmap2.requires_grad)
    if dropout < 1.0 and needs_grad:
        keep = torch.rand(E, generator=generator, device=fmap1.device) < dropout
    return _CorrReference.apply(fmap1, fmap2, coords.detach(), ii.long(), jj.long(), int(radius), keep)


def _check_inputs(fmap1, fmap2, coords, ii, jj, radius, dropout) -> None:
    if fmap1.dim() != 5 or fmap1.shape[-1] != fmap1.shape[-2]:
        raise ValueError(f"corr: fmap1 must be (B, K, C, P, P), got {tuple(fmap1.shape)}")
    if fmap2.dim() != 5:
        raise ValueError(f"corr: fmap2 must be (B, N, C, H, W), got {tuple(fmap2.shape)}")
    B, K, C, P, _ = fmap1.shape
    if fmap1.dtype != fmap2.dtype:
        raise TypeError(f"corr: fmap1 and fmap2 must share a dtype, got {fmap1.dtype} and {fmap2.dtype}")
    if fmap2.shape[0] != B or fmap2.shape[2] != C:
        raise ValueError(
            f"corr: fmap2 {tuple(fmap2.shape)} must share batch {B} and channels {C} with fmap1"
        )
    if ii.dim() != 1 or jj.shape != ii.shape:
        raise ValueError(f"corr: ii and jj must be equal-length (E,) vectors, got {tuple(ii.shape)}, {tuple(jj.shape)}")
    E = ii.shape[0]
    if tuple(coords.shape) != (B, E, 2, P, P):
        raise ValueError(f"corr: coords must be (B, E, 2, P, P) = {(B, E, 2, P, P)}, got {tuple(coords.shape)}")
    if radius < 0:
        raise ValueError(f"corr: radius must be >= 0, got {radius}")
    if not 0.0 <= dropout <= 1.0:
        raise ValueError(f"corr: dropout is a keep probability in [0, 1], got {dropout}")
    if E and needs_range_check(ii) and (int(ii.min()) < 0 or int(ii.max()) >= K):  # a sync on GPUs
        raise IndexError(f"corr: ii must index fmap1's {K} patches, got range [{int(ii.min())}, {int(ii.max())}]")
    if E and needs_range_check(jj) and (int(jj.min()) < 0 or int(jj.max()) >= fmap2.shape[1]):
        raise IndexError(
            f"corr: jj must index fmap2's {fmap2.shape[1]} frames, got range [{int(jj.min())}, {int(jj.max())}]"
        )


def _tap_layout(fmap1_shape, fmap2_shape, coords, ii, jj, radius):
    """Per row (b, e, u, v): row index into fmap1's table, tap indices into fmap2's table.

    Returns:
        f1_rows (L,), taps (L, T, T) flat indices (clamped; only meaningful where valid),
        valid (L, T, T) bool, fx (L,), fy (L,), with T = 2r+2 and L = B·E·P·P, in the
        (b, e, u, v) row-major order.
    """
    B, K, _, P, _ = fmap1_shape
    _, N, _, H, W = fmap2_shape
    E = ii.shape[0]
    device = coords.device
    x = coords[:, :, 0].reshape(-1)
    y = coords[:, :, 1].reshape(-1)
    # clamp the integer corner to just outside the map: every tap stays out of range, and the
    # cast to int64 stays well defined for huge or non-finite coordinates
    x0 = torch.nan_to_num(torch.floor(x), nan=-(radius + 2.0)).clamp(-(radius + 2.0), W + radius + 1.0)
    y0 = torch.nan_to_num(torch.floor(y), nan=-(radius + 2.0)).clamp(-(radius + 2.0), H + radius + 1.0)
    fx, fy = x - torch.floor(x), y - torch.floor(y)
    offsets = torch.arange(2 * radius + 2, device=device) - radius
    rows = y0.long()[:, None] + offsets  # (L, T)
    cols = x0.long()[:, None] + offsets
    valid = ((rows >= 0) & (rows < H))[:, :, None] & ((cols >= 0) & (cols < W))[:, None, :]
    b = torch.arange(B, device=device).view(B, 1, 1, 1)
    e = torch.arange(E, device=device).view(1, E, 1, 1)
    u = torch.arange(P, device=device).view(1, 1, P, 1)
    v = torch.arange(P, device=device).view(1, 1, 1, P)
    f1_rows = (((b * K + ii[e]) * P + u) * P + v).reshape(-1)
    frame = (b * N + jj[e]).expand(B, E, P, P).reshape(-1, 1, 1)
    taps = (frame * H + rows.clamp(0, H - 1)[:, :, None]) * W + cols.clamp(0, W - 1)[:, None, :]
    return f1_rows, taps, valid, fx, fy


def _blend(taps: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor) -> torch.Tensor:
    """(L, T, T) tap values (row, col) -> (L, T−1, T−1) bilinear blend (row = y, col = x)."""
    fx, fy = fx.view(-1, 1, 1), fy.view(-1, 1, 1)
    return (
        (1 - fy) * (1 - fx) * taps[:, :-1, :-1]
        + (1 - fy) * fx * taps[:, :-1, 1:]
        + fy * (1 - fx) * taps[:, 1:, :-1]
        + fy * fx * taps[:, 1:, 1:]
    )


def _unblend(grad: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor) -> torch.Tensor:
    """Adjoint of :func:`_blend`: (L, T−1, T−1) -> (L, T, T)."""
    fx, fy = fx.view(-1, 1, 1), fy.view(-1, 1, 1)
    L, S, _ = grad.shape
    out = grad.new_zeros((L, S + 1, S + 1))
    out[:, :-1, :-1] += (1 - fy) * (1 - fx) * grad
    out[:, :-1, 1:] += (1 - fy) * fx * grad
    out[:, 1:, :-1] += fy * (1 - fx) * grad
    out[:, 1:, 1:] += fy * fx * grad
    return out


def _channels_last_table(fmap: torch.Tensor) -> torch.Tensor:
    """(B, M, C, H, W) -> (B·M·H·W, C): each tap's channel vector is contiguous."""
    return fmap.permute(0, 1, 3, 4, 2).reshape(-1, fmap.shape[2])


class _CorrReference(torch.autograd.Function):
    """Chunked gather-and-dot correlation; recomputes the gathers in backward to save memory."""

    @staticmethod
    def forward(ctx, fmap1, fmap2, coords, ii, jj, radius, keep):
        B, E = coords.shape[:2]
        P, C = fmap1.shape[-1], fmap1.shape[2]
        f1_rows, taps, valid, fx, fy = _tap_layout(fmap1.shape, fmap2.shape, coords, ii, jj, radius)
        table1, table2 = _channels_last_table(fmap1), _channels_last_table(fmap2)
        T = 2 * radius + 2
        L = f1_rows.shape[0]
        out = fmap1.new_empty((L, T - 1, T - 1))
        chunk = max(1, _CHUNK_ELEMENTS // (T * T * C))
        for start in range(0, L, chunk):
            s = slice(start, start + chunk)
            window = table2.index_select(0, taps[s].reshape(-1)).view(-1, T * T, C)  # (l, T², C)
            dots = torch.bmm(window, table1[f1_rows[s]].unsqueeze(-1)).view(-1, T, T)
            dots = dots * valid[s]
            out[s] = _blend(dots, fx[s].to(dots.dtype), fy[s].to(dots.dtype))
        ctx.save_for_backward(fmap1, fmap2, coords, ii, jj, keep)
        ctx.radius = radius
        # (b, e, u, v, y-offset, x-offset) -> (b, e, x-offset, y-offset, u, v)
        return out.view(B, E, P, P, T - 1, T - 1).permute(0, 1, 5, 4, 2, 3).contiguous()

    @staticmethod
    def backward(ctx, grad_out):
        fmap1, fmap2, coords, ii, jj, keep = ctx.saved_tensors
        need1, need2 = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        if not (need1 or need2):
            return None, None, None, None, None, None, None
        radius = ctx.radius
        B, E = coords.shape[:2]
        P, C = fmap1.shape[-1], fmap1.shape[2]
        T = 2 * radius + 2
        f1_rows, taps, valid, fx, fy = _tap_layout(fmap1.shape, fmap2.shape, coords, ii, jj, radius)
        grad = grad_out.permute(0, 1, 4, 5, 3, 2).reshape(-1, T - 1, T - 1)
        rows = torch.arange(f1_rows.shape[0], device=grad.device)
        if keep is not None:  # dropped edges propagate nothing: skip their rows entirely
            rows = rows.view(B, E, P * P)[:, keep].reshape(-1)
        table1, table2 = _channels_last_table(fmap1), _channels_last_table(fmap2)
        grad1 = torch.zeros_like(table1) if need1 else None
        grad2 = torch.zeros_like(table2) if need2 else None
        chunk = max(1, _CHUNK_ELEMENTS // (T * T * C))
        for start in range(0, rows.shape[0], chunk):
            r = rows[start : start + chunk]
            g = _unblend(grad[r], fx[r].to(grad.dtype), fy[r].to(grad.dtype)) * valid[r]
            g = g.view(-1, 1, T * T)
            tap_index = taps[r].reshape(-1)
            if need1:
                window = table2.index_select(0, tap_index).view(-1, T * T, C)
                grad1.index_add_(0, f1_rows[r], torch.bmm(g, window).squeeze(1))
            if need2:
                contrib = g.transpose(1, 2) * table1[f1_rows[r]].unsqueeze(1)  # (l, T², C)
                grad2.index_add_(0, tap_index, contrib.reshape(-1, C))
        if need1:
            grad1 = grad1.view(fmap1.shape[0], fmap1.shape[1], P, P, C).permute(0, 1, 4, 2, 3)
        if need2:
            Bn, N, _, H, W = fmap2.shape
            grad2 = grad2.view(Bn, N, H, W, C).permute(0, 1, 4, 2, 3)
        return grad1, grad2, None, None, None, None, None
