"""corr: the compiled kernel against its pure-PyTorch twin (values, gradients, dropout).

The twin itself is checked against an independent ``grid_sample`` computation in
tests/model/test_model_corr.py; here the kernel must reproduce it on every device, in float32
and float64, including taps outside the map, non-finite coordinates, several radii, batches,
the kept-edge gradient draw, and channels-last inputs.
"""

from __future__ import annotations

import pytest
import torch

from autoloop.bench.problems import random_corr_problem
from autoloop.ops._backend import load_extension
from autoloop.ops.corr import corr, corr_reference

needs_ext = pytest.mark.skipif(load_extension() is None, reason="autoloop._C is not built")

TOL = {torch.float32: dict(rtol=1e-5, atol=1e-5), torch.float64: dict(rtol=1e-11, atol=1e-11)}


def _problem(device, dtype, **kw):
    # patch pixels roughly one pixel apart, as a reprojected 3x3 patch is, with sub-pixel jitter
    return list(random_corr_problem(dtype=dtype, device=device, patch_grid=True, jitter=0.4, **kw))


def _run(op, fmap1, fmap2, coords, ii, jj, radius, grad, dropout=1.0, seed=None):
    f1 = fmap1.clone().requires_grad_(True)
    f2 = fmap2.clone().requires_grad_(True)
    generator = None if seed is None else torch.Generator(device=fmap1.device).manual_seed(seed)
    out = op(f1, f2, coords, ii, jj, radius, dropout, generator)
    out.backward(grad)
    return out.detach(), f1.grad, f2.grad


@needs_ext
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("radius,batch", [(0, 1), (1, 2), (3, 1), (3, 2)])
def test_kernel_matches_reference(device, dtype, radius, batch):
    fmap1, fmap2, coords, ii, jj = _problem(device, dtype, B=batch, seed=radius + 10 * batch)
    D = 2 * radius + 1
    grad = torch.randn(batch, ii.shape[0], D, D, 3, 3, dtype=dtype, device=device)
    got = _run(corr, fmap1, fmap2, coords, ii, jj, radius, grad)
    want = _run(corr_reference, fmap1, fmap2, coords, ii, jj, radius, grad)
    assert got[0].shape == (batch, ii.shape[0], D, D, 3, 3)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, **TOL[dtype])


@needs_ext
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_kernel_large_channels_and_odd_sizes(device, dtype):
    """C not a multiple of the SIMD width, wide maps, many edges per patch and frame."""
    fmap1, fmap2, coords, ii, jj = _problem(device, dtype, K=4, N=2, C=37, H=14, W=31, E=40, seed=5)
    grad = torch.randn(1, 40, 7, 7, 3, 3, dtype=dtype, device=device)
    for g, w in zip(_run(corr, fmap1, fmap2, coords, ii, jj, 3, grad),
                    _run(corr_reference, fmap1, fmap2, coords, ii, jj, 3, grad)):
        torch.testing.assert_close(g, w, **TOL[dtype])


@needs_ext
@pytest.mark.parametrize("patch", [1, 2, 5])
def test_kernel_other_patch_sizes(device, patch):
    """Patch sides other than 3 (pixel groups of 1-3 per patch row, stretched patches)."""
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, P=patch, E=15, seed=20 + patch)
    coords = coords * torch.tensor([1.0, 1.7], dtype=torch.float64, device=device).view(1, 1, 2, 1, 1)
    grad = torch.randn(1, 15, 5, 5, patch, patch, dtype=torch.float64, device=device)
    for g, w in zip(_run(corr, fmap1, fmap2, coords, ii, jj, 2, grad),
                    _run(corr_reference, fmap1, fmap2, coords, ii, jj, 2, grad)):
        torch.testing.assert_close(g, w, **TOL[torch.float64])


@needs_ext
def test_kernel_far_outside(device):
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, E=6, seed=2)
    coords[0, 0] = 1e7
    coords[0, 1, 1] = -1e7
    grad = torch.randn(1, 6, 7, 7, 3, 3, dtype=torch.float64, device=device)
    got = _run(corr, fmap1, fmap2, coords, ii, jj, 3, grad)
    want = _run(corr_reference, fmap1, fmap2, coords, ii, jj, 3, grad)
    assert torch.all(got[0][0, :2] == 0)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, **TOL[torch.float64])


@needs_ext
def test_kernel_non_finite_forward(device):
    """NaN / inf coordinates read no tap and give NaN outputs there, as in the reference."""
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, E=6, seed=2)
    coords[0, 2, 0, 1, 1] = float("nan")
    coords[0, 3, 1, 0, 0] = float("inf")
    got = corr(fmap1, fmap2, coords, ii, jj, 3)
    want = corr_reference(fmap1, fmap2, coords, ii, jj, 3)
    torch.testing.assert_close(got, want, equal_nan=True, **TOL[torch.float64])
    assert torch.isnan(got[0, 2, :, :, 1, 1]).all() and torch.isfinite(got[0, 4:]).all()


@needs_ext
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dropout_draw_matches_reference(device, dtype):
    """Same generator state: the same edges propagate gradients, the forward is unchanged."""
    fmap1, fmap2, coords, ii, jj = _problem(device, dtype, E=30, seed=7)
    grad = torch.randn(1, 30, 7, 7, 3, 3, dtype=dtype, device=device)
    got = _run(corr, fmap1, fmap2, coords, ii, jj, 3, grad, dropout=0.4, seed=11)
    want = _run(corr_reference, fmap1, fmap2, coords, ii, jj, 3, grad, dropout=0.4, seed=11)
    full = _run(corr, fmap1, fmap2, coords, ii, jj, 3, grad)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, **TOL[dtype])
    torch.testing.assert_close(got[0], full[0], rtol=0, atol=0)
    assert not torch.allclose(got[1], full[1])  # some edges were dropped
    # nothing survives dropout 0
    _, g1, g2 = _run(corr, fmap1, fmap2, coords, ii, jj, 3, grad, dropout=0.0, seed=1)
    assert torch.all(g1 == 0) and torch.all(g2 == 0)


@needs_ext
def test_channels_last_inputs(device):
    """Inputs stored channels-last (or otherwise strided) give the same result."""
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, seed=9)
    f2_cl = fmap2.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    f1_cl = fmap1.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    grad = torch.randn(1, ii.shape[0], 7, 7, 3, 3, dtype=torch.float64, device=device)
    got = _run(corr, f1_cl, f2_cl, coords, ii, jj, 3, grad)
    want = _run(corr_reference, fmap1, fmap2, coords, ii, jj, 3, grad)
    for g, w in zip(got, want):
        torch.testing.assert_close(g, w, **TOL[torch.float64])


@needs_ext
def test_kernel_gradcheck_float64(device):
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, K=3, N=2, C=3, H=6, W=7, E=5, seed=4)
    fmap1.requires_grad_(True)
    fmap2.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: corr(a, b, coords, ii, jj, 1), (fmap1, fmap2))
    assert torch.autograd.gradcheck(lambda a, b: corr(a, b, coords, ii, jj, 3), (fmap1, fmap2))


@needs_ext
def test_opcheck(device):
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float32, E=9, seed=3)
    corr(fmap1, fmap2, coords, ii, jj, 3)  # registers the fake and autograd implementations
    kept = torch.tensor([0, 2, 3, 7], device=device)
    for kept_edges in (None, kept):
        args = (fmap1.clone().requires_grad_(True), fmap2.clone().requires_grad_(True), coords, ii, jj, 3, kept_edges)
        torch.library.opcheck(torch.ops.autoloop.corr_forward.default, args)
        grad = torch.randn(1, 9, 7, 7, 3, 3, device=device)
        torch.library.opcheck(torch.ops.autoloop.corr_backward.default,
                              (grad, fmap1, fmap2, coords, ii, jj, 3, kept_edges))


@needs_ext
def test_kernel_rejects_bad_inputs():
    fmap1, fmap2, coords, ii, jj = _problem("cpu", torch.float32)
    op = torch.ops.autoloop.corr_forward
    with pytest.raises(RuntimeError, match=r"coords must have shape \(B, E, 2, P, P\)"):
        op(fmap1, fmap2, coords[:, :-1], ii, jj, 3)
    with pytest.raises(RuntimeError, match="must share a dtype"):
        op(fmap1, fmap2.double(), coords, ii, jj, 3)
    with pytest.raises(RuntimeError, match="ii and jj must be int64"):
        op(fmap1, fmap2, coords, ii.int(), jj, 3)
    bad = jj.clone()
    bad[3] = 99
    with pytest.raises(RuntimeError, match="jj must index the 3 frames"):
        op(fmap1, fmap2, coords, ii, bad, 3)
    with pytest.raises(RuntimeError, match="kept_edges must index"):
        torch.ops.autoloop.corr_backward(torch.zeros(1, 17, 7, 7, 3, 3), fmap1, fmap2, coords, ii, jj, 3,
                                         torch.tensor([40]))



# ------------------------------------------------------------------ half precision
#: unit round-off of each half type: a float32 sum rounded once is within u·|x| of its value
UNIT_ROUNDOFF = {torch.bfloat16: 2.0**-8, torch.float16: 2.0**-11}


def _within_rounding(got, want64, dtype):
    """|got − want| <= u·|want| + 1e-5·max|want| (the float32 sums' own error), elementwise."""
    assert got.dtype == dtype
    err = (got.double() - want64).abs()
    bound = UNIT_ROUNDOFF[dtype] * want64.abs() + 1e-5 * want64.abs().max()
    assert bool((err <= bound).all()), f"worst excess {float((err - bound).max()):.3g} over the rounding bound"


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_kernel_within_one_rounding_of_float64(device, dtype):
    """bf16 / fp16 maps: values and both gradients within one rounding of the float64 twin run
    on the same (half-representable) inputs, i.e. every sum accumulates in float32."""
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, B=2, C=37, H=10, W=14, E=30, seed=31)
    f1, f2 = fmap1.to(dtype), fmap2.to(dtype)
    grad = torch.randn(2, 30, 7, 7, 3, 3, dtype=torch.float64, device=device).to(dtype)
    coords32 = coords.float()
    got = _run(corr, f1, f2, coords32, ii, jj, 3, grad)
    want = _run(corr_reference, f1.double(), f2.double(), coords32.double(), ii, jj, 3, grad.double())
    for g, w in zip(got, want):
        _within_rounding(g, w, dtype)
    # the half reference (the fallback path) meets the same bound
    for g, w in zip(_run(corr_reference, f1, f2, coords32, ii, jj, 3, grad), want):
        _within_rounding(g, w, dtype)


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_kernel_with_dropout_and_channels_last(device, dtype):
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, E=25, seed=32)
    f1, f2 = fmap1.to(dtype), fmap2.to(dtype).permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    grad = torch.randn(1, 25, 7, 7, 3, 3, device=device).to(dtype)
    got = _run(corr, f1, f2, coords.float(), ii, jj, 3, grad, dropout=0.5, seed=3)
    want = _run(corr_reference, f1.double(), f2.double(), coords.float().double(), ii, jj, 3, grad.double(),
                dropout=0.5, seed=3)
    for g, w in zip(got, want):
        _within_rounding(g, w, dtype)


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_opcheck_half(device, dtype):
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float32, E=9, seed=3)
    f1, f2 = fmap1.to(dtype), fmap2.to(dtype)
    corr(f1, f2, coords, ii, jj, 3)  # registers the fake and autograd implementations
    for kept_edges in (None, torch.tensor([1, 4, 8], device=device)):
        args = (f1.clone().requires_grad_(True), f2.clone().requires_grad_(True), coords, ii, jj, 3, kept_edges)
        torch.library.opcheck(torch.ops.autoloop.corr_forward.default, args)
        grad = torch.randn(1, 9, 7, 7, 3, 3, device=device).to(dtype)
        torch.library.opcheck(torch.ops.autoloop.corr_backward.default, (grad, f1, f2, coords, ii, jj, 3, kept_edges))


@needs_ext
def test_half_kernel_rejects_half_coordinates():
    fmap1, fmap2, coords, ii, jj = _problem("cpu", torch.float32)
    with pytest.raises(RuntimeError, match="coords must have dtype Float"):
        torch.ops.autoloop.corr_forward(fmap1.bfloat16(), fmap2.bfloat16(), coords.bfloat16(), ii, jj, 3)


@needs_ext
def test_fallbacks_log_once_and_half_types_do_not_fall_back(caplog):
    from autoloop.ops import _backend

    fmap1, fmap2, coords, ii, jj = _problem("cpu", torch.float32, P=9, E=5, seed=40)
    _backend._warned.clear()
    with caplog.at_level("WARNING", logger="autoloop.ops"):
        for _ in range(3):  # patch side 9 exceeds the CPU half's limit: the reference, said once
            out = corr(fmap1, fmap2, coords, ii, jj, 1)
        torch.testing.assert_close(out, corr_reference(fmap1, fmap2, coords, ii, jj, 1))
        small = _problem("cpu", torch.float32, seed=41)
        for dtype in (torch.bfloat16, torch.float16, torch.float32):
            corr(small[0].to(dtype), small[1].to(dtype), small[2], small[3], small[4], 3)
    messages = [r.getMessage() for r in caplog.records if "corr uses the pure-PyTorch reference" in r.getMessage()]
    assert messages == ["autoloop.ops.corr uses the pure-PyTorch reference (patch side 9 > 8 on CPU)"]


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_kernel_on_a_ring_buffer_with_unused_slots(device, dtype):
    """Edges that read only some patches and frames of large buffers (as the VO's ring
    buffers): the CPU half widens just those; values stay within one rounding."""
    fmap1, fmap2, coords, ii, jj = _problem(device, torch.float64, K=40, N=12, E=25, seed=33)
    ii = 10 + ii % 7  # patches 10..16 of 40
    jj = 5 + jj % 3   # frames 5..7 of 12
    f1, f2 = fmap1.to(dtype), fmap2.to(dtype)
    got = corr(f1, f2, coords.float(), ii, jj, 3)
    want = corr_reference(f1.double(), f2.double(), coords.float().double(), ii, jj, 3)
    _within_rounding(got, want, dtype)
