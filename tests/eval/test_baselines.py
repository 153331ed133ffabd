"""The constant-velocity baseline: the motion model alone from the first 8 ground-truth poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.eval.baselines import constant_velocity


def _screw(n, dt=1.0, step=(0.1, 0.0, 0.05), turn=(0.0, 0.03, 0.01)):
    """Camera-to-world rows of a camera moving with constant body velocity (a screw motion),
    built by scipy: C_k = C_0 · Δ^k with Δ fixed."""
    delta = np.eye(4)
    delta[:3, :3] = Rotation.from_rotvec(np.array(turn) * dt).as_matrix()
    delta[:3, 3] = np.array(step) * dt
    pose, rows = np.eye(4), []
    pose[:3, 3] = [1.0, -2.0, 0.5]
    for _ in range(n):
        rows.append(np.concatenate([pose[:3, 3], Rotation.from_matrix(pose[:3, :3]).as_quat()]))
        pose = pose @ delta
    return np.array(rows)


def test_a_steady_camera_is_extrapolated_exactly():
    rows = _screw(40)
    out = constant_velocity(np.arange(40.0), rows[:8], 40)
    np.testing.assert_allclose(out[:8], rows[:8], atol=1e-12)
    np.testing.assert_allclose(out[:, :3], rows[:, :3], atol=1e-9)
    dots = np.abs(np.sum(out[:, 3:] * rows[:, 3:], axis=1))  # q and -q are one rotation
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


def test_it_keeps_the_start_velocity_and_follows_the_timestamps():
    """A camera that stops after frame 8 is not followed (no measurement), and a frame gap twice as
    long extrapolates twice as far (the timestamp ratio)."""
    rows = _screw(8)
    out = constant_velocity(np.arange(12.0), rows, 12)
    step = np.linalg.norm(rows[1, :3] - rows[0, :3])
    assert np.linalg.norm(out[-1, :3] - out[-2, :3]) == pytest.approx(step, rel=1e-9)
    stamps = np.concatenate([np.arange(8.0), [9.0]])  # frame 8 comes two intervals after frame 7
    far = constant_velocity(stamps, rows, 9)
    assert np.linalg.norm(far[8, :3] - rows[7, :3]) == pytest.approx(2 * step, rel=0.02)


def test_bad_start_is_refused():
    with pytest.raises(ValueError, match="start poses"):
        constant_velocity(np.arange(3.0), np.zeros((1, 7)), 3)


def test_eval_scores_the_baseline_without_a_network(tmp_path):
    """eval.main with baseline on a generated scene: a finite ATE, no random-weights warning, the
    baseline named in results.md."""
    from autoloop.data.synthetic import SyntheticConfig, generate
    from autoloop.eval import EvalConfig, main

    generate(tmp_path / "data" / "room_loop_b", SyntheticConfig(frames=24, width=160, height=120, seed=3,
                                                                      world="room", path="loop"))
    run = main(EvalConfig(dataset="tartanair", root=tmp_path / "data", out=tmp_path / "out",
                          sequences=["room_loop_b"], trials=1, baseline="constant-velocity",
                          vo_config="configs/vo/synthetic.yaml", plots=False, progress=False))
    (seq,) = run.sequences
    assert seq.status == "ok" and math.isfinite(seq.median_ate) and seq.median_ate > 0
    assert not run.random_weights
    assert "baseline: constant-velocity" in (tmp_path / "out" / "results.md").read_text()
    with pytest.raises(ValueError, match="exclude"):
        EvalConfig(dataset="tartanair", root=tmp_path, baseline="constant-velocity", oracle=True)
