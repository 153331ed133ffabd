"""The weighted objective: each term reported, the weights applied, loop term optional.

Every term is checked against an independent numpy/scipy computation (``loss_reference``), not
against the project's own ``flow_loss`` / ``pose_loss``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from loss_reference import clip_loop_loss_ref, exp_se3, pose_error_ref, random_pose, scaled, to_data

from autoloop.geometry import SE3
from autoloop.losses import FLOW_WEIGHT, POSE_WEIGHT, LoopTargets, total_loss
from autoloop.model.outputs import IterationOutput


def _se3(mats) -> SE3:
    return SE3(torch.tensor(np.stack([to_data(m) for m in mats]), dtype=torch.float64))


def flow_ref(coords: np.ndarray, coords_gt: np.ndarray, valid: np.ndarray) -> float:
    """One iteration of DPVO's flow term by loops: per valid edge the smallest pixel error, then the mean."""
    errors = []
    for b in range(valid.shape[0]):
        for e in range(valid.shape[1]):
            if valid[b, e] > 0.5:
                d = (coords[b, e] - coords_gt[b, e]).reshape(-1, 2)
                errors.append(min(float(np.hypot(dx, dy)) for dx, dy in d))
    return float(np.mean(errors)) if errors else 0.0


def _clip(rng, n=5, iterations=4):
    """Random clip; returns (outputs, loop targets, independently computed {loop, flow, pose})."""
    gt_c2w_metric = [random_pose(rng, max_angle=1.0, t_scale=2.0) for _ in range(n)]
    clip_scale = 0.6
    gt_w2c = [np.linalg.inv(scaled(c, clip_scale)) for c in gt_c2w_metric]
    outputs, last_pred = [], None
    flow, pose = 0.0, 0.0
    for k in range(iterations):
        pred_w2c = [exp_se3(0.2 * rng.normal(size=6)) @ g for g in gt_w2c]
        coords_np = rng.normal(size=(1, 6, 3, 3, 2))
        coords_gt_np = rng.normal(size=(1, 6, 3, 3, 2))
        valid_np = np.array([[1.0, 1.0, 0.0, 1.0, 0.0, 1.0]])
        flow += flow_ref(coords_np, coords_gt_np, valid_np)
        if k >= 2:  # DPVO's pose term starts at iteration 2
            pose += pose_error_ref(pred_w2c, gt_w2c)[0]
        coords = torch.tensor(coords_np, requires_grad=True)
        outputs.append(IterationOutput(
            valid=torch.tensor(valid_np),
            coords=coords,
            coords_gt=torch.tensor(coords_gt_np),
            poses=SE3(_se3(pred_w2c).data[None].requires_grad_(True)),
            poses_gt=_se3(gt_w2c)[None],
            edges_ii=torch.zeros(6, dtype=torch.long),
            edges_jj=torch.ones(6, dtype=torch.long),
            iteration=k,
        ))
        last_pred = pred_w2c
    pairs = [(0, 4), (3, 1)]
    gt_rel = [np.linalg.inv(gt_c2w_metric[a]) @ gt_c2w_metric[b] for a, b in pairs]
    targets = LoopTargets(torch.tensor(pairs), _se3(gt_rel), clip_scale)
    expected = {"loop": clip_loop_loss_ref(last_pred, gt_w2c, pairs, gt_rel, clip_scale, 1.0),
                "flow": flow, "pose": pose}
    return outputs, targets, expected


def test_total_is_the_weighted_sum_of_reported_terms():
    rng = np.random.default_rng(0)
    outputs, targets, ref = _clip(rng)
    terms = total_loss(outputs, targets, loop_weight=0.35)
    expected_loop = ref["loop"]
    assert terms.loop.item() == pytest.approx(expected_loop, rel=1e-9)
    assert terms.flow.item() == pytest.approx(ref["flow"], rel=1e-12)
    assert terms.pose.item() == pytest.approx(ref["pose"], rel=1e-9)
    expected = 0.1 * ref["flow"] + 10.0 * ref["pose"] + 0.35 * expected_loop
    assert terms.total.item() == pytest.approx(expected, rel=1e-9)
    assert (terms.flow_weight, terms.pose_weight, terms.loop_weight) == (0.1, 10.0, 0.35)
    assert (FLOW_WEIGHT, POSE_WEIGHT) == (0.1, 10.0)
    assert terms.num_loop_pairs == 2
    logged = terms.as_floats()
    assert logged["loss/loop"] == pytest.approx(expected_loop, rel=1e-9) and logged["weight/loop"] == 0.35


def test_loop_gradient_reaches_only_the_last_iteration_poses():
    rng = np.random.default_rng(1)
    outputs, targets, _ = _clip(rng)
    with_loop = total_loss(outputs, targets, loop_weight=2.0).total
    without = total_loss(outputs, None, loop_weight=2.0).total
    g_with = torch.autograd.grad(with_loop, [o.poses.data for o in outputs], allow_unused=True)
    g_without = torch.autograd.grad(without, [o.poses.data for o in outputs], allow_unused=True)
    assert g_with[0] is None and g_without[0] is None  # iterations 0, 1: no pose loss either
    for k in range(2, len(outputs) - 1):
        torch.testing.assert_close(g_with[k], g_without[k])
    assert not torch.allclose(g_with[-1], g_without[-1])


@pytest.mark.parametrize("loop", [None, "empty"])
def test_no_loop_pairs_gives_zero_loop_term(loop):
    rng = np.random.default_rng(2)
    outputs, _, _ = _clip(rng, iterations=3)
    targets = LoopTargets.empty(dtype=torch.float64) if loop == "empty" else None
    terms = total_loss(outputs, targets, loop_weight=5.0)
    assert terms.loop.item() == 0.0 and terms.num_loop_pairs == 0
    assert terms.total.item() == pytest.approx(0.1 * terms.flow.item() + 10 * terms.pose.item(), rel=1e-12)
    terms.total.backward()
    assert all(torch.isfinite(o.poses.data.grad).all() for o in outputs[2:])


def test_custom_weights_are_used_and_reported():
    rng = np.random.default_rng(3)
    outputs, targets, _ = _clip(rng, iterations=3)
    terms = total_loss(outputs, targets, loop_weight=1.0, flow_weight=1.0, pose_weight=0.0)
    assert terms.total.item() == pytest.approx(terms.flow.item() + terms.loop.item(), rel=1e-12)
    assert terms.pose_weight == 0.0
    with pytest.raises(ValueError, match="no iteration"):
        total_loss([], None)


def test_hand_made_clip_against_closed_form_values():
    """Three frames, two iterations, values worked out by hand.

    Flow: edge 0's nine pixels are off by (3, 4), (6, 8), ... so its smallest error is 5; edge 1
    is off by 1 pixel at its best pixel; edge 2 is invalid with a huge error that must not count.
    Iteration 0 gives (5 + 1) / 2 = 3, iteration 1 (all errors doubled) 6: L_flow = 9.
    Pose (iteration 2 only, so absent here): 0. Total = 0.1 * 9 = 0.9; with w_loop and no pairs, still 0.9.
    """
    gt = SE3(torch.tensor([[[0, 0, 0, 0, 0, 0, 1.0], [1, 0, 0, 0, 0, 0, 1.0], [2, 0, 0, 0, 0, 0, 1.0]]],
                          dtype=torch.float64))
    outputs = []
    for k, factor in enumerate((1.0, 2.0)):
        coords_gt = torch.zeros(1, 3, 3, 3, 2, dtype=torch.float64)
        coords = torch.zeros(1, 3, 3, 3, 2, dtype=torch.float64)
        coords[0, 0] = torch.tensor([3.0, 4.0], dtype=torch.float64) * torch.arange(1, 10, dtype=torch.float64).reshape(3, 3, 1)
        coords[0, 1] = 7.0
        coords[0, 1, 2, 0] = torch.tensor([0.6, 0.8], dtype=torch.float64)  # |(0.6, 0.8)| = 1: the edge's best pixel
        coords[0, 2] = 1e6
        outputs.append(IterationOutput(valid=torch.tensor([[1.0, 1.0, 0.0]], dtype=torch.float64),
                                       coords=coords * factor, coords_gt=coords_gt, poses=gt, poses_gt=gt,
                                       edges_ii=torch.zeros(3, dtype=torch.long),
                                       edges_jj=torch.ones(3, dtype=torch.long), iteration=k))
    terms = total_loss(outputs, None, loop_weight=0.7)
    assert terms.flow.item() == pytest.approx(9.0, rel=1e-12)
    assert terms.pose.item() == 0.0 and terms.loop.item() == 0.0
    assert terms.total.item() == pytest.approx(0.9, rel=1e-12)


def test_hand_made_pose_error_closed_form():
    """Two frames, iteration 2; the prediction rotates frame 1 by 0.3 rad about its optical axis.

    Ordered pairs (0, 1) and (1, 0): the rotation error is 0.3 rad each way. The error transform
    dP dG^-1 is (R, e_x - R e_x) for (0, 1) and (R^T, 0) for (1, 0). Its log's translation part is
    V(theta)^-1 t; for t perpendicular to the axis V scales lengths by 2 sin(theta/2) / theta and
    |e_x - R e_x| = 2 sin(theta/2), so |tau| = theta = 0.3 for (0, 1) and 0 for (1, 0). DPVO's
    scale fit is 1 (the predicted centres equal the true ones).
    Pose term = mean(tr) + mean(ro) = 0.15 + 0.3 = 0.45; total = 10 x that.
    """
    from scipy.spatial.transform import Rotation

    def w2c(c2w_t, c2w_rotvec):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_rotvec(c2w_rotvec).as_matrix()
        m[:3, 3] = c2w_t
        return np.linalg.inv(m)

    gt = [w2c([0, 0, 0], [0, 0, 0]), w2c([1, 0, 0], [0, 0, 0])]
    pred = [w2c([0, 0, 0], [0, 0, 0]), w2c([1, 0, 0], [0, 0, 0.3])]
    out = IterationOutput(valid=torch.ones(1, 1, dtype=torch.float64),
                          coords=torch.zeros(1, 1, 3, 3, 2, dtype=torch.float64),
                          coords_gt=torch.zeros(1, 1, 3, 3, 2, dtype=torch.float64),
                          poses=_se3(pred)[None], poses_gt=_se3(gt)[None],
                          edges_ii=torch.zeros(1, dtype=torch.long), edges_jj=torch.ones(1, dtype=torch.long),
                          iteration=2)
    expected = 0.45
    assert pose_error_ref(pred, gt)[0] == pytest.approx(expected, rel=1e-9)  # the numpy reference agrees
    terms = total_loss([out], None, loop_weight=0.0)
    assert terms.pose.item() == pytest.approx(expected, rel=1e-9)
    assert terms.total.item() == pytest.approx(10.0 * expected, rel=1e-9)


def test_loop_over_all_iterations_sums_the_pairs_present_in_each():
    """``loop_iterations="all"``: the sum over iterations >= 2 (DPVO's pose-loss weighting) of the
    loop loss of the pairs whose frames that iteration holds; a growing clip (3, 4, 5, 5, 5
    frames) holds pair (3, 1) from iteration 1 on and (0, 4) from iteration 2 on. The default
    ("final") is the last iteration's alone; gradients reach every iteration >= 2."""
    from autoloop.losses.loop import clip_loop_loss

    rng = np.random.default_rng(5)
    outputs, targets, ref = _clip(rng, n=5, iterations=5)
    sizes = [3, 4, 5, 5, 5]
    grown = [IterationOutput(valid=o.valid, coords=o.coords, coords_gt=o.coords_gt,
                             poses=SE3(o.poses.data[:, :n].detach().requires_grad_(True)),
                             poses_gt=SE3(o.poses_gt.data[:, :n]), edges_ii=o.edges_ii, edges_jj=o.edges_jj,
                             iteration=o.iteration) for o, n in zip(outputs, sizes)]
    final = total_loss(grown, targets, loop_weight=1.0)
    every = total_loss(grown, targets, loop_weight=1.0, loop_iterations="all")
    assert final.loop.item() == pytest.approx(ref["loop"], rel=1e-9)
    expected = 0.0
    for out, n in zip(grown[2:], sizes[2:]):
        keep = (targets.pairs < n).all(dim=1)
        assert bool(keep.all())  # from iteration 2 on both pairs are present here
        expected += clip_loop_loss(out.poses, out.poses_gt, targets.pairs[keep], targets.gt_rel[keep],
                                   targets.clip_scale).item()
    assert every.loop.item() == pytest.approx(expected, rel=1e-12)
    assert every.loop.item() > final.loop.item()
    grads = torch.autograd.grad(every.loop, [o.poses.data for o in grown], allow_unused=True)
    assert grads[0] is None and grads[1] is None and all(g is not None and g.abs().sum() > 0 for g in grads[2:])
    with pytest.raises(ValueError, match="loop_iterations"):
        total_loss(grown, targets, loop_iterations="last")


def test_loop_over_all_iterations_skips_pairs_not_yet_present():
    rng = np.random.default_rng(6)
    outputs, targets, _ = _clip(rng, n=5, iterations=4)
    sizes = [3, 3, 4, 5]  # iteration 2 holds 4 frames: only pair (3, 1)
    grown = [IterationOutput(valid=o.valid, coords=o.coords, coords_gt=o.coords_gt,
                             poses=SE3(o.poses.data[:, :n]), poses_gt=SE3(o.poses_gt.data[:, :n]),
                             edges_ii=o.edges_ii, edges_jj=o.edges_jj, iteration=o.iteration)
             for o, n in zip(outputs, sizes)]
    from autoloop.losses.loop import clip_loop_loss

    every = total_loss(grown, targets, loop_iterations="all").loop.item()
    at2 = clip_loop_loss(grown[2].poses, grown[2].poses_gt, targets.pairs[1:], targets.gt_rel[1:],
                         targets.clip_scale).item()
    at3 = clip_loop_loss(grown[3].poses, grown[3].poses_gt, targets.pairs, targets.gt_rel, targets.clip_scale).item()
    assert every == pytest.approx(at2 + at3, rel=1e-12)
