"""The training forward (``AutoLoopNet``): graph growth, shapes, checkpoints, gradients.

Graph rules are checked against DPVO's recipe re-derived here (fact sheet §a6); the clip is
a tiny synthetic scene from ``autoloop.data.synthetic``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from autoloop.geometry import SE3
from autoloop.model.checkpoint import load_model, load_state_dict_checked
from autoloop.model.ba_layer import TrainingBA
from autoloop.model.dpvo_net import DPVONet
from autoloop.model.network import AutoLoopNet
from autoloop.ops._backend import load_extension

needs_ext = pytest.mark.skipif(load_extension() is None, reason="autoloop._C is not built")

PER_FRAME = 4  # patches per frame in the graph tests
DIM = 384


# ------------------------------------------------------------------ helpers
def feature_state(net, frames=10, initial=8, seed=0, structure_only=False, h=12, w=16):
    """A ClipState from random features (no encoder), GT poses moving along z."""
    g = torch.Generator().manual_seed(seed)
    K = frames * PER_FRAME
    fmap = torch.randn(1, frames, 128, h, w, generator=g)
    gmap = torch.randn(1, K, 128, 3, 3, generator=g)
    imap = torch.randn(1, K, DIM, 1, 1, generator=g)
    cx = torch.randint(1, w - 1, (K,), generator=g).double()
    cy = torch.randint(1, h - 1, (K,), generator=g).double()
    off = torch.arange(-1, 2.0, dtype=torch.float64)
    patches = torch.zeros(1, K, 3, 3, 3, dtype=torch.float64)
    patches[0, :, 0] = cx[:, None, None] + off[None, None, :]
    patches[0, :, 1] = cy[:, None, None] + off[None, :, None]
    patches[0, :, 2] = torch.rand(K, 1, 1, generator=g, dtype=torch.float64) + 0.5
    index = torch.arange(frames).repeat_interleave(PER_FRAME)
    xi = torch.zeros(1, frames, 6)
    xi[..., 2] = -0.05 * torch.arange(frames)
    intrinsics = torch.tensor([16.0, 16.0, w / 2, h / 2]).expand(1, frames, 4)
    return net.init_state(fmap, gmap, imap, patches.float(), index, SE3.exp(xi), intrinsics, frames=initial,
                          structure_only=structure_only, generator=torch.Generator().manual_seed(seed + 1))


def expected_growth(ii, jj, kk, index, n):
    """DPVO's new edges for frame n, written out with loops: (ii, jj, kk) lists, prepended."""
    new_k, new_j = [], []
    for k in range(len(index)):  # old patches -> frame n
        if index[k] < n:
            new_k.append(k)
            new_j.append(n)
    for k in range(len(index)):  # patches of frame n -> frames 0..n, patch-major
        if index[k] == n:
            for j in range(n + 1):
                new_k.append(k)
                new_j.append(j)
    return [index[k] for k in new_k] + ii, new_j + jj, new_k + kk


def flow_loss(outputs):
    """DPVO's flow term, written here: per edge the min over patch pixels of the error."""
    total = 0.0
    for out in outputs:
        err = (out.coords - out.coords_gt).norm(dim=-1).flatten(2).min(dim=-1).values
        valid = out.valid > 0.5
        total = total + err[valid].mean()
    return total


# ------------------------------------------------------------------ parameters and checkpoints
def test_parameter_tree_is_dpvo(reference_fixture, tmp_path):
    net = AutoLoopNet()
    sd = reference_fixture["state_dict"]
    assert set(net.state_dict()) == set(sd) == set(DPVONet().state_dict())
    assert sum(p.numel() for p in net.parameters()) == 3_384_324
    load_state_dict_checked(net, sd, strict=True)
    for key, value in sd.items():
        assert torch.equal(net.state_dict()[key], value), key
    # and through the public loader, from a plain upstream-style file with DDP prefixes
    path = tmp_path / "dpvo.pth"
    torch.save(dict(reference_fixture["state_dict_ddp"]), path)
    loaded = load_model(path, model=AutoLoopNet())
    assert isinstance(loaded, AutoLoopNet)
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in sd.items())


# ------------------------------------------------------------------ graph construction
def test_initial_graph_and_depth_init():
    net = AutoLoopNet()
    state = feature_state(net, frames=10, initial=8)
    K8 = 8 * PER_FRAME
    # patch-major meshgrid of patches of frames 0..7 and target frames 0..7
    expected = [(k, j) for k in range(K8) for j in range(8)]
    assert list(zip(state.kk.tolist(), state.jj.tolist())) == expected
    assert torch.equal(state.ii, state.kk // PER_FRAME)
    assert state.net.shape == (1, len(expected), DIM) and not bool(state.net.any())
    depth = state.patches[0, :, 2]
    assert bool((depth >= 0).all() and (depth < 1).all())
    assert bool((depth == depth[:, :1, :1]).all())  # one depth per patch
    assert torch.equal(state.patches[..., :2, :, :], state.patches_gt[..., :2, :, :])
    assert torch.equal(state.poses.data, SE3.identity(1, 10).data)


def test_growth_follows_dpvo():
    net = AutoLoopNet()
    state = feature_state(net, frames=10, initial=8)
    index = state.index.tolist()
    ii, jj, kk = state.ii.tolist(), state.jj.tolist(), state.kk.tolist()
    net_before = torch.randn_like(state.net)
    state.net = net_before.clone()
    patches_before = state.patches.clone()
    state.poses = SE3.exp(0.1 * torch.randn(1, 10, 6))
    poses_before = state.poses.data.clone()

    net.grow(state, removal_probability=0.0)
    ii, jj, kk = expected_growth(ii, jj, kk, index, 8)
    assert state.ii.tolist() == ii and state.jj.tolist() == jj and state.kk.tolist() == kk
    added = len(ii) - net_before.shape[1]
    assert not bool(state.net[:, :added].any()) and torch.equal(state.net[:, added:], net_before)
    # pose of the new frame copied from its predecessor, the others untouched
    assert torch.equal(state.poses.data[:, 8], poses_before[:, 7])
    keep = [i for i in range(10) if i != 8]
    assert torch.equal(state.poses.data[:, keep], poses_before[:, keep])
    # new patches: lower median of all patch pixels of frames 7 and 6
    recent = patches_before[0, [k for k in range(len(index)) if index[k] in (6, 7)], 2].numpy().ravel()
    lower_median = np.sort(recent)[(recent.size - 1) // 2]
    new = [k for k in range(len(index)) if index[k] == 8]
    assert bool((state.patches[0, new, 2] == float(lower_median)).all())
    others = [k for k in range(len(index)) if index[k] != 8]
    assert torch.equal(state.patches[0, others], patches_before[0, others])
    assert state.active_frames == 9


def test_growth_removes_frame_n_minus_4_edges():
    net = AutoLoopNet()
    state = feature_state(net, frames=10, initial=8)
    ii, jj, kk = expected_growth(state.ii.tolist(), state.jj.tolist(), state.kk.tolist(), state.index.tolist(), 8)
    net.grow(state, removal_probability=1.0)
    keep = [e for e in range(len(ii)) if ii[e] != 4 and jj[e] != 4]
    assert state.ii.tolist() == [ii[e] for e in keep]
    assert state.jj.tolist() == [jj[e] for e in keep]
    assert state.kk.tolist() == [kk[e] for e in keep]
    assert state.net.shape[1] == len(keep)


def test_structure_only_keeps_gt_poses():
    net = AutoLoopNet()
    state = feature_state(net, frames=10, initial=8, structure_only=True)
    gt = state.poses_gt.data.clone()
    net.grow(state, removal_probability=0.0)
    with torch.no_grad():
        out = net.step(state, 8)
    assert out.structure_only
    assert torch.equal(out.poses.data, gt[:, :9]) and torch.equal(out.poses_gt.data, gt[:, :9])


def test_poses_and_patches_detached_but_hidden_state_carried():
    net = AutoLoopNet()
    state = feature_state(net, frames=10, initial=8)
    first_hidden = state.net.requires_grad_()
    out0 = net.step(state, 0)
    out1 = net.step(state, 1)
    loss = out1.coords.sum() + out1.poses.data.sum()
    grad_hidden, grad_poses0 = torch.autograd.grad(loss, [first_hidden, out0.poses.data], allow_unused=True)
    assert grad_hidden is not None and float(grad_hidden.abs().sum()) > 0  # BPTT through the hidden state
    assert grad_poses0 is None  # poses detached between iterations


# ------------------------------------------------------------------ the whole forward on a synthetic clip
@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    from autoloop.data.synthetic import SyntheticConfig, generate
    from autoloop.data.tartanair import TartanAirSequence

    folder = generate(tmp_path_factory.mktemp("synthetic"), SyntheticConfig(frames=7, width=96, height=64, seed=3))[0]
    seq = TartanAirSequence(folder)
    images = torch.stack([torch.from_numpy(seq.load_image(i)).permute(2, 0, 1).float() for i in range(len(seq))])
    depth = torch.stack([torch.from_numpy(seq.load_depth(i)) for i in range(len(seq))])
    world_to_camera = seq.camera_to_world.inv().float()
    return dict(
        images=images[None], poses=world_to_camera.data[None], disps=(1.0 / depth)[None],
        intrinsics=seq.intrinsics_tensor().expand(1, len(seq), 4).clone(),
    )


def test_gt_patches_sample_depth_at_offset_one(clip):
    net = AutoLoopNet()
    g = torch.Generator().manual_seed(0)
    state = net.prepare(clip["images"], clip["poses"], clip["disps"], clip["intrinsics"], patches_per_image=8,
                        generator=g)
    x = state.patches_gt[0, :, 0].round().long()
    y = state.patches_gt[0, :, 1].round().long()
    frame = state.index[:, None, None].expand_as(x)
    full_res = clip["disps"][0][frame, 4 * y + 1, 4 * x + 1]
    torch.testing.assert_close(state.patches_gt[0, :, 2], full_res, rtol=0, atol=0)
    torch.testing.assert_close(state.intrinsics, clip["intrinsics"] / 4)


def test_training_forward_backward(clip):
    torch.manual_seed(0)
    net = AutoLoopNet()
    g = torch.Generator().manual_seed(7)
    outputs = net(clip["images"], clip["poses"], clip["disps"], clip["intrinsics"], iterations=6,
                  patches_per_image=12, initial_frames=4, removal_probability=0.0, generator=g)
    assert [o.iteration for o in outputs] == list(range(6))
    active = [4, 4, 4, 4, 5, 6]  # one frame added at iterations 4 and 5
    for out, n in zip(outputs, active):
        pairs = sum(1 for i, j in itertools.product(range(n), repeat=2) if 1 <= abs(i - j) <= 2)
        E = 12 * pairs  # the graph is complete over the n active frames
        assert out.coords.shape == out.coords_gt.shape == (1, E, 3, 3, 2)
        assert out.valid.shape == (1, E) and out.edges_ii.shape == out.edges_jj.shape == (E,)
        gap = (out.edges_ii - out.edges_jj).abs()
        assert bool(((gap >= 1) & (gap <= 2)).all())
        assert out.poses.shape == out.poses_gt.shape == (1, n)
        assert torch.equal(out.poses_gt.data, clip["poses"][:, :n])
        assert torch.equal(out.poses.data[:, 0], SE3.identity(1).data)  # gauge: pose 0 fixed
        assert bool(torch.isfinite(out.coords).all()) and float(out.valid.mean()) > 0.5
    loss = flow_loss(outputs)
    assert torch.isfinite(loss)
    loss.backward()
    for group in ("patchify.fnet.", "patchify.inet.", "update."):
        params = [(k, p) for k, p in net.named_parameters() if k.startswith(group)]
        assert params
        for k, p in params:
            assert p.grad is not None and bool(torch.isfinite(p.grad).all()), k
        # every weight is reached (some biases have an exactly-zero true gradient: those
        # before an instance norm, and SoftAgg's g.bias, which the soft-max cancels)
        missing = [k for k, p in params if p.dim() >= 2 and float(p.grad.abs().sum()) == 0]
        assert not missing, f"no gradient reached {missing}"


def test_bad_clip_inputs(clip):
    net = AutoLoopNet()
    args = [clip["images"], clip["poses"], clip["disps"], clip["intrinsics"]]
    with pytest.raises(ValueError, match="multiple of 4"):
        net.prepare(clip["images"][..., :62, :], *args[1:])
    with pytest.raises(ValueError, match=r"poses must be \(B, N, 7\)"):
        net.prepare(args[0], clip["poses"][..., :6], *args[2:])
    with pytest.raises(ValueError, match=r"disps must be \(B, N, H, W\)"):
        net.prepare(*args[:2], clip["disps"][:, :3], args[3])
    with pytest.raises(ValueError, match=r"intrinsics must be \(B, N, 4\)"):
        net.prepare(*args[:3], clip["intrinsics"][..., :3])


# ------------------------------------------------------------------ the BA build under no_grad (issue 11 §3)
def _three_ba_steps(net, grad: bool):
    torch.manual_seed(0)
    state = feature_state(net, frames=10, initial=8, seed=3)
    with torch.set_grad_enabled(grad):
        outs = [net.step(state, i) for i in range(3)]
    return torch.stack([o.poses.data for o in outs]).detach(), state.patches.detach()


def test_reference_under_no_grad_computes_as_training():
    torch.manual_seed(1)
    net = AutoLoopNet(ba_step=TrainingBA(no_grad_kernel=False))
    with_grad = _three_ba_steps(net, grad=True)
    without = _three_ba_steps(net, grad=False)
    assert torch.equal(with_grad[0], without[0]) and torch.equal(with_grad[1], without[1])


@needs_ext
def test_kernel_under_no_grad_is_close_to_training():
    torch.manual_seed(1)
    net = AutoLoopNet()  # default: kernel without gradients
    assert net.ba_step.no_grad_kernel
    training = _three_ba_steps(net, grad=True)
    validation = _three_ba_steps(net, grad=False)
    assert not torch.equal(training[0], validation[0])  # float64 inside: not the same numbers
    torch.testing.assert_close(validation[0], training[0], rtol=0, atol=1e-4)
    torch.testing.assert_close(validation[1], training[1], rtol=1e-4, atol=1e-4)
