"""``bench.py vo-precision``: the streaming VO in two precisions on one device, same frames, same seed.

A generated 480×640 sequence runs through ``autoloop.inference`` twice, in ``--precisions``
(default fp32 and fp16, the GPU check's pair), with the same network (``--weights``, or the
random initial weights with the motion probe off) and the same seed. Reported: frames per
second of each (after a warm-up run, ``torch.cuda.synchronize`` around the timing), the
speed-up, and how far the trajectories differ: the ATE of the second against the first
(Sim(3)-aligned, evo, as ``eval.py`` scores) and each against the ground truth.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--config", default="configs/vo/default.yaml", help="VO config YAML")
    parser.add_argument("--precisions", nargs=2, default=["fp32", "fp16"], metavar=("FIRST", "SECOND"))
    parser.add_argument("--weights", default=None, help="checkpoint (default: random initial weights)")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--seed", type=int, default=1234)


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run(args: argparse.Namespace) -> dict:
    from autoloop.bench.vo import _sequence
    from autoloop.config import load_config, resolve_config_path
    from autoloop.eval.metrics import ate
    from autoloop.inference import VisualOdometry, VOConfig
    from autoloop.inference.api import load_network
    from autoloop.inference.trajectory import Trajectory

    device = torch.device(args.device)
    overrides = [] if args.weights else ["motion_probe_thresh=0"]
    net = load_network(args.weights, seed=args.seed, device=device)
    images, stamps, intrinsics, truth = _sequence(args.frames, args.height, args.width, 0)
    result: dict = {"benchmark": "vo-precision", "device": str(device), "frames": args.frames,
                    "size": [args.height, args.width], "weights": args.weights or "random initial weights"}
    rows = {}
    for precision in args.precisions:
        cfg = load_config(VOConfig, resolve_config_path(args.config), [*overrides, f"precision={precision}"])
        for attempt in ("warm-up", "timed"):
            vo = VisualOdometry(net, cfg, intrinsics, device=device, seed=args.seed)
            _synchronize(device)
            start = time.perf_counter()
            for stamp, image in zip(stamps, images):
                vo.track(stamp, image)
            trajectory = vo.finish()
            _synchronize(device)
            seconds = time.perf_counter() - start
        rows[precision] = trajectory.pose_rows()
        result[precision] = {"fps": args.frames / seconds, "seconds": seconds,
                             "ate_vs_truth": _ate(ate, Trajectory, stamps, rows[precision], truth)}
    first, second = args.precisions
    result["speedup"] = result[second]["fps"] / result[first]["fps"]
    result["ate_second_vs_first"] = _ate(ate, Trajectory, stamps, rows[second], rows[first])
    result["max_position_difference"] = float(np.abs(rows[second][:, :3] - rows[first][:, :3]).max())
    return result


def _ate(ate, trajectory_cls, stamps, estimate: np.ndarray, reference: np.ndarray):
    try:
        est = trajectory_cls.from_rows(np.asarray(stamps), estimate).to_evo()
        ref = trajectory_cls.from_rows(np.asarray(stamps), reference).to_evo()
        return float(ate(est, ref).rmse)
    except Exception as err:  # noqa: BLE001 - a degenerate (unmoving) trajectory cannot be aligned
        return f"not aligned: {err}"
