"""instance_norm: the channels-last CPU kernel against its twin and a float64 statement by hand."""

from __future__ import annotations

import pytest
import torch

from autoloop.ops._backend import load_extension
from autoloop.ops.instance_norm import instance_norm, instance_norm_reference

needs_ext = pytest.mark.skipif(load_extension() is None, reason="autoloop._C is not built")


def _by_definition(x: torch.Tensor, eps: float) -> torch.Tensor:
    """Independent statement in float64: centre, divide by the biased standard deviation."""
    x = x.double()
    mean = x.mean(dim=(2, 3), keepdim=True)
    var = ((x - mean) ** 2).mean(dim=(2, 3), keepdim=True)
    return (x - mean) / torch.sqrt(var + eps)


def _map(shape, seed, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(*shape, generator=g, dtype=torch.float64) * 3 + 5
    x[:, : max(1, shape[1] // 8)] *= 100  # channels with a large mean: cancellation would show
    return x.to(dtype).contiguous(memory_format=torch.channels_last)


@needs_ext
@pytest.mark.parametrize("shape", [(1, 32, 60, 80), (3, 64, 17, 9), (2, 5, 1, 3), (1, 128, 70, 70)])
def test_kernel_matches_definition_float64(shape):
    x = _map(shape, 0, torch.float64)
    with torch.no_grad():
        got = instance_norm(x, 1e-5)
    assert got.dtype == torch.float64 and got.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(got, _by_definition(x, 1e-5), rtol=1e-12, atol=1e-12)


@needs_ext
@pytest.mark.parametrize("shape", [(1, 32, 240, 320), (15, 32, 24, 32), (1, 64, 120, 160)])
def test_kernel_float32_is_as_accurate_as_pytorch(shape):
    x = _map(shape, 1)
    exact = _by_definition(x, 1e-5)
    with torch.no_grad():
        got = instance_norm(x)
    ours = (got.double() - exact).abs().max().item()
    theirs = (instance_norm_reference(x.contiguous()).double() - exact).abs().max().item()
    assert ours <= 2 * theirs + 1e-7, (ours, theirs)
    assert ours < 2e-6


@needs_ext
def test_kernel_does_not_depend_on_thread_count():
    x = _map((1, 32, 96, 128), 2)
    threads = torch.get_num_threads()
    try:
        with torch.no_grad():
            torch.set_num_threads(1)
            one = instance_norm(x)
            torch.set_num_threads(max(2, threads))
            many = instance_norm(x)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(one, many)


def test_gradients_flow_through_the_reference():
    x = _map((2, 4, 6, 5), 3, torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: instance_norm(t), (x,))
    torch.testing.assert_close(instance_norm(x), _by_definition(x.detach(), 1e-5).to(x.dtype))


def test_contiguous_input_keeps_its_layout():
    x = _map((1, 8, 5, 7), 4).contiguous()
    with torch.no_grad():
        got = instance_norm(x)
    assert got.is_contiguous()
    torch.testing.assert_close(got.double(), _by_definition(x, 1e-5), rtol=1e-5, atol=2e-6)


def test_rejects_wrong_rank():
    with pytest.raises(ValueError, match=r"\(N, C, H, W\)"):
        instance_norm(torch.zeros(3, 4, 5))


@needs_ext
def test_opcheck():
    x = _map((2, 8, 6, 5), 5)
    with torch.no_grad():
        instance_norm(x)  # registers the fake implementation
    torch.library.opcheck(torch.ops.autoloop.instance_norm.default, (x, 1e-5))


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_input_normalises_in_float32_and_rounds_once(dtype):
    x = _map((1, 16, 30, 40), 6).to(dtype)
    with torch.no_grad():
        got = instance_norm(x)
    assert got.dtype == dtype and got.is_contiguous(memory_format=torch.channels_last)
    exact = _by_definition(x.double(), 1e-5)
    unit = 2.0**-8 if dtype == torch.bfloat16 else 2.0**-11
    assert float((got.double() - exact).abs().max()) <= unit * float(exact.abs().max())
