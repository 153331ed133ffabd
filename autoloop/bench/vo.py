"""``bench.py vo``: frames per second of the streaming VO, with a per-stage breakdown.

A generated sequence (``autoloop.data.synthetic``, 480×640 by default) runs through
``autoloop.inference.VisualOdometry`` at a VO config (``configs/vo/default.yaml``: DPVO's
default) with the network's random initial weights or ``--weights`` (timing does not depend
on the weights, only on the number of edges, which the keyframe decisions change a little).
Random weights barely move patches, so the motion probe would skip every frame before
initialisation: without ``--weights`` the bench sets ``motion_probe_thresh=0`` (override
with ``--set``).

Reported, as one JSON object:

* frames/s over the frames after initialisation (the first ``init_frames`` keyframes and
  their ``init_iterations`` rounds are the warm-up), wall and process CPU time per frame;
* per-stage CPU and wall seconds per frame: encoders (``patchify.fnet`` / ``inet``),
  correlation (``FeatureMemory.correlation``), update operator, BA (the ``ba`` call of a
  round), bookkeeping (everything else: patch draw, reprojection, edges, keyframe test);
* FLOPs per frame (``FlopCounterMode``: matrix products and convolutions, 2 per multiply-add;
  the correlation kernel by its formula), counted over the last ``--count-frames`` frames;
* this machine's ``torch.mm`` rate on 2048² matrices in the precision the run uses (and
  fp32), measured in the same run before and after the frames, and the whole per-frame work
  as a fraction of the higher of the two: ``FLOPs per frame / (CPU seconds per frame × mm FLOP
  per CPU second)``. (The first products of a process ran measurably slower, so the rate
  before alone would flatter the fraction.)
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch

from autoloop.bench.step_profile import StageClock, higher_rate, mm_rates, module_timers, network_timers

__all__ = ["add_arguments", "run"]

STAGES = ("encoders", "correlation", "update", "ba")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench.py vo``."""
    parser.add_argument("--frames", type=int, default=40, help="frames of the generated sequence")
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--config", default="configs/vo/default.yaml", help="VO config YAML")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a VO config value (repeatable), e.g. --set precision=fp32")
    parser.add_argument("--weights", default=None, help="checkpoint (default: random initial weights)")
    parser.add_argument("--count-frames", type=int, default=3, help="last frames whose FLOPs are counted")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)


def _sequence(frames: int, height: int, width: int, seed: int):
    """Images (uint8 BGR, H×W×3), timestamps, full-resolution intrinsics and the (N, 7)
    camera-to-world truth of a generated run."""
    from autoloop.data.synthetic import SyntheticConfig, generate
    from autoloop.data.tartanair import TartanAirSequence

    with tempfile.TemporaryDirectory() as folder:
        seq = TartanAirSequence(generate(folder, SyntheticConfig(frames=frames, width=width, height=height,
                                                                 seed=seed))[0])
        images = [seq.load_image(i) for i in range(frames)]
        intrinsics = [float(v) for v in seq.intrinsics_tensor().reshape(-1)[:4]]
        truth = seq.camera_to_world_np.copy()
    return images, [0.1 * i for i in range(frames)], intrinsics, truth


def _track_timed(vo, clock, stamps, images, frames: int, counted: int):
    """Track every frame: the initialised frames timed (wall and CPU, per stage through ``clock``),
    the last ``counted`` frames FLOP-counted instead; ``(timed frames, wall, cpu, flops, trajectory)``."""
    from autoloop.bench.train_step import _counter

    timed_frames, wall, cpu, flops = 0, 0.0, 0.0, 0
    wrapped = False
    with module_timers(clock, network_timers(vo.net)):
        for index, (stamp, image) in enumerate(zip(stamps, images)):
            if not wrapped and vo.features is not None:  # allocated by the first track()
                vo.features.correlation = clock.timed("correlation", vo.features.correlation)
                wrapped = True
            if index >= frames - counted:  # FLOPs of the last frames (not timed)
                clock.enabled = False
                counter = _counter()
                with counter:
                    vo.track(stamp, image)
                flops += counter.get_total_flops()
                continue
            clock.enabled = vo.is_initialized
            w, c = time.perf_counter(), time.process_time()
            vo.track(stamp, image)
            if clock.enabled:
                wall += time.perf_counter() - w
                cpu += time.process_time() - c
                timed_frames += 1
        clock.enabled = False
        trajectory = vo.finish()
    return timed_frames, wall, cpu, flops, trajectory


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark (see the module docstring); returns the JSON-ready result."""
    import autoloop.inference.vo as vo_module
    from autoloop.config import load_config
    from autoloop.inference import VisualOdometry, VOConfig
    from autoloop.inference.config import resolve_precision
    from autoloop.model.checkpoint import load_model
    from autoloop.model.dpvo_net import DPVONet
    from autoloop.ops._backend import backend_info

    torch.manual_seed(args.seed)
    device = torch.device(args.device)
    overrides = list(args.overrides)
    if not args.weights and not any(o.startswith("motion_probe_thresh=") for o in overrides):
        overrides.insert(0, "motion_probe_thresh=0")  # random weights: keep every frame
    cfg = load_config(VOConfig, args.config, overrides)
    dtype = resolve_precision(cfg.precision, device)
    net = load_model(args.weights) if args.weights else DPVONet()
    images, stamps, intrinsics, _ = _sequence(args.frames, args.height, args.width, args.seed)
    rates_before = mm_rates(dtype)

    vo = VisualOdometry(net, cfg, intrinsics, device=device, seed=args.seed)
    clock = StageClock(STAGES)
    clock.enabled = False
    original_ba = vo_module.ba
    vo_module.ba = clock.timed("ba", original_ba)  # the round's BA call, for this run only
    counted = max(0, min(args.count_frames, args.frames // 4))
    try:
        timed_frames, wall, cpu, flops, trajectory = _track_timed(vo, clock, stamps, images, args.frames, counted)
    finally:
        vo_module.ba = original_ba

    per = max(timed_frames, 1)
    flops_per_frame = flops / max(counted, 1)
    rates_after = mm_rates(dtype)
    rate_used = higher_rate(rates_before, rates_after, dtype)
    stages_cpu = {k: v / per for k, v in clock.cpu.items()}
    stages_cpu["bookkeeping"] = cpu / per - sum(stages_cpu.values())
    stages_wall = {k: v / per for k, v in clock.wall.items()}
    stages_wall["bookkeeping"] = wall / per - sum(stages_wall.values())
    return {
        "benchmark": "vo",
        "backend": backend_info(),
        "config": {"file": args.config, "overrides": overrides, "frames": args.frames,
                   "height": args.height, "width": args.width, "patches_per_frame": cfg.patches_per_frame,
                   "precision": cfg.precision, "compute_dtype": str(dtype).replace("torch.", ""),
                   "device": str(device), "threads": torch.get_num_threads(),
                   "weights": args.weights or "random initial weights"},
        "timed_frames": timed_frames,
        "frames_per_second_wall": timed_frames / wall if wall else None,
        "frames_per_second_cpu": timed_frames / cpu if cpu else None,
        "per_frame_cpu_s": stages_cpu,
        "per_frame_wall_s": stages_wall,
        "flops_per_frame": flops_per_frame,
        "flops_counted_over_frames": counted,
        "mm_rate_before": rates_before,
        "mm_rate_after": rates_after,
        "fraction_of_mm_rate": (flops_per_frame / ((cpu / per) * rate_used)) if cpu and counted else None,
        "fraction_how": "FLOPs per frame / (CPU seconds per frame x torch.mm FLOP per CPU second in the "
                        "precision used: the higher of the rates measured before and after the run)",
        "keyframes_at_end": int(vo.num_keyframes),
        "edges_at_end": int(vo.num_edges),
        "trajectory_poses": len(trajectory.timestamps),
    }
