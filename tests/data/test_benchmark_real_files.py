"""Benchmark readers on real benchmark files (tests/fixtures/data/benchmarks, provenance in
tests/fixtures/data/README.md): timestamps, calibration and ground-truth frames checked against
the benchmarks' documented values and against independently converted files."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.config import ConfigError
from autoloop.data.benchmarks import DATASETS, get_dataset, load_eval_config
from autoloop.data.benchmarks.euroc import EurocConfig, EurocDataset
from autoloop.data.benchmarks.icl_nuim import IclNuimConfig, IclNuimDataset
from autoloop.data.benchmarks.kitti import KittiConfig, KittiDataset
from autoloop.data.benchmarks.tartanair_eval import TartanAirEvalConfig, TartanAirEvalDataset
from autoloop.data.benchmarks.tum import TumDataset
from autoloop.data.trajectory_io import DatasetError


@pytest.fixture(scope="module")
def bench(fixtures_dir) -> Path:
    return fixtures_dir / "data" / "benchmarks"


def _placeholder_images(paths, size_hw):
    """The first image a real PNG of the benchmark's size, the others empty files (the readers
    only check that listed images exist and read the first for the size)."""
    for i, path in enumerate(paths):
        path.parent.mkdir(parents=True, exist_ok=True)
        if i == 0:
            cv2.imwrite(str(path), np.zeros((*size_hw, 3), np.uint8))
        else:
            path.write_bytes(b"")


def _angle_deg(r_a, r_b):
    return np.degrees(Rotation.from_matrix(np.swapaxes(r_a, -1, -2) @ r_b).magnitude())


# ----------------------------------------------------------------------------------- KITTI


def test_kitti_real_frames_calibration_and_crop(bench):
    ds = KittiDataset(bench / "kitti", KittiConfig(camera="image_0", sequences=["00"]))
    assert ds.sequence_names() == ["00"]
    seq = ds.sequence("00")
    frames = seq.frames(stride=1)
    assert [t for t, _ in frames] == [0.0, 0.1037359]  # times.txt rows 0-1
    assert [p.name for _, p in frames] == ["000000.png", "000001.png"]
    assert len(seq.frames()) == 1  # the config's stride 2
    # row P0 (image_0): elements 0, 5, 2, 6 = the published sequence 00-02 intrinsics
    np.testing.assert_array_equal(seq.calibration.intrinsics, [718.856, 718.856, 607.1928, 185.2157])
    assert seq.calibration.distortion is None
    (t0, image), = list(seq.iter_images())
    assert image.shape == (376, 1240, 3) and image.dtype == np.uint8  # 1241 -> multiple of 4
    raw = cv2.imread(str(frames[0][1]), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(image, raw[:, :1240])
    np.testing.assert_array_equal(seq.intrinsics, [718.856, 718.856, 607.1928, 185.2157])
    stamps, poses = seq.ground_truth_np()
    np.testing.assert_array_equal(stamps, [0.0, 0.1037359])
    rows = np.loadtxt(bench / "kitti" / "poses" / "00.txt").reshape(-1, 3, 4)
    np.testing.assert_allclose(poses[:, :3], rows[:, :, 3], atol=1e-12)  # image_0 is cam0: no offset


def test_kitti_image_2_ground_truth_is_moved_by_the_rectified_baseline(bench, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(bench / "kitti", root)
    (root / "sequences" / "00" / "image_0").rename(root / "sequences" / "00" / "image_2")
    seq = KittiDataset(root, KittiConfig()).sequence("00")
    p2 = np.loadtxt(root / "sequences" / "00" / "calib.txt", usecols=range(1, 13))[2].reshape(3, 4)
    np.testing.assert_array_equal(seq.calibration.intrinsics, [p2[0, 0], p2[1, 1], p2[0, 2], p2[1, 2]])
    t2 = np.linalg.inv(p2[:, :3]) @ p2[:, 3]
    assert 0.05 < t2[0] < 0.07  # image_2 sits about 6 cm left of cam0
    rows = np.loadtxt(root / "poses" / "00.txt").reshape(-1, 3, 4)
    _, poses = seq.ground_truth_np()
    # a point x2 = x0 + t2 in camera 2 is at the origin of camera 2 when x0 = -t2
    np.testing.assert_allclose(poses[:, :3], rows[:, :, 3] - rows[:, :, :3] @ t2, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(poses[:, 3:]).as_matrix(), rows[:, :, :3], atol=1e-6)
    as_published = KittiDataset(root, KittiConfig(ground_truth_frame="cam0")).sequence("00").ground_truth_np()[1]
    np.testing.assert_allclose(as_published[:, :3], rows[:, :, 3], atol=1e-12)


def test_kitti_missing_and_malformed_files_are_named(bench, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(bench / "kitti", root)
    cfg = KittiConfig(camera="image_0")
    (root / "sequences" / "00" / "times.txt").unlink()
    with pytest.raises(DatasetError, match=r"sequences/00/times\.txt: KITTI times\.txt not found"):
        KittiDataset(root, cfg).sequence("00").frames()
    (root / "sequences" / "00" / "times.txt").write_text("0.0\n0.1\n0.2\n")
    with pytest.raises(DatasetError, match=r"3 times for 2 images"):
        KittiDataset(root, cfg).sequence("00").frames()
    (root / "sequences" / "00" / "times.txt").write_text("0.0\n0.1\n")
    (root / "sequences" / "00" / "calib.txt").write_text("P0: 1 2 3\n")
    with pytest.raises(DatasetError, match=r"calib\.txt:1: expected 'NAME: 12 numbers'"):
        KittiDataset(root, cfg).sequence("00").calibration
    (root / "poses" / "00.txt").unlink()
    with pytest.raises(DatasetError, match=r"poses/00\.txt: KITTI ground truth not found"):
        KittiDataset(root, cfg).sequence("00").ground_truth()
    with pytest.raises(DatasetError, match="no kitti sequence '05'"):
        KittiDataset(root, cfg).sequence("05")


# ----------------------------------------------------------------------------------- EuRoC


def _euroc_tree(bench, tmp_path) -> Path:
    seq = tmp_path / "euroc" / "V1_01_easy"
    shutil.copytree(bench / "euroc" / "V1_01_easy", seq)
    names = [line.split(",")[1] for line in (seq / "mav0/cam0/data.csv").read_text().splitlines()[1:]]
    _placeholder_images([seq / "mav0/cam0/data" / n for n in names], (480, 752))
    return seq


def test_euroc_real_frames_and_calibration(bench, tmp_path):
    folder = _euroc_tree(bench, tmp_path)
    ds = EurocDataset(folder.parent, EurocConfig())
    assert ds.sequence_names() == ["V1_01_easy"]
    assert "MH_01_easy" in ds.missing_sequences()
    seq = ds.sequence("V1_01_easy")
    frames = seq.frames(stride=1)
    assert len(frames) == 95 and len(seq.frames()) == 48  # stride 2
    lines = (folder / "mav0/cam0/data.csv").read_text().splitlines()[1:]
    ns = np.array([int(line.split(",")[0]) for line in lines])
    np.testing.assert_allclose([t for t, _ in frames], ns / 1e9, rtol=0, atol=1e-6)
    assert frames[0][1].name == "1403715273262142976.png"
    # sensor.yaml's cam0 values (= DPVO's calib/euroc.txt)
    np.testing.assert_array_equal(seq.calibration.intrinsics, [458.654, 457.296, 367.215, 248.375])
    np.testing.assert_array_equal(seq.calibration.distortion, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
    assert seq.preprocessor.output_size_hw == (480, 752)


def test_euroc_ground_truth_is_the_camera_not_the_body(bench, tmp_path):
    """Body GT (original CSV, V2_02) + cam0 T_BS must reproduce DPVO's independently converted cam0
    file: positions to < 0.1 mm; DPVO's quaternion columns hold world->camera (its R_cw), so our
    camera-to-world rotation must be their transpose."""
    folder = _euroc_tree(bench, tmp_path)
    gt_dir = folder / "mav0/state_groundtruth_estimate0"
    shutil.copy(bench / "euroc/V2_02_medium/data_first1000.csv", gt_dir / "data.csv")
    stamps, poses = EurocDataset(folder.parent, EurocConfig()).sequence("V1_01_easy").ground_truth_np()
    assert len(stamps) == 1000
    np.testing.assert_allclose(np.diff(stamps), 0.005, atol=1e-6)  # 200 Hz, ns -> s
    dpvo = np.loadtxt(bench / "euroc/V2_02_medium/dpvo_cam0_in_range.txt", comments="#")
    nearest = np.abs(stamps[:, None] - dpvo[None, :, 0] / 1e9).argmin(0)
    assert np.abs(stamps[nearest] - dpvo[:, 0] / 1e9).max() < 1e-6
    np.testing.assert_allclose(poses[nearest, :3], dpvo[:, 1:4], atol=1e-4)
    r_cw_dpvo = Rotation.from_quat(dpvo[:, [5, 6, 7, 4]]).as_matrix()
    r_wc = Rotation.from_quat(poses[nearest, 3:]).as_matrix()
    assert _angle_deg(r_wc, np.swapaxes(r_cw_dpvo, 1, 2)).max() < 0.05
    # without the extrinsics the positions would be off by the 6.7 cm lever arm
    body = np.loadtxt(gt_dir / "data.csv", delimiter=",", comments="#")[nearest, 1:4]
    assert np.linalg.norm(body - dpvo[:, 1:4], axis=1).min() > 0.05


def test_euroc_bad_files_are_named(bench, tmp_path):
    folder = _euroc_tree(bench, tmp_path)
    ds = EurocDataset(folder.parent, EurocConfig())
    with pytest.raises(DatasetError, match=r"state_groundtruth_estimate0/data\.csv: EuRoC ground truth not found"):
        ds.sequence("V1_01_easy").ground_truth()
    (folder / "mav0/state_groundtruth_estimate0/data.csv").write_text("#t\n1403715273262142976,1,2,3\n")
    with pytest.raises(DatasetError, match=r"data\.csv:2: expected at least 8 comma-separated values"):
        ds.sequence("V1_01_easy").ground_truth()
    csv = folder / "mav0/cam0/data.csv"
    csv.write_text(csv.read_text() + "notanumber,x.png\n")
    with pytest.raises(DatasetError, match=r"cam0/data\.csv:97: timestamp 'notanumber' is not an integer"):
        ds.sequence("V1_01_easy").frames()
    (folder / "mav0/cam0/sensor.yaml").unlink()
    with pytest.raises(DatasetError, match=r"cam0/sensor\.yaml: EuRoC sensor\.yaml not found"):
        ds.sequence("V1_01_easy").calibration


# ----------------------------------------------------------------------------------- TUM


def _tum_tree(bench, fixtures_dir, tmp_path) -> Path:
    seq = tmp_path / "tum" / "rgbd_dataset_freiburg1_xyz"
    seq.mkdir(parents=True)
    shutil.copy(bench / "tum" / "rgb.txt", seq / "rgb.txt")
    shutil.copy(fixtures_dir / "data/trajectories/tum/fr1_xyz/freiburg1_xyz-groundtruth.txt", seq / "groundtruth.txt")
    names = [line.split()[1] for line in (seq / "rgb.txt").read_text().splitlines() if not line.startswith("#")]
    _placeholder_images([seq / n for n in names], (480, 640))
    return seq


def test_tum_real_frames_calibration_and_ground_truth(bench, fixtures_dir, tmp_path):
    folder = _tum_tree(bench, fixtures_dir, tmp_path)
    seq = get_dataset("tum", folder.parent).sequence("rgbd_dataset_freiburg1_xyz")
    frames = seq.frames()
    assert len(frames) == 798
    assert all(f"{t:.6f}" == p.stem for t, p in frames)  # timestamps are the file names
    # every rgb time of the independent ORB-SLAM2 association file is a frame time
    assoc = np.loadtxt(bench / "tum" / "fr1_xyz_associations_orbslam2.txt", usecols=0)
    assert np.abs(np.array([t for t, _ in frames])[:, None] - assoc[None]).min(0).max() < 1e-6
    np.testing.assert_array_equal(seq.calibration.intrinsics, [517.3, 516.5, 318.6, 255.3])
    np.testing.assert_array_equal(seq.calibration.distortion, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
    np.testing.assert_allclose(seq.intrinsics, [517.3, 516.5, 302.6, 247.3])
    assert seq.preprocessor.output_size_hw == (464, 608)
    stamps, camera_to_world = seq.ground_truth()
    reference = np.loadtxt(folder / "groundtruth.txt", comments="#")
    np.testing.assert_array_equal(stamps, reference[:, 0])
    np.testing.assert_allclose(camera_to_world.data.numpy()[:, :3], reference[:, 1:4])
    assert stamps[0] < frames[0][0] - 3.0  # GT starts 3.5 s before the first image (SOURCES.md)


# ----------------------------------------------------------------------------------- ICL-NUIM


def _icl_tree(bench, tmp_path) -> Path:
    seq = tmp_path / "icl" / "traj0_frei_png"
    shutil.copytree(bench / "icl_nuim" / "traj0_frei_png", seq)
    indices = [int(line.split()[2]) for line in (seq / "associations.txt").read_text().splitlines()]
    _placeholder_images([seq / "rgb" / f"{i}.png" for i in indices], (480, 640))
    return seq


def test_icl_nuim_frames_calibration_and_index_timestamps(bench, tmp_path):
    folder = _icl_tree(bench, tmp_path)
    seq = get_dataset("icl-nuim", folder.parent).sequence("traj0_frei_png")
    frames = seq.frames(stride=1)
    assert [p.name for _, p in frames[:3]] == ["1.png", "2.png", "3.png"] and len(frames) == 200
    np.testing.assert_allclose([t for t, _ in frames], np.arange(1, 201) / 30.0)
    np.testing.assert_array_equal(seq.calibration.intrinsics, [481.2, 480.0, 319.5, 239.5])
    stamps, _ = seq.ground_truth_np()
    np.testing.assert_allclose(stamps, np.loadtxt(folder / "traj0.gt.freiburg", usecols=0) / 30.0)
    # without associations.txt: rgb/*.png in numeric order (10.png after 9.png)
    (folder / "associations.txt").unlink()
    names = [p.name for _, p in get_dataset("icl-nuim", folder.parent).sequence("traj0_frei_png").frames(1)]
    assert names[:11] == [f"{i}.png" for i in range(1, 12)]


def test_icl_nuim_freiburg_camera_is_y_up_and_the_reader_flips_it(bench, tmp_path):
    """ICL-NUIM's office kt0 replays the living-room kt0 handheld motion; the POV-Ray render
    commands give that motion with the renderer's y-up camera. The file's frame-to-frame
    motions match them unflipped; the reader's (flip_y) match them with y negated, i.e. in the
    project's y-down camera."""
    folder = _icl_tree(bench, tmp_path)
    pov = np.loadtxt(bench / "icl_nuim" / "lr_kt0_povray_camera_params_first200.txt", comments="#")
    frame_of = {int(k): i for i, k in enumerate(pov[:, 0])}
    r_pov = np.swapaxes(pov[:, 1:10].reshape(-1, 3, 3), 1, 2)  # rows are the camera axes in the world
    t_pov = pov[:, 10:13]

    def relative(stamps, rotations, positions, lag=20):
        index = {int(round(s * 30.0)): i for i, s in enumerate(stamps)}
        out = []
        for k in sorted(index):
            if k + lag in index and k in frame_of and k + lag in frame_of:
                a, b = index[k], index[k + lag]
                pa, pb = frame_of[k], frame_of[k + lag]
                ours = rotations[a].T @ (positions[b] - positions[a])
                theirs = r_pov[pa].T @ (t_pov[pb] - t_pov[pa])
                out.append((ours, theirs))
        return np.array(out)

    flip = np.array([1.0, -1.0, 1.0])
    results = {}
    for flip_y in (False, True):
        cfg = IclNuimConfig(ground_truth_flip_y=flip_y)
        stamps, poses = IclNuimDataset(folder.parent, cfg).sequence("traj0_frei_png").ground_truth_np()
        pairs = relative(stamps, Rotation.from_quat(poses[:, 3:]).as_matrix(), poses[:, :3])
        assert len(pairs) > 100
        results[flip_y] = (np.linalg.norm(pairs[:, 0] - pairs[:, 1], axis=1).mean(),
                           np.linalg.norm(pairs[:, 0] - pairs[:, 1] * flip, axis=1).mean(),
                           np.linalg.norm(pairs[:, 1], axis=1).mean())
    unflipped_same, unflipped_mirrored, step = results[False]
    flipped_same, flipped_mirrored, _ = results[True]
    assert step > 0.03  # the 20-frame motions are several centimetres
    assert unflipped_same < 0.01 < unflipped_mirrored  # the file: y-up camera like POV-Ray
    assert flipped_mirrored < 0.01 < flipped_same  # the reader: y-down camera


# ----------------------------------------------------------------------------------- TartanAir


P_NED_TO_CAM = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def test_tartanair_validation_and_test_layouts(fixtures_dir, tmp_path):
    pose_lines = (fixtures_dir / "data/trajectories/tartanair/office_P000/P000.txt").read_text().splitlines()[:50]
    ned = np.array([[float(v) for v in line.split()] for line in pose_lines])
    cam_t = ned[:, :3] @ P_NED_TO_CAM.T
    cam_r = P_NED_TO_CAM @ Rotation.from_quat(ned[:, 3:]).as_matrix() @ P_NED_TO_CAM.T

    val = tmp_path / "val" / "office" / "office" / "Hard" / "P007"
    _placeholder_images([val / "image_left" / f"{i:06d}_left.png" for i in range(50)], (480, 640))
    (val / "pose_left.txt").write_text("\n".join(pose_lines) + "\n")
    ds = get_dataset("tartanair", tmp_path / "val")
    assert ds.sequence_names() == ["office/office/Hard/P007"]
    seq = ds.sequence("office/office/Hard/P007")
    np.testing.assert_array_equal([t for t, _ in seq.frames()], np.arange(50.0))
    np.testing.assert_array_equal(seq.calibration.intrinsics, [320.0, 320.0, 320.0, 240.0])
    stamps, poses = seq.ground_truth_np()
    np.testing.assert_array_equal(stamps, np.arange(50.0))
    np.testing.assert_allclose(poses[:, :3], cam_t, atol=1e-12)
    assert _angle_deg(Rotation.from_quat(poses[:, 3:]).as_matrix(), cam_r).max() < 1e-6

    mono = tmp_path / "test" / "mono"
    _placeholder_images([mono / "MH003" / f"{i:06d}.png" for i in range(50)], (480, 640))
    (mono / "mono_gt").mkdir()
    (mono / "mono_gt" / "MH003.txt").write_text("\n".join(pose_lines) + "\n")
    test_ds = TartanAirEvalDataset(tmp_path / "test", TartanAirEvalConfig(split="test"))
    assert test_ds.sequence_names() == ["MH003"]
    np.testing.assert_allclose(test_ds.sequence("MH003").ground_truth_np()[1], poses)
    (mono / "mono_gt" / "MH003.txt").write_text("\n".join(pose_lines[:49]) + "\n")
    with pytest.raises(DatasetError, match=r"MH003\.txt: 49 poses for 50 images"):
        test_ds.sequence("MH003").ground_truth()


# ----------------------------------------------------------------------------------- configs


@pytest.mark.parametrize("name", list(DATASETS))
def test_eval_configs_load_and_reject_unknown_keys(name, tmp_path):
    cfg = load_eval_config(name)
    assert isinstance(cfg, DATASETS[name].config_class)
    expected_stride = {"kitti": 2, "euroc": 2, "tum": 1, "icl-nuim": 2, "tartanair": 1}[name]
    assert cfg.stride == expected_stride  # DPVO's evaluation defaults
    with pytest.raises(ConfigError, match="unknown key"):
        load_eval_config(name, overrides=["strde=3"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("stride: two\n")
    with pytest.raises(ConfigError, match="key 'stride': expected an integer"):
        load_eval_config(name, bad)


def test_dataset_root_errors(tmp_path):
    with pytest.raises(DatasetError, match="root is not a folder"):
        get_dataset("euroc", tmp_path / "absent")
    with pytest.raises(DatasetError, match=r"no tum sequence found .*rgb\.txt"):
        get_dataset("tum", tmp_path).sequence_names()
    with pytest.raises(ValueError, match="unknown dataset 'kitty'"):
        get_dataset("kitty", tmp_path)
    with pytest.raises(TypeError, match="needs a TumConfig"):
        TumDataset(tmp_path, KittiConfig())


def test_tartanair_validation_names_match_other_folder_depths(fixtures_dir, tmp_path):
    pose_lines = (fixtures_dir / "data/trajectories/tartanair/office_P000/P000.txt").read_text().splitlines()[:3]
    shallow = tmp_path / "a" / "office" / "Hard" / "P007"  # scene/Difficulty/P### without the doubled scene
    other = tmp_path / "a" / "office" / "Hard" / "P001"  # a trajectory that is not in DPVO's list
    for folder in (shallow, other):
        _placeholder_images([folder / "image_left" / f"{i:06d}_left.png" for i in range(3)], (480, 640))
        (folder / "pose_left.txt").write_text("\n".join(pose_lines) + "\n")
    ds = get_dataset("tartanair", tmp_path / "a")
    assert ds.sequence_names() == ["office/office/Hard/P007"]
    assert ds.sequence("office/office/Hard/P007").path == shallow
    only_other = tmp_path / "b" / "office" / "Hard" / "P001"
    shutil.copytree(other, only_other)
    with pytest.raises(DatasetError, match="no tartanair sequence found"):
        get_dataset("tartanair", tmp_path / "b").sequence_names()  # real-shaped but not in the list: not all


@pytest.mark.parametrize("name, sequence, paper", [
    ("kitti", "05", "05"), ("kitti", "12", None), ("euroc", "MH_01_easy", "MH01"), ("euroc", "V2_03_difficult", "V203"),
    ("tum", "rgbd_dataset_freiburg1_360", "360"), ("icl-nuim", "living_room_traj2_frei_png", "lr-kt2"),
    ("icl-nuim", "traj3_frei_png", "of-kt3"), ("tartanair", "MH004", "MH004"),
    ("tartanair", "office/office/Hard/P007", None),
])
def test_paper_row_names(name, sequence, paper, tmp_path):
    assert DATASETS[name](tmp_path, load_eval_config(name)).paper_name(sequence) == paper


def test_euroc_sensor_resolution_must_match_the_images(bench, tmp_path):
    folder = _euroc_tree(bench, tmp_path)
    first = folder / "mav0/cam0/data/1403715273262142976.png"
    cv2.imwrite(str(first), np.zeros((240, 376, 3), np.uint8))  # half-size images with the full-size calibration
    with pytest.raises(DatasetError, match=r"resolution \[752, 480\] .* images are 376x240"):
        EurocDataset(folder.parent, EurocConfig()).sequence("V1_01_easy").calibration


def test_icl_nuim_dpvo_folder_names_are_found_under_the_release_names(bench, tmp_path):
    folder = _icl_tree(bench, tmp_path)
    dpvo_style = folder.parent / "office_room_traj0_loop"
    folder.rename(dpvo_style)
    ds = get_dataset("icl-nuim", dpvo_style.parent)
    assert ds.sequence_names() == ["traj0_frei_png"]
    seq = ds.sequence("traj0_frei_png")
    assert seq.path == dpvo_style and ds.paper_name("traj0_frei_png") == "of-kt0"
    assert len(seq.ground_truth_np()[0]) == 200  # traj0.gt.freiburg found inside
