"""What the generator writes: TartanAir layout, poses the reader gives back, determinism, atomic
and resumable writes, the CLI and the YAML config."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import matplotlib.image
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.testing import load_module
from autoloop.config import ConfigError, load_config
from autoloop.data.synthetic import SyntheticConfig, generate, generate_sequence, plan_scene
from autoloop.data.synthetic import writer as writer_module
from autoloop.data.tartanair import TartanAirSequence, find_sequences
from autoloop.data.trajectory_io import DatasetError

REPO = Path(__file__).resolve().parents[2]
P_NED_TO_CAM = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
SMALL = SyntheticConfig(frames=5, width=48, height=36, world="room", path="loop", seed=3)


def _files(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_layout_and_read_back(tmp_path):
    cfg = SyntheticConfig(frames=6, width=64, height=48, world="street", path="revisit", seed=4)
    folder = generate_sequence(tmp_path, cfg, 0)
    assert folder == tmp_path / "street_revisit_000"
    names = sorted(p.name for p in (folder / "image_left").iterdir())
    assert names == [f"{i:06d}_left.png" for i in range(6)]
    assert sorted(p.name for p in (folder / "depth_left").iterdir()) == [f"{i:06d}_left_depth.npy" for i in range(6)]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folders left

    truth = plan_scene(cfg, 0).camera_to_world  # the poses that were rendered
    seq = TartanAirSequence(folder)
    assert len(seq) == 6 and seq.image_size == (64, 48)
    assert seq.intrinsics == pytest.approx((32.0, 32.0, 32.0, 24.0))
    np.testing.assert_allclose(seq.camera_to_world_np, truth, atol=1e-12)

    # pose_left.txt holds NED rows: t_ned = P^T t_cam, R_ned = P^T R_cam P (written out independently)
    rows = np.loadtxt(folder / "pose_left.txt")
    assert rows.shape == (6, 7)
    np.testing.assert_allclose(rows[:, :3], truth[:, :3] @ P_NED_TO_CAM, atol=1e-12)
    r_ned = P_NED_TO_CAM.T @ Rotation.from_quat(truth[:, 3:]).as_matrix() @ P_NED_TO_CAM
    np.testing.assert_allclose(Rotation.from_quat(rows[:, 3:]).as_matrix(), r_ned, atol=1e-12)

    depth = np.load(folder / "depth_left" / "000000_left_depth.npy")
    assert depth.dtype == np.float32 and depth.shape == (48, 64)


def test_png_holds_rgb_of_the_rendered_bgr(tmp_path):
    folder = generate_sequence(tmp_path, SMALL, 0)
    scene = plan_scene(SMALL, 0)
    bgr, depth = scene.renderer().render(scene.camera_to_world[2])
    path = folder / "image_left" / "000002_left.png"
    np.testing.assert_array_equal(cv2.imread(str(path)), bgr)
    rgb = matplotlib.image.imread(str(path))  # independent decoder, RGB order, floats in [0, 1]
    np.testing.assert_allclose(rgb * 255.0, bgr[..., ::-1].astype(np.float64), atol=1e-3)
    np.testing.assert_array_equal(np.load(folder / "depth_left" / "000002_left_depth.npy"), depth)


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    cfg = SyntheticConfig(frames=3, width=48, height=36, world="mixed", path="mixed", num_sequences=2, seed=9)
    first = generate(tmp_path / "a", cfg)
    second = generate(tmp_path / "b", cfg)
    assert [p.name for p in first] == ["room_loop_000", "street_figure8_001"]
    for a, b in zip(first, second):
        fa, fb = _files(a), _files(b)
        assert fa.keys() == fb.keys() and all(fa[k] == fb[k] for k in fa), f"{a.name} differs between runs"
    other = generate(tmp_path / "c", SyntheticConfig(**{**cfg.__dict__, "seed": 10}))
    assert _files(other[0])["image_left/000000_left.png"] != _files(first[0])["image_left/000000_left.png"]
    assert find_sequences(tmp_path / "a") == first


def test_resume_skips_and_config_change_is_refused(tmp_path):
    folder = generate_sequence(tmp_path, SMALL, 0)
    stamp = (folder / "pose_left.txt").stat().st_mtime_ns
    assert generate_sequence(tmp_path, SMALL, 0) == folder
    assert (folder / "pose_left.txt").stat().st_mtime_ns == stamp  # skipped, not rewritten
    changed = SyntheticConfig(**{**SMALL.__dict__, "frames": 4})
    with pytest.raises(DatasetError, match="exists but was not made with this config"):
        generate_sequence(tmp_path, changed, 0)
    replaced = generate_sequence(tmp_path, SyntheticConfig(**{**changed.__dict__, "overwrite": True}), 0)
    assert len(TartanAirSequence(replaced)) == 4


def test_failure_leaves_no_partial_sequence(tmp_path, monkeypatch):
    real_render = writer_module.Renderer.render
    calls = {"n": 0}

    def failing_render(self, pose):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # as if the user pressed Ctrl-C mid-sequence
        return real_render(self, pose)

    monkeypatch.setattr(writer_module.Renderer, "render", failing_render)
    with pytest.raises(KeyboardInterrupt):
        generate_sequence(tmp_path, SMALL, 0)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(writer_module.Renderer, "render", real_render)
    assert len(TartanAirSequence(generate_sequence(tmp_path, SMALL, 0))) == 5


def test_sift_matches_are_geometrically_correct(tmp_path):
    cfg = SyntheticConfig(frames=4, width=256, height=192, world="room", path="loop", seed=6)
    seq = TartanAirSequence(generate_sequence(tmp_path, cfg, 0))
    sift = cv2.SIFT_create()
    grey = [cv2.cvtColor(seq.load_image(k), cv2.COLOR_BGR2GRAY) for k in (0, 3)]
    (k0, d0), (k1, d1) = (sift.detectAndCompute(g, None) for g in grey)
    assert len(k0) > 150 and len(k1) > 150
    matches = [m for m, n in cv2.BFMatcher().knnMatch(d0, d1, k=2) if m.distance < 0.8 * n.distance]
    assert len(matches) > 60
    fx, fy, cx, cy = seq.intrinsics
    poses, depth = seq.camera_to_world_np, seq.load_depth(0)
    rot0, rot3 = (Rotation.from_quat(poses[k, 3:]).as_matrix() for k in (0, 3))
    errors = []
    for m in matches:
        u, v = k0[m.queryIdx].pt
        z = depth[int(round(v)), int(round(u))]
        world = rot0 @ np.array([(u - cx) / fx * z, (v - cy) / fy * z, z]) + poses[0, :3]
        cam = rot3.T @ (world - poses[3, :3])
        predicted = np.array([fx * cam[0] / cam[2] + cx, fy * cam[1] / cam[2] + cy])
        errors.append(np.linalg.norm(predicted - np.array(k1[m.trainIdx].pt)))
    assert np.mean(np.array(errors) < 2.0) > 0.8  # the matches agree with the ground-truth geometry


def test_config_file_and_validation(tmp_path):
    cfg = load_config(SyntheticConfig, REPO / "configs" / "synthetic.yaml")
    assert cfg.world == "mixed" and cfg.width == 640
    bad = tmp_path / "bad.yaml"
    bad.write_text("frames: 10\nframez: 3\n")
    with pytest.raises(ConfigError, match="framez"):
        load_config(SyntheticConfig, bad)
    with pytest.raises(ConfigError, match="speed must be in"):
        load_config(SyntheticConfig, None, ["speed=-1"])
    with pytest.raises(ConfigError, match="world"):
        load_config(SyntheticConfig, None, ["world=forest"])


def _run_cli(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, str(REPO / "scripts" / "make_synthetic.py"), *args],
                          capture_output=True, text=True, env=env, timeout=300)


def test_cli(tmp_path, shared_dir):
    kitti = shared_dir / "data/trajectories/kitti/00/00.txt"
    done = _run_cli("--out", str(tmp_path), "--frames", "3", "--width", "40", "--height", "30", "--world", "street",
                    "--trajectory", str(kitti), "--trajectory-format", "kitti", "--trajectory-stride", "20",
                    "--no-progress")
    assert done.returncode == 0, done.stderr
    folder = tmp_path / "street_trajectory_000"
    assert done.stdout.strip().splitlines()[-1] == str(folder)
    assert len(TartanAirSequence(folder)) == 3


def test_cli_bad_arguments(tmp_path, capsys):
    script = load_module(REPO / "scripts" / "make_synthetic.py")
    assert script.main(["--out", str(tmp_path / "x"), "--frames", "3", "--world", "forest"]) == 2
    assert "key 'world': expected one of" in capsys.readouterr().err
    assert script.main(["--out", str(tmp_path / "y"), "--trajectory", str(tmp_path / "none.txt"),
                        "--trajectory-format", "tum", "--frames", "2", "--width", "32", "--height", "24"]) == 2
    assert "none.txt: trajectory file not found" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
