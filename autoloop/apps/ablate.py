"""The curriculum ablation: fine-tune one checkpoint under each w_loop curriculum, score each.

For every arm (a curriculum) and seed: fine-tune ``weights`` on the training scenes and their
loop database (``autoloop.train.main``; the seed fixes the clip stream, so every arm of a
seed sees the same clips in the same steps), then evaluate the result on the held-out
scenes (``autoloop.eval.main``: ATE after Sim(3) alignment, median over trials) and score
its loop consistency (``autoloop.eval.loop_consistency``: the relative-pose error of the
ground-truth revisit pairs, rotation in degrees and translation over the extent, the
quantity the loop loss targets). The starting weights are scored the same way once, without
fine-tuning (the ``start`` row: what fine-tuning changed at all). Everything resumes: a rerun
skips finished runs.

Output in ``out`` (``autoloop.apps.ablation_report``): ``runs.csv`` / ``runs.json`` (one row per
arm and seed), ``results.md`` (median and interquartile range per arm and metric, each arm's
per-seed difference from ``none`` with a sign test, the paper's claimed ordering beside the
measured one, wall time) and ``ablation.png`` (box plots).

    python scripts/ablate.py --weights weights/dpvo_synthetic.pth --data-root data/revisit \\
        --loops data/revisit_loops.db --heldout data/heldout --out runs/ablation --seeds 0 1 2 3 4
    python scripts/ablate.py ... --seeds 0 1 --arms ddpg none --steps 30     # a smaller rerun

Exit status: 0 done, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from autoloop.apps.ablation_report import DIAGNOSTICS, METRICS, paired_against, plot, results_markdown, summarize
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["ARMS", "PAPER_ARMS", "AblationConfig", "main", "build_parser", "cli"]

#: arm -> curriculum overrides (configs/curriculum.yaml keys); w0 = 0.1, wF = 1 unless set
ARMS = {
    "ddpg": {"kind": "ddpg"},
    "none": {"kind": "constant", "w0": 0.0, "wF": 0.0},
    "constant-w0": {"kind": "constant"},
    "constant-1": {"kind": "constant", "w0": 1.0, "wF": 1.0},
    "linear": {"kind": "linear"},
    "cosine": {"kind": "cosine"},
    # not a curriculum: a loop weight ~1e-6 of the update, so any difference from `none` is what
    # a negligible perturbation of the training does to the result (the ablation's noise floor)
    "placebo": {"kind": "constant", "w0": 1.0e-4, "wF": 1.0e-4},
}
#: the paper's arms, run by default (``placebo`` on request)
PAPER_ARMS = [arm for arm in ARMS if arm != "placebo"]


@dataclass(frozen=True)
class AblationConfig:
    """One ablation (command line: ``scripts/ablate.py``)."""

    #: the checkpoint every arm starts from (strict keys)
    weights: Path
    #: training scenes (TartanAir layout, with revisits) and their loop database
    data_root: Path
    loops_db: Path
    #: held-out scenes (TartanAir layout) and the names to use (empty: every sequence found)
    heldout_root: Path
    out: Path = Path("runs/ablation")
    heldout_sequences: list[str] = field(default_factory=list)
    arms: list[str] = field(default_factory=lambda: list(PAPER_ARMS))
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    #: fine-tuning config and overrides (the same for every arm but the curriculum)
    train_config: Path = Path("configs/finetune_tiny.yaml")
    train_overrides: list[str] = field(default_factory=list)
    steps: int = 60
    #: evaluation: VO config, trials per sequence, frames per sequence (None: all)
    vo_config: Path = Path("configs/vo/synthetic.yaml")
    vo_overrides: list[str] = field(default_factory=list)
    trials: int = 1
    max_frames: Optional[int] = None
    #: revisit pairs of the loop-consistency score: at least this many frames apart
    revisit_min_gap: int = 50

    def __post_init__(self) -> None:
        unknown = [a for a in self.arms if a not in ARMS]
        if unknown:
            raise ValueError(f"arms: unknown {unknown}; expected some of {list(ARMS)}")
        if not self.seeds or self.steps < 1 or self.trials < 1:
            raise ValueError("seeds must be non-empty, steps and trials >= 1")


def _train(cfg: AblationConfig, arm: str, seed: int, folder: Path) -> Path:
    from autoloop.train import load_train_config
    from autoloop.train import main as train_main
    from autoloop.train.checkpoints import list_checkpoints

    overrides = [*cfg.train_overrides, f"steps={cfg.steps}", f"seed={seed}", "logging.progress=false"]
    overrides += [f"curriculum.{key}={value}" for key, value in ARMS[arm].items()]
    train_cfg = load_train_config(cfg.train_config, overrides)
    train_cfg = dataclasses.replace(train_cfg, data_roots=[cfg.data_root], loops_db=cfg.loops_db,
                                    weights=cfg.weights, out=folder)
    summary = train_main(train_cfg, resume=bool(list_checkpoints(folder)))  # a finished run returns at once
    if not summary["finished"]:
        raise RuntimeError(f"{folder}: fine-tuning did not finish")
    return folder / "model.pth"


def _score(cfg: AblationConfig, weights: Path, folder: Path) -> dict:
    from autoloop.data.trajectory_io import read_tum
    from autoloop.eval import EvalConfig
    from autoloop.eval import main as eval_main
    from autoloop.eval.loop_consistency import loop_consistency, revisit_pairs

    names = list(cfg.heldout_sequences) or sorted(p.parent.relative_to(cfg.heldout_root).as_posix()
                                                  for p in cfg.heldout_root.glob("**/pose_left.txt"))
    run = eval_main(EvalConfig(dataset="tartanair", root=cfg.heldout_root, out=folder, weights=weights,
                               sequences=names, trials=cfg.trials, vo_config=cfg.vo_config,
                               vo_overrides=list(cfg.vo_overrides), max_frames=cfg.max_frames, plots=False,
                               progress=False, table_methods=[]))
    ates, rotations, translations = [], [], []
    for seq in run.sequences:
        if seq.status != "ok":
            raise RuntimeError(f"{folder}: {seq.name} failed: {seq.reason}")
        ates.append(seq.median_ate)
        gt = read_tum(folder / seq.groundtruth).camera_to_world
        pairs = revisit_pairs(gt, min_gap=cfg.revisit_min_gap)
        per_trial = [loop_consistency(read_tum(folder / t.trajectory).camera_to_world, gt, pairs)
                     for t in seq.ok_trials]
        if per_trial[0]["pairs"]:
            rotations.append(float(np.median([r["rotation_deg"] for r in per_trial])))
            translations.append(float(np.median([r["translation_rel"] for r in per_trial])))
    mean = lambda values: float(np.mean(values)) if values else None  # noqa: E731
    return {"ate": mean(ates), "loop_rotation_deg": mean(rotations), "loop_translation_rel": mean(translations),
            "sequences": len(ates), "sequences_with_revisits": len(rotations)}


def main(cfg: AblationConfig) -> dict:
    """Run (or resume) the ablation; returns ``{"rows", "summary", "seconds"}`` (also written to ``cfg.out``)."""
    from autoloop.utils.io import atomic_write_text

    started = time.perf_counter()
    out = Path(cfg.out)
    reference = _recorded(out / "start" / "scores.json", lambda: {  # the starting weights, not fine-tuned
        "arm": "start", "seed": None, **_score(cfg, Path(cfg.weights), out / "start" / "eval")})
    rows = []
    for seed in cfg.seeds:
        for arm in cfg.arms:
            folder = out / arm / f"seed_{seed}"
            fresh = not (folder / "scores.json").is_file()
            row = _recorded(folder / "scores.json", lambda: {"arm": arm, "seed": seed, **_score(
                cfg, _train(cfg, arm, seed, folder / "train"), folder / "eval")})
            rows.append({**row, **training_diagnostics(folder / "train")})
            if fresh:
                print(f"[ablation] {arm} seed {seed}: ATE {row['ate']:.4f} m, loop rotation "
                      f"{row['loop_rotation_deg']} deg, translation {row['loop_translation_rel']}", flush=True)
    summary = summarize(rows, cfg.arms)
    paired = paired_against(rows, cfg.arms) if "none" in cfg.arms else {}
    seconds = time.perf_counter() - started
    atomic_write_text(out / "runs.json", json.dumps({"reference": reference, "rows": rows, "summary": summary,
                                                     "paired_with_none": paired}, indent=2) + "\n")
    columns = ["arm", "seed", *METRICS, *DIAGNOSTICS, "seconds"]
    atomic_write_text(out / "runs.csv", ",".join(columns) + "\n" + "".join(
        ",".join("" if r.get(k) is None else str(r[k]) for k in columns) + "\n" for r in rows))
    overrides = "".join(f" `{o}`" for o in cfg.train_overrides)
    header = (f"From `{cfg.weights}`, {cfg.steps} fine-tuning steps per run (`{cfg.train_config}`"
              f"{', with' + overrides if overrides else ''}), seeds "
              f"{list(cfg.seeds)} (the same clips for every arm of a seed); held-out `{cfg.heldout_root}`, "
              f"{cfg.trials} trial(s) per sequence. Cells: median [25th, 75th percentile] over the seeds.")
    atomic_write_text(out / "results.md", results_markdown(summary, header, seconds, reference, rows, paired))
    plot(rows, cfg.arms, out / "ablation.png", reference)
    return {"reference": reference, "rows": rows, "summary": summary, "paired_with_none": paired,
            "seconds": seconds}


def _recorded(record_path: Path, compute) -> dict:
    """The row a run wrote to ``record_path``; else ``compute()``, timed (``seconds``) and written."""
    from autoloop.utils.io import atomic_write_text

    if record_path.is_file():
        return json.loads(record_path.read_text())
    t0 = time.perf_counter()
    row = {**compute(), "seconds": time.perf_counter() - t0}
    atomic_write_text(record_path, json.dumps(row, indent=2) + "\n")
    return row


def training_diagnostics(run_dir: Path) -> dict:
    """Mean ``w_loop`` over the steps and the median loop gradient share over the diagnosed steps."""
    from autoloop.train.metrics import read_metrics

    records = read_metrics(run_dir)
    weights = [r["w_loop"] for r in records if r.get("w_loop") is not None]
    shares = [r["loop_grad_share"] for r in records if r.get("loop_grad_share") is not None]
    return {"w_loop_mean": float(np.mean(weights)) if weights else None,
            "loop_grad_share_median": float(np.median(shares)) if shares else None}


def build_parser() -> argparse.ArgumentParser:
    p = make_parser(__doc__)
    p.add_argument("--weights", type=Path, required=True, help="checkpoint every arm starts from")
    p.add_argument("--data-root", type=Path, required=True, help="training scenes with revisits")
    p.add_argument("--loops", type=Path, required=True, help="their loop database")
    p.add_argument("--heldout", type=Path, required=True, help="held-out scenes (TartanAir layout)")
    p.add_argument("--sequences", nargs="*", default=[], help="held-out sequence names (default: all)")
    p.add_argument("--out", type=Path, default=Path("runs/ablation"))
    p.add_argument("--arms", nargs="+", default=list(PAPER_ARMS), choices=list(ARMS),
                   help="curricula to run (default: the paper's six; `placebo`, w_loop = 1e-4, measures "
                        "how far a negligible change of the training moves the scores)")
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


def cli(argv=None) -> int:
    """``scripts/ablate.py``; returns the exit status."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        main(AblationConfig(weights=args.weights, data_root=args.data_root, loops_db=args.loops,
                              heldout_root=args.heldout, out=args.out, heldout_sequences=list(args.sequences),
                              arms=list(args.arms), seeds=list(args.seeds), train_config=args.train_config,
                              train_overrides=list(args.train_overrides), steps=args.steps,
                              vo_config=args.vo_config, vo_overrides=list(args.vo_overrides), trials=args.trials,
                              max_frames=args.max_frames, revisit_min_gap=args.revisit_min_gap))
        return 0

    return run_cli(body)
