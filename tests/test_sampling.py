"""Training clips: DPVO's units, and loop poses expressed in the clip's units."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from autoloop.data.synthetic import SyntheticConfig, generate
from autoloop.data.tartanair import DEPTH_SCALE, TartanAirSequence
from autoloop.sampling.clips import legacy_loop_clip_frames, load_clip, sample_loop_clip


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("clips")
    (folder,) = generate(root, SyntheticConfig(frames=24, width=64, height=48, path="loop", seed=3))
    return TartanAirSequence(folder)


def _matrix(row):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(row[3:]).as_matrix()
    T[:3, 3] = row[:3]
    return T


def test_loop_clip_frames():
    assert legacy_loop_clip_frames(3, 40, 6, 100) == [3, 4, 5, 40, 41, 42]
    assert legacy_loop_clip_frames(3, 5, 6, 7) == [3, 4, 4, 5, 6, 6]  # runs clipped at j - 1 and at the end
    with pytest.raises(ValueError, match="not inside"):
        legacy_loop_clip_frames(5, 3, 4, 10)


def test_clip_units_follow_dpvo(sequence):
    frames = [0, 1, 2, 15, 16, 17]
    a, b = 1, 16
    T_a, T_b = _matrix(sequence.camera_to_world_np[a]), _matrix(sequence.camera_to_world_np[b])
    rel = np.linalg.inv(T_a) @ T_b  # metric pose of b relative to a
    rel_row = np.concatenate([rel[:3, 3], Rotation.from_matrix(rel[:3, :3]).as_quat()])
    clip = load_clip(sequence, frames, [(a, b, rel_row), (0, 23, rel_row)], dtype=torch.float64)

    # the per-clip scale: 0.7 * q98 of the inverse depth of the depth divided by DEPTH_SCALE
    depth = np.stack([sequence.load_depth(i) for i in frames]).astype(np.float64) / DEPTH_SCALE
    s = 0.7 * np.quantile(1 / depth, 0.98)
    assert clip.metric_to_clip == pytest.approx(s / DEPTH_SCALE)
    np.testing.assert_allclose(clip.inverse_depth.numpy(), 1 / depth / s, rtol=1e-6)

    # world-to-camera poses: inverses of the camera-to-world poses with scaled translations
    for k, frame in enumerate(frames):
        T = _matrix(sequence.camera_to_world_np[frame])
        T[:3, 3] *= s / DEPTH_SCALE
        np.testing.assert_allclose(clip.world_to_camera[k].matrix().numpy(), np.linalg.inv(T), atol=1e-9)

    # only the pair with both frames in the clip is kept, in clip-local indices and clip units
    assert clip.loop_pairs.tolist() == [[1, 4]]
    P = [clip.world_to_camera[k].inv().matrix().numpy() for k in (1, 4)]
    np.testing.assert_allclose(clip.loop_relative_gt[0].matrix().numpy(), np.linalg.inv(P[0]) @ P[1], atol=1e-9)
    assert clip.images.shape == (6, 3, 48, 64) and clip.images.max() <= 255


def test_demo_sampler_gives_a_loop_clip_in_clip_units(sequence):
    from autoloop.loops.store.database import LoopPair

    T_a, T_b = _matrix(sequence.camera_to_world_np[2]), _matrix(sequence.camera_to_world_np[14])
    rel = np.linalg.inv(T_a) @ T_b
    row = np.concatenate([rel[:3, 3], Rotation.from_matrix(rel[:3, :3]).as_quat()])
    pair = LoopPair("s", 2, 14, 0.9, 40, 0.5, 80, None, row, 0.9, 0.9)
    clip = sample_loop_clip(sequence, [pair], num_frames=6, generator=np.random.default_rng(0))
    assert clip.is_loop_clip and clip.frame_ids == [2, 3, 4, 14, 15, 16] and clip.loop_pairs.tolist() == [[0, 3]]
    # the metric pose is kept; the clip-unit view is the scaled one
    np.testing.assert_allclose(clip.loop_relative_metric.data[0, :3].numpy(), row[:3], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(clip.loop_relative_gt.data[0, :3].numpy(), row[:3] * clip.metric_to_clip,
                               rtol=1e-5, atol=1e-6)
