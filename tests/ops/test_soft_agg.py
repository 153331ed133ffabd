"""soft_agg: the CPU kernel against its twin and a per-group loop, values and gradients."""

from __future__ import annotations

import pytest
import torch

from autoloop.ops._backend import load_extension
from autoloop.ops.soft_agg import soft_agg, soft_agg_reference

needs_ext = pytest.mark.skipif(load_extension() is None, reason="autoloop._C is not built")


def _by_definition(values, scores, group, num_groups):
    """Independent statement: for each group, torch.softmax over its rows, then the weighted sum."""
    B, _, D = values.shape
    out = values.new_zeros(B, num_groups, D)
    for g in range(num_groups):
        rows = (group == g).nonzero().view(-1)
        if rows.numel():
            weights = torch.softmax(scores[:, rows], dim=1)
            out[:, g] = (weights * values[:, rows]).sum(dim=1)
    return out


def _problem(B=2, E=37, D=21, G=9, seed=0, dtype=torch.float64, scale=3.0):
    g = torch.Generator().manual_seed(seed)
    values = torch.randn(B, E, D, generator=g, dtype=dtype)
    scores = torch.randn(B, E, D, generator=g, dtype=dtype) * scale
    group = torch.randint(0, G - 1, (E,), generator=g)  # group G - 1 stays empty
    return values, scores, group, G


@pytest.mark.parametrize("op", [soft_agg, soft_agg_reference], ids=["soft_agg", "reference"])
def test_matches_definition(op):
    if op is soft_agg and load_extension() is None:
        pytest.skip("autoloop._C is not built")
    values, scores, group, G = _problem()
    got = op(values, scores, group, G)
    torch.testing.assert_close(got, _by_definition(values, scores, group, G), rtol=1e-12, atol=1e-12)
    assert torch.equal(got[:, G - 1], torch.zeros_like(got[:, G - 1]))


@needs_ext
def test_float32_kernel_matches_float64_and_is_stable_for_large_scores():
    values, scores, group, G = _problem(B=1, E=500, D=384, G=40, seed=1, scale=30.0)
    scores[:, :5] += 500.0  # far beyond exp's range without the per-group shift
    exact = _by_definition(values, scores, group, G)
    got = soft_agg(values.float(), scores.float(), group, G)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got.double(), exact, rtol=1e-5, atol=1e-5)


@needs_ext
def test_strided_rows_are_read_in_place():
    fused = torch.randn(1, 50, 2 * 16, dtype=torch.float64)
    values, scores = fused.split(16, dim=-1)
    group = torch.arange(50) % 7
    torch.testing.assert_close(soft_agg(values, scores, group, 7),
                               soft_agg_reference(values.contiguous(), scores.contiguous(), group, 7),
                               rtol=1e-12, atol=1e-12)


@needs_ext
def test_gradcheck_float64():
    values, scores, group, G = _problem(B=1, E=13, D=10, G=5, seed=2)
    values.requires_grad_(True)
    scores.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v, s: soft_agg(v, s, group, G), (values, scores))


@needs_ext
def test_gradients_match_reference_float32():
    values, scores, group, G = _problem(B=1, E=300, D=40, G=25, seed=3, dtype=torch.float32)
    upstream = torch.randn(1, G, 40, generator=torch.Generator().manual_seed(4))
    grads = []
    for op in (soft_agg, soft_agg_reference):
        v, s = values.clone().requires_grad_(True), scores.clone().requires_grad_(True)
        (op(v, s, group, G) * upstream).sum().backward()
        grads.append((v.grad, s.grad))
    for got, want in zip(*grads):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


@needs_ext
def test_does_not_depend_on_thread_count():
    values, scores, group, G = _problem(B=1, E=2000, D=64, G=150, seed=5, dtype=torch.float32)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = soft_agg(values, scores, group, G)
        torch.set_num_threads(max(2, threads))
        many = soft_agg(values, scores, group, G)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(one, many)


@needs_ext
def test_bad_group_is_named():
    values, scores, _, _ = _problem(B=1, E=4, D=3, G=2)
    with pytest.raises(RuntimeError, match="group must be in"):
        soft_agg(values, scores, torch.tensor([0, 1, 2, 0]), 2)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"\(B, E, D\)"):
        soft_agg(torch.zeros(3, 4), torch.zeros(3, 4), torch.zeros(3, dtype=torch.long), 1)


@needs_ext
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_inputs_pool_in_float32_and_round_once(dtype):
    values, scores, group, G = _problem(B=1, E=200, D=48, G=20, seed=6)
    values, scores = values.to(dtype), scores.to(dtype)
    exact = _by_definition(values.double(), scores.double(), group, G)
    got = soft_agg(values, scores, group, G)
    assert got.dtype == dtype
    unit = 2.0**-8 if dtype == torch.bfloat16 else 2.0**-11
    assert float((got.double() - exact).abs().max()) <= unit * float(exact.abs().max()) + 1e-6


@needs_ext
def test_opcheck():
    values, scores, group, G = _problem(B=1, E=30, D=12, G=6, seed=7, dtype=torch.float32)
    soft_agg(values, scores, group, G)  # registers fake and autograd implementations
    torch.library.opcheck(torch.ops.autoloop.soft_agg_forward.default,
                          (values.requires_grad_(True), scores.requires_grad_(True), group, G))
    pooled = soft_agg(values.detach(), scores.detach(), group, G)
    torch.library.opcheck(torch.ops.autoloop.soft_agg_backward.default,
                          (torch.randn_like(pooled), values.detach(), scores.detach(), group, pooled))
