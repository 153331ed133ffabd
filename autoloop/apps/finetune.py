"""``scripts/finetune.py`` (and ``torchrun ... scripts/finetune.py``): the trainer's command line.

Builds the :class:`~autoloop.train.config.TrainConfig` from the YAML file and the flags, the
evaluation-backed validator when ``validation.every`` asks for one, and runs
:func:`autoloop.train.run.main`. Exit status: 0 done, 2 bad config / data / refused resume (the
message says why), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

from autoloop.utils.cli import run_cli

__all__ = ["build_parser", "cli"]

USAGE = """examples:
  python scripts/finetune.py --config configs/finetune.yaml --data-root data/tartanair --loops loops.db \\
      --weights dpvo.pth --out runs/autoloop
  python scripts/finetune.py --config configs/finetune.yaml ... --out runs/autoloop --resume
  torchrun --nproc_per_node 2 scripts/finetune.py --config configs/finetune.yaml ...
  python scripts/finetune.py --config configs/finetune_tiny.yaml --data-root demo_out/data \\
      --loops demo_out/loops.db --weights demo_out/start_model.pth --out runs/tiny --set curriculum.kind=cosine
  python scripts/finetune.py --config configs/pretrain_synthetic.yaml --from-scratch --time-limit 120 ...
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="Fine-tune DPVO with the loop-closure loss and the DDPG-set w_loop.",
                                epilog=USAGE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, default=None, help="YAML config (default: configs/finetune.yaml values)")
    p.add_argument("--data-root", dest="data_roots", type=Path, action="append", default=None, metavar="DIR",
                   help="dataset root with TartanAir-layout sequences (repeatable; overrides data_roots)")
    p.add_argument("--loops", type=Path, default=None, metavar="FILE", help="loop database (overrides loops_db)")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--weights", type=Path, default=None,
                       help="starting weights: upstream dpvo.pth or an AutoLoop checkpoint (this or --from-scratch "
                            "is required, unless the config sets weights)")
    start.add_argument("--from-scratch", action="store_true",
                       help="start from seeded random weights with the structure-only warm-up (config: weights: scratch)")
    p.add_argument("--out", type=Path, default=None, metavar="RUN_DIR", help="run folder (overrides out)")
    p.add_argument("--steps", type=int, default=None, help="optimiser steps (overrides steps)")
    p.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR from its newest checkpoint")
    p.add_argument("--time-limit", type=float, default=None, metavar="MINUTES",
                   help="stop cleanly after this many minutes of training, with a checkpoint (continue with --resume)")
    p.add_argument("--force", action="store_true",
                   help="with --resume: continue although the config or the data differ from the checkpoint's")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. --set optimizer.lr=1e-4 --set curriculum.kind=cosine (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _config_from_args(args):
    from autoloop.train.config import SCRATCH, load_train_config

    cfg = load_train_config(args.config, args.overrides)
    changes = {}
    if args.data_roots is not None:
        changes["data_roots"] = list(args.data_roots)
    for name in ("loops", "weights", "out", "steps"):
        value = getattr(args, name)
        if value is not None:
            changes["loops_db" if name == "loops" else name] = value
    if args.from_scratch:
        changes["weights"] = Path(SCRATCH)
    if args.force:
        changes["force_resume"] = True
    if args.no_progress:
        changes["logging"] = dataclasses.replace(cfg.logging, progress=False)
    return dataclasses.replace(cfg, **changes)


def _validator(cfg):
    """The evaluation-backed validator of ``cfg.validation`` (rank 0 validates), or None when off."""
    if cfg.validation.every == 0 or int(os.environ.get("RANK", "0")) != 0:
        return None
    from autoloop.eval.validation import Validator

    return Validator(cfg.validation, cfg.out, cfg.data_roots, cfg.model.device)


def cli(argv=None) -> int:
    """``scripts/finetune.py``; returns the exit status (rank 0 alone prints the backend line)."""
    args = build_parser().parse_args(argv)

    def body() -> None:
        from autoloop.train.run import main

        cfg = _config_from_args(args)
        main(cfg, resume=args.resume, time_limit_minutes=args.time_limit, validator=_validator(cfg))

    return run_cli(body, backend=int(os.environ.get("RANK", "0")) == 0, prog="finetune",
                   interrupted_message="interrupted; rerun with --resume to continue from the last checkpoint")
