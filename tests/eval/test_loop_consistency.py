"""Loop consistency against scipy: revisit pairs from the ground truth, relative-pose errors after Sim(3)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.eval.loop_consistency import loop_consistency, revisit_pairs


def _circle(n=120, laps=2, radius=3.0):
    """Two laps of a circle, the camera looking along the tangent (z forward), rows [t, q_xyzw]."""
    angle = np.linspace(0, 2 * np.pi * laps, n, endpoint=False)
    rows = []
    for a in angle:
        forward = np.array([-np.sin(a), 0.0, np.cos(a)])
        down = np.array([0.0, 1.0, 0.0])
        right = np.cross(down, forward)
        rot = np.stack([right, down, forward], axis=1)  # columns: camera x, y, z in the world
        rows.append(np.concatenate([[radius * np.cos(a), 0.0, radius * np.sin(a)], Rotation.from_matrix(rot).as_quat()]))
    return np.array(rows)


def test_revisit_pairs_are_the_second_lap_against_the_first():
    gt = _circle()
    pairs = revisit_pairs(gt, min_gap=30, max_distance=0.05, max_angle=20)
    assert len(pairs) > 0 and np.all(pairs[:, 1] - pairs[:, 0] >= 30)
    assert set((pairs[:, 1] - pairs[:, 0]).tolist()) == {60}  # one lap later, same place and heading


def test_a_similar_copy_is_perfectly_consistent():
    gt = _circle()
    pairs = revisit_pairs(gt, min_gap=30, max_distance=0.05, max_angle=20)
    sim_rot = Rotation.from_rotvec([0.2, -0.5, 0.3])
    est = gt.copy()
    est[:, :3] = 2.5 * sim_rot.apply(gt[:, :3]) + [1.0, -2.0, 0.5]
    est[:, 3:] = (sim_rot * Rotation.from_quat(gt[:, 3:])).as_quat()
    result = loop_consistency(est, gt, pairs)
    assert result["pairs"] == len(pairs)
    assert result["rotation_deg"] == pytest.approx(0.0, abs=1e-6)
    assert result["translation_rel"] == pytest.approx(0.0, abs=1e-9)


def test_errors_against_scipy_for_a_drifting_heading():
    """The second lap turned by a growing yaw drift: the rotation error of a pair is the drift
    between its frames (scipy's angle of R_ref_ij^-1 R_est_ij), positions unchanged."""
    gt = _circle()
    pairs = revisit_pairs(gt, min_gap=30, max_distance=0.05, max_angle=20)
    drift = np.radians(np.linspace(0, 12, len(gt)))
    est = gt.copy()
    est[:, 3:] = (Rotation.from_quat(gt[:, 3:]) * Rotation.from_rotvec(np.outer(drift, [0, 1, 0]))).as_quat()
    result = loop_consistency(est, gt, pairs)
    r_est, r_ref = Rotation.from_quat(est[:, 3:]), Rotation.from_quat(gt[:, 3:])
    angles = [np.degrees(((r_ref[i].inv() * r_ref[j]).inv() * (r_est[i].inv() * r_est[j])).magnitude())
              for i, j in pairs]
    assert result["rotation_deg"] == pytest.approx(np.median(angles), rel=1e-6)
    assert result["rotation_deg"] == pytest.approx(12 * 60 / 120, rel=0.05)
    assert result["translation_rel"] == pytest.approx(0.0, abs=1e-9)


def test_no_pairs():
    assert loop_consistency(_circle(), _circle(), np.zeros((0, 2))) == {"pairs": 0, "rotation_deg": None,
                                                                         "translation_rel": None}
