"""TartanAir reader on hand-made sequences: poses, intrinsics, BGR images, metric depth, bad input."""

from __future__ import annotations

import cv2
import matplotlib.image
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from autoloop.data.tartanair import DEPTH_SCALE, DatasetError, TartanAirSequence, find_sequences

P_NED_TO_CAM = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # cam (x, y, z) = NED (y, z, x)


def make_sequence(folder, frames=3, width=64, height=48, depth=True, seed=0):
    """Write a TartanAir-layout sequence with random content; returns (images, depths, ned_rows)."""
    rng = np.random.default_rng(seed)
    (folder / "image_left").mkdir(parents=True)
    images = rng.integers(0, 256, size=(frames, height, width, 3), dtype=np.uint8)
    for i, img in enumerate(images):
        assert cv2.imwrite(str(folder / "image_left" / f"{i:06d}_left.png"), img)
    depths = rng.uniform(0.5, 50.0, size=(frames, height, width)).astype(np.float32)
    if depth:
        (folder / "depth_left").mkdir()
        for i, d in enumerate(depths):
            np.save(folder / "depth_left" / f"{i:06d}_left_depth.npy", d)
    rows = np.concatenate([rng.normal(size=(frames, 3)) * 5, Rotation.random(frames, random_state=seed).as_quat()], 1)
    np.savetxt(folder / "pose_left.txt", rows)
    return images, depths, rows


def test_poses_images_depth_intrinsics(tmp_path):
    images, depths, rows = make_sequence(tmp_path / "P000", frames=4)
    seq = TartanAirSequence(tmp_path / "P000")
    assert len(seq) == 4 and seq.image_size == (64, 48)
    # poses: NED -> camera axes by the explicit matrix relabelling of world and body
    r_cam = P_NED_TO_CAM @ Rotation.from_quat(rows[:, 3:]).as_matrix() @ P_NED_TO_CAM.T
    np.testing.assert_allclose(seq.camera_to_world_np[:, :3], rows[:, :3] @ P_NED_TO_CAM.T, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(seq.camera_to_world_np[:, 3:]).as_matrix(), r_cam, atol=1e-9)
    se3 = seq.camera_to_world
    assert se3.shape == (4,) and se3.dtype == torch.float64
    np.testing.assert_allclose(se3.matrix()[:, :3, :3].numpy(), r_cam, atol=1e-9)
    w2c = seq.world_to_camera.matrix().numpy()  # inverse: [R^T | -R^T t]
    np.testing.assert_allclose(w2c[:, :3, :3], r_cam.transpose(0, 2, 1), atol=1e-9)
    np.testing.assert_allclose(w2c[:, :3, 3], -np.einsum("nji,nj->ni", r_cam, rows[:, :3] @ P_NED_TO_CAM.T), atol=1e-9)
    # intrinsics: fx = fy = 320, cx = 320, cy = 240 at 640x480, scaled to 64x48
    assert seq.intrinsics == pytest.approx((32.0, 32.0, 32.0, 24.0))
    assert TartanAirSequence(tmp_path / "P000", intrinsics=(1, 2, 3, 4)).intrinsics == (1.0, 2.0, 3.0, 4.0)
    # images exactly as stored, BGR; depth metric (not divided by DEPTH_SCALE)
    for i in range(4):
        img = seq.load_image(i)
        assert img.dtype == np.uint8 and img.shape == (48, 64, 3)
        np.testing.assert_array_equal(img, images[i])
        d = seq.load_depth(i)
        assert d.dtype == np.float32
        np.testing.assert_array_equal(d, depths[i])
    assert DEPTH_SCALE == 5.0


@pytest.mark.parametrize("size, expected", [((640, 480), (320, 320, 320, 240)), ((320, 240), (160, 160, 160, 120)),
                                            ((1280, 480), (640, 320, 640, 240))])
def test_intrinsics_scale_with_resolution(tmp_path, size, expected):
    make_sequence(tmp_path / "s", frames=1, width=size[0], height=size[1], depth=False)
    assert TartanAirSequence(tmp_path / "s").intrinsics == pytest.approx(expected)


def test_images_are_bgr(tmp_path):
    make_sequence(tmp_path / "s", frames=1, depth=False)
    blue_bgr = np.zeros((48, 64, 3), dtype=np.uint8)
    blue_bgr[..., 0] = 255  # OpenCV order: blue first
    path = tmp_path / "s" / "image_left" / "000000_left.png"
    cv2.imwrite(str(path), blue_bgr)
    rgb = matplotlib.image.imread(str(path))  # an independent PNG decoder, RGB order
    assert rgb[..., 2].min() == 1.0 and rgb[..., 0].max() == 0.0  # the file holds a blue image
    img = TartanAirSequence(tmp_path / "s").load_image(0)
    assert img[..., 0].min() == 255 and img[..., 2].max() == 0  # returned as BGR, not converted


def test_find_sequences_recursive_sorted(tmp_path):
    make_sequence(tmp_path / "scene_b" / "scene_b" / "Easy" / "P001", frames=1, depth=False)
    make_sequence(tmp_path / "scene_a" / "scene_a" / "Hard" / "P000", frames=1, depth=False)
    make_sequence(tmp_path / "flat", frames=1, depth=False)
    (tmp_path / "no_pose" / "image_left").mkdir(parents=True)  # not a sequence: no pose file
    cv2.imwrite(str(tmp_path / "no_pose" / "image_left" / "000000_left.png"), np.zeros((4, 4, 3), np.uint8))
    (tmp_path / "empty" / "image_left").mkdir(parents=True)
    (tmp_path / "empty" / "pose_left.txt").write_text("0 0 0 0 0 0 1\n")
    found = find_sequences(tmp_path)
    assert found == [tmp_path / "flat", tmp_path / "scene_a/scene_a/Hard/P000", tmp_path / "scene_b/scene_b/Easy/P001"]
    assert find_sequences(tmp_path / "flat") == [tmp_path / "flat"]
    with pytest.raises(DatasetError, match="not a folder"):
        find_sequences(tmp_path / "missing")


# ----------------------------------------------------------------------------- bad input


def test_missing_pose_file(tmp_path):
    make_sequence(tmp_path / "s", depth=False)
    (tmp_path / "s" / "pose_left.txt").unlink()
    with pytest.raises(DatasetError, match=r"s: missing pose_left\.txt"):
        TartanAirSequence(tmp_path / "s")


def test_wrong_column_count_names_file_and_line(tmp_path):
    _, _, rows = make_sequence(tmp_path / "s", depth=False)
    lines = (tmp_path / "s" / "pose_left.txt").read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:6])
    (tmp_path / "s" / "pose_left.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"s/pose_left\.txt:2: expected 7 values .* got 6"):
        TartanAirSequence(tmp_path / "s")


def test_image_pose_count_mismatch(tmp_path):
    make_sequence(tmp_path / "s", frames=3, depth=False)
    (tmp_path / "s" / "image_left" / "000002_left.png").unlink()
    with pytest.raises(DatasetError, match="2 images in image_left/ but 3 poses"):
        TartanAirSequence(tmp_path / "s")


def test_nan_pose(tmp_path):
    _, _, rows = make_sequence(tmp_path / "s", depth=False)
    rows[2, 1] = np.nan
    np.savetxt(tmp_path / "s" / "pose_left.txt", rows)
    with pytest.raises(DatasetError, match=r"pose_left\.txt:3: non-finite value in column\(s\) ty"):
        TartanAirSequence(tmp_path / "s")


def test_non_unit_quaternion(tmp_path):
    _, _, rows = make_sequence(tmp_path / "s", depth=False)
    rows[1, 3:] *= 1.01
    np.savetxt(tmp_path / "s" / "pose_left.txt", rows)
    with pytest.raises(DatasetError, match=r"pose_left\.txt:2: quaternion .* norm 1\.01"):
        TartanAirSequence(tmp_path / "s")
    rows[1, 3:] /= 1.01
    rows[1, 3:] *= 1 + 5e-4  # within the tolerance: accepted and normalised
    np.savetxt(tmp_path / "s" / "pose_left.txt", rows)
    q = TartanAirSequence(tmp_path / "s").camera_to_world_np[1, 3:]
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)


def test_depth_count_mismatch(tmp_path):
    make_sequence(tmp_path / "s", frames=3)
    (tmp_path / "s" / "depth_left" / "000001_left_depth.npy").unlink()
    with pytest.raises(DatasetError, match="2 depth maps in depth_left/ but 3 images"):
        TartanAirSequence(tmp_path / "s")


def test_unreadable_image_names_file(tmp_path):
    make_sequence(tmp_path / "s", frames=3, depth=False)
    (tmp_path / "s" / "image_left" / "000001_left.png").write_bytes(b"\x89PNG broken")
    seq = TartanAirSequence(tmp_path / "s")
    with pytest.raises(DatasetError, match=r"000001_left\.png: cannot read image"):
        seq.load_image(1)
    (tmp_path / "s" / "image_left" / "000000_left.png").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"000000_left\.png: cannot read image"):
        TartanAirSequence(tmp_path / "s")  # the first image is read at construction


def test_bad_depth_and_missing_depth(tmp_path):
    make_sequence(tmp_path / "s", frames=2)
    np.save(tmp_path / "s" / "depth_left" / "000001_left_depth.npy", np.zeros((10, 10), np.float32))
    seq = TartanAirSequence(tmp_path / "s")
    with pytest.raises(DatasetError, match=r"000001_left_depth\.npy: depth is 10x10, images are 64x48"):
        seq.load_depth(1)
    make_sequence(tmp_path / "n", frames=1, depth=False)
    nodepth = TartanAirSequence(tmp_path / "n")
    assert nodepth.depth_paths is None
    with pytest.raises(DatasetError, match="no depth_left"):
        nodepth.load_depth(0)


def test_intrinsics_file_overrides_defaults(tmp_path):
    from autoloop.data.tartanair import sequence_intrinsics

    make_sequence(tmp_path / "s", frames=1, width=64, height=48, depth=False)
    assert sequence_intrinsics(tmp_path / "s", (48, 64)) == pytest.approx((32.0, 32.0, 32.0, 24.0))
    (tmp_path / "s" / "intrinsics.txt").write_text("# fx fy cx cy at 64x48\n48.1 47.5 31.2 23.9\n")
    assert sequence_intrinsics(tmp_path / "s", (48, 64)) == pytest.approx((48.1, 47.5, 31.2, 23.9))
    assert TartanAirSequence(tmp_path / "s").intrinsics == pytest.approx((48.1, 47.5, 31.2, 23.9))
    # an explicit argument still wins over the file
    assert TartanAirSequence(tmp_path / "s", intrinsics=(1, 2, 3, 4)).intrinsics == (1.0, 2.0, 3.0, 4.0)


@pytest.mark.parametrize("text", ["48 47 31", "48 47 31 23 1", "fx fy cx cy", "0 47 31 23", "48 nan 31 23", ""])
def test_malformed_intrinsics_file_is_named(tmp_path, text):
    make_sequence(tmp_path / "s", frames=1, depth=False)
    (tmp_path / "s" / "intrinsics.txt").write_text(text)
    with pytest.raises(DatasetError, match=r"intrinsics\.txt: expected one line 'fx fy cx cy'"):
        TartanAirSequence(tmp_path / "s")
