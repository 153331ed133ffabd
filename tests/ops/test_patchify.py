"""patchify: kernel vs reference twin vs an independent grid_sample computation."""

import pytest
import torch
import torch.nn.functional as F

from autoloop.ops import patchify as patchify_mod
from autoloop.ops._backend import load_extension
from autoloop.ops.patchify import patchify, patchify_reference

needs_ext = pytest.mark.skipif(load_extension() is None, reason="autoloop._C is not built")


def _inputs(device, dtype, B=2, C=5, H=9, W=11, M=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    fmap = torch.randn(B, C, H, W, generator=g, dtype=dtype).to(device)
    # centres inside, on the border and outside the map, integer and fractional
    coords = (torch.rand(B, M, 2, generator=g, dtype=dtype) * torch.tensor([W + 4.0, H + 4.0], dtype=dtype) - 2)
    coords[:, 0] = torch.tensor([3.0, 4.0], dtype=dtype)  # an integer centre
    return fmap, coords.to(device)


def _grid_sample_patches(fmap, coords, radius):
    """Independent computation: bilinear sampling with zero padding via grid_sample."""
    B, C, H, W = fmap.shape
    D = 2 * radius + 1
    offs = torch.arange(-radius, radius + 1, dtype=fmap.dtype, device=fmap.device)
    oy, ox = torch.meshgrid(offs, offs, indexing="ij")
    x = coords[..., 0, None, None] + ox  # (B, M, D, D)
    y = coords[..., 1, None, None] + oy
    grid = torch.stack([2 * x / (W - 1) - 1, 2 * y / (H - 1) - 1], dim=-1)  # align_corners=True
    out = F.grid_sample(fmap, grid.reshape(B, -1, D, 2), mode="bilinear", padding_mode="zeros", align_corners=True)
    return out.reshape(B, C, -1, D, D).permute(0, 2, 1, 3, 4)


@pytest.mark.parametrize("radius", [0, 1, 3])
def test_reference_matches_grid_sample(radius):
    fmap, coords = _inputs("cpu", torch.float64)
    expected = _grid_sample_patches(fmap, coords, radius)
    torch.testing.assert_close(patchify_reference(fmap, coords, radius), expected, rtol=1e-10, atol=1e-10)


def test_integer_centres_are_plain_indexing():
    fmap = torch.randn(1, 3, 10, 12, dtype=torch.float64)
    coords = torch.tensor([[[4.0, 5.0], [1.0, 1.0]]], dtype=torch.float64)
    out = patchify_reference(fmap, coords, 1)
    torch.testing.assert_close(out[0, 0], fmap[0, :, 4:7, 3:6])
    torch.testing.assert_close(out[0, 1], fmap[0, :, 0:3, 0:3])


@needs_ext
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("radius", [0, 1, 2])
def test_kernel_matches_reference(device, dtype, radius):
    fmap, coords = _inputs(device, dtype)
    fmap_k = fmap.clone().requires_grad_(True)
    fmap_r = fmap.clone().requires_grad_(True)
    out_k = patchify(fmap_k, coords, radius)
    out_r = patchify_reference(fmap_r, coords, radius)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(out_k, out_r, rtol=tol, atol=tol)
    grad = torch.randn_like(out_k)
    out_k.backward(grad)
    out_r.backward(grad)
    torch.testing.assert_close(fmap_k.grad, fmap_r.grad, rtol=tol, atol=tol)


@needs_ext
@pytest.mark.parametrize("layout", ["channels_last", "transposed", "sliced"])
def test_kernel_reads_strided_maps(device, layout):
    fmap, coords = _inputs(device, torch.float64)
    if layout == "channels_last":
        strided = fmap.contiguous(memory_format=torch.channels_last)
    elif layout == "transposed":
        strided = fmap.transpose(2, 3).contiguous().transpose(2, 3)
    else:
        strided = torch.cat([fmap, fmap], dim=3)[..., : fmap.shape[3]]  # rows of stride 2W
    assert not strided.is_contiguous()
    torch.testing.assert_close(patchify(strided, coords, 1), patchify_reference(fmap, coords, 1),
                               rtol=1e-12, atol=1e-12)


@needs_ext
def test_kernel_gradcheck_float64(device):
    fmap, coords = _inputs(device, torch.float64, B=1, C=2, H=6, W=7, M=4)
    fmap.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda f: patchify(f, coords, 1), (fmap,))


def test_reference_gradcheck_float64():
    fmap, coords = _inputs("cpu", torch.float64, B=1, C=2, H=6, W=7, M=4)
    fmap.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda f: patchify_reference(f, coords, 1), (fmap,))


@needs_ext
def test_opcheck(device):
    fmap, coords = _inputs(device, torch.float32)
    patchify(fmap, coords, 1)  # registers fake and autograd implementations
    torch.library.opcheck(torch.ops.autoloop.patchify_forward.default, (fmap.requires_grad_(True), coords, 1))
    grad = torch.randn(2, 7, 5, 3, 3, device=device)
    torch.library.opcheck(torch.ops.autoloop.patchify_backward.default, (grad, coords, 1, 9, 11))


@needs_ext
def test_kernel_rejects_bad_shapes():
    fmap, coords = _inputs("cpu", torch.float32)
    with pytest.raises(ValueError, match="coords must be"):
        patchify(fmap, coords[..., :1], 1)
    with pytest.raises(RuntimeError, match="coords must have dtype Float"):
        torch.ops.autoloop.patchify_forward(fmap, coords.double(), 1)


def test_fallback_without_extension(monkeypatch):
    """With the extension disabled the op still works, through the reference."""
    fmap, coords = _inputs("cpu", torch.float64)
    monkeypatch.setattr(patchify_mod, "load_extension", lambda: None)
    torch.testing.assert_close(patchify(fmap, coords, 1), _grid_sample_patches(fmap, coords, 1))


# ------------------------------------------------------------------ half precision
UNIT_ROUNDOFF = {torch.bfloat16: 2.0**-8, torch.float16: 2.0**-11}


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
@pytest.mark.parametrize("radius", [0, 1])
def test_half_kernel_within_one_rounding_of_float64(device, dtype, radius):
    """bf16 / fp16 maps with float32 centres: forward and gradient within one rounding of the
    float64 reference on the same inputs (the blend and the scatter sum in float32)."""
    fmap64, coords64 = _inputs(device, torch.float64, C=16, M=20, seed=5)
    fmap = fmap64.to(dtype).requires_grad_(True)
    coords = coords64.float()
    out = patchify(fmap, coords, radius)
    ref_fmap = fmap.detach().double().requires_grad_(True)
    ref = patchify_reference(ref_fmap, coords.double(), radius)
    grad = torch.randn(ref.shape, dtype=torch.float64, device=device).to(dtype)
    out.backward(grad)
    ref.backward(grad.double())
    for got, want in ((out.detach(), ref.detach()), (fmap.grad, ref_fmap.grad)):
        assert got.dtype == dtype
        err = (got.double() - want).abs()
        assert bool((err <= UNIT_ROUNDOFF[dtype] * want.abs() + 1e-6 * want.abs().max()).all())


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_opcheck_half(device, dtype):
    fmap, coords = _inputs(device, torch.float32)
    fmap = fmap.to(dtype)
    patchify(fmap, coords, 1)
    torch.library.opcheck(torch.ops.autoloop.patchify_forward.default, (fmap.requires_grad_(True), coords, 1))
    grad = torch.randn(2, 7, 5, 3, 3, device=device).to(dtype)
    torch.library.opcheck(torch.ops.autoloop.patchify_backward.default, (grad, coords, 1, 9, 11))


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_scatter_backward_equals_the_references_gradient(radius):
    """The CPU backward of the 1x1 windows (``patchify_backward_scatter``) against autograd through
    the reference in float64, windows across the borders included; half grads are summed in
    float32 and rounded once."""
    from autoloop.ops.patchify import patchify_backward_scatter, patchify_reference

    g = torch.Generator().manual_seed(radius)
    fmap = torch.randn(2, 3, 7, 9, generator=g, dtype=torch.float64, requires_grad=True)
    coords = torch.rand(2, 11, 2, generator=g, dtype=torch.float64) * torch.tensor([12.0, 10.0]) - 1.5
    out = patchify_reference(fmap, coords, radius)
    grad = torch.randn(out.shape, generator=g, dtype=torch.float64)
    (expected,) = torch.autograd.grad(out, fmap, grad)
    torch.testing.assert_close(patchify_backward_scatter(grad, coords, radius, 7, 9), expected, rtol=1e-12, atol=1e-12)
    half = patchify_backward_scatter(grad.to(torch.bfloat16), coords.float(), radius, 7, 9)
    assert half.dtype == torch.bfloat16
    widened = patchify_backward_scatter(grad.to(torch.bfloat16).float(), coords.float(), radius, 7, 9)
    assert torch.equal(half, widened.to(torch.bfloat16))
