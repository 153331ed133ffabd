"""The VO machinery with the oracle update on generated loop sequences (no weights needed).

The oracle returns, for every edge, the flow that moves the patch centre onto its true
reprojection, so the graph, the BA, keyframe removal and the motion model alone decide the
accuracy. Accuracy is the ATE after Sim(3) alignment (``autoloop.geometry.align``, Umeyama)
relative to the trajectory extent (RMS distance of the true positions from their mean).

The sequences are 320x240: DPVO's flow thresholds (motion probe 2 px, keyframe 15 px, both
at 1/4 resolution) are set for 640x480 and are scaled by 320/640 here, so the frames kept and
skipped are those a 640x480 run of the same motion would keep.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from autoloop.config import load_config
from autoloop.data.synthetic import SyntheticConfig, generate
from autoloop.data.tartanair import TartanAirSequence
from autoloop.geometry.align import align_trajectories
from autoloop.inference import OracleUpdate, VisualOdometry, VOConfig
from autoloop.inference.motion import predict_pose

WIDTH, HEIGHT, FRAMES = 320, 240, 300
SCALE = WIDTH / 640


@pytest.fixture(scope="module")
def loop_sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("vo_oracle")
    folder = generate(root, SyntheticConfig(frames=FRAMES, width=WIDTH, height=HEIGHT, seed=7, world="room",
                                            path="loop", laps=2, num_sequences=1))[0]
    seq = TartanAirSequence(folder)
    depths = np.stack([seq.load_depth(i) for i in range(len(seq))])
    return seq, depths


@pytest.fixture(autouse=True)
def one_thread():
    # thousands of small ops per frame: a second thread only adds contention on a shared machine
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def config(*overrides: str) -> VOConfig:
    base = [f"keyframe_thresh={15.0 * SCALE}", f"motion_probe_thresh={2.0 * SCALE}", "precision=fp32"]
    return load_config(VOConfig, "configs/vo/default.yaml", base + list(overrides))


def relative_ate(seq, depths, cfg, vo_class=VisualOdometry, frames=FRAMES, noise=0.0, noise_seed=0, device="cpu"):
    """ATE / extent, and the VO, for the first ``frames`` frames."""
    gt = seq.camera_to_world[:frames]
    oracle = OracleUpdate(depths=depths[:frames], camera_to_world=gt, intrinsics=seq.intrinsics, noise=noise,
                          seed=noise_seed)
    vo = vo_class(None, cfg, intrinsics=seq.intrinsics, update=oracle, seed=1234, device=device)
    for i in range(frames):
        vo.track(float(i), seq.load_image(i))
    traj = vo.finish()
    assert len(traj) == frames
    estimate = traj.camera_to_world.double().cpu()
    truth = gt.double().translation()
    aligned, _ = align_trajectories(estimate, truth)
    ate = (aligned.translation() - truth).norm(dim=-1).pow(2).mean().sqrt()
    extent = (truth - truth.mean(0)).norm(dim=-1).pow(2).mean().sqrt()
    return float(ate / extent), vo


# ---------------------------------------------------------------------------- broken pieces
class ForgetsPatchShift(VisualOdometry):
    """Keyframe removal renumbers frames but forgets to move later patch ids down by M."""

    def _shift_indices(self, k):
        g = self.graph
        later = g.ii > k
        g.ii[later] -= 1
        g.jj[g.jj > k] -= 1


class RemovesRecentEdges(VisualOdometry):
    """The removal window test inverted: drops the edges of the recent patches instead."""

    def _edges_beyond_window(self):
        g = self.graph
        return torch.div(g.kk, g.M, rounding_mode="floor") >= g.n - self.cfg.removal_window


class MotionFromWrongSlot(VisualOdometry):
    """The motion model reads P(n-2) from the end of the buffer (a negative index) instead."""

    def _predict_pose(self):
        g = self.graph
        return predict_pose(g.poses_[g.n - 1], g.poses_[-2], self.timestamps, "DAMPED_LINEAR", 0.5)


# ---------------------------------------------------------------------------- tests
def test_oracle_run_is_accurate_with_keyframe_removal(loop_sequence, device):
    seq, depths = loop_sequence
    ratio, vo = relative_ate(seq, depths, config(), device=device)
    kept = vo.keyframe_indices()
    removed = sorted(t for t, (_, rel) in vo.graph.removed.items() if rel is not None)
    assert len(removed) > FRAMES // 4, "keyframe removal must be active on this sequence"
    assert vo.num_keyframes == len(kept) < FRAMES // 2
    assert ratio < 0.01, f"ATE is {100 * ratio:.2f} % of the extent"


@pytest.mark.parametrize("broken", [ForgetsPatchShift, RemovesRecentEdges, MotionFromWrongSlot],
                         ids=["keyframe-index-shift", "edge-removal", "motion-model"])
def test_a_broken_piece_makes_it_fail(loop_sequence, broken):
    seq, depths = loop_sequence
    try:
        ratio, _ = relative_ate(seq, depths, config("patches_per_frame=48"), vo_class=broken, frames=160)
    except IndexError:  # stale patch ids can run past the patch buffer: failing loudly is failing too
        assert broken is ForgetsPatchShift
        return
    assert ratio > 0.03, f"{broken.__name__} still gives an ATE of {100 * ratio:.2f} % of the extent"


def test_noisy_oracle_degrades_gracefully(loop_sequence):
    seq, depths = loop_sequence
    ratios = {}
    for noise in (0.0, 1.0, 4.0):
        ratios[noise], _ = relative_ate(seq, depths, config("patches_per_frame=48"), frames=160, noise=noise,
                                        noise_seed=5)
    assert all(np.isfinite(list(ratios.values())))
    assert ratios[1.0] < 0.02 and ratios[4.0] < 0.06, ratios
    assert ratios[4.0] > ratios[0.0], ratios  # noise costs accuracy, but not the track


class CountingOracle(OracleUpdate):
    """The oracle, counting its calls so far (a motion probe is a call too)."""

    calls = 0

    def __call__(self, inputs):
        self.calls += 1
        return super().__call__(inputs)


@pytest.mark.parametrize("rounds", [1, 2])
def test_iterations_per_frame_runs_that_many_rounds_per_keyframe(loop_sequence, rounds):
    seq, depths = loop_sequence
    frames, cfg = 60, config("patches_per_frame=16", f"iterations_per_frame={rounds}")
    oracle = CountingOracle(depths=depths[:frames], camera_to_world=seq.camera_to_world[:frames],
                            intrinsics=seq.intrinsics)
    vo = VisualOdometry(None, cfg, intrinsics=seq.intrinsics, update=oracle, seed=1234)
    per_frame = []
    for i in range(frames):
        before = oracle.calls
        vo.track(float(i), seq.load_image(i))
        if vo.is_initialized:
            per_frame.append(oracle.calls - before)
    # the frame that completes initialisation runs its motion probe and init_iterations;
    # every later frame is added (no probe after initialisation) and runs exactly `rounds`
    assert per_frame[0] == 1 + cfg.init_iterations
    assert len(per_frame) > 40 and set(per_frame[1:]) == {rounds}, per_frame
    with pytest.raises(ValueError, match="iterations_per_frame"):
        VOConfig(iterations_per_frame=0)
