"""Building blocks against naive re-derivations: SoftAgg, grouping, GradientClip, neighbours."""

from __future__ import annotations

import pytest
import torch

from autoloop.model.blocks import GatedResidual, GradientClip, SoftAgg, group_inverse
from autoloop.model.update import Update
from autoloop.ops.neighbors import neighbors_reference


def naive_soft_agg(module: SoftAgg, x: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    """Per group and channel: softmax of g over the members, weighted sum of f, then h."""
    out = torch.empty_like(x)
    for value in torch.unique(keys):
        members = (keys == value).nonzero().squeeze(1)
        xs = x[:, members]  # (B, m, D)
        weights = torch.softmax(module.g(xs), dim=1)
        pooled = (weights * module.f(xs)).sum(1)  # (B, D)
        out[:, members] = module.h(pooled)[:, None]
    return out


def test_soft_agg_matches_per_group_loop():
    g = torch.Generator().manual_seed(0)
    module = SoftAgg(8).double()
    x = (3 * torch.randn(2, 30, 8, generator=g, dtype=torch.float64)).requires_grad_()
    keys = torch.tensor([7, 3, 100, 3, 7, 55] * 5)[torch.randperm(30, generator=g)]
    groups, count = group_inverse(keys)
    assert count == 4
    got = module(x, groups, count)
    expected = naive_soft_agg(module, x, keys)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)
    # same without the explicit group count
    torch.testing.assert_close(module(x, groups), expected, rtol=1e-12, atol=1e-12)
    # gradients too (the softmax stabiliser carries no gradient, as it must not)
    upstream = torch.randn(2, 30, 8, generator=g, dtype=torch.float64)
    grad_got = torch.autograd.grad((got * upstream).sum(), (x, *module.parameters()))
    grad_exp = torch.autograd.grad((expected * upstream).sum(), (x, *module.parameters()))
    for a, b in zip(grad_got, grad_exp):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def test_soft_agg_is_stable_for_large_scores():
    module = SoftAgg(4).double()
    with torch.no_grad():
        module.g.weight.mul_(1e4)
    x = torch.randn(1, 6, 4, dtype=torch.float64) * 100
    keys = torch.tensor([0, 0, 1, 1, 1, 2])
    groups, count = group_inverse(keys)
    got = module(x, groups, count)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got, naive_soft_agg(module, x, keys), rtol=1e-9, atol=1e-9)


def test_pair_grouping_is_collision_free():
    # upstream hashes pairs as ii * 12345 + jj, which merges (0, 12345) with (1, 0)
    ii = torch.tensor([0, 1, 0, 1, 2])
    jj = torch.tensor([12345, 0, 12345, 0, 3])
    groups, count = group_inverse(ii, jj)
    assert count == 3
    assert groups[0] == groups[2] and groups[1] == groups[3]
    assert len({int(groups[0]), int(groups[1]), int(groups[4])}) == 3


def test_group_inverse_matches_row_unique():
    # the packed 1-D path must number groups exactly as unique over rows does
    generator = torch.Generator().manual_seed(3)
    for low, high in ((0, 5), (-40, 40), (0, 20000)):
        keys = [torch.randint(low, high, (500,), generator=generator) for _ in range(3)]
        for count_keys in (1, 2, 3):
            got, count = group_inverse(*keys[:count_keys])
            uniq, expected = torch.unique(torch.stack(keys[:count_keys], dim=1), dim=0, return_inverse=True)
            assert count == uniq.shape[0]
            assert torch.equal(got, expected)


def test_gradient_clip():
    clip = GradientClip()
    x = torch.zeros(7, requires_grad=True)
    y = clip(x)
    torch.testing.assert_close(y, x)
    grad = torch.tensor([-1.0, -0.005, 0.0, 0.003, 0.02, float("nan"), float("inf")])
    y.backward(grad)
    torch.testing.assert_close(x.grad, torch.tensor([-0.01, -0.005, 0.0, 0.003, 0.01, 0.0, 0.01]))


def test_update_heads_clip_their_gradients():
    torch.manual_seed(0)
    update = Update().double()
    E = 6
    net = torch.randn(1, E, 384, dtype=torch.float64)
    head_in = net.clone().requires_grad_()
    delta = update.d(head_in)
    (1e3 * delta).sum().backward()  # un-clipped, d(sum)/d(linear output) would be 1e3
    linear = update.d[1]
    # the gradient that reached the linear layer's bias is the clipped one: 0.01 per edge
    torch.testing.assert_close(linear.bias.grad, torch.full((2,), 0.01 * E, dtype=torch.float64))
    update.zero_grad()
    update.w(head_in).sum().backward()
    # the clip sits before the sigmoid: the logits receive clamp(sigmoid'(logits), ±0.01)
    logits = update.w[1](torch.relu(net))
    slope = torch.sigmoid(logits) * (1 - torch.sigmoid(logits))
    assert slope.max() > 0.01  # so the clip is active for some entries
    expected = slope.clamp(max=0.01).sum(1).squeeze(0)
    torch.testing.assert_close(update.w[1].bias.grad, expected.detach())


def test_gated_residual_formula():
    layer = GatedResidual(5).double()
    x = torch.randn(3, 5, dtype=torch.float64)
    gate = torch.sigmoid(x @ layer.gate[0].weight.T + layer.gate[0].bias)
    res = torch.relu(x @ layer.res[0].weight.T + layer.res[0].bias) @ layer.res[2].weight.T + layer.res[2].bias
    torch.testing.assert_close(layer(x), x + gate * res)


def naive_neighbors(kk, jj):
    """Python loop: previous/next edge of the same patch ordered by (target frame, edge index)."""
    kk, jj = kk.tolist(), jj.tolist()
    ix, jx = [], []
    for e in range(len(kk)):
        same = sorted((jj[f], f) for f in range(len(kk)) if kk[f] == kk[e])
        pos = same.index((jj[e], e))
        ix.append(same[pos - 1][1] if pos > 0 else -1)
        jx.append(same[pos + 1][1] if pos + 1 < len(same) else -1)
    return torch.tensor(ix), torch.tensor(jx)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_neighbors_match_python_loop(seed):
    g = torch.Generator().manual_seed(seed)
    E = 60
    kk = torch.randint(0, 9, (E,), generator=g) * 3  # sparse patch ids
    jj = torch.randint(0, 5, (E,), generator=g)  # many ties: equal (patch, target) pairs
    ix, jx = neighbors_reference(kk, jj)
    exp_ix, exp_jx = naive_neighbors(kk, jj)
    assert torch.equal(ix, exp_ix) and torch.equal(jx, exp_jx)


def test_neighbors_edge_cases():
    empty = torch.zeros(0, dtype=torch.long)
    ix, jx = neighbors_reference(empty, empty)
    assert ix.shape == jx.shape == (0,)
    ix, jx = neighbors_reference(torch.tensor([4]), torch.tensor([2]))
    assert ix.tolist() == [-1] and jx.tolist() == [-1]
    with pytest.raises(ValueError, match="equal-length"):
        neighbors_reference(torch.zeros(3, dtype=torch.long), torch.zeros(2, dtype=torch.long))


# ------------------------------------------------------------------ batched linear layers
def test_fused_heads_equal_the_separate_modules():
    """Update.heads batches d and w into one product: same values and parameter gradients."""
    torch.manual_seed(3)
    update = Update().double()
    net = torch.randn(1, 9, 384, dtype=torch.float64)
    delta, weight = update.heads(net)
    torch.testing.assert_close(delta, update.d(net), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(weight, update.w(net), rtol=1e-12, atol=1e-12)
    params = [update.d[1].weight, update.d[1].bias, update.w[1].weight, update.w[1].bias]
    fused = torch.autograd.grad((1e3 * delta).sum() + weight.sum(), params)
    separate = torch.autograd.grad((1e3 * update.d(net)).sum() + update.w(net).sum(), params)
    for a, b in zip(fused, separate):  # the gradient clips still act per head
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_fused_linear_and_gated_residual_match_plain_layers():
    from autoloop.model.blocks import fused_linear

    torch.manual_seed(4)
    a, b = torch.nn.Linear(5, 3).double(), torch.nn.Linear(5, 4).double()
    x = torch.randn(2, 6, 5, dtype=torch.float64)
    ya, yb = fused_linear(x, a, b)
    torch.testing.assert_close(ya, a(x), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(yb, b(x), rtol=1e-12, atol=1e-12)
    layer = GatedResidual(5).double()
    expected = x + torch.sigmoid(layer.gate[0](x)) * layer.res(x)
    torch.testing.assert_close(layer(x), expected, rtol=1e-12, atol=1e-12)


def test_update_with_cached_edge_index_matches_the_plain_formula():
    """The operator with precomputed bookkeeping (EdgeIndex) against its formula written out
    with neighbors_reference, plain indexing (−1 = last edge, masked) and the separate heads."""
    from autoloop.model.update import EdgeIndex

    torch.manual_seed(5)
    update = Update().double()
    E = 30
    ii, jj, kk = torch.randint(0, 4, (E,)), torch.randint(0, 4, (E,)), torch.randint(0, 8, (E,))
    net0 = torch.randn(1, E, 384, dtype=torch.float64)
    inp = torch.randn(1, E, 384, dtype=torch.float64)
    corr = torch.randn(1, E, 882, dtype=torch.float64)
    got = update(net0, inp, corr, ii, jj, kk, edges=EdgeIndex.build(ii, jj, kk))

    net = update.norm(net0 + inp + update.corr(corr))
    prev, nxt = neighbors_reference(kk, jj)
    assert (prev < 0).any() and (nxt < 0).any()  # the masked case is exercised
    net = net + update.c1((prev >= 0).double().view(1, -1, 1) * net[:, prev])
    net = net + update.c2((nxt >= 0).double().view(1, -1, 1) * net[:, nxt])
    groups, count = group_inverse(kk)
    net = net + update.agg_kk(net, groups, count)
    groups, count = group_inverse(ii, jj)
    net = net + update.agg_ij(net, groups, count)
    net = update.gru(net)
    for a, b in zip(got, (net, update.d(net), update.w(net))):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
