"""The training step: it learns (overfitting one clip), it skips non-finite steps without
touching anything, and its schedule is DPVO's OneCycle."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from autoloop.train.distributed import World
from autoloop.train.resize import shrink_clip
from autoloop.train.trainer import Trainer


def _variant(cfg, **sections):
    """``cfg`` with fields of its sections replaced: ``_variant(cfg, model={"iterations": 3})``."""
    changes = {}
    for name, values in sections.items():
        if isinstance(values, dict):
            changes[name] = dataclasses.replace(getattr(cfg, name), **values)
        else:
            changes[name] = values
    return dataclasses.replace(cfg, **changes)


@pytest.fixture(scope="module")
def training_set(tiny_cfg):
    from autoloop.sampling import TrainingSet

    cfg = _variant(tiny_cfg, sampling={"num_frames": 6, "augment": dataclasses.replace(tiny_cfg.sampling.augment, enabled=False)})
    return TrainingSet.build(cfg.data_roots, cfg.loops_db, cfg.sampling), cfg


@pytest.mark.parametrize("threads", [1, 2])
def test_overfitting_one_clip_lowers_total_and_loop_loss(training_set, threads):
    """40 steps on one fixed clip (same frames, same patches every step) from random weights at
    a moderate constant lr: the median total loss of the last 10 steps is under half the loss
    of the untrained network (step 0), and so is the loop loss.

    The reference is step 0, which every float path computes alike, and the last steps are
    summarised by their median: the first steps jump (to ~2x the start) and the path after
    them depends on the rounding of the CPU and the thread count (at lr 3e-4 and 30 steps a
    window-mean test passed at 0.47 on one CPU and failed at 0.84 on another). At lr 1e-4
    the fall is steady: the ratio was 0.24-0.30 at 1 and 2 threads on an AVX2 EPYC."""
    ts, cfg = training_set
    from autoloop.curriculum import CurriculumConfig

    cfg = _variant(cfg, steps=40, model={"iterations": 3, "structure_only_steps": 0},
                   optimizer={"schedule": "constant", "lr": 1e-4},
                   curriculum=CurriculumConfig(kind="constant", w0=1.0, wF=1.0))
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        trainer = Trainer(cfg, World(), ts)
        clip = shrink_clip(ts.sample(torch.Generator().manual_seed(3)), cfg.max_image_width)
        assert clip.num_loop_pairs >= 1
        records = [trainer.train_step([clip], [torch.Generator().manual_seed(5)]) for _ in range(cfg.steps)]
    finally:
        torch.set_num_threads(previous)
    total = np.array([r["loss"] for r in records])
    loop = np.array([r["loop"] for r in records])
    assert all(r["skipped"] == 0 and r["w_loop"] == 1.0 for r in records)
    assert np.median(total[-10:]) < 0.5 * total[0], total
    assert np.median(loop[-10:]) < 0.5 * loop[0], loop


def _snapshot(trainer):
    return {
        "weights": {k: v.clone() for k, v in trainer.module.state_dict().items()},
        "optimizer": copy.deepcopy(trainer.optimizer.state_dict()),
        "controller": copy.deepcopy(trainer.controller.state_dict()),
    }


def _equal(a, b) -> bool:
    """Exact equality of nested containers of tensors and numbers (tensors compared in full)."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return a == b or (a != a and b != b)  # NaN == NaN here


def _assert_same(a, b):
    for key in a["weights"]:
        assert torch.equal(a["weights"][key], b["weights"][key]), key
    # the moments and step counts; only param_groups' lr moves (the schedule follows the step index)
    assert _equal(a["optimizer"]["state"], b["optimizer"]["state"])
    assert _equal(a["controller"], b["controller"])


def test_non_finite_loss_skips_the_step_and_touches_nothing(training_set, one_thread):
    ts, cfg = training_set
    cfg = _variant(cfg, steps=4, model={"iterations": 3, "structure_only_steps": 0})
    trainer = Trainer(cfg, World(), ts)
    good = shrink_clip(ts.sample(torch.Generator().manual_seed(1)), cfg.max_image_width)
    trainer.train_step([good])  # one real step: optimiser moments and agent state exist
    before = _snapshot(trainer)
    w_before = trainer.w_loop

    bad = shrink_clip(ts.sample(torch.Generator().manual_seed(2)), cfg.max_image_width)
    bad.images[1] = float("nan")  # a corrupt frame: features and with them the losses become NaN
    record = trainer.train_step([bad])
    assert record["skipped"] == 1 and record["skipped_total"] == 1 and record["agent_stepped"] == 0
    assert not np.isfinite(record["loss"]) or not np.isfinite(record["grad_norm"])
    _assert_same(before, _snapshot(trainer))
    assert trainer.w_loop == w_before and record["next_w_loop"] == w_before
    assert trainer.step == 2  # the step index (and with it the schedule) moves on

    record = trainer.train_step([good])  # training goes on normally
    assert record["skipped"] == 0 and record["skipped_total"] == 1 and np.isfinite(record["loss"])


def test_schedule_is_dpvo_onecycle(tiny_cfg):
    """lr over 3,360 steps against the closed form of OneCycle with pct_start 0.01, linear
    annealing: from lr/25 up to lr at step 0.01·T − 1, then down to lr/25/1e4 at step T − 1."""
    cfg = _variant(tiny_cfg, steps=3360)
    trainer = Trainer(cfg, World())
    lrs = []
    for _ in range(cfg.steps):
        lrs.append(trainer.optimizer.param_groups[0]["lr"])
        trainer.optimizer.step()  # no gradients: parameters stay, only the schedule is walked
        trainer.scheduler.step()
    peak, total = 8e-5, 3360
    start, end, top = peak / 25, peak / 25 / 1e4, 0.01 * total - 1
    steps = np.arange(total)
    expected = np.where(steps <= top, start + (peak - start) * steps / top,
                        peak + (end - peak) * (steps - top) / (total - 1 - top))
    np.testing.assert_allclose(lrs, expected, rtol=1e-9, atol=1e-15)
    assert max(lrs) == pytest.approx(peak, rel=0.03) and lrs[-1] == pytest.approx(end)


def test_loss_tracker_scale_ignores_zero_losses():
    """The agent's normalisation scale is the mean of the first non-zero |L| (zeros carry no
    scale); an earlier version counted zeros and froze the scale at (few values) / 64."""
    from autoloop.curriculum.rewards import LossTracker

    rng = np.random.default_rng(0)
    values = np.concatenate([np.zeros(60), rng.uniform(0.5, 2.0, 200)])
    tracker = LossTracker(alpha=0.5, reference_steps=64)
    assert tracker.scale == 1.0
    for v in values:
        tracker.update(v)
    nonzero = values[values > 0]
    assert tracker.scale == pytest.approx(nonzero[:64].mean(), rel=1e-12)
    assert tracker.scale > 0.5  # not 4 values / 64


def test_shrink_clip_against_block_means(training_set):
    """Halving a 160x120 clip: images are the 2x2 block means, inverse depths one sample of each
    block, intrinsics halved; loop pairs and poses untouched."""
    ts, _ = training_set
    clip = ts.sample(torch.Generator().manual_seed(4))
    small = shrink_clip(clip, 80)
    n, _, h, w = clip.images.shape
    assert small.images.shape == (n, 3, h // 2, w // 2) and small.inverse_depth.shape == (n, h // 2, w // 2)
    blocks = clip.images.numpy().reshape(n, 3, h // 2, 2, w // 2, 2).mean(axis=(3, 5))
    np.testing.assert_allclose(small.images.numpy(), blocks, rtol=1e-5, atol=1e-3)
    depth_blocks = clip.inverse_depth.numpy().reshape(n, h // 2, 2, w // 2, 2)
    assert (np.abs(depth_blocks - small.inverse_depth.numpy()[:, :, None, :, None]) < 1e-7).any(axis=(2, 4)).all()
    np.testing.assert_allclose(small.intrinsics.numpy(), clip.intrinsics.numpy() * 0.5)
    assert torch.equal(small.loop_pairs, clip.loop_pairs) and torch.equal(small.world_to_camera.data, clip.world_to_camera.data)
    assert shrink_clip(clip, None) is clip and shrink_clip(clip, w) is clip


def test_scale_clip_is_what_the_vo_feeds_the_network(training_set):
    """Doubling a 160x120 clip (``image_scale: 2``): images are OpenCV's bilinear 2x of each frame
    (to one grey level: the VO's frames pass the same ``resize_frame``), inverse depths repeat
    each sample 2x2, intrinsics keep pixel centres; loop pairs and poses untouched."""
    import cv2

    from autoloop.geometry.camera import resized_intrinsics
    from autoloop.train.resize import scale_clip

    ts, _ = training_set
    clip = ts.sample(torch.Generator().manual_seed(4))
    big = scale_clip(clip, 2.0)
    n, _, h, w = clip.images.shape
    assert big.images.shape == (n, 3, 2 * h, 2 * w) and big.images.dtype == clip.images.dtype
    frame = clip.images[0].permute(1, 2, 0).numpy().round().astype(np.uint8)
    reference = cv2.resize(frame, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR).astype(np.float32)
    assert np.abs(big.images[0].permute(1, 2, 0).numpy() - reference).max() <= 1.0
    expected_depth = clip.inverse_depth.repeat_interleave(2, dim=1).repeat_interleave(2, dim=2)
    assert torch.equal(big.inverse_depth, expected_depth)
    torch.testing.assert_close(big.intrinsics, resized_intrinsics(clip.intrinsics, 2.0).to(clip.intrinsics.dtype))
    assert torch.equal(big.loop_pairs, clip.loop_pairs) and torch.equal(big.world_to_camera.data, clip.world_to_camera.data)
    assert scale_clip(clip, 1.0) is clip


def test_trainer_draws_clips_at_its_image_scale(training_set):
    ts, cfg = training_set
    cfg = dataclasses.replace(cfg, max_image_width=None)
    plain = Trainer(cfg, World(), ts)
    doubled = Trainer(dataclasses.replace(cfg, image_scale=2.0), World(), ts)
    small, big = plain.draw_clips(0)[0], doubled.draw_clips(0)[0]
    assert big.images.shape[-2:] == (2 * small.images.shape[-2], 2 * small.images.shape[-1])
    assert big.frame_ids == small.frame_ids  # the same clip, only resized
