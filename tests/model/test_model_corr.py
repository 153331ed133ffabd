"""The correlation reference against an independent ``grid_sample`` computation.

``grid_sample(align_corners=True, padding_mode="zeros")`` samples the frame features
bilinearly with zero padding per tap; since correlation is linear in the frame features,
correlating with the sampled feature equals blending the integer-tap correlations, which is
what the reference computes. Gradients are checked the same way, plus float64 gradcheck, and
the training "dropout" (only the kept edges propagate feature gradients, coords never do).
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from autoloop.bench.problems import random_corr_problem
from autoloop.ops.corr import corr, corr_reference


def grid_sample_corr(fmap1, fmap2, coords, ii, jj, radius):
    """(B, E, 2r+1 (x-offset), 2r+1 (y-offset), P, P) via grid_sample, independent of the op."""
    B, K, C, P, _ = fmap1.shape
    H, W = fmap2.shape[-2:]
    E = ii.shape[0]
    D = 2 * radius + 1
    offsets = torch.arange(-radius, radius + 1, dtype=coords.dtype)
    # sample points (B, E, ox, oy, u, v)
    x = coords[:, :, 0][:, :, None, None] + offsets.view(1, 1, D, 1, 1, 1)
    y = coords[:, :, 1][:, :, None, None] + offsets.view(1, 1, 1, D, 1, 1)
    x, y = torch.broadcast_tensors(x, y)
    grid = torch.stack([2 * x / (W - 1) - 1, 2 * y / (H - 1) - 1], dim=-1)  # (B, E, D, D, P, P, 2)
    out = []
    for b in range(B):
        frames = fmap2[b, jj]  # (E, C, H, W)
        sampled = F.grid_sample(frames, grid[b].reshape(E, D * D, P * P, 2), mode="bilinear",
                                padding_mode="zeros", align_corners=True)  # (E, C, D*D, P*P)
        patch = fmap1[b, ii].reshape(E, C, 1, P * P)
        out.append((sampled * patch).sum(1).view(E, D, D, P, P))
    return torch.stack(out)


def random_problem(B=1, K=5, N=3, C=6, P=3, H=9, W=11, E=12, spread=4.0, dtype=torch.float64, seed=0):
    # patch pixels scattered around the centre at non-integer offsets
    return random_corr_problem(B=B, K=K, N=N, C=C, P=P, H=H, W=W, E=E, spread=spread, dtype=dtype, seed=seed,
                               patch_grid=False, jitter=1.3)


@pytest.mark.parametrize("radius", [0, 1, 3])
@pytest.mark.parametrize("batch", [1, 2])
def test_matches_grid_sample(radius, batch):
    fmap1, fmap2, coords, ii, jj = random_problem(B=batch, E=20, seed=radius + 10 * batch)
    expected = grid_sample_corr(fmap1, fmap2, coords, ii, jj, radius)
    for op in (corr_reference, corr):
        got = op(fmap1, fmap2, coords, ii, jj, radius)
        assert got.shape == (batch, 20, 2 * radius + 1, 2 * radius + 1, 3, 3)
        torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-10)


def test_integer_coordinates_and_far_outside():
    fmap1, fmap2, coords, ii, jj = random_problem(E=8, seed=3)
    coords = torch.round(coords)
    coords[0, 0] = 1e6  # far outside: every tap is padding
    coords[0, 1, 0] = -1e6
    expected = grid_sample_corr(fmap1, fmap2, coords, ii, jj, 3)
    got = corr_reference(fmap1, fmap2, coords, ii, jj, 3)
    torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-10)
    assert torch.all(got[0, :2] == 0)


def test_float32_matches_float64():
    fmap1, fmap2, coords, ii, jj = random_problem(E=10, seed=4)
    ref = corr_reference(fmap1, fmap2, coords, ii, jj, 3)
    got = corr_reference(fmap1.float(), fmap2.float(), coords.float(), ii, jj, 3)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), ref, rtol=1e-4, atol=1e-4)


def test_gradients_match_grid_sample_autograd():
    fmap1, fmap2, coords, ii, jj = random_problem(E=15, seed=5)
    upstream_grad = torch.randn(1, 15, 7, 7, 3, 3, dtype=torch.float64)
    grads = []
    for fn in (corr_reference, grid_sample_corr):
        a, b = fmap1.clone().requires_grad_(), fmap2.clone().requires_grad_()
        (fn(a, b, coords, ii, jj, 3) * upstream_grad).sum().backward()
        grads.append((a.grad, b.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(grads[0][1], grads[1][1], rtol=1e-10, atol=1e-10)


def test_gradcheck_float64():
    fmap1, fmap2, coords, ii, jj = random_problem(K=2, N=2, C=2, P=2, H=4, W=5, E=4, spread=2.0, seed=6)
    fmap1.requires_grad_()
    fmap2.requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: corr_reference(a, b, coords, ii, jj, 1), (fmap1, fmap2))
    # radius 3 (all taps, most outside this tiny map): the fast, random-projection variant
    assert torch.autograd.gradcheck(lambda a, b: corr_reference(a, b, coords, ii, jj, 3), (fmap1, fmap2), fast_mode=True)


def test_no_gradient_to_coords():
    fmap1, fmap2, coords, ii, jj = random_problem(seed=7)
    coords.requires_grad_()
    fmap2.requires_grad_()
    corr_reference(fmap1, fmap2, coords, ii, jj, 3).sum().backward()
    assert coords.grad is None
    assert fmap2.grad is not None and fmap2.grad.abs().sum() > 0


def test_dropout_keeps_feature_gradients_of_a_random_subset_of_edges():
    E = 300
    # one patch per edge, so a patch's gradient comes from its edge alone
    fmap1, fmap2, coords, _, jj = random_problem(K=E, N=3, E=E, seed=8)
    ii = torch.arange(E)
    upstream_grad = torch.randn(1, E, 7, 7, 3, 3, dtype=torch.float64)

    def grads(dropout, generator=None, edges=None):
        a, b = fmap1.clone().requires_grad_(), fmap2.clone().requires_grad_()
        sel = slice(None) if edges is None else edges
        out = corr_reference(a, b, coords[:, sel], ii[sel], jj[sel], 3, dropout, generator)
        (out * upstream_grad[:, sel]).sum().backward()
        return out.detach(), a.grad[0], b.grad  # patch gradients (K, C, P, P)

    full_out, full1, full2 = grads(1.0)
    out, g1, g2 = grads(0.2, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, full_out, rtol=0, atol=0)  # forward unchanged
    kept = g1.flatten(1).abs().sum(1) > 0
    # kept edges: exactly the full gradient (no rescaling); dropped edges: exactly zero
    torch.testing.assert_close(g1[kept], full1[kept], rtol=1e-12, atol=1e-12)
    assert torch.all(g1[~kept] == 0)
    assert 0.12 < kept.double().mean().item() < 0.28, kept.double().mean()
    # frame-feature gradient = the kept edges' contributions only
    _, _, subset2 = grads(1.0, edges=kept.nonzero().squeeze(1))
    torch.testing.assert_close(g2, subset2, rtol=1e-10, atol=1e-10)
    # seeded: the same generator seed keeps the same edges, another seed others
    _, again, _ = grads(0.2, torch.Generator().manual_seed(0))
    assert torch.equal(again.flatten(1).abs().sum(1) > 0, kept)
    _, other, _ = grads(0.2, torch.Generator().manual_seed(1))
    assert not torch.equal(other.flatten(1).abs().sum(1) > 0, kept)


def test_dropout_draws_nothing_without_gradients():
    fmap1, fmap2, coords, ii, jj = random_problem(seed=9)
    gen = torch.Generator().manual_seed(5)
    state = gen.get_state()
    with torch.no_grad():
        corr_reference(fmap1, fmap2, coords, ii, jj, 3, 0.2, gen)
    assert torch.equal(gen.get_state(), state)


def test_bad_inputs_are_named():
    fmap1, fmap2, coords, ii, jj = random_problem(seed=10)
    with pytest.raises(ValueError, match="coords"):
        corr_reference(fmap1, fmap2, coords[:, :-1], ii, jj, 3)
    with pytest.raises(IndexError, match="ii"):
        corr_reference(fmap1, fmap2, coords, ii + 100, jj, 3)
    with pytest.raises(IndexError, match="jj"):
        corr_reference(fmap1, fmap2, coords, ii, jj - 100, 3)
    with pytest.raises(TypeError, match="dtype"):
        corr_reference(fmap1.float(), fmap2, coords, ii, jj, 3)
    with pytest.raises(ValueError, match="dropout"):
        corr_reference(fmap1, fmap2, coords, ii, jj, 3, dropout=1.5)
