"""Synthetic sequences in each benchmark's own layout, read back by the benchmark readers: the
rendered poses at the rendered timestamps, the calibration, undistortion against a pinhole
render, depth, and the on-disk conventions (EuRoC body frame, KITTI cam0, ICL-NUIM y-up)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from autoloop.config import ConfigError, load_config
from autoloop.data.benchmarks import get_dataset
from autoloop.data.synthetic import SyntheticConfig, generate_sequence, plan_scene
from autoloop.data.synthetic.layouts import LAYOUTS, NATIVE_CAMERAS, layout_calibration
from autoloop.data.synthetic.render import Renderer

REPO = Path(__file__).resolve().parents[2]
# small renders with each benchmark's aspect ratio (KITTI 1241x376 / 5, EuRoC 752x480 / 4, others 640x480 / 4)
SIZES = {"tartanair": (64, 48), "kitti": (248, 75), "euroc": (188, 120), "tum": (160, 120), "icl-nuim": (160, 120)}
FRAMES = 5
# timestamps (s) the readers must give, written out independently of the generator
EXPECTED_TIMES = {
    "tartanair": np.arange(FRAMES, dtype=float),
    "kitti": np.array([0.0, 0.103642, 0.207284, 0.310926, 0.414568]),
    "euroc": 1403636579.763555584 + 0.05 * np.arange(FRAMES),
    "tum": np.round(1305031102.1753 + np.arange(FRAMES) / 30.0, 4),
    "icl-nuim": np.arange(FRAMES) / 30.0,
}


def _config(layout: str, **changes) -> SyntheticConfig:
    width, height = SIZES[layout]
    return SyntheticConfig(**{"frames": FRAMES, "width": width, "height": height, "world": "room", "path": "loop",
                              "seed": 5, "layout": layout, **changes})


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """Every layout written once: layout -> (root, cfg)."""
    base = tmp_path_factory.mktemp("layouts")
    out = {}
    for layout in LAYOUTS:
        cfg = _config(layout)
        generate_sequence(base / layout, cfg, 0)
        out[layout] = (base / layout, cfg)
    return out


def _rotation_error_deg(a, b):
    return np.degrees((Rotation.from_quat(a).inv() * Rotation.from_quat(b)).magnitude())


@pytest.mark.parametrize("layout", LAYOUTS)
def test_read_back_gives_rendered_poses_at_rendered_times(generated, layout):
    root, cfg = generated[layout]
    ds = get_dataset(layout, root)  # the default configs/eval/<layout>.yaml
    (name,) = ds.sequence_names()
    seq = ds.sequence(name)
    frames = seq.frames(stride=1)
    times = np.array([t for t, _ in frames])
    np.testing.assert_allclose(times, EXPECTED_TIMES[layout], rtol=0, atol=1e-6)
    rendered = plan_scene(cfg, 0).camera_to_world
    stamps, camera_to_world = seq.ground_truth()
    poses = camera_to_world.data.numpy()
    matched = np.abs(stamps[:, None] - times[None]).argmin(0)
    np.testing.assert_array_equal(stamps[matched], times)  # same timestamps exactly (same text)
    np.testing.assert_allclose(poses[matched, :3], rendered[:, :3], atol=1e-9)
    assert _rotation_error_deg(poses[matched, 3:], rendered[:, 3:]).max() < 1e-6
    if layout == "euroc":  # 200 Hz ground truth between the 20 Hz frames
        assert len(stamps) == 10 * (FRAMES - 1) + 1
        np.testing.assert_allclose(np.diff(stamps), 0.005, atol=1e-6)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_calibration_round_trip_and_depth(generated, layout):
    root, cfg = generated[layout]
    ds = get_dataset(layout, root)
    seq = ds.sequence(ds.sequence_names()[0])
    (w0, h0), k0, d0 = NATIVE_CAMERAS[layout]
    width, height = SIZES[layout]
    sx, sy = width / w0, height / h0
    np.testing.assert_allclose(seq.calibration.intrinsics, [k0[0] * sx, k0[1] * sy, k0[2] * sx, k0[3] * sy],
                               rtol=1e-12)
    if d0 is None:
        assert not seq.calibration.has_distortion
    else:
        np.testing.assert_array_equal(seq.calibration.distortion, d0)
    assert seq.image_size_hw == (height, width)
    scene = plan_scene(cfg, 0)
    pinhole = Renderer(scene.world, scene.faces, scene.atlas, width, height, scene.intrinsics)
    image, depth = pinhole.render(scene.camera_to_world[3])
    depth_read = seq.depth(3)
    np.testing.assert_array_equal(depth_read, seq.preprocessor.crop_array(depth))
    assert depth_read.shape == seq.preprocessor.output_size_hw and depth_read.dtype == np.float32
    # the renderer's truth beside the depth, keyed by image name (what the oracle reads)
    truth_dir = seq.path / ("depth_autoloop" if layout != "tartanair" else "")
    lines = [line.split() for line in (truth_dir / "oracle_camera_to_world.txt").read_text().splitlines()
             if not line.startswith("#")]
    assert [parts[0] for parts in lines] == [p.stem for p in seq.image_paths]
    np.testing.assert_allclose(np.array([[float(v) for v in parts[1:]] for parts in lines]), scene.camera_to_world,
                               atol=1e-15)
    np.testing.assert_allclose(np.loadtxt(truth_dir / "oracle_intrinsics.txt"), seq.calibration.intrinsics, rtol=1e-12)
    loaded = seq.load_image(3)
    assert loaded.shape == (*seq.preprocessor.output_size_hw, 3) and loaded.dtype == np.uint8
    if d0 is None and layout != "euroc":  # no lens: the file holds the pinhole render exactly
        np.testing.assert_array_equal(loaded, seq.preprocessor.crop_array(image))


@pytest.mark.parametrize("layout", ["euroc", "tum"])
def test_undistorted_images_match_a_pinhole_render(generated, layout):
    root, cfg = generated[layout]
    ds = get_dataset(layout, root)
    seq = ds.sequence(ds.sequence_names()[0])
    scene = plan_scene(cfg, 0)
    width, height = SIZES[layout]
    pinhole = Renderer(scene.world, scene.faces, scene.atlas, width, height, scene.intrinsics)
    for i in (0, 4):
        reference, _ = pinhole.render(scene.camera_to_world[i])
        if layout == "euroc":  # monochrome camera
            reference = cv2.cvtColor(cv2.cvtColor(reference, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
        reference = seq.preprocessor.crop_array(reference).astype(np.float64)
        undistorted = seq.load_image(i).astype(np.float64)
        raw = seq.preprocessor.crop_array(cv2.imread(str(seq.frames(1)[i][1]), cv2.IMREAD_COLOR)).astype(np.float64)
        h, w = reference.shape[:2]
        inner = (slice(h // 8, h - h // 8), slice(w // 8, w - w // 8))
        error = np.abs(undistorted - reference)[inner].mean()
        error_raw = np.abs(raw - reference)[inner].mean()
        assert error < 3.0, f"{layout} frame {i}: undistorted image differs from the pinhole render by {error:.2f}"
        assert error_raw > 3 * error, f"{layout}: the distortion is too weak to test ({error_raw:.2f} vs {error:.2f})"


def test_on_disk_conventions(generated):
    """The files themselves hold each benchmark's frame, not the rendered camera."""
    # EuRoC: body poses, T_W_B = T_W_C T_BS^-1, with a non-identity T_BS in sensor.yaml
    root, cfg = generated["euroc"]
    rendered = plan_scene(cfg, 0).camera_to_world
    sensor = yaml.safe_load((root / "MH_01_easy/mav0/cam0/sensor.yaml").read_text().split("\n", 1)[1])
    t_bs = np.asarray(sensor["T_BS"]["data"]).reshape(4, 4)
    assert np.abs(t_bs - np.eye(4)).max() > 0.5
    csv = np.loadtxt(root / "MH_01_easy/mav0/state_groundtruth_estimate0/data.csv", delimiter=",", comments="#")
    assert csv.shape[1] == 17
    frame_rows = csv[::10]
    camera = np.tile(np.eye(4), (FRAMES, 1, 1))
    camera[:, :3, :3] = Rotation.from_quat(rendered[:, 3:]).as_matrix()
    camera[:, :3, 3] = rendered[:, :3]
    body = camera @ np.linalg.inv(t_bs)
    np.testing.assert_allclose(frame_rows[:, 1:4], body[:, :3, 3], atol=1e-9)
    wxyz = frame_rows[:, 4:8]
    assert _rotation_error_deg(wxyz[:, [1, 2, 3, 0]], Rotation.from_matrix(body[:, :3, :3]).as_quat()).max() < 1e-6
    # KITTI: poses/00.txt is cam0, the rendered image_2 camera sits -t2 from it (about 6 cm)
    root, cfg = generated["kitti"]
    rendered = plan_scene(cfg, 0).camera_to_world
    cam0 = np.loadtxt(root / "poses" / "00.txt").reshape(-1, 3, 4)
    p2 = np.loadtxt(root / "sequences/00/calib.txt", usecols=range(1, 13))[2].reshape(3, 4)
    t2 = np.linalg.solve(p2[:, :3], p2[:, 3])
    np.testing.assert_allclose(cam0[:, :, 3] - cam0[:, :, :3] @ t2, rendered[:, :3], atol=1e-9)
    assert np.linalg.norm(cam0[:, :, 3] - rendered[:, :3], axis=1).min() > 0.05
    # ICL-NUIM: the file keeps a y-up camera in a y-flipped world (F C F)
    root, cfg = generated["icl-nuim"]
    rendered = plan_scene(cfg, 0).camera_to_world
    stored = np.loadtxt(root / "living_room_traj0_frei_png" / "livingRoom0.gt.freiburg")
    np.testing.assert_array_equal(stored[:, 0], np.arange(FRAMES))
    np.testing.assert_allclose(stored[:, 1:4], rendered[:, :3] * [1, -1, 1], atol=1e-9)
    flip = np.diag([1.0, -1.0, 1.0])
    expected = flip @ Rotation.from_quat(rendered[:, 3:]).as_matrix() @ flip
    assert np.degrees((Rotation.from_quat(stored[:, 4:]).inv() * Rotation.from_matrix(expected)).magnitude()).max() < 1e-6
    # TUM: 4-decimal GT times, 6-decimal image names
    root, _ = generated["tum"]
    lines = (root / "rgbd_dataset_freiburg1_xyz" / "groundtruth.txt").read_text().splitlines()
    assert lines[2] == "# timestamp tx ty tz qx qy qz qw" and lines[3].split()[0] == "1305031102.1753"
    assert (root / "rgbd_dataset_freiburg1_xyz" / "rgb" / "1305031102.175300.png").is_file()


def test_distorted_render_culling_is_exact(generated):
    """Obstacle rectangles mapped through the lens cull nothing that a brute-force render hits."""
    _, cfg = generated["tum"]
    scene = plan_scene(cfg, 0)
    calib = layout_calibration("tum", *SIZES["tum"])

    class NoCulling(Renderer):
        def _screen_rects(self, rot, origin):
            rects, zmin = super()._screen_rects(rot, origin)
            rects[:] = [0, self.width, 0, self.height]
            return rects, zmin

    args = (scene.world, scene.faces, scene.atlas, *SIZES["tum"], tuple(calib.intrinsics))
    culled, brute = Renderer(*args, distortion=calib.distortion), NoCulling(*args, distortion=calib.distortion)
    for pose in scene.camera_to_world:
        a, da = culled.render(pose)
        b, db = brute.render(pose)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(da, db)


def test_layout_determinism_resume_and_names(tmp_path):
    cfg = _config("euroc", frames=3)
    first = generate_sequence(tmp_path / "a", cfg, 0)
    again = generate_sequence(tmp_path / "a", cfg, 0)  # resumes: same folder, nothing rewritten
    second = generate_sequence(tmp_path / "b", cfg, 0)
    files = lambda root: {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}  # noqa: E731
    assert first == again and files(first) == files(second)
    assert not [p for p in (tmp_path / "a").iterdir() if p.name.startswith(".")]
    named = generate_sequence(tmp_path / "c", _config("kitti", frames=2, sequence_name="07"), 0)
    assert named == tmp_path / "c" / "sequences" / "07" and (tmp_path / "c" / "poses" / "07.txt").is_file()
    with pytest.raises(ValueError, match="sequence_name names one sequence"):
        SyntheticConfig(layout="tum", sequence_name="x", num_sequences=2)
    with pytest.raises(ConfigError, match="layout"):
        load_config(SyntheticConfig, None, ["layout=kitty"])


def test_cli_layout(tmp_path):
    out = tmp_path / "tum"
    result = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "make_synthetic.py"), "--out", str(out), "--layout", "icl-nuim",
         "--frames", "2", "--width", "64", "--height", "48", "--no-progress"],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    seq = get_dataset("icl-nuim", out).sequence("living_room_traj0_frei_png")
    assert len(seq.frames(1)) == 2 and seq.has_depth
    assert sorted(p.name for p in (out / "living_room_traj0_frei_png").iterdir()) == [
        "associations.txt", "autoloop_calibration.txt", "depth", "depth_autoloop", "livingRoom0.gt.freiburg", "rgb",
        "synthetic.yaml"]


@pytest.mark.parametrize("layout, source, fmt", [
    ("euroc", "data/benchmarks/euroc/V2_02_medium/data_first1000.csv", "euroc"),
    ("tum", "data/trajectories/tum/fr1_xyz/freiburg1_xyz-groundtruth.txt", "tum"),
])
def test_layouts_along_real_trajectories(fixtures_dir, tmp_path, layout, source, fmt):
    """Rendered along a real trajectory: the read-back camera motion is the real camera's (frame-to-frame
    rotations are unchanged by the fit's rotation, scale and shift). For EuRoC that needs the body
    poses moved to cam0 by T_BS (the body's own relative rotations differ)."""
    stride = 100
    cfg = _config(layout, frames=4, trajectory_file=fixtures_dir / source, trajectory_format=fmt,
                  trajectory_stride=stride)
    root = tmp_path / layout
    generate_sequence(root, cfg, 0)
    ds = get_dataset(layout, root)
    seq = ds.sequence(ds.sequence_names()[0])
    stamps, poses = seq.ground_truth_np()
    times = np.array([t for t, _ in seq.frames(1)])
    read = poses[np.abs(stamps[:, None] - times[None]).argmin(0)]
    if fmt == "euroc":
        rows = np.loadtxt(fixtures_dir / source, delimiter=",", comments="#")[::stride][:4]
        body = Rotation.from_quat(rows[:, [5, 6, 7, 4]])
        sensor = yaml.safe_load((root / "MH_01_easy/mav0/cam0/sensor.yaml").read_text().split("\n", 1)[1])
        t_bs = np.asarray(sensor["T_BS"]["data"]).reshape(4, 4)
        real = body * Rotation.from_matrix(t_bs[:3, :3])
    else:
        rows = np.loadtxt(fixtures_dir / source, comments="#")[::stride][:4]
        body = real = Rotation.from_quat(rows[:, 4:8])
    ours = Rotation.from_quat(read[:, 3:])
    step = lambda r: (r[:-1].inv() * r[1:]).as_matrix()  # noqa: E731
    np.testing.assert_allclose(step(ours), step(real), atol=1e-6)
    if fmt == "euroc":
        assert np.abs(step(body) - step(real)).max() > 1e-3  # T_BS matters for these motions
