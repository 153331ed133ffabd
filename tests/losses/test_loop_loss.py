"""Loop-closure loss against an independent numpy/scipy computation (matrices + scipy logm)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from loss_reference import (
    clip_loop_loss_ref,
    exp_se3,
    from_data,
    huber as huber_ref,
    log_se3,
    loop_loss_ref,
    random_pose,
    scaled,
    to_data,
)

from autoloop.geometry import SE3
from autoloop.losses import DEFAULT_DELTA, clip_loop_loss, huber, loop_loss


def _se3(mats: list[np.ndarray], requires_grad: bool = False) -> SE3:
    data = torch.tensor(np.stack([to_data(m) for m in mats]) if mats else np.zeros((0, 7)), dtype=torch.float64)
    return SE3(data.requires_grad_(requires_grad))


def _pairs_with_errors(rng, norms):
    """Predicted / true relative poses whose error twist has the given norms (angles < 2)."""
    pred, gt = [], []
    for norm in norms:
        xi = rng.normal(size=6)
        xi *= norm / np.linalg.norm(xi)
        if np.linalg.norm(xi[3:]) > 2.0:
            xi[3:] *= 2.0 / np.linalg.norm(xi[3:])
        p = random_pose(rng, t_scale=2.0)
        pred.append(p)
        gt.append(p @ exp_se3(xi))
    return pred, gt


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("delta", [DEFAULT_DELTA, 0.3])
def test_loop_loss_matches_matrix_log_reference(seed, delta):
    rng = np.random.default_rng(seed)
    pred, gt = _pairs_with_errors(rng, rng.uniform(0.02, 3.0, size=6))
    got = loop_loss(_se3(pred), _se3(gt), delta)
    assert got.dtype == torch.float64 and got.shape == ()
    assert got.item() == pytest.approx(loop_loss_ref(pred, gt, delta), rel=1e-9, abs=1e-12)


def test_loop_loss_is_not_symmetric_in_its_arguments_order():
    """T^-1 G, not G^-1 T composed the other way: swapping the *frames* of a pair matters."""
    rng = np.random.default_rng(3)
    pred, gt = _pairs_with_errors(rng, [0.5, 0.7])
    swapped = [np.linalg.inv(p) for p in pred]
    assert loop_loss(_se3(swapped), _se3(gt)).item() > 10 * loop_loss(_se3(pred), _se3(gt)).item()


def test_huber_branches_closed_form():
    x = torch.tensor([-3.0, -1.0, -0.2, 0.0, 0.5, 1.0, 1.5, 4.0], dtype=torch.float64)
    for delta in (1.0, 0.5, 2.0):
        expected = [huber_ref(v, delta) for v in x.tolist()]
        assert huber(x, delta).tolist() == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match="delta"):
        huber(x, 0.0)


def test_loop_loss_quadratic_and_linear_branches():
    rng = np.random.default_rng(4)
    # all residuals below delta: mean of ||v||^2 / 2
    pred, gt = _pairs_with_errors(rng, [0.1, 0.4, 0.9])
    norms = [np.linalg.norm(log_se3(np.linalg.inv(p) @ g)) for p, g in zip(pred, gt)]
    assert max(norms) < 1.0
    assert loop_loss(_se3(pred), _se3(gt), 1.0).item() == pytest.approx(np.mean([0.5 * n * n for n in norms]), rel=1e-9)
    # all above delta: mean of delta (||v|| - delta / 2)
    pred, gt = _pairs_with_errors(rng, [1.2, 2.0, 2.9])
    norms = [np.linalg.norm(log_se3(np.linalg.inv(p) @ g)) for p, g in zip(pred, gt)]
    assert min(norms) > 1.0
    assert loop_loss(_se3(pred), _se3(gt), 1.0).item() == pytest.approx(np.mean([n - 0.5 for n in norms]), rel=1e-9)


def test_empty_loop_set_is_exactly_zero_with_zero_gradient():
    pred = _se3([], requires_grad=True)
    gt = _se3([])
    loss = loop_loss(pred, gt)
    assert loss.item() == 0.0 and not torch.isnan(loss)
    loss.backward()
    assert pred.data.grad is not None and pred.data.grad.shape == (0, 7)


def test_zero_residual_gives_zero_loss_and_finite_gradient():
    rng = np.random.default_rng(5)
    poses = [random_pose(rng) for _ in range(3)]
    xi = torch.zeros(3, 6, dtype=torch.float64, requires_grad=True)
    pred = SE3.exp(xi) * _se3(poses)
    loss = loop_loss(pred, _se3(poses))
    loss.backward()
    assert loss.item() == pytest.approx(0.0, abs=1e-24)
    assert torch.isfinite(xi.grad).all() and xi.grad.abs().max() < 1e-9


@pytest.mark.parametrize("norms", [[0.3, 0.6], [1.5, 2.5], [0.4, 2.2]])
def test_loop_loss_gradcheck(norms):
    rng = np.random.default_rng(6)
    pred, gt = _pairs_with_errors(rng, norms)
    base, target = _se3(pred), _se3(gt)
    xi = (0.01 * torch.randn(len(norms), 6, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: loop_loss(SE3.exp(x) * base, target, 1.0), (xi,))


def test_loop_loss_gradient_matches_finite_differences_of_the_reference():
    """d loss / d xi for pred = exp(xi) pred0, with the reference differentiated numerically."""
    rng = np.random.default_rng(7)
    pred, gt = _pairs_with_errors(rng, [0.5, 1.7])
    xi = torch.zeros(2, 6, dtype=torch.float64, requires_grad=True)
    loop_loss(SE3.exp(xi) * _se3(pred), _se3(gt)).backward()
    eps = 1e-6
    numeric = np.zeros((2, 6))
    for k in range(2):  # the mean over 2 pairs: pair k's term alone, divided by 2
        for d in range(6):
            step = np.zeros(6)
            step[d] = eps
            plus = loop_loss_ref([exp_se3(step) @ pred[k]], [gt[k]], 1.0)
            minus = loop_loss_ref([exp_se3(-step) @ pred[k]], [gt[k]], 1.0)
            numeric[k, d] = (plus - minus) / (2 * eps) / 2
    np.testing.assert_allclose(xi.grad.numpy(), numeric, rtol=1e-5, atol=1e-8)


def test_loop_loss_rejects_bad_inputs():
    a = SE3.identity(3, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"\(N,\)"):
        loop_loss(a, SE3.identity(2, dtype=torch.float64))
    with pytest.raises(TypeError, match="SE3"):
        loop_loss(a.data, a)
    with pytest.raises(ValueError, match="delta"):
        loop_loss(a, a, delta=-1.0)


# ------------------------------------------------------------------ clip level
def _clip(rng, n=6):
    """Metric camera-to-world GT of a clip, its clip-unit world-to-camera GT, and a noisy prediction."""
    gt_c2w_metric = [random_pose(rng, max_angle=1.0, t_scale=3.0) for _ in range(n)]
    return gt_c2w_metric


@pytest.mark.parametrize("seed", [0, 1])
def test_clip_loop_loss_matches_reference(seed):
    rng = np.random.default_rng(10 + seed)
    n, clip_scale = 6, 0.37
    gt_c2w_metric = _clip(rng, n)
    gt_w2c = [np.linalg.inv(scaled(c, clip_scale)) for c in gt_c2w_metric]
    pred_w2c = [exp_se3(0.3 * rng.normal(size=6)) @ g for g in gt_w2c]
    pairs = [(0, 4), (1, 5), (5, 2)]
    gt_rel = [np.linalg.inv(gt_c2w_metric[a]) @ gt_c2w_metric[b] for a, b in pairs]
    got = clip_loop_loss(_se3(pred_w2c), _se3(gt_w2c), torch.tensor(pairs), _se3(gt_rel), clip_scale)
    expected = clip_loop_loss_ref(pred_w2c, gt_w2c, pairs, gt_rel, clip_scale, DEFAULT_DELTA)
    assert got.item() == pytest.approx(expected, rel=1e-9)


def test_clip_loop_loss_is_zero_for_a_correct_prediction_up_to_scale_and_world_frame():
    """Monocular prediction = truth / 2.5 in an arbitrary world frame; database in metres."""
    rng = np.random.default_rng(20)
    n, clip_scale = 7, 0.21
    gt_c2w_metric = _clip(rng, n)
    gt_c2w_clip = [scaled(c, clip_scale) for c in gt_c2w_metric]
    world = random_pose(rng)
    pred_c2w = [world @ scaled(c, 1 / 2.5) for c in gt_c2w_clip]
    pairs = [(0, 6), (2, 5), (6, 1)]
    gt_rel = [np.linalg.inv(gt_c2w_metric[a]) @ gt_c2w_metric[b] for a, b in pairs]
    args = (
        _se3([np.linalg.inv(c) for c in pred_c2w]),
        _se3([np.linalg.inv(c) for c in gt_c2w_clip]),
    )
    assert clip_loop_loss(*args, torch.tensor(pairs), _se3(gt_rel), clip_scale).item() < 1e-18
    # the pose of a with respect to b instead of b with respect to a is an error
    flipped = [(b, a) for a, b in pairs]
    assert clip_loop_loss(*args, torch.tensor(flipped), _se3(gt_rel), clip_scale).item() > 1e-3
    # forgetting the metric -> clip conversion is an error
    assert clip_loop_loss(*args, torch.tensor(pairs), _se3(gt_rel), 1.0).item() > 1e-3


def test_clip_loop_loss_accepts_batch_of_one_and_tensor_scale():
    rng = np.random.default_rng(21)
    gt = [np.linalg.inv(c) for c in _clip(rng, 4)]
    pred = [exp_se3(0.2 * rng.normal(size=6)) @ g for g in gt]
    rel = [random_pose(rng)]
    a = clip_loop_loss(_se3(pred), _se3(gt), torch.tensor([[0, 3]]), _se3(rel), 0.5)
    b = clip_loop_loss(_se3(pred)[None], _se3(gt)[None], torch.tensor([[0, 3]]), _se3(rel), torch.tensor(0.5))
    assert a.item() == pytest.approx(b.item(), rel=1e-12)


def test_clip_loop_loss_without_pairs_is_zero_with_zero_gradient():
    rng = np.random.default_rng(22)
    gt = [np.linalg.inv(c) for c in _clip(rng, 5)]
    pred = _se3([exp_se3(0.2 * rng.normal(size=6)) @ g for g in gt], requires_grad=True)
    loss = clip_loop_loss(pred, _se3(gt), torch.zeros(0, 2, dtype=torch.long), _se3([]), 0.3)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(pred.data.grad, torch.zeros_like(pred.data))


def test_clip_loop_loss_rejects_bad_pairs():
    poses = SE3.identity(4, dtype=torch.float64)
    rel = SE3.identity(1, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        clip_loop_loss(poses, poses, torch.tensor([[0, 4]]), rel, 1.0)
    with pytest.raises(TypeError, match="integer"):
        clip_loop_loss(poses, poses, torch.tensor([[0.0, 1.0]]), rel, 1.0)
    with pytest.raises(ValueError, match="N = 2"):
        clip_loop_loss(poses, poses, torch.tensor([[0, 1], [1, 2]]), rel, 1.0)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        clip_loop_loss(poses, poses, torch.tensor([0, 1]), rel, 1.0)


def test_reference_helpers_round_trip():
    """The reference itself: data <-> matrix and expm/logm are inverse (angle < pi)."""
    rng = np.random.default_rng(30)
    m = random_pose(rng, max_angle=2.5)
    np.testing.assert_allclose(from_data(to_data(m)), m, atol=1e-12)
    xi = np.array([0.3, -0.2, 0.5, 0.4, -1.0, 0.7])
    np.testing.assert_allclose(log_se3(exp_se3(xi)), xi, atol=1e-10)


@pytest.fixture(scope="module")
def loop_scene(tmp_path_factory):
    from autoloop.data.synthetic import SyntheticConfig, generate

    (folder,) = generate(tmp_path_factory.mktemp("loop_scene"),
                         SyntheticConfig(frames=40, width=64, height=48, seed=9, path="loop", laps=2))
    return folder


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-24), (torch.float32, 1e-10)])
def test_ground_truth_poses_of_a_sampled_clip_give_zero_loop_loss(loop_scene, dtype, tol):
    """The clip keeps G_ab metric and the loss scales it once: at the clip's own ground truth the
    loop loss vanishes (to rounding); scaling G_ab a second time would not."""
    from scipy.spatial.transform import Rotation

    from autoloop.data.tartanair import TartanAirSequence
    from autoloop.losses.loop import loop_targets_in_clip_units
    from autoloop.losses.total import LoopTargets
    from autoloop.sampling import AugmentConfig
    from autoloop.sampling.clips import load_clip

    seq = TartanAirSequence(loop_scene)

    def metric_relative(i, j):  # independent: matrices of the reader's camera-to-world rows
        mats = []
        for row in seq.camera_to_world_np[[i, j]]:
            m = np.eye(4)
            m[:3, :3] = Rotation.from_quat(row[3:]).as_matrix()
            m[:3, 3] = row[:3]
            mats.append(m)
        rel = np.linalg.inv(mats[0]) @ mats[1]
        return np.concatenate([rel[:3, 3], Rotation.from_matrix(rel[:3, :3]).as_quat()])

    frames = [1, 2, 4, 5, 21, 22, 24, 25]
    pairs = [(2, 22, metric_relative(2, 22)), (4, 25, metric_relative(4, 25))]
    augment = AugmentConfig(color_prob=1.0, zoom_prob=1.0)  # augmentation must not change the poses
    clip = load_clip(seq, frames, pairs, dtype=dtype, augment=augment, generator=torch.Generator().manual_seed(0))
    assert clip.loop_pairs.tolist() == [[1, 5], [2, 7]] and clip.metric_to_clip != pytest.approx(1.0, abs=0.05)
    targets = clip.loop_targets()
    assert isinstance(targets, LoopTargets)
    truth = clip.world_to_camera
    loss = clip_loop_loss(truth, truth, targets.pairs, targets.gt_rel, targets.clip_scale)
    assert loss.dtype == dtype and 0.0 <= loss.item() <= tol
    # the clip's view of the targets is the same single conversion
    np.testing.assert_allclose(clip.loop_relative_gt.data.double().numpy(),
                               loop_targets_in_clip_units(targets.gt_rel, targets.clip_scale).data.double().numpy())
    # the old double scaling (targets already in clip units, scaled again) is clearly wrong
    twice = clip_loop_loss(truth, truth, targets.pairs, clip.loop_relative_gt, clip.metric_to_clip)
    assert twice.item() > 1e-4
