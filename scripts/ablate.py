#!/usr/bin/env python
"""The curriculum ablation: fine-tune a checkpoint under each w_loop curriculum, 5 seeds, score each.

    python scripts/ablate.py --weights weights/dpvo_synthetic.pth --data-root data/revisit \\
        --loops data/revisit_loops.db --heldout data/heldout --out runs/ablation
    python scripts/ablate.py ... --seeds 0 1 --arms ddpg none --steps 30     # a smaller rerun

Writes runs.csv / runs.json, results.md (median and IQR per arm, the paper's ordering beside the
measured one) and ablation.png into --out; rerunning resumes. See autoloop/apps/ablate.py.
Exit status: 0 done, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    from autoloop.apps.ablate import ARMS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__.split("\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", type=Path, required=True, help="checkpoint every arm starts from")
    p.add_argument("--data-root", type=Path, required=True, help="training scenes with revisits")
    p.add_argument("--loops", type=Path, required=True, help="their loop database")
    p.add_argument("--heldout", type=Path, required=True, help="held-out scenes (TartanAir layout)")
    p.add_argument("--sequences", nargs="*", default=[], help="held-out sequence names (default: all)")
    p.add_argument("--out", type=Path, default=Path("runs/ablation"))
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--steps", type=int, default=60, help="fine-tuning steps per run")
    p.add_argument("--train-config", type=Path, default=Path("configs/finetune_tiny.yaml"))
    p.add_argument("--train-set", dest="train_overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--vo-config", type=Path, default=Path("configs/vo/synthetic.yaml"))
    p.add_argument("--vo-set", dest="vo_overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--trials", type=int, default=1, help="VO runs per held-out sequence (median)")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--revisit-min-gap", type=int, default=50, help="frames between the two views of a revisit")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from autoloop.utils.cli import run_cli

    def body() -> int:
        from autoloop.apps.ablate import AblationConfig
        from autoloop.apps.ablate import main as ablate

        ablate(AblationConfig(weights=args.weights, data_root=args.data_root, loops_db=args.loops,
                              heldout_root=args.heldout, out=args.out, heldout_sequences=list(args.sequences),
                              arms=list(args.arms), seeds=list(args.seeds), train_config=args.train_config,
                              train_overrides=list(args.train_overrides), steps=args.steps,
                              vo_config=args.vo_config, vo_overrides=list(args.vo_overrides), trials=args.trials,
                              max_frames=args.max_frames, revisit_min_gap=args.revisit_min_gap))
        return 0

    return run_cli(body)


if __name__ == "__main__":
    sys.exit(main())
