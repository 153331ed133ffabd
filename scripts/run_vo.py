#!/usr/bin/env python
"""Run visual odometry on a folder of images or a video; write a TUM trajectory and a top-view PNG.

    python scripts/run_vo.py --images frames/ --calib "458.654 457.296 367.215 248.375 -0.2834 0.0740 0.0002 0.00002" \\
        --weights dpvo.pth --out traj.txt --plot traj.png
    python scripts/run_vo.py --images video.mp4 --calib calib.txt --weights dpvo.pth --stride 2
    python scripts/run_vo.py --images data/synthetic/room_loop_000 --oracle --out traj.txt   # ground-truth oracle

--calib: "fx fy cx cy [k1 k2 p1 p2 [k3]]" or a file holding those numbers (distortion -> undistorted).
Timestamps come from the file names when they are numbers (16+ digit integers: nanoseconds), else
the frame index; evo_ape reads the output directly: evo_ape tum groundtruth.txt traj.txt -as
Exit status: 0 done, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import sys
from pathlib import Path


def build_parser():
    from autoloop.utils.cli import make_parser

    p = make_parser(__doc__)
    p.add_argument("--images", type=Path, required=True, help="image folder or video file")
    p.add_argument("--calib", default=None, help='"fx fy cx cy [k1 k2 p1 p2 [k3]]" or a file with those numbers')
    p.add_argument("--weights", type=Path, default=None, help="checkpoint (omitted: random weights)")
    p.add_argument("--config", type=Path, default=Path("configs/vo/default.yaml"), help="VO config YAML")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="VO config override (repeatable)")
    p.add_argument("--stride", type=int, default=1, help="use every S-th frame")
    p.add_argument("--out", type=Path, default=Path("traj.txt"), help="TUM trajectory (default traj.txt)")
    p.add_argument("--plot", type=Path, default=None, help="top-view PNG")
    p.add_argument("--oracle", action="store_true",
                   help="ground-truth oracle update; --images must be a TartanAir-layout sequence folder")
    p.add_argument("--max-frames", type=int, default=None, help="only the first N frames")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--seed", type=int, default=1234, help="seed of the VO's random draws (default 1234)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from autoloop.utils.cli import run_cli

    def body() -> None:
        from autoloop.inference.run_vo import RunVOConfig, main as run_vo_main

        run_vo_main(RunVOConfig(images=args.images, calib=args.calib, weights=args.weights, config=args.config,
                                overrides=list(args.overrides), stride=args.stride, out=args.out, plot=args.plot,
                                oracle=args.oracle, device=args.device, seed=args.seed, max_frames=args.max_frames,
                                progress=not args.no_progress))

    return run_cli(body)


if __name__ == "__main__":
    sys.exit(main())
