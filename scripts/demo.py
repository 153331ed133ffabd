#!/usr/bin/env python
"""The whole AutoLoop chain on the built-in synthetic data (what `make demo` runs).

    python scripts/demo.py --out demo_out [--frames 240] [--train-steps 12] [--trials 1] [--weights dpvo.pth]

Renders training and held-out scenes, builds the loop database, fine-tunes with
configs/finetune_tiny.yaml, evaluates the starting and the fine-tuned weights (and the
ground-truth oracle) on the held-out scenes, and writes a before/after table. Rerunning resumes.
"""

import sys
from pathlib import Path

from autoloop.demo import DemoConfig, main
from autoloop.utils.cli import make_parser, run_cli


def parse(argv=None) -> DemoConfig:
    d = DemoConfig()
    p = make_parser(__doc__)
    p.add_argument("--out", type=Path, default=d.out, help="output folder (default demo_out)")
    p.add_argument("--frames", type=int, default=d.frames, help="frames per training scene")
    p.add_argument("--heldout-frames", type=int, default=d.heldout_frames, help="frames per held-out scene")
    p.add_argument("--width", type=int, default=d.width)
    p.add_argument("--height", type=int, default=d.height)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--train-steps", type=int, default=d.train_steps, help="fine-tuning steps (0 skips)")
    p.add_argument("--trials", type=int, default=d.eval_trials, help="VO runs per held-out scene")
    p.add_argument("--weights", type=Path, default=None, help="DPVO/AutoLoop checkpoint to start from")
    a = p.parse_args(argv)
    return DemoConfig(out=a.out, frames=a.frames, heldout_frames=a.heldout_frames, width=a.width,
                      height=a.height, seed=a.seed, train_steps=a.train_steps, eval_trials=a.trials,
                      weights=a.weights)


if __name__ == "__main__":
    config = parse()
    sys.exit(run_cli(lambda: main(config) and None, backend=False))
