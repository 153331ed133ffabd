"""Ground truth: relative pose convention and depth overlap against closed-form cases."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.loops.truth.groundtruth import is_ground_truth_loop, overlap, relative_pose

INTR = (100.0, 100.0, 80.0, 60.0)  # 160 x 120 images


def _pose(rotvec, t):
    return np.concatenate([np.asarray(t, float), Rotation.from_rotvec(rotvec).as_quat()])


def test_relative_pose_maps_camera_j_points_to_camera_i():
    rng = np.random.default_rng(0)
    for _ in range(5):
        pi = _pose(rng.normal(size=3), rng.normal(size=3))
        pj = _pose(rng.normal(size=3), rng.normal(size=3))
        T = relative_pose(pi, pj)
        X_j = rng.normal(size=(10, 3))
        # independent path: camera j -> world -> camera i with scipy rotations
        Rj, Ri = Rotation.from_quat(pj[3:]), Rotation.from_quat(pi[3:])
        X_w = Rj.apply(X_j) + pj[:3]
        X_i_ref = Ri.inv().apply(X_w - pi[:3])
        X_i = Rotation.from_quat(T[3:]).apply(X_j) + T[:3]
        np.testing.assert_allclose(X_i, X_i_ref, atol=1e-10)
        assert T[6] >= 0


def test_relative_pose_batched_and_identity():
    p = np.stack([_pose([0.1, 0.2, 0.3], [1, 2, 3])] * 4)
    np.testing.assert_allclose(relative_pose(p, p), np.tile([0, 0, 0, 0, 0, 0, 1.0], (4, 1)), atol=1e-12)


def test_overlap_identity_and_sideways_shift_on_a_plane():
    depth = np.full((120, 160), 5.0, np.float32)
    ident = _pose([0, 0, 0], [0, 0, 0])
    assert overlap(depth, depth, ident, ident, INTR, stride=1) == pytest.approx(1.0)
    # camera j moved 1 m along +x (its right): a fronto-parallel plane at 5 m shifts by fx*1/5 = 20 px,
    # so i's pixels with u - 20 >= -0.5 stay in view: columns 20..159 of 160 (rounded projection)
    shifted = _pose([0, 0, 0], [1.0, 0, 0])
    expected = (160 - 20) / 160
    assert overlap(depth, depth, ident, shifted, INTR, stride=1) == pytest.approx(expected, abs=1 / 160)


def test_overlap_needs_agreeing_depth():
    depth_i = np.full((120, 160), 5.0, np.float32)
    depth_j = depth_i.copy()
    depth_j[:, :80] = 2.0  # an occluder in front of the left half of j
    ident = _pose([0, 0, 0], [0, 0, 0])
    assert overlap(depth_i, depth_j, ident, ident, INTR, stride=1) == pytest.approx(0.5)
    # within tolerance counts: 4 % off at a 5 % tolerance
    assert overlap(depth_i, depth_i * 1.04, ident, ident, INTR, stride=2, depth_tolerance=0.05) == pytest.approx(1.0)


def test_overlap_behind_camera_and_invalid_depth():
    depth = np.full((120, 160), 5.0, np.float32)
    ident = _pose([0, 0, 0], [0, 0, 0])
    turned = _pose([0, np.pi, 0], [0, 0, 0])  # looking backwards
    assert overlap(depth, depth, ident, turned, INTR) == 0.0
    assert overlap(np.full_like(depth, np.nan), depth, ident, ident, INTR) == 0.0


def test_ground_truth_loop_definition():
    assert is_ground_truth_loop(0, 60, 0.5, min_frame_gap=50, min_overlap=0.5)
    assert not is_ground_truth_loop(0, 49, 0.9, min_frame_gap=50, min_overlap=0.5)
    assert not is_ground_truth_loop(0, 100, 0.49, min_frame_gap=50, min_overlap=0.5)
    assert not is_ground_truth_loop(0, 100, None, min_frame_gap=50, min_overlap=0.5)
