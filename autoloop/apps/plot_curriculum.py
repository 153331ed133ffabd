"""``scripts/plot_curriculum.py``: run the DDPG loop-weight agent on a toy problem and plot its w_loop trace as a PNG.

The toy makes the loop loss a known function of the weight with a known optimum, so the plot
shows whether and how fast the agent settles (see autoloop/curriculum/plot.py).

    python scripts/plot_curriculum.py --optimum 0.55 --seed 0 --out runs/curriculum_toy.png
    python scripts/plot_curriculum.py --optimum 0.3 0.75 --lag 0.9 --config configs/curriculum.yaml

Exit status: 0 success, 2 bad input.
"""

from __future__ import annotations

from pathlib import Path

from autoloop.curriculum.plot import ToyPlotOptions
from autoloop.utils.cli import add_config_arguments, make_parser, run_cli

__all__ = ["build_parser", "cli"]


def build_parser():
    p = make_parser(__doc__)
    d = ToyPlotOptions()
    p.add_argument("--optimum", type=float, nargs="+", default=list(d.optimum),
                   help="optimal weight(s) of the toy; one panel row per value (default 0.55)")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the agent (the toy noise uses seed + 1000)")
    p.add_argument("--steps", type=int, default=d.steps, help="training steps (paper: 3360)")
    p.add_argument("--lag", type=float, default=d.lag, help="response lag of the toy in [0, 1)")
    p.add_argument("--noise", type=float, default=d.noise, help="std of the toy loss noise")
    p.add_argument("--out", type=Path, default=d.out, help="output PNG")
    add_config_arguments(p, "the CurriculumConfig defaults (configs/curriculum.yaml holds them)")
    return p


def cli(argv=None) -> int:
    """``scripts/plot_curriculum.py``; returns the exit status."""
    args = build_parser().parse_args(argv)

    def body():
        from autoloop.config import load_config
        from autoloop.curriculum import CurriculumConfig
        from autoloop.curriculum.plot import main as plot_main

        cfg = load_config(CurriculumConfig, args.config, args.overrides)
        plot_main(cfg, ToyPlotOptions(optimum=tuple(args.optimum), seed=args.seed, steps=args.steps, lag=args.lag,
                                      noise=args.noise, out=args.out))

    return run_cli(body)

