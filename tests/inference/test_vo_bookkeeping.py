"""Patch-graph bookkeeping of the streaming VO against hand-worked small cases.

The expected edge lists below were worked out by hand from DPVO's rules (see
``autoloop/inference/graph.py``): with M patches per frame and patch lifetime L, adding
keyframe n − 1 appends (patch-major) the patches of keyframes [max(n − L, 0), n − 1) seen in
n − 1, then the patches of n − 1 seen in keyframes [max(n − L, 0), n); removing keyframe k
drops every edge touching k, patches of later keyframes move down by M, later keyframes by 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from autoloop.inference import VisualOdometry, VOConfig
from autoloop.inference.graph import backward_edges, forward_edges
from autoloop.inference.motion import predict_pose, timestamp_ratio


def pairs(kk, jj):
    return list(zip(kk.tolist(), jj.tolist()))


def test_forward_and_backward_edges_by_hand():
    # M = 2, L = 2, keyframe 2 just added (n = 3)
    assert pairs(*forward_edges(3, 2, 2)) == [(2, 2), (3, 2)]
    assert pairs(*backward_edges(3, 2, 2)) == [(4, 1), (4, 2), (5, 1), (5, 2)]
    # the first frame has no forward edges and one self-edge per patch
    assert pairs(*forward_edges(1, 2, 13)) == []
    assert pairs(*backward_edges(1, 2, 13)) == [(0, 0), (1, 0)]
    # lifetime longer than the history: everything from frame 0
    assert pairs(*forward_edges(3, 1, 13)) == [(0, 2), (1, 2)]
    assert pairs(*backward_edges(3, 1, 13)) == [(2, 0), (2, 1), (2, 2)]


class ZeroUpdate:
    """An update that moves nothing: poses stay at identity, so every keyframe flow is 0."""

    needs_correlation = False
    needs_features = False

    def __call__(self, inputs):
        E = inputs.ii.shape[0]
        zeros = torch.zeros(1, E, 2, device=inputs.ii.device)
        return inputs.net, zeros, zeros


def tiny_vo(**overrides) -> VisualOdometry:
    settings = dict(patches_per_frame=1, patch_lifetime=3, keyframe_index=2, init_frames=3, removal_window=5,
                    optimization_window=4, feature_memory=8, motion_probe_thresh=0.0, keyframe_thresh=1.0,
                    buffer_size=16, precision="fp32")
    settings.update(overrides)
    return VisualOdometry(None, VOConfig(**settings), intrinsics=(16.0, 16.0, 8.0, 8.0), update=ZeroUpdate(), seed=0)


def frame():
    return np.zeros((16, 16, 3), dtype=np.uint8)


def edges(vo):
    g = vo.graph
    assert torch.equal(g.ii, torch.div(g.kk, g.M, rounding_mode="floor")), "ii must be the patch's keyframe"
    return pairs(g.kk, g.jj)


def test_edge_lists_while_adding_frames():
    vo = tiny_vo(keyframe_thresh=0.0)  # flow 0 is never < 0: no keyframe is removed
    vo.track(0.0, frame())
    assert edges(vo) == [(0, 0)]
    vo.track(1.0, frame())
    assert edges(vo) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    vo.track(2.0, frame())  # initialisation (3 keyframes)
    after_three = [(0, 0), (0, 1), (1, 0), (1, 1), (0, 2), (1, 2), (2, 0), (2, 1), (2, 2)]
    assert edges(vo) == after_three
    vo.track(3.0, frame())  # lifetime 3: patch 0 no longer reaches the new frame
    assert edges(vo) == after_three + [(1, 3), (2, 3), (3, 1), (3, 2), (3, 3)]
    assert vo.num_keyframes == 4


def test_edge_lists_after_removing_keyframes():
    vo = tiny_vo()  # every keyframe flow is 0 < 1: keyframe n - 2 goes at every frame after init
    for t in range(4):
        vo.track(float(t), frame())
    # frame 3 made n = 4; keyframe k = 2 was removed, frames 3 -> slot 2
    assert edges(vo) == [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2), (2, 1), (2, 2)]
    assert vo.keyframe_indices().tolist() == [0, 1, 3]
    assert vo.graph.frame_index_[:3].tolist() == [0, 1, 3]
    vo.track(4.0, frame())  # same again: frame 3 (slot 2) removed, frame 4 takes slot 2
    assert edges(vo) == [(0, 0), (0, 1), (1, 0), (1, 1), (1, 2), (2, 1), (2, 2)]
    assert vo.keyframe_indices().tolist() == [0, 1, 4]
    assert sorted(vo.graph.removed) == [2, 3]
    assert vo.graph.removed[2][0] == 1 and vo.graph.removed[3][0] == 1  # chained to frame 1


def test_removal_window_drops_old_patches():
    vo = tiny_vo(removal_window=3, keyframe_thresh=0.0)  # no keyframe removal; window of 3 keyframes
    for t in range(3):
        vo.track(float(t), frame())
    vo.track(3.0, frame())  # n = 4: the edges of patches of keyframes < 4 - 3 = 1 go
    assert edges(vo) == [(1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2), (1, 3), (2, 3), (3, 1), (3, 2), (3, 3)]
    vo.track(4.0, frame())  # n = 5: new edges appended, then patch 1's edges go
    assert edges(vo) == [(2, 0), (2, 1), (2, 2), (2, 3), (3, 1), (3, 2), (3, 3), (2, 4), (3, 4), (4, 2), (4, 3),
                         (4, 4)]


def test_removed_frames_are_chained_back_into_the_trajectory():
    vo = tiny_vo()
    for t in range(6):
        vo.track(float(t), frame())
    traj = vo.finish()
    assert len(traj) == 6
    np.testing.assert_allclose(traj.pose_rows(), np.tile([0, 0, 0, 0, 0, 0, 1.0], (6, 1)), atol=1e-6)
    np.testing.assert_array_equal(traj.timestamps, np.arange(6.0))


def test_timestamp_ratio_and_padding():
    assert timestamp_ratio([0.0, 1.0, 3.0]) == 2.0
    assert timestamp_ratio([5.0, 5.5, 6.0, 7.5]) == 3.0
    # upstream pads the list in front with three 1s
    assert timestamp_ratio([3.0, 5.0]) == (5.0 - 3.0) / (3.0 - 1.0)


def test_damped_linear_motion_by_hand():
    identity = torch.tensor([0, 0, 0, 0, 0, 0, 1.0], dtype=torch.float64)
    ahead = torch.tensor([1.0, 0, 0, 0, 0, 0, 1.0], dtype=torch.float64)
    # pure translation, equal gaps: half a step more
    pred = predict_pose(ahead, identity, [0.0, 1.0, 2.0], "DAMPED_LINEAR", 0.5)
    np.testing.assert_allclose(pred.numpy(), [1.5, 0, 0, 0, 0, 0, 1], atol=1e-12)
    # the gap doubles: a whole step more
    pred = predict_pose(ahead, identity, [0.0, 1.0, 3.0], "DAMPED_LINEAR", 0.5)
    np.testing.assert_allclose(pred.numpy(), [2.0, 0, 0, 0, 0, 0, 1], atol=1e-12)
    # rotation about z by 0.2 rad, damping 0.5: 0.3 rad in total
    a = 0.2
    turned = torch.tensor([0, 0, 0, 0, 0, math.sin(a / 2), math.cos(a / 2)], dtype=torch.float64)
    pred = predict_pose(turned, identity, [0.0, 1.0, 2.0], "DAMPED_LINEAR", 0.5)
    np.testing.assert_allclose(pred.numpy(), [0, 0, 0, 0, 0, math.sin(0.15), math.cos(0.15)], atol=1e-12)
    # constant pose copies P1
    assert torch.equal(predict_pose(turned, identity, [0.0, 1.0, 2.0], "CONSTANT_POSE"), turned)


def test_track_rejects_bad_input():
    vo = tiny_vo()
    with pytest.raises(ValueError, match="multiple of 4"):
        vo.track(0.0, np.zeros((18, 16, 3), dtype=np.uint8))
    vo = tiny_vo()
    vo.track(0.0, frame())
    with pytest.raises(ValueError, match="timestamps must increase"):
        vo.track(0.0, frame())
    with pytest.raises(ValueError, match="first frame was"):
        vo.track(1.0, np.zeros((20, 16, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="3 colour channels"):
        vo.track(1.0, np.zeros((16, 16, 4), dtype=np.uint8))


def test_config_loads_and_rejects_unknown_keys(tmp_path):
    from autoloop.config import ConfigError, load_config

    default = load_config(VOConfig, "configs/vo/default.yaml")
    fast = load_config(VOConfig, "configs/vo/fast.yaml")
    assert (default.patches_per_frame, default.removal_window, default.optimization_window,
            default.patch_lifetime, default.keyframe_thresh) == (96, 22, 10, 13, 15.0)
    assert (fast.patches_per_frame, fast.removal_window, fast.optimization_window, fast.patch_lifetime) == (48, 16, 7, 11)
    bad = tmp_path / "bad.yaml"
    bad.write_text("patches_per_frme: 10\n")
    with pytest.raises(ConfigError, match="patches_per_frme"):
        load_config(VOConfig, bad)
    with pytest.raises(ConfigError, match="removal_window"):  # upstream would need its global BA here
        load_config(VOConfig, "configs/vo/default.yaml", ["removal_window=7"])
