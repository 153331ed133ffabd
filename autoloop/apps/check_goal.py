"""``scripts/check_goal.py MODEL/results.json --constant-velocity CV/results.json [--random RND/results.json]``:
the learning goal of README "Pretraining from scratch", scene by scene (autoloop/eval/goal.py).

Each file is a ``results.json`` of ``eval.py`` on the same ``--root``: the trained model (median
of its trials, the goal's count being 5), the constant-velocity baseline (``--baseline
constant-velocity``) and, optionally, the seeded random weights (no ``--weights``; without them
their ATE counts as the extent). Prints a Markdown table; exit status 0 when every scene meets
the goal, 1 when some scene misses it, 2 on bad input.

    python scripts/eval.py --dataset tartanair --root data/heldout --config configs/vo/synthetic.yaml \\
        --weights weights/intermediate/pretrain_continuation.pth --trials 5 --out runs/heldout
    python scripts/eval.py --dataset tartanair --root data/heldout --config configs/vo/synthetic.yaml \\
        --baseline constant-velocity --out runs/heldout_cv
    python scripts/check_goal.py runs/heldout/results.json --constant-velocity runs/heldout_cv/results.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

from autoloop.eval.goal import goal_table, learning_goal, read_medians
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["check_goal", "build_parser", "cli"]


def check_goal(model: Path, constant_velocity: Path, random: Path | None = None,
               extent_fraction: float = 0.10, ratio: float = 0.5) -> int:
    """Print the goal table; 0 when every scene meets the goal, else 1."""
    rows = learning_goal(read_medians(model), read_medians(constant_velocity),
                         read_medians(random) if random is not None else None, extent_fraction, ratio)
    print(goal_table(rows))
    return 0 if rows and all(row.met for row in rows) else 1


def build_parser() -> argparse.ArgumentParser:
    p = make_parser(__doc__)
    p.add_argument("model", type=Path, help="results.json of the trained model")
    p.add_argument("--constant-velocity", type=Path, required=True, help="results.json of the baseline")
    p.add_argument("--random", type=Path, default=None, help="results.json of the random weights (default: extent)")
    p.add_argument("--extent-fraction", type=float, default=0.10, help="ATE bound as a fraction of the extent")
    p.add_argument("--ratio", type=float, default=0.5, help="ATE bound as a multiple of each baseline")
    return p


def cli(argv=None) -> int:
    """``scripts/check_goal.py``; returns the exit status."""
    args = build_parser().parse_args(argv)
    return run_cli(lambda: check_goal(args.model, args.constant_velocity, args.random, args.extent_fraction,
                                      args.ratio), prog="check_goal")
