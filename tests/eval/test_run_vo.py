"""scripts/run_vo.py: image folders and videos in, a TUM trajectory evo_ape reads out, and clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from autoloop.testing import load_module
from autoloop.data.synthetic.config import SyntheticConfig
from autoloop.data.synthetic.writer import generate_sequence
from autoloop.data.trajectory_io import DatasetError, write_tum
from autoloop.data.frame_source import timestamps_from_names

REPO = Path(__file__).resolve().parents[2]
EVO_APE = Path(sys.executable).with_name("evo_ape")
FAST = ["--set", "patches_per_frame=16", "--no-progress"]


def _script():
    return load_module(REPO / "scripts" / "run_vo.py", "run_vo_script")


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """A TartanAir-layout generated sequence (images, depth, poses), 160x128, 24 frames."""
    cfg = SyntheticConfig(frames=24, width=160, height=128, world="room", path="loop", seed=5, speed=0.25)
    return generate_sequence(tmp_path_factory.mktemp("seq"), cfg, 0)


def _run(argv, capsys):
    status = _script().main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out + captured.err


def _copy_frames(sequence: Path, folder: Path, names: list[str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    sources = sorted((sequence / "image_left").glob("*.png"))
    for src, name in zip(sources, names):
        (folder / name).write_bytes(src.read_bytes())
    return folder


def test_oracle_on_tartanair_folder_writes_a_trajectory_evo_reads(sequence, tmp_path, capsys):
    out, plot = tmp_path / "traj.txt", tmp_path / "traj.png"
    status, text = _run(["--images", sequence, "--oracle", "--out", out, "--plot", plot] + FAST, capsys)
    assert status == 0, text
    assert "frames/s" in text and "oracle ATE" in text
    rows = np.loadtxt(out)
    assert rows.shape == (24, 8)
    np.testing.assert_array_equal(rows[:, 0], np.arange(24))  # '000000_left' is no number: frame index
    assert plot.stat().st_size > 1000
    # evo_ape reads the file as it is: against the sequence's ground truth (TUM, same frame ids)
    from autoloop.data.tartanair import TartanAirSequence

    gt = write_tum(tmp_path / "gt.tum", TartanAirSequence(sequence).camera_to_world_np, np.arange(24.0))
    assert EVO_APE.is_file(), f"evo_ape not found beside {sys.executable}"
    zip_path = tmp_path / "ape.zip"
    subprocess.run([str(EVO_APE), "tum", str(gt), str(out), "-as", "--save_results", str(zip_path), "--no_warnings"],
                   check=True, capture_output=True, timeout=120)
    with zipfile.ZipFile(zip_path) as zf:
        rmse = json.loads(zf.read("stats.json"))["rmse"]
    reported = float(text.split("oracle ATE against pose_left.txt (Sim(3) aligned): ")[1].split()[0])
    assert rmse == pytest.approx(reported, abs=2e-6)  # printed with 6 decimals


def test_random_weights_on_a_video_with_distortion(sequence, tmp_path, capsys):
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 128))
    assert writer.isOpened()
    for path in sorted((sequence / "image_left").glob("*.png"))[:10]:
        writer.write(cv2.imread(str(path)))
    writer.release()
    out = tmp_path / "traj.txt"
    status, text = _run(["--images", video, "--calib", "80 80 80 64 -0.05 0.01 0 0", "--out", out] + FAST, capsys)
    assert status == 0, text
    assert "RANDOM weights" in text and "undistorted" in text
    rows = np.loadtxt(out)
    assert rows.shape == (10, 8) and np.all(np.diff(rows[:, 0]) > 0)
    np.testing.assert_allclose(rows[:, 0], np.arange(10) / 10.0, atol=1e-3)  # the container's frame times


def test_timestamps_from_names(tmp_path):
    seconds = [tmp_path / n for n in ("1305031102.211214.png", "1305031102.175304.png", "1305031102.243211.png")]
    paths, stamps, how = timestamps_from_names(seconds)
    assert how == "seconds" and [p.name for p in paths] == sorted(p.name for p in seconds)
    np.testing.assert_allclose(stamps, [1305031102.175304, 1305031102.211214, 1305031102.243211])
    nanos = [tmp_path / f"{t}.png" for t in (1403636579813555456, 1403636579763555584)]
    paths, stamps, how = timestamps_from_names(nanos)
    assert how == "nanoseconds" and paths[0].name.startswith("1403636579763")
    np.testing.assert_allclose(stamps, [1403636579.763555584, 1403636579.813555456])
    icl = [tmp_path / f"{i}.png" for i in (10, 9, 100, 0)]  # numeric order, not lexicographic
    paths, stamps, how = timestamps_from_names(icl)
    assert [p.stem for p in paths] == ["0", "9", "10", "100"] and how == "seconds"
    paths, stamps, how = timestamps_from_names([tmp_path / "b_left.png", tmp_path / "a_left.png"])
    assert how == "index" and list(stamps) == [0.0, 1.0]


@pytest.mark.parametrize("case", ["no_images", "unreadable", "sizes", "calib_count", "calib_text", "calib_outside",
                                  "few_frames", "non_increasing", "missing"])
def test_bad_input_gets_a_clear_error(sequence, tmp_path, capsys, case):
    names = [f"{i:06d}.png" for i in range(12)]
    folder = tmp_path / "frames"
    calib = "80 80 80 64"
    if case == "no_images":
        folder.mkdir()
        (folder / "notes.txt").write_text("no images here")
        expected = "no images"
    elif case == "unreadable":
        _copy_frames(sequence, folder, names)
        (folder / "000005.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
        expected = "000005.png: cannot read image"
    elif case == "sizes":
        _copy_frames(sequence, folder, names)
        image = cv2.imread(str(folder / "000007.png"))
        cv2.imwrite(str(folder / "000007.png"), cv2.resize(image, (128, 96)))
        expected = "000007.png: image is 128x96, the first frame is 160x128"
    elif case == "calib_count":
        _copy_frames(sequence, folder, names)
        calib = "80 80 80"
        expected = "3 numbers"
    elif case == "calib_text":
        _copy_frames(sequence, folder, names)
        calib_file = tmp_path / "calib.txt"
        calib_file.write_text("fx=80 fy=80\n")
        calib = str(calib_file)
        expected = str(calib_file)
    elif case == "calib_outside":
        _copy_frames(sequence, folder, names)
        calib = "320 320 320 240"  # the 640x480 camera on 160x128 images
        expected = "principal point (320, 240) lies outside the 160x128 images"
    elif case == "few_frames":
        _copy_frames(sequence, folder, names[:7])
        expected = "only 7 usable frame(s)"
    elif case == "non_increasing":
        _copy_frames(sequence, folder, ["1.png", "2.png", "3.png", "02.png"] + [f"{i}.png" for i in range(4, 12)])
        expected = "does not increase"
    else:
        folder = tmp_path / "nowhere"
        expected = "no such folder or video file"
    status, text = _run(["--images", folder, "--calib", calib, "--out", tmp_path / "t.txt"] + FAST, capsys)
    assert status == 2, text
    error = [ln for ln in text.splitlines() if ln.startswith("error: ")]
    assert error and expected in error[0], text
    assert not (tmp_path / "t.txt").exists()


def test_stride_leaves_too_few_frames(sequence, tmp_path, capsys):
    folder = _copy_frames(sequence, tmp_path / "frames", [f"{i:06d}.png" for i in range(20)])
    status, text = _run(["--images", folder, "--calib", "80 80 80 64", "--stride", 3] + FAST, capsys)
    assert status == 2 and "only 7 usable frame(s) with stride 3" in text
    with pytest.raises(DatasetError):
        timestamps_from_names([tmp_path / "5.png", tmp_path / "5.0.png"])
