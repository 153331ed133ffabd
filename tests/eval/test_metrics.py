"""ATE against closed forms, an independent numpy Umeyama, and the evo_ape command line."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.data.trajectory_io import write_tum
from autoloop.eval.metrics import (EvaluationFailure, ate, ate_from_files, evo_command, segment_scales,
                                   to_evo_trajectory, trajectory_extent)

EVO_APE = Path(sys.executable).with_name("evo_ape")


def _trajectory(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 7) camera_to_world rows along a wobbly loop with varying orientation."""
    t = np.linspace(0, 2 * np.pi, n)
    pos = np.stack([3 * np.cos(t), 0.3 * np.sin(3 * t), 2 * np.sin(t)], axis=1) + 0.01 * rng.standard_normal((n, 3))
    quat = Rotation.from_rotvec(np.stack([0.1 * np.sin(t), t, 0.05 * np.cos(2 * t)], axis=1)).as_quat()  # xyzw
    return np.concatenate([pos, quat], axis=1)


def _sim3(poses: np.ndarray, scale: float, rotvec, translation) -> np.ndarray:
    """Apply x -> s R x + t to camera_to_world poses (orientations rotated by R)."""
    rot = Rotation.from_rotvec(rotvec)
    out = poses.copy()
    out[:, :3] = scale * rot.apply(poses[:, :3]) + np.asarray(translation)
    out[:, 3:] = (rot * Rotation.from_quat(poses[:, 3:])).as_quat()
    return out


def _umeyama_rmse(est: np.ndarray, ref: np.ndarray) -> float:
    """Independent Sim(3) Umeyama (1991) fit of est onto ref, RMSE of the residuals."""
    mx, my = est.mean(0), ref.mean(0)
    dx, dy = est - mx, ref - my
    cov = dy.T @ dx / len(est)
    u, d, vt = np.linalg.svd(cov)
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt))])
    rot = u @ s @ vt
    scale = np.trace(np.diag(d) @ s) / (dx ** 2).sum(1).mean()
    aligned = scale * est @ rot.T + (my - scale * rot @ mx)
    return float(np.sqrt(((aligned - ref) ** 2).sum(1).mean()))


def test_sim3_transformed_trajectory_has_zero_ate():
    rng = np.random.default_rng(0)
    gt = _trajectory(200, rng)
    est = _sim3(gt, 0.37, [0.3, -1.2, 0.5], [4.0, -2.0, 7.5])
    stamps = np.arange(200) * 0.05
    result = ate(to_evo_trajectory(stamps, est), to_evo_trajectory(stamps, gt))
    assert result.rmse < 1e-9
    assert result.scale == pytest.approx(1 / 0.37, rel=1e-9)
    assert result.num_matched == 200


def test_segment_scales_recover_a_drifting_scale():
    # each quarter of the estimate is the truth's quarter scaled about its own centroid, then the
    # whole moved by a Sim(3): the quarters' scales come back up to the one global factor
    rng = np.random.default_rng(3)
    gt = _trajectory(200, rng)
    factors = np.array([0.5, 1.0, 2.0, 4.0])
    est = gt.copy()
    for k, f in enumerate(factors):
        part = est[50 * k: 50 * (k + 1), :3]
        part[:] = part.mean(0) + f * (part - part.mean(0))
    est = _sim3(est, 0.37, [0.3, -1.2, 0.5], [4.0, -2.0, 7.5])
    stamps = np.arange(200) * 0.05
    result = ate(to_evo_trajectory(stamps, est), to_evo_trajectory(stamps, gt))
    scales = np.array(segment_scales(result.aligned_positions, result.reference_positions))
    np.testing.assert_allclose(scales / scales[1], factors, rtol=1e-9)
    summary = result.summary()
    assert summary["scale_drift"] == pytest.approx(8.0, rel=1e-9)
    assert summary["extent"] == pytest.approx(np.sqrt(((gt[:, :3] - gt[:, :3].mean(0)) ** 2).sum(1).mean()))
    assert summary["ate_relative"] == pytest.approx(result.rmse / summary["extent"])
    # a drift-free estimate: every part at the aligned scale 1, drift 1
    exact = ate(to_evo_trajectory(stamps, _sim3(gt, 2.0, [0, 0.4, 0], [1, 2, 3])), to_evo_trajectory(stamps, gt))
    assert exact.summary()["scale_drift"] == pytest.approx(1.0, abs=1e-9)
    # a part whose truth stands still has no scale
    still = np.zeros((8, 3))
    assert np.isnan(segment_scales(still + 1.0, still, segments=2)).all()
    assert trajectory_extent(np.array([[0.0, 0, 0], [2.0, 0, 0]])) == pytest.approx(1.0)


def test_known_noise_gives_known_rmse():
    """Noise with zero mean and orthogonal to the centred positions leaves the optimal Sim(3)
    the inverse of the applied one, so the residual is exactly the noise."""
    rng = np.random.default_rng(1)
    clean = _trajectory(300, rng)
    centred = clean[:, :3] - clean[:, :3].mean(0)
    basis = np.concatenate([np.ones((300, 1)), centred], axis=1)  # (N, 4)
    noise = 0.05 * rng.standard_normal((300, 3))
    noise -= basis @ np.linalg.lstsq(basis, noise, rcond=None)[0]  # project out mean and span(positions)
    gt = clean.copy()
    gt[:, :3] += noise
    est = _sim3(clean, 2.5, [-0.4, 0.9, 0.1], [1.0, 2.0, 3.0])
    stamps = np.arange(300, dtype=np.float64)
    result = ate(to_evo_trajectory(stamps, est), to_evo_trajectory(stamps, gt))
    expected = np.sqrt((noise ** 2).sum(1).mean())
    assert expected > 0.04
    assert result.rmse == pytest.approx(expected, rel=1e-9)
    assert result.scale == pytest.approx(1 / 2.5, rel=1e-9)


def test_matches_independent_umeyama_with_timestamp_association():
    """GT at 200 Hz, estimate at 20 Hz on the same clock with jitter: evo picks the nearest GT pose."""
    rng = np.random.default_rng(2)
    gt = _trajectory(2000, rng)
    gt_stamps = 1403636579.0 + np.arange(2000) * 0.005
    idx = np.arange(3, 2000, 10)
    est = _sim3(gt[idx], 0.8, [0.1, 0.2, 0.3], [1, 1, 1])
    est[:, :3] += 0.02 * rng.standard_normal((len(idx), 3))
    est_stamps = gt_stamps[idx] + rng.uniform(-0.002, 0.002, len(idx))
    result = ate(to_evo_trajectory(est_stamps, est), to_evo_trajectory(gt_stamps, gt), max_diff=0.01)
    assert result.num_matched == len(idx)
    assert result.rmse == pytest.approx(_umeyama_rmse(est[:, :3], gt[idx, :3]), rel=1e-9)
    np.testing.assert_allclose(result.reference_positions, gt[idx, :3])


def _evo_cli_rmse(ref: Path, est: Path, tmp_path: Path, max_diff: float) -> float:
    assert EVO_APE.is_file(), f"evo_ape not found beside {sys.executable} (pip install evo)"
    out = tmp_path / "evo_result.zip"
    cmd = evo_command(ref, est, max_diff).split()
    subprocess.run([str(EVO_APE)] + cmd[1:] + ["--save_results", str(out), "--no_warnings"], check=True,
                   capture_output=True, text=True, timeout=120)
    with zipfile.ZipFile(out) as zf:
        return float(json.loads(zf.read("stats.json"))["rmse"])


@pytest.mark.parametrize("case", ["index", "subsampled", "jitter"])
def test_equals_evo_command_line(tmp_path, case):
    rng = np.random.default_rng(3)
    full = _trajectory(400, rng)
    full_stamps = 100.0 + np.arange(400) * 0.1
    gt, gt_stamps = full, full_stamps
    if case == "index":  # TartanAir: same timestamps on both
        est, est_stamps = full, full_stamps.copy()
    elif case == "subsampled":  # KITTI stride 2
        est, est_stamps = full[::2], full_stamps[::2]
    else:  # the estimate extends past the GT at both ends, with clock jitter
        gt, gt_stamps = full[20:380], full_stamps[20:380]
        est, est_stamps = full, full_stamps + rng.uniform(-0.004, 0.004, 400)
    est = _sim3(est, 3.0, [0.5, 0.1, -0.2], [0, 5, 0])
    est[:, :3] += 0.3 * rng.standard_normal((len(est), 3))
    ref_file = write_tum(tmp_path / "gt.tum", gt, gt_stamps)
    est_file = write_tum(tmp_path / "est.tum", est, est_stamps)
    ours = ate_from_files(est_file, ref_file, max_diff=0.01)
    cli = _evo_cli_rmse(ref_file, est_file, tmp_path, 0.01)
    assert ours.rmse > 0.05
    assert ours.rmse == pytest.approx(cli, rel=1e-12, abs=1e-12)
    assert ours.num_matched == {"index": 400, "subsampled": 200, "jitter": 360}[case]


def test_failures_are_reported():
    rng = np.random.default_rng(4)
    gt = _trajectory(50, rng)
    stamps = np.arange(50, dtype=np.float64)
    bad = gt.copy()
    bad[10, 0] = np.nan
    with pytest.raises(EvaluationFailure, match="non-finite"):
        ate(to_evo_trajectory(stamps, bad), to_evo_trajectory(stamps, gt))
    with pytest.raises(EvaluationFailure, match="no timestamps in common"):
        ate(to_evo_trajectory(stamps + 1000, gt), to_evo_trajectory(stamps, gt))
    still = np.tile(gt[:1], (50, 1))
    with pytest.raises(EvaluationFailure, match="does not move"):
        ate(to_evo_trajectory(stamps, still), to_evo_trajectory(stamps, gt))
    with pytest.raises(EvaluationFailure, match="only 40 of 50"):
        ate(to_evo_trajectory(stamps, gt), to_evo_trajectory(stamps[:40], gt[:40]), require_all=True)
