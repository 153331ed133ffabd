"""``VOConfig.image_scale``: frames resized before the VO, intrinsics resized with them.

References: OpenCV's bilinear ``cv2.resize`` for the pixels, and a blob rendered at a known
sub-pixel projection for the intrinsics (its intensity centroid after OpenCV's resize must land
where the scaled intrinsics project the same point).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from autoloop.config import load_config
from autoloop.data.synthetic import SyntheticConfig, generate
from autoloop.data.tartanair import TartanAirSequence
from autoloop.inference import OracleUpdate, VisualOdometry, VOConfig
from autoloop.geometry.align import align_trajectories
from autoloop.geometry.camera import resized_intrinsics
from autoloop.inference.frames import resize_frame


@pytest.mark.parametrize("scale", [2, 3])
def test_resize_frame_matches_opencv_bilinear(scale):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(30, 40, 3), dtype=np.uint8)
    ours = resize_frame(torch.from_numpy(image).permute(2, 0, 1), float(scale)).permute(1, 2, 0).numpy()
    reference = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    assert ours.dtype == np.uint8 and ours.shape == reference.shape
    # OpenCV works in fixed point: rounding may differ by one grey level, never more
    assert np.abs(ours.astype(int) - reference.astype(int)).max() <= 1


def test_resize_frame_identity_at_one():
    image = torch.randint(0, 256, (3, 8, 12), dtype=torch.uint8)
    assert resize_frame(image, 1.0) is image


@pytest.mark.parametrize("scale", [2.0, 3.0])
def test_resized_intrinsics_project_where_the_resized_image_shows_the_point(scale):
    intrinsics = (80.0, 78.0, 79.5, 59.5)
    point = np.array([0.31, -0.17, 2.0])  # camera frame, metres
    fx, fy, cx, cy = intrinsics
    u, v = fx * point[0] / point[2] + cx, fy * point[1] / point[2] + cy
    ys, xs = np.mgrid[0:120, 0:160]
    blob = np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * 2.0**2))
    image = np.round(blob * 255).astype(np.float32)
    resized = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    ys2, xs2 = np.mgrid[0:resized.shape[0], 0:resized.shape[1]]
    centroid = np.array([(resized * xs2).sum(), (resized * ys2).sum()]) / resized.sum()
    fx2, fy2, cx2, cy2 = resized_intrinsics(intrinsics, scale).tolist()
    expected = np.array([fx2 * point[0] / point[2] + cx2, fy2 * point[1] / point[2] + cy2])
    np.testing.assert_allclose(centroid, expected, atol=0.02)
    # the DPVO convention (all four multiplied) would be half a pixel off per unit of scale - 1
    assert np.abs(centroid - np.array([scale * u, scale * v])).min() > 0.4 * (scale - 1)


@pytest.fixture(scope="module")
def small_sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("vo_scale")
    folder = generate(root, SyntheticConfig(frames=24, width=80, height=60, seed=3, world="room", path="loop",
                                            num_sequences=1))[0]
    seq = TartanAirSequence(folder)
    depths = np.stack([seq.load_depth(i) for i in range(len(seq))])
    return seq, depths


def _track(seq, depths, cfg, intrinsics, frames):
    oracle = OracleUpdate(depths=depths, camera_to_world=seq.camera_to_world, intrinsics=seq.intrinsics)
    vo = VisualOdometry(None, cfg, intrinsics=intrinsics, update=oracle, seed=1234)
    for i, frame in enumerate(frames):
        vo.track(float(i), frame)
    return vo.finish()


def test_image_scale_is_the_vo_on_resized_frames(small_sequence):
    """image_scale = 2 on 80x60 frames is, to the bit, the plain VO on the resized frames with
    the resized intrinsics; and the oracle (which reads its own depth maps) still tracks."""
    seq, depths = small_sequence
    overrides = ["precision=fp32", "keyframe_thresh=0.5", "motion_probe_thresh=0.1", "patches_per_frame=16"]
    images = [torch.from_numpy(seq.load_image(i)).permute(2, 0, 1) for i in range(len(seq))]
    scaled = _track(seq, depths, load_config(VOConfig, None, overrides + ["image_scale=2.0"]), seq.intrinsics,
                    images)
    plain = _track(seq, depths, load_config(VOConfig, None, overrides),
                   resized_intrinsics(seq.intrinsics, 2.0).tolist(), [resize_frame(im, 2.0) for im in images])
    assert torch.equal(scaled.camera_to_world.data, plain.camera_to_world.data)
    truth = seq.camera_to_world.double().translation()
    extent = (truth - truth.mean(0)).norm(dim=-1).pow(2).mean().sqrt()
    assert extent > 0.05  # the camera moves
    aligned, _ = align_trajectories(scaled.camera_to_world.double(), truth)
    ate = (aligned.translation() - truth).norm(dim=-1).pow(2).mean().sqrt()
    assert ate < 0.02 * extent


def test_image_scale_must_be_positive():
    with pytest.raises(ValueError, match="image_scale"):
        VOConfig(image_scale=0.0)


def test_a_scale_that_breaks_the_multiple_of_four_is_named(small_sequence):
    seq, _ = small_sequence
    vo = VisualOdometry(None, VOConfig(image_scale=1.5), intrinsics=seq.intrinsics,
                        update=OracleUpdate(depths=np.ones((2, 60, 80)), camera_to_world=seq.camera_to_world[:2],
                                            intrinsics=seq.intrinsics))
    with pytest.raises(ValueError, match="image_scale"):
        vo.track(0.0, seq.load_image(0))  # 80x60 x 1.5 = 120x90: 90 is not a multiple of 4
