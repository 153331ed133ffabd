"""Oracle end to end on every benchmark layout: generated sequence -> reader -> VO (oracle) -> evo ATE.

The oracle's truth (renderer poses and pinhole intrinsics, keyed by image name) comes from the
files the generator writes next to the depth (or, without them, from re-planning the scene its
metadata describes); it never passes through the reader under test, so the ATE is near zero only when the
reader's frame timestamps, ground-truth timestamps and frame, and calibration all agree with the
renderer. Each layout also gets a deliberately wrong variant that must fail.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from autoloop.data.synthetic.config import SyntheticConfig
from autoloop.data.synthetic.writer import generate_sequence, plan_scene
from autoloop.eval import EvalConfig, main as eval_main
from autoloop.data.synthetic.truth import INTRINSICS_FILE, POSES_FILE, truth_folder

LAYOUTS = ("kitti", "euroc", "tum", "icl-nuim", "tartanair")
# (frames rendered, metres per frame): 60 tracked frames moving 0.2 m each after the protocol's stride
# (KITTI, EuRoC and ICL-NUIM take every 2nd frame); at that motion DPVO's initialisation probe
# (2 px at 1/4 resolution) skips no frame
MOTION = {"kitti": (120, 0.1), "euroc": (120, 0.1), "tum": (60, 0.2), "icl-nuim": (120, 0.1), "tartanair": (60, 0.2)}
# the benchmarks' own image sizes: the readers' configured calibrations apply unchanged, and the
# motion probe of DPVO's initialisation (2 px at 1/4 resolution) skips no frame at this speed
SIZES = {"kitti": (1241, 376), "euroc": (752, 480), "tum": (640, 480), "icl-nuim": (640, 480), "tartanair": (640, 480)}
IMAGE_FOLDERS = {"kitti": "image_2", "euroc": "mav0/cam0/data", "tum": "rgb", "icl-nuim": "rgb",
                 "tartanair": "image_left"}
#: a broken reader must at least triple the oracle's ATE (the synthetic room is a few metres across,
#: so a camera-to-body offset of 6 cm, EuRoC's, is a small but clear signal)
FACTOR = 3.0
VO_OVERRIDES = ["patches_per_frame=24"]  # the oracle is exact: few patches suffice, and they keep the test fast


def _numeric_key(path: Path):
    match = re.match(r"[0-9]+(\.[0-9]+)?", path.stem)
    return float(match.group(0)) if match else path.stem


def _config(layout: str) -> SyntheticConfig:
    width, height = SIZES[layout]
    frames, speed = MOTION[layout]
    return SyntheticConfig(layout=layout, frames=frames, width=width, height=height, world="room", path="loop",
                           seed=3, laps=1, speed=speed)


def _generate(root: Path, layout: str) -> tuple[Path, str, float]:
    frames, _ = MOTION[layout]
    cfg = _config(layout)
    folder = generate_sequence(root, cfg, 0)
    scene = plan_scene(cfg, 0)
    images = sorted((folder / IMAGE_FOLDERS[layout]).glob("*.png"), key=_numeric_key)
    assert len(images) == frames
    side = truth_folder(folder, "depth_autoloop")
    assert (side / POSES_FILE).is_file() and (side / INTRINSICS_FILE).is_file()  # the generator wrote its truth
    positions = scene.camera_to_world[:, :3]
    extent = float(np.sqrt(((positions - positions.mean(0)) ** 2).sum(1).mean()))
    name = folder.name
    return folder, name, extent


@pytest.fixture(scope="module")
def layouts(tmp_path_factory):
    out = {}
    for layout in LAYOUTS:
        root = tmp_path_factory.mktemp(layout.replace("-", "_"))
        folder, name, extent = _generate(root, layout)
        out[layout] = (root, folder, name, extent)
    return out


def _evaluate(layout, root, name, out, **kwargs):
    cfg = EvalConfig(dataset=layout, root=root, out=out, sequences=[name], trials=1, oracle=True,
                     vo_overrides=VO_OVERRIDES, progress=False, plots=kwargs.pop("plots", False), **kwargs)
    run = eval_main(cfg)
    (seq,) = run.sequences
    return seq


def _rescore_with(layout, root, name, good_out: Path, bad_out: Path, **kwargs):
    """Score the oracle trajectory already estimated against a (deliberately broken) reader's ground truth:
    the trajectory file is copied without its record, so the evaluation only rescores it."""
    src = good_out / name.replace("/", "__") / "trial_00.tum"
    dst = bad_out / name.replace("/", "__") / "trial_00.tum"
    dst.parent.mkdir(parents=True)
    shutil.copy(src, dst)
    return _evaluate(layout, root, name, bad_out, **kwargs)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_oracle_gives_near_zero_ate(layouts, layout, tmp_path):
    root, folder, name, extent = layouts[layout]
    seq = _evaluate(layout, root, name, tmp_path / "run", plots=True)
    assert seq.status == "ok", seq.reason
    (trial,) = seq.trials
    assert trial.ate_stats["num_matched"] == trial.frames  # every estimated pose found its ground truth
    assert trial.ate < 0.005 * extent, (layout, trial.ate, extent)
    assert (tmp_path / "run" / "results.md").is_file() and (tmp_path / "run" / seq.plot).is_file()
    # the recorded ATE is what evo's command line prints for the files the run wrote
    assert _evo_cli(tmp_path / "run", seq.evo_command) == pytest.approx(trial.ate, rel=1e-9)
    layouts[layout] = layouts[layout] + (tmp_path / "run",)


def _evo_cli(run_dir: Path, command: str) -> float:
    """Run the run's own ``evo_ape ...`` command (in the run folder) and read its RMSE."""
    evo_ape = Path(sys.executable).with_name("evo_ape")
    assert evo_ape.is_file(), f"evo_ape not found beside {sys.executable}"
    args = command.split()
    assert args[:2] == ["evo_ape", "tum"] and "-as" in args
    subprocess.run([str(evo_ape)] + args[1:] + ["--save_results", "ape.zip", "--no_warnings"], cwd=run_dir,
                   check=True, capture_output=True, timeout=120)
    with zipfile.ZipFile(run_dir / "ape.zip") as zf:
        return float(json.loads(zf.read("stats.json"))["rmse"])


def test_truth_files_and_generator_metadata_agree(layouts, tmp_path):
    """Both sources of the renderer truth give the same poses and intrinsics for every frame, and
    the files hold the scene the generator planned."""
    from autoloop.data.benchmarks import get_dataset
    from autoloop.inference.sequence_oracle import oracle_truth

    root, folder, name, extent = layouts["tum"][:4]
    seq = get_dataset("tum", root).sequence(name)
    indices = list(range(0, len(seq), 7))
    from_files = oracle_truth(seq, indices, 0.01)
    assert "renderer truth in" in from_files.source
    side = truth_folder(folder, "depth_autoloop")
    for f in (POSES_FILE, INTRINSICS_FILE):
        shutil.move(side / f, tmp_path / f)
    try:
        from_meta = oracle_truth(seq, indices, 0.01)
    finally:
        for f in (POSES_FILE, INTRINSICS_FILE):
            shutil.move(tmp_path / f, side / f)
    assert "re-planned" in from_meta.source
    np.testing.assert_allclose(from_files.camera_to_world, from_meta.camera_to_world, rtol=0, atol=1e-9)
    np.testing.assert_allclose(from_files.intrinsics, from_meta.intrinsics, rtol=0, atol=1e-9)
    scene = plan_scene(_config("tum"), 0)
    np.testing.assert_allclose(from_meta.camera_to_world, scene.camera_to_world[indices], rtol=0, atol=1e-12)
    np.testing.assert_allclose(from_meta.intrinsics, np.array(scene.intrinsics) - [0, 0, 16, 8])  # TUM crop


def _good_run(layouts, layout):
    entry = layouts[layout]
    if len(entry) < 5:
        pytest.fail(f"test_oracle_gives_near_zero_ate[{layout}] must run first (it produces the trajectory)")
    return entry


def test_euroc_without_camera_extrinsics_fails(layouts, tmp_path):
    """GT left in the body (IMU) frame: an identity T_BS in sensor.yaml."""
    root, folder, name, extent, good = _good_run(layouts, "euroc")
    sensor = folder / "mav0" / "cam0" / "sensor.yaml"
    original = sensor.read_text()
    try:
        text = re.sub(r"(T_BS:.*?data:\s*)\[[^\]]*\]", r"\g<1>[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, "
                      r"0.0, 0.0, 0.0, 0.0, 1.0]", original, flags=re.S)
        assert text != original
        sensor.write_text(text)
        seq = _rescore_with("euroc", root, name, good, tmp_path / "bad")
    finally:
        sensor.write_text(original)
    assert seq.status == "ok"
    assert seq.median_ate > FACTOR * _ate_of(good, name)


def _ate_of(run_dir: Path, name: str) -> float:
    return json.loads((run_dir / name.replace("/", "__") / "trial_00.json").read_text())["ate"]


def test_tum_clock_offset_fails(layouts, tmp_path):
    """Ground-truth timestamps 0.5 s late: association pairs frames with the wrong poses."""
    root, folder, name, extent, good = _good_run(layouts, "tum")
    gt = folder / "groundtruth.txt"
    original = gt.read_text()
    try:
        lines = [ln if ln.startswith("#") or not ln.strip() else
                 f"{float(ln.split()[0]) + 0.5:.4f} " + " ".join(ln.split()[1:]) for ln in original.splitlines()]
        gt.write_text("\n".join(lines) + "\n")
        seq = _rescore_with("tum", root, name, good, tmp_path / "bad")
    finally:
        gt.write_text(original)
    assert seq.status == "ok"
    assert seq.median_ate > FACTOR * _ate_of(good, name)


def test_kitti_cam0_ground_truth_frame_fails(layouts, tmp_path):
    """poses/NN.txt as published (cam0), not moved to the image_2 camera that is read."""
    root, folder, name, extent, good = _good_run(layouts, "kitti")
    seq = _rescore_with("kitti", root, name, good, tmp_path / "bad", dataset_overrides=["ground_truth_frame=cam0"])
    # the convention guard sees that the other setting fits far better, and says which
    assert seq.status == "failed" and "with ground_truth_frame=camera trial 0 aligns" in seq.reason, seq.reason
    assert "--dataset-set ground_truth_frame=camera" in seq.reason
    seq = _rescore_with("kitti", root, name, good, tmp_path / "unguarded",
                        dataset_overrides=["ground_truth_frame=cam0", "convention_check=false"])
    assert seq.status == "ok"
    assert seq.median_ate > FACTOR * _ate_of(good, name)


def test_icl_nuim_without_y_flip_fails(layouts, tmp_path):
    """The freiburg files' y-up camera taken as the project's y-down camera."""
    root, folder, name, extent, good = _good_run(layouts, "icl-nuim")
    seq = _rescore_with("icl-nuim", root, name, good, tmp_path / "bad", dataset_overrides=["ground_truth_flip_y=false"])
    assert seq.status == "failed" and "with ground_truth_flip_y=True trial 0 aligns" in seq.reason, seq.reason
    assert "--dataset-set ground_truth_flip_y=true" in seq.reason
    seq = _rescore_with("icl-nuim", root, name, good, tmp_path / "unguarded",
                        dataset_overrides=["ground_truth_flip_y=false", "convention_check=false"])
    assert seq.status == "ok"
    assert seq.median_ate > FACTOR * _ate_of(good, name)


def test_tartanair_wrong_calibration_fails(layouts, tmp_path):
    """A focal length 15 % off: VO's geometry no longer matches how the pixels truly move."""
    root, folder, name, extent, good = _good_run(layouts, "tartanair")
    calib = folder / "autoloop_calibration.txt"
    try:
        calib.write_text("368.0 368.0 320.0 240.0\n")
        seq = _evaluate("tartanair", root, name, tmp_path / "bad")
    finally:
        calib.unlink()
    assert seq.status != "ok" or seq.median_ate > FACTOR * _ate_of(good, name)


def test_convention_guard_names_euroc_body_frame(layouts, tmp_path):
    """EuRoC's IMU path taken as the camera's: the guard scores trial 0 the other way too and
    fails the sequence, naming the right value."""
    root, folder, name, extent, good = _good_run(layouts, "euroc")
    seq = _rescore_with("euroc", root, name, good, tmp_path / "bad", dataset_overrides=["ground_truth_frame=body"])
    assert seq.status == "failed", seq.reason
    assert "with ground_truth_frame=camera trial 0 aligns" in seq.reason
    assert "--dataset-set ground_truth_frame=camera" in seq.reason


def test_tartanair_axes_need_no_guard():
    """TartanAir's NED -> camera reorder is a proper rotation of world and body: the rows read
    either way give the same Sim(3)-aligned ATE for the same estimate."""
    from autoloop.data.trajectory_io import ned_to_camera_frame
    from autoloop.eval.metrics import ate
    from autoloop.inference.trajectory import Trajectory

    est = Trajectory.from_rows(np.arange(40.0), ned_to_camera_frame(_random_walk(40)))
    ned = Trajectory.from_rows(np.arange(40.0), _random_walk(40, seed=1))
    cam = Trajectory.from_rows(np.arange(40.0), ned_to_camera_frame(_random_walk(40, seed=1)))
    assert ate(est.to_evo(), ned.to_evo()).rmse == pytest.approx(ate(est.to_evo(), cam.to_evo()).rmse, rel=1e-6)


def _random_walk(n, seed=0):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    positions = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    quats = Rotation.from_rotvec(rng.normal(scale=0.3, size=(n, 3))).as_quat()
    return np.concatenate([positions, quats], axis=1)
