"""The VO's public surface: seeded draws in DPVO's order, the network path, checkpoints,
``run()``, and the trajectory writers (checked against evo and the project's readers)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from autoloop.data.trajectory_io import read_kitti, read_tum
from autoloop.geometry import SE3
from autoloop.inference import Trajectory, VisualOdometry, VOConfig, run
from autoloop.model.checkpoint import save_model
from autoloop.model.dpvo_net import DPVONet


class ZeroUpdate:
    needs_correlation = False
    needs_features = False

    def __call__(self, inputs):
        zeros = torch.zeros(1, inputs.ii.shape[0], 2, device=inputs.ii.device)
        return inputs.net, zeros, zeros


def small_config(**kw):
    settings = dict(patches_per_frame=8, buffer_size=64, precision="fp32")
    settings.update(kw)
    return VOConfig(**settings)


def frames(count, h=64, w=96, seed=0):
    rng = np.random.default_rng(seed)
    return [(float(t), rng.integers(0, 256, (h, w, 3), dtype=np.uint8)) for t in range(count)]


def test_draws_follow_dpvo_order_including_skipped_frames(device):
    """Per frame: M x's, then M y's (randint on the 1/4-res grid), then M inverse depths, from one generator."""
    M, h, w = 8, 16, 24
    # the probe's flow is 0 < 1 for every frame, so every frame after the first is skipped:
    # the draws still happen, and the graph keeps frame 0's patches only
    vo = VisualOdometry(None, small_config(patches_per_frame=M, motion_probe_thresh=1.0), (50.0, 50.0, 48.0, 32.0),
                        update=ZeroUpdate(), seed=99, device=device)
    for t, img in frames(5, 4 * h, 4 * w):
        vo.track(t, img)
    assert vo.num_keyframes == 1 and sorted(vo.graph.removed) == [1, 2, 3, 4]
    replay = torch.Generator(device=device).manual_seed(99)
    draws = []
    for _ in range(5):
        x = torch.randint(1, w - 1, (1, 1, M), generator=replay, device=device)
        y = torch.randint(1, h - 1, (1, 1, M), generator=replay, device=device)
        d = torch.rand((1, M, 1, 1), generator=replay, device=device)
        draws.append((x.view(M), y.view(M), d.view(M)))
    patches = vo.graph.patches_[0]  # (M, 3, 3, 3)
    x0, y0, d0 = draws[0]
    assert torch.equal(patches[:, 0, 1, 1], x0.float()) and torch.equal(patches[:, 1, 1, 1], y0.float())
    assert torch.equal(patches[:, 0, 0, 0], x0.float() - 1) and torch.equal(patches[:, 1, 2, 2], y0.float() + 1)
    assert torch.equal(patches[:, 2], d0.view(M, 1, 1).expand(M, 3, 3))
    # the generator advanced by exactly five frames of draws
    assert torch.equal(vo.generator.get_state(), replay.get_state())


def test_network_run_is_seeded_and_complete(tmp_path, device):
    torch.manual_seed(0)
    net = DPVONet().eval()
    with torch.no_grad():  # random weights give tiny flows; scale the flow head so frames pass the probe
        net.update.d[1].weight.mul_(30.0)
        net.update.d[1].bias.mul_(30.0)
    cfg = small_config(patch_lifetime=5, removal_window=8, optimization_window=4, feature_memory=13)
    seq = frames(14)
    intrinsics = (60.0, 60.0, 48.0, 32.0)
    a = run(seq, net, cfg, intrinsics, seed=5, device=device)
    b = run(seq, net, cfg, intrinsics, seed=5, device=device)
    c = run(seq, net, cfg, intrinsics, seed=6, device=device)
    assert len(a) == 14 and np.all(np.isfinite(a.pose_rows()))
    np.testing.assert_array_equal(a.pose_rows(), b.pose_rows())  # seeded runs are reproducible
    assert not np.array_equal(a.pose_rows(), c.pose_rows())
    np.testing.assert_array_equal(a.timestamps, np.arange(14.0))
    path = save_model(net, tmp_path / "net.pt")
    vo = VisualOdometry.from_checkpoint(path, config=cfg, intrinsics=intrinsics, seed=5, device=device)
    for t, img in seq:
        vo.track(t, torch.from_numpy(img).permute(2, 0, 1))  # (3, H, W) tensors work too
    np.testing.assert_array_equal(vo.finish().pose_rows(), a.pose_rows())


def test_trajectory_writers_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    rows = np.concatenate([rng.normal(size=(5, 3)), q], axis=1)
    traj = Trajectory(np.arange(5) * 0.1 + 3.0, SE3(torch.from_numpy(rows)))
    tum = read_tum(traj.to_tum(tmp_path / "t.txt"))
    np.testing.assert_allclose(tum.timestamps, traj.timestamps)
    same_sign = np.sign(np.sum(tum.camera_to_world[:, 3:] * rows[:, 3:], axis=1, keepdims=True))
    np.testing.assert_allclose(tum.camera_to_world[:, :3], rows[:, :3], atol=1e-9)
    np.testing.assert_allclose(tum.camera_to_world[:, 3:] * same_sign, rows[:, 3:], atol=1e-9)
    kitti = read_kitti(traj.to_kitti(tmp_path / "k.txt"))
    np.testing.assert_allclose(kitti.camera_to_world[:, :3], rows[:, :3], atol=1e-9)
    evo_traj = traj.to_evo()
    from evo.tools import file_interface

    evo_file = file_interface.read_tum_trajectory_file(str(tmp_path / "t.txt"))
    np.testing.assert_allclose(evo_traj.positions_xyz, evo_file.positions_xyz, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(evo_traj.orientations_quat_wxyz * evo_file.orientations_quat_wxyz, 1)),
                               1.0, atol=1e-9)
    with pytest.raises(ValueError, match="timestamps"):
        Trajectory(np.arange(4.0), SE3(torch.from_numpy(rows)))


def test_finish_needs_frames_and_track_after_finish_fails():
    vo = VisualOdometry(None, small_config(), (50.0, 50.0, 48.0, 32.0), update=ZeroUpdate())
    with pytest.raises(RuntimeError, match="no frame"):
        vo.finish()
    vo.track(0.0, frames(1)[0][1])
    vo.finish()
    with pytest.raises(RuntimeError, match="finish"):
        vo.track(1.0, frames(1)[0][1])
