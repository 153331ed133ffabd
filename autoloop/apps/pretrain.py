"""``scripts/pretrain.py``: the whole synthetic pretraining recipe as one resumable command.

The recipe of README "Pretraining from scratch": render the training scenes, then train the
DPVO network from random weights in stages, each starting from the one before:

* ``stage1``: ``configs/pretrain_synthetic.yaml`` (3000 steps) from random weights, with DPVO's
  structure-only warm-up;
* ``stage2``: ``configs/pretrain_synthetic_stage2.yaml`` (500 steps) from stage 1's model;
* ``continuation``: the same config at lr 5e-5 for 1000 steps, from stage 2's model.

Each stage is an ordinary run of the trainer (``autoloop.train.main``) in ``OUT/<stage>``, so a
command stopped at any point (``--time-limit``, Ctrl-C, SIGTERM, a lost machine after its last
checkpoint) continues exactly when it is run again: a finished stage returns at once, a started
one resumes from its newest checkpoint, the scenes already rendered are kept.

    python scripts/pretrain.py --out runs/pretrain_synthetic --time-limit 120   # and again, until done
    python scripts/pretrain.py --out runs/pretrain_synthetic --until stage1       # stage 1 alone

The model to use is ``OUT/<last stage>/model.pth`` (printed at the end). ``--set KEY=VALUE``
applies to every stage after its own settings (e.g. smaller sizes for a quick look); a changed
setting is refused on resume, as ``finetune.py --resume`` refuses it. Exit status: 0 done or
stopped at the time limit (the last line says which), 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from autoloop.config import REPO_ROOT
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["Stage", "RECIPE", "TRAINING_SCENES", "VALIDATION_SCENES", "PretrainConfig", "main", "build_parser", "cli"]


@dataclass(frozen=True)
class Stage:
    """One training run of the recipe: its config, the overrides on top, where it starts."""

    name: str
    config: Path
    overrides: tuple[str, ...] = ()
    #: None: random weights (``--from-scratch``); else the stage whose model it starts from
    starts_from: Optional[str] = None
    #: in-run validation every this many steps (and after the last), about every 25 min of
    #: stage 1 on a 2-core CPU: a validation (2 scenes of 100 frames of VO) costs 2-3 min there
    validate_every: int = 500


RECIPE = (
    Stage("stage1", REPO_ROOT / "configs" / "pretrain_synthetic.yaml", validate_every=500),
    Stage("stage2", REPO_ROOT / "configs" / "pretrain_synthetic_stage2.yaml", starts_from="stage1",
          validate_every=250),
    Stage("continuation", REPO_ROOT / "configs" / "pretrain_synthetic_stage2.yaml",
          ("steps=1000", "optimizer.lr=5.0e-5"), starts_from="stage2", validate_every=250),
)
#: the training scenes (``make_synthetic.py`` flags of the README's recipe): 20 scenes, 6000 frames
TRAINING_SCENES = {"num_sequences": 20, "world": "mixed", "path": "mixed", "frames": 300, "width": 160,
                   "height": 120, "seed": 100}
#: the in-run validation's scenes: a room loop and a street figure-eight of 100 frames, seeds of
#: their own (neither the training scenes nor the held-out test scenes of seed 5000)
VALIDATION_SCENES = {**TRAINING_SCENES, "num_sequences": 2, "frames": 100, "seed": 6000}
VALIDATION_VO_CONFIG = REPO_ROOT / "configs" / "vo" / "synthetic.yaml"


@dataclass(frozen=True)
class PretrainConfig:
    #: where the training scenes are (rendered there when missing)
    data_root: Path = Path("data/pretrain")
    #: one run folder per stage under it
    out: Path = Path("runs/pretrain_synthetic")
    #: stop cleanly (with a checkpoint) after this many minutes of the stages' runs in all (the
    #: rendering not counted; a stage that starts trains at least one step); None: to the end
    time_limit_minutes: Optional[float] = None
    #: the last stage to run (None: all of RECIPE)
    until: Optional[str] = None
    #: ``KEY=VALUE`` for every stage, after its own
    overrides: list[str] = field(default_factory=list)
    #: the scenes' settings over TRAINING_SCENES (e.g. ``{"frames": 40}`` for a quick look); the
    #: validation scenes take them too, but keep their own count and seed
    scene_changes: dict = field(default_factory=dict)
    #: where the validation scenes are (rendered there when missing); None: no in-run validation
    validation_root: Optional[Path] = Path("data/pretrain_val")
    progress: bool = True

    def __post_init__(self) -> None:
        names = [stage.name for stage in RECIPE]
        if self.until is not None and self.until not in names:
            raise ValueError(f"until: unknown stage {self.until!r}; expected one of {names}")
        if self.time_limit_minutes is not None and self.time_limit_minutes <= 0:
            raise ValueError(f"time_limit_minutes must be > 0, got {self.time_limit_minutes}")
        unknown = sorted(set(self.scene_changes) - set(TRAINING_SCENES))
        if unknown:
            raise ValueError(f"scene_changes: unknown {unknown}; expected some of {sorted(TRAINING_SCENES)}")


def stages_to_run(until: Optional[str]) -> tuple[Stage, ...]:
    names = [stage.name for stage in RECIPE]
    return RECIPE if until is None else RECIPE[:names.index(until) + 1]


def _render_scenes(cfg: PretrainConfig) -> list[str]:
    """Render what is missing of both scene sets; returns the validation sequences' names."""
    from autoloop.data.synthetic import main as synthetic_main
    from autoloop.data.synthetic.config import SyntheticConfig

    # sequences already written with these settings are kept (make_synthetic skips them)
    synthetic_main(SyntheticConfig(**{**TRAINING_SCENES, **cfg.scene_changes}), cfg.data_root, progress=cfg.progress)
    if cfg.validation_root is None:
        return []
    own = {key: VALIDATION_SCENES[key] for key in ("num_sequences", "seed")}
    folders = synthetic_main(SyntheticConfig(**{**VALIDATION_SCENES, **cfg.scene_changes, **own}),
                             cfg.validation_root, progress=cfg.progress)
    return [Path(folder).relative_to(cfg.validation_root).as_posix() for folder in folders]


def _stage_config(cfg: PretrainConfig, stage: Stage, validation_sequences: list[str]):
    from autoloop.train import load_train_config
    from autoloop.train.config import SCRATCH

    validation = []
    if cfg.validation_root is not None:  # before the user's overrides, which may change any of it
        validation = [f"validation.every={stage.validate_every}", "validation.dataset=tartanair",
                      f"validation.root={cfg.validation_root}", f"validation.vo_config={VALIDATION_VO_CONFIG}",
                      f"validation.sequences=[{', '.join(validation_sequences)}]"]
    train_cfg = load_train_config(stage.config, [*stage.overrides, *validation, *cfg.overrides])
    weights = Path(SCRATCH) if stage.starts_from is None else cfg.out / stage.starts_from / "model.pth"
    return dataclasses.replace(train_cfg, data_roots=[cfg.data_root], weights=weights,
                               out=cfg.out / stage.name,
                               logging=dataclasses.replace(train_cfg.logging, progress=cfg.progress))


def _validator(train_cfg):
    if train_cfg.validation.every == 0:
        return None
    from autoloop.eval.validation import Validator

    return Validator(train_cfg.validation, train_cfg.out, train_cfg.data_roots, train_cfg.model.device)


def main(cfg: PretrainConfig) -> dict:
    """Render what is missing, then run (or resume, or skip when done) each stage in order.

    Returns ``{"stages": [the trainer's summary of each stage that ran], "finished": every stage
    asked for is done, "model": the newest stage's model.pth, "stopped_in": the stage the time
    limit stopped, or None}``.
    """
    from autoloop.train import main as train_main
    from autoloop.train.checkpoints import list_checkpoints

    validation_sequences = _render_scenes(cfg)
    summaries, stopped_in, model, trained_minutes = [], None, None, 0.0
    for stage in stages_to_run(cfg.until):
        remaining = None
        if cfg.time_limit_minutes is not None:
            remaining = cfg.time_limit_minutes - trained_minutes
            if remaining <= 0:
                stopped_in = stage.name
                break
        train_cfg = _stage_config(cfg, stage, validation_sequences)
        print(f"[pretrain] {stage.name}: {train_cfg.steps} steps of {stage.config.name}"
              f"{' ' + ' '.join(stage.overrides) if stage.overrides else ''}, from "
              f"{'random weights' if stage.starts_from is None else train_cfg.weights}", flush=True)
        started = time.monotonic()
        summary = train_main(train_cfg, resume=bool(list_checkpoints(train_cfg.out)),
                             time_limit_minutes=remaining, validator=_validator(train_cfg))
        trained_minutes += (time.monotonic() - started) / 60.0
        summaries.append({"stage": stage.name, **{k: v for k, v in summary.items() if k != "last"}})
        model = summary["model"]
        if not summary["finished"]:
            stopped_in = stage.name
            break
    finished = stopped_in is None
    if finished:
        print(f"[pretrain] done: {model}", flush=True)
    else:
        print(f"[pretrain] stopped at the time limit in {stopped_in}; run the same command again to continue",
              flush=True)
    return {"stages": summaries, "finished": finished, "model": model, "stopped_in": stopped_in}


def build_parser() -> argparse.ArgumentParser:
    p = make_parser(__doc__)
    defaults = PretrainConfig()
    p.add_argument("--data-root", type=Path, default=defaults.data_root, help="training scenes (rendered if missing)")
    p.add_argument("--out", type=Path, default=defaults.out, help="one run folder per stage under it")
    p.add_argument("--time-limit", type=float, default=None, metavar="MINUTES",
                   help="stop cleanly after this many minutes of training in all, rendering not counted "
                        "(rerun the same command to continue)")
    p.add_argument("--until", choices=[stage.name for stage in RECIPE], default=None, help="the last stage to run")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="trainer config override for every stage (repeatable)")
    p.add_argument("--scene", dest="scene_changes", action="append", default=[], metavar="KEY=VALUE",
                   help=f"training-scene setting over the recipe's ({', '.join(TRAINING_SCENES)}; repeatable)")
    p.add_argument("--validation-root", type=Path, default=defaults.validation_root,
                   help="the in-run validation's scenes (rendered if missing)")
    p.add_argument("--no-validation", action="store_true", help="no in-run validation")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _scene_changes(items: list[str]) -> dict:
    changes = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in TRAINING_SCENES:
            raise ValueError(f"--scene {item!r}: expected KEY=VALUE with KEY one of {list(TRAINING_SCENES)}")
        changes[key] = type(TRAINING_SCENES[key])(value)
    return changes


def cli(argv=None) -> int:
    """``scripts/pretrain.py``; returns the exit status."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        main(PretrainConfig(data_root=args.data_root, out=args.out, time_limit_minutes=args.time_limit,
                            until=args.until, overrides=list(args.overrides),
                            scene_changes=_scene_changes(args.scene_changes),
                            validation_root=None if args.no_validation else args.validation_root,
                            progress=not args.no_progress))
        return 0

    return run_cli(body)
