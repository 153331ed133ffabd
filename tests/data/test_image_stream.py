"""autoloop.data.image_stream: calibration text, the lens model against OpenCV, undistort + crop
as DPVO's evaluation scripts, image folders and videos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from autoloop.data.image_stream import (
    Calibration,
    ImagePreprocessor,
    distort_normalized,
    iter_video,
    list_images,
    parse_calibration,
    undistort_normalized,
)
from autoloop.data.trajectory_io import DatasetError

TUM_FR1 = "517.3 516.5 318.6 255.3 0.2624 -0.9531 -0.0054 0.0026 1.1633"
EUROC_CAM0 = [458.654, 457.296, 367.215, 248.375, -0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]


def test_parse_calibration_file_text_and_list(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("# a comment line\n517.3 516.5  318.6 255.3   # K\n0.2624 -0.9531 -0.0054 0.0026 1.1633\n")
    from_file = parse_calibration(path)
    from_text = parse_calibration(TUM_FR1)
    from_str_path = parse_calibration(str(path))
    from_list = parse_calibration([float(v) for v in TUM_FR1.split()])
    for calib in (from_file, from_text, from_str_path, from_list):
        np.testing.assert_array_equal(calib.intrinsics, [517.3, 516.5, 318.6, 255.3])
        np.testing.assert_array_equal(calib.distortion, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
    assert from_file == from_text == from_list
    plain = parse_calibration("481.20 480.00 319.50 239.50")
    assert plain.distortion is None and not plain.has_distortion
    # round trip through the text form is exact
    for calib in (from_file, plain, parse_calibration(EUROC_CAM0)):
        assert parse_calibration(calib.to_text()) == calib


@pytest.mark.parametrize("text, message", [
    ("517.3 516.5 318.6", "3 numbers"),
    ("517.3 516.5 318.6 255.3 0.1", "5 numbers"),
    ("517.3 516.5 318.6 255.3 0.1 0.2 0.3", "7 numbers"),
    ("517.3 0 318.6 255.3", "non-zero"),
])
def test_parse_calibration_rejects_bad_counts(text, message):
    with pytest.raises(DatasetError, match=message):
        parse_calibration(text)


def test_parse_calibration_names_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("517.3 516.5\n318.6 abc\n")
    with pytest.raises(DatasetError, match=r"bad\.txt:2: 'abc' is not a number"):
        parse_calibration(path)
    with pytest.raises(DatasetError, match="calibration file not found"):
        parse_calibration(tmp_path / "missing.txt")


@pytest.mark.parametrize("coefficients", [EUROC_CAM0[4:], [float(v) for v in TUM_FR1.split()[4:]],
                                          [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.003]])
def test_lens_model_matches_opencv_and_inverts(coefficients):
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.6, 0.6, 500), rng.uniform(-0.45, 0.45, 500)
    k = np.array([[400.0, 0, 320.0], [0, 390.0, 240.0], [0, 0, 1]])
    d = np.asarray(coefficients)
    projected, _ = cv2.projectPoints(np.stack([x, y, np.ones_like(x)], 1), np.zeros(3), np.zeros(3), k, d)
    xd, yd = distort_normalized(x, y, d)
    np.testing.assert_allclose(400.0 * xd + 320.0, projected[:, 0, 0], atol=1e-9)
    np.testing.assert_allclose(390.0 * yd + 240.0, projected[:, 0, 1], atol=1e-9)
    xu, yu = undistort_normalized(xd, yd, d)
    np.testing.assert_allclose(xu, x, atol=1e-10)
    np.testing.assert_allclose(yu, y, atol=1e-10)


def test_preprocessor_tum_crop_moves_principal_point_and_undistorts_like_opencv():
    calib = parse_calibration(TUM_FR1)
    prep = ImagePreprocessor(calib, (480, 640), crop=(8, 8, 16, 16), multiple=16)
    assert prep.output_size_hw == (464, 608)
    np.testing.assert_allclose(prep.intrinsics, [517.3, 516.5, 318.6 - 16, 255.3 - 8])
    image = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    expected = cv2.undistort(image, calib.camera_matrix(), calib.distortion)[8:472, 16:624]
    out = prep(image)
    assert out.dtype == np.uint8 and out.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(out, expected)
    with pytest.raises(DatasetError, match="expected 640x480"):
        prep(image[:, :600])


def test_preprocessor_kitti_multiple_of_4_and_no_distortion_is_a_crop_only():
    calib = Calibration(np.array([718.856, 718.856, 607.1928, 185.2157]))
    prep = ImagePreprocessor(calib, (375, 1242), multiple=4)
    assert prep.output_size_hw == (372, 1240)
    np.testing.assert_array_equal(prep.intrinsics, calib.intrinsics)  # right/bottom crop: K unchanged
    image = np.random.default_rng(2).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    np.testing.assert_array_equal(prep(image), image[:372, :1240])
    depth = np.random.default_rng(3).random((375, 1242)).astype(np.float32)
    np.testing.assert_array_equal(prep.crop_array(depth), depth[:372, :1240])


def test_list_images_sorted_and_errors(tmp_path):
    for name in ("b.png", "a.jpg", "c.PNG", "notes.txt"):
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in list_images(tmp_path)] == ["a.jpg", "b.png", "c.PNG"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="no images"):
        list_images(empty)
    with pytest.raises(DatasetError, match="image folder not found"):
        list_images(tmp_path / "absent")


def test_iter_video_frames_stride_and_times(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    assert writer.isOpened()
    for i in range(6):
        writer.write(np.full((24, 32, 3), 40 * i, np.uint8))
    writer.release()
    frames = list(iter_video(path, stride=2))
    assert [round(t, 6) for t, _ in frames] == [0.0, 0.2, 0.4]
    levels = [int(image.mean().round()) for _, image in frames]
    assert all(abs(level - 80 * k) <= 3 for k, level in enumerate(levels)), levels  # MJPG is lossy
    with pytest.raises(DatasetError, match="video file not found"):
        list(iter_video(tmp_path / "none.avi"))
