"""``scripts/demo.py`` (what ``make demo`` runs): the whole AutoLoop chain on the built-in data.

    python scripts/demo.py --out demo_out [--frames 240] [--train-steps 12] [--trials 1] [--weights FILE|random]

1. render synthetic scenes in TartanAir's layout: training scenes with revisits, and held-out
   scenes that training never sees — ``autoloop.data.synthetic``;
2. build the loop-closure database over the training scenes and print its report —
   ``autoloop.loops``;
3. fine-tune with ``configs/finetune_tiny.yaml`` (loop clips, flow + pose + loop losses, w_loop
   from the DDPG agent, checkpoints, TensorBoard) — ``autoloop.train``;
4. evaluate the starting and the fine-tuned weights on the held-out scenes (VO, evo ATE after
   Sim(3) alignment, FPS), and the ground-truth oracle as the floor of the chain —
   ``autoloop.inference`` + ``autoloop.eval``;
5. one before/after table and a guide to the files written.

By default the chain starts from the built-in model, ``weights/dpvo_synthetic.pth`` (DPVO's network
trained here from random weights on generated scenes: it knows only the generated worlds), so
the table compares a trained model with its fine-tuned self. ``--weights dpvo.pth`` starts from
DPVO's checkpoint instead, ``--weights random`` from seeded random weights (the numbers then show
the pieces working together, not accuracy). Every stage resumes: a second run reuses what the
first wrote.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from autoloop.config import BUILTIN_WEIGHTS, REPO_ROOT
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["DemoConfig", "main", "parse_config", "cli"]


#: training scenes (revisiting paths, so the loop database has pairs) and held-out scenes
TRAIN_SCENES = (("room", "loop"), ("street", "figure8"), ("room", "back_and_forth"))
HELDOUT_SCENES = (("room", "revisit"), ("street", "loop"))
#: fine-tuning a trained start as it was trained (frames upsampled 2x, 24 patches, no warm-up),
#: gently; configs/finetune_tiny.yaml's own values suit a start from random weights
TRAINED_START_OVERRIDES = ("max_image_width=null", "image_scale=2.0", "model.patches_per_image=24",
                           "model.structure_only_steps=0", "optimizer.lr=1.0e-5")


@dataclass(frozen=True)
class DemoConfig:
    """Options of the demo (command line: ``scripts/demo.py``)."""

    #: output folder (``data/``, ``loops.db``, ``finetune/``, ``eval_*/``, ``results.md``).
    out: Path = Path("demo_out")
    #: frames per training scene.
    frames: int = 240
    #: frames per held-out scene.
    heldout_frames: int = 80
    #: image width and height of the synthetic scenes (the built-in model's 160x120).
    width: int = 160
    height: int = 120
    #: master seed of every stage (held-out scenes use seeds from 1000 on).
    seed: int = 0
    #: fine-tuning steps (``configs/finetune_tiny.yaml`` otherwise; 0 skips stages 3-4's "after").
    train_steps: int = 12
    #: VO runs per held-out scene (the paper: 5; the ATE is their median).
    eval_trials: int = 1
    #: DPVO / AutoLoop checkpoint to start from (None: seeded random weights).
    weights: Optional[Path] = BUILTIN_WEIGHTS
    #: VO config of the evaluation, in ``configs/vo/`` (synthetic.yaml: the built-in model's, at
    #: 160x120 with frames upsampled 2x).
    vo_config: str = "synthetic.yaml"


def _banner(text: str) -> None:
    print(f"\n=== {text} ===", flush=True)


def make_scenes(cfg: DemoConfig) -> tuple[Path, Path]:
    """Render the training and held-out scenes; returns their two roots."""
    from autoloop.data.synthetic import SyntheticConfig, generate

    train_root, heldout_root = cfg.out / "data" / "train", cfg.out / "data" / "heldout"
    for index, (world, path) in enumerate(TRAIN_SCENES):
        scene = SyntheticConfig(world=world, path=path, frames=cfg.frames, width=cfg.width,
                                height=cfg.height, seed=cfg.seed + index)
        generate(train_root / f"scene{index}", scene, progress=True)
    for index, (world, path) in enumerate(HELDOUT_SCENES):
        scene = SyntheticConfig(world=world, path=path, frames=cfg.heldout_frames, width=cfg.width,
                                height=cfg.height, seed=cfg.seed + 1000 + index)
        generate(heldout_root / f"heldout{index}", scene, progress=True)
    return train_root, heldout_root


def build_loops(cfg: DemoConfig, root: Path) -> Path:
    from autoloop.config import load_config
    from autoloop.loops.build import main as build_main
    from autoloop.loops.config import LoopConfig

    loops_cfg = load_config(LoopConfig, REPO_ROOT / "configs" / "loops.yaml")
    return build_main(loops_cfg, root, cfg.out / "loops.db", report=True, progress=True)


def starting_weights(cfg: DemoConfig) -> Path:
    """The weights both "before" and fine-tuning start from: ``cfg.weights`` or seeded random ones."""
    if cfg.weights is not None:
        return Path(cfg.weights)
    import torch

    from autoloop.model.network import AutoLoopNet
    from autoloop.utils.io import atomic_torch_save

    path = cfg.out / "start_model.pth"
    if not path.is_file():
        torch.manual_seed(cfg.seed)
        atomic_torch_save(AutoLoopNet().state_dict(), path)
    return path


def finetune(cfg: DemoConfig, train_root: Path, db_path: Path, weights: Path) -> Path:
    """Fine-tune from ``weights``; returns the exported ``model.pth`` (resumes a finished or cut run)."""
    from autoloop.train import load_train_config
    from autoloop.train import main as train_main
    from autoloop.train.checkpoints import list_checkpoints

    overrides = [*(TRAINED_START_OVERRIDES if cfg.weights is not None else ()), f"steps={cfg.train_steps}"]
    train_cfg = load_train_config(REPO_ROOT / "configs" / "finetune_tiny.yaml", overrides)
    run_dir = cfg.out / "finetune"
    train_cfg = dataclasses.replace(train_cfg, data_roots=[train_root], loops_db=db_path,
                                    weights=weights, out=run_dir, seed=cfg.seed)
    train_main(train_cfg, resume=bool(list_checkpoints(run_dir)))
    return run_dir / "model.pth"


def evaluate(cfg: DemoConfig, heldout_root: Path, name: str, weights: Optional[Path], oracle: bool = False):
    from autoloop.eval import EvalConfig
    from autoloop.eval import main as eval_main

    # Random weights barely move patches, so DPVO's motion probe (skip frames whose probe
    # update moves patches < 2 px) would skip every frame and the VO would never initialise:
    # the demo switches the probe off then, so the chain still produces a trajectory.
    overrides = ["motion_probe_thresh=0.0"] if cfg.weights is None and not oracle else []
    # the held-out scenes by name (the reader's default list is DPVO's 32 TartanAir trajectories)
    scenes = sorted(p.parent.relative_to(heldout_root).as_posix() for p in heldout_root.glob("*/*/pose_left.txt"))
    eval_cfg = EvalConfig(dataset="tartanair", root=heldout_root, out=cfg.out / f"eval_{name}", sequences=scenes,
                          weights=weights, trials=1 if oracle else cfg.eval_trials, seed=1234,
                          vo_config=REPO_ROOT / "configs" / "vo" / cfg.vo_config, vo_overrides=overrides,
                          oracle=oracle)
    return eval_main(eval_cfg)


def _cell(value, digits: int) -> str:
    return "failed" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def comparison_table(runs: dict) -> str:
    """Markdown: one row per held-out scene, ATE (m) and FPS of each run side by side."""
    names = [name for name in runs if runs[name] is not None]
    header = "| scene | " + " | ".join(f"{n} ATE [m] | {n} FPS" for n in names) + " |"
    lines = [header, "|" + "---|" * (1 + 2 * len(names))]
    scenes = [s.name for s in runs[names[0]].sequences]
    for scene in scenes:
        cells = []
        for name in names:
            seq = next((s for s in runs[name].sequences if s.name == scene), None)
            cells += [_cell(seq.median_ate if seq else None, 4), _cell(seq.fps if seq else None, 1)]
        lines.append(f"| {scene} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


GUIDE = """Files written under {out}:
  data/train/, data/heldout/   rendered scenes (TartanAir layout: image_left/, depth_left/, pose_left.txt)
  loops.db (+ report PNG)      the loop-closure database of the training scenes
  start_model.pth              the starting weights with --weights random (seeded); else --weights itself
  finetune/                    the fine-tuning run: config.yaml, metrics.jsonl, checkpoints/, model.pth,
                               tensorboard/ (tensorboard --logdir {out}/finetune), training.png
  eval_before/, eval_after/    VO on the held-out scenes: trajectories (TUM), results.md/json/csv, plots
  eval_oracle/                 the same chain with the ground-truth oracle in place of the network
  results.md                   the before/after table below

The same chain with DPVO's checkpoint and real TartanAir:
  python scripts/precompute_loops.py --root TARTANAIR --out loops.db --report
  python scripts/finetune.py --config configs/finetune.yaml --data-root TARTANAIR --loops loops.db \\
      --weights dpvo.pth --out runs/autoloop
  python scripts/eval.py --dataset tartanair --root TARTANAIR --weights dpvo.pth --out runs/eval_dpvo
  python scripts/eval.py --dataset tartanair --root TARTANAIR --weights runs/autoloop/model.pth --out runs/eval_autoloop"""


def main(cfg: DemoConfig) -> dict:
    """Run every stage (each resumes); returns the summary printed at the end."""
    from autoloop.utils.io import atomic_write_text

    cfg.out.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    t0 = time.perf_counter()

    _banner("1/5 synthetic scenes (training and held-out)")
    train_root, heldout_root = make_scenes(cfg)

    _banner("2/5 loop-closure database of the training scenes")
    db_path = build_loops(cfg, train_root)
    from autoloop.loops import LoopDatabase

    with LoopDatabase.open(db_path) as db:
        summary["loop_database"] = {"path": str(db_path), **db.summary()}

    start = starting_weights(cfg)
    finetuned = None
    if cfg.train_steps > 0:
        _banner(f"3/5 fine-tuning ({cfg.train_steps} steps of configs/finetune_tiny.yaml)")
        finetuned = finetune(cfg, train_root, db_path, start)
        from autoloop.apps.plot_training import plot_run

        print(f"training curves: {plot_run(cfg.out / 'finetune', smooth=3)}")

    _banner("4/5 evaluation on the held-out scenes: before, after, oracle")
    runs = {"before": evaluate(cfg, heldout_root, "before", start),
            "after": evaluate(cfg, heldout_root, "after", finetuned) if finetuned else None,
            "oracle": evaluate(cfg, heldout_root, "oracle", None, oracle=True)}

    _banner("5/5 results")
    table = comparison_table(runs)
    start_kind = str(cfg.weights) if cfg.weights else "seeded random weights"
    note = ("" if cfg.weights else
            "\nStarting from random weights, 'before' and 'after' show the chain working, not accuracy: "
            "a few CPU steps cannot teach a random network VO. The oracle column (ground-truth flow in "
            "place of the network) is the floor the chain reaches when the network is right.\n")
    text = (f"# AutoLoop demo: before / after fine-tuning\n\nstart: {start_kind}; fine-tuning: "
            f"{cfg.train_steps} steps; ATE after Sim(3) alignment (evo -as), median of "
            f"{cfg.eval_trials} trial(s)\n\n{table}\n{note}")
    atomic_write_text(cfg.out / "results.md", text)
    print(text)
    summary["results"] = str(cfg.out / "results.md")
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    print(GUIDE.format(out=cfg.out))
    print(json.dumps(summary, indent=2, default=str))
    return summary


def parse_config(argv=None) -> DemoConfig:
    """The :class:`DemoConfig` of a ``scripts/demo.py`` command line."""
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
    p.add_argument("--weights", default=str(d.weights),
                   help="checkpoint to start from (default: the built-in model); 'random': seeded random weights")
    a = p.parse_args(argv)
    return DemoConfig(out=a.out, frames=a.frames, heldout_frames=a.heldout_frames, width=a.width,
                      height=a.height, seed=a.seed, train_steps=a.train_steps, eval_trials=a.trials,
                      weights=None if a.weights == "random" else Path(a.weights))


def cli(argv=None) -> int:
    """``scripts/demo.py``; returns the exit status."""
    config = parse_config(argv)
    return run_cli(lambda: main(config) and None)
