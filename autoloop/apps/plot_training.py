"""``scripts/plot_training.py RUN_DIR [RUN_DIR ...]``: the loss curves and ``w_loop`` over the steps of a run.

Several run folders are drawn as one run in the order given, each continuing the steps of the
one before and the boundaries marked: the stages of ``scripts/pretrain.py`` (``plot_training.py
runs/pretrain_synthetic/{stage1,stage2,continuation} --out curves.png``).

One PNG (``RUN_DIR/training.png``, for several runs ``training.png`` beside them, unless
``--out``), one panel per stage of the story, from the top:

- the total loss and its weighted terms (``flow_weight·L_flow``, ``pose_weight·L_pose``,
  ``w_loop·L_loop``) on a log axis, each step faint and a moving **median** over ``--smooth``
  steps bold (a median, because one bad clip's spike would drag a mean for a whole window);
- the raw loop loss on loop clips, with the loop term's gradient share when diagnostics ran —
  only for runs that sampled loop clips;
- ``w_loop`` at each step (the paper's figure of the weight during fine-tuning) and the
  learning rate on a second axis; the learning rate alone where ``w_loop`` is 0 throughout
  (pretraining, the ``w_loop = 0`` arm of an ablation);
- the in-run validation ATE, when the run has ``validation.jsonl``.

Skipped steps are marked.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from autoloop.train.metrics import read_jsonl, read_metrics
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["plot_run", "join_runs", "panels_of", "schedule_series", "moving_median", "build_parser", "cli"]

_PANEL_HEIGHTS = {"losses": 2.0, "loop": 1.0, "schedule": 1.2, "validation": 1.4}


def _series(records, key):
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in records], dtype=float)


def moving_median(values: np.ndarray, window: int) -> np.ndarray:
    """The median of the finite values among the last ``window`` (trailing); NaN where none.

    ``values`` is ``(T,)``; the result has the same shape. A window of 1 returns the input.
    """
    values = np.asarray(values, dtype=float)
    if window <= 1:
        return values
    out = np.full_like(values, np.nan)
    for i in range(len(values)):
        chunk = values[max(0, i - window + 1): i + 1]
        chunk = chunk[np.isfinite(chunk)]
        if chunk.size:
            out[i] = np.median(chunk)
    return out


def panels_of(records: list[dict], validations: list[dict]) -> list[str]:
    """The panels a run's figure has, top to bottom: the loop panel only if loop clips ran,
    the validation panel only if the run validated."""
    panels = ["losses"]
    if (_series(records, "loop_clips") > 0).any():
        panels.append("loop")
    panels.append("schedule")
    if validations:
        panels.append("validation")
    return panels


def join_runs(run_dirs) -> tuple[list[dict], list[dict], list[tuple[int, str]]]:
    """The records and validations of runs drawn one after the other, and where each starts.

    Run ``k``'s steps are shifted by the steps of the runs before it (its last recorded step
    plus one each), its validations with them; each run's ``best`` marker is dropped when there
    are several (it names a step of that run alone). Returns ``(records, validations,
    [(first step, run name), ...])``.
    """
    records, validations, starts, offset = [], [], [], 0
    for run_dir in map(Path, run_dirs):
        own = read_metrics(run_dir)
        if not own:
            raise ValueError(f"{run_dir / 'metrics.jsonl'}: no step recorded yet")
        starts.append((offset, run_dir.name))
        records += [dict(r, step=r["step"] + offset) for r in own]
        validations += [dict(v, step=v["step"] + offset, **({} if len(run_dirs) == 1 else {"best": None}))
                        for v in _read_validations(run_dir)]
        offset += own[-1]["step"] + 1
    return records, validations, starts


def plot_run(run_dir, out: str | Path | None = None, smooth: int = 20) -> Path:
    """Write the training figure of ``run_dir`` (a folder, or several drawn as one); returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dirs = [Path(run_dir)] if isinstance(run_dir, (str, Path)) else [Path(d) for d in run_dir]
    records, validations, starts = join_runs(run_dirs)
    panels = panels_of(records, validations)
    heights = [_PANEL_HEIGHTS[p] for p in panels]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 1.6 + 2.6 * sum(heights)), sharex=True,
                             gridspec_kw={"height_ratios": heights}, squeeze=False)
    axis_of = dict(zip(panels, axes[:, 0]))
    _plot_losses(axis_of["losses"], records, _loss_weights(run_dirs[0]), smooth,
                 " + ".join(name for _, name in starts))
    if "loop" in axis_of:
        _plot_loop(axis_of["loop"], records, smooth)
    _plot_schedule(axis_of["schedule"], records)
    if "validation" in axis_of:
        _plot_validations(axis_of["validation"], validations)
    for first, name in starts[1:]:  # where each later run begins
        for axis in axes[:, 0]:
            axis.axvline(first, color="tab:gray", linestyle="-.", linewidth=0.9)
        axes[0, 0].annotate(name, (first, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12),
                            textcoords="offset points", fontsize=8, color="tab:gray")
    axes[-1, 0].set_xlabel("step")
    fig.tight_layout()
    default = run_dirs[0] / "training.png" if len(run_dirs) == 1 else run_dirs[0].parent / "training.png"
    out = Path(out) if out is not None else default
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _loss_weights(run_dir: Path) -> dict:
    import yaml

    weights = {"flow_weight": 0.1, "pose_weight": 10.0}
    config_path = run_dir / "config.yaml"
    if config_path.is_file():
        weights.update((yaml.safe_load(config_path.read_text()) or {}).get("loss", {}))
    return weights


def _plot_losses(axis, records, weights, smooth, title) -> None:
    steps = _series(records, "step")
    terms = {
        "total": _series(records, "loss"),
        f"{weights['flow_weight']:g}·flow": weights["flow_weight"] * _series(records, "flow"),
        f"{weights['pose_weight']:g}·pose": weights["pose_weight"] * _series(records, "pose"),
        "w_loop·loop": _series(records, "w_loop") * _series(records, "loop"),
    }
    for (name, values), colour in zip(terms.items(), ["black", "tab:blue", "tab:green", "tab:red"]):
        positive = np.where(values > 0, values, np.nan)
        if not np.isfinite(positive).any():
            continue  # e.g. w_loop·loop in a run without loop clips: no empty legend entry
        axis.plot(steps, positive, color=colour, alpha=0.25, linewidth=0.8)
        axis.plot(steps, moving_median(positive, smooth), color=colour, label=name, linewidth=1.6)
    if (terms["total"] > 0).any():
        axis.set_yscale("log")
    skipped = steps[_series(records, "skipped") > 0]
    for s in skipped:
        axis.axvline(s, color="orange", alpha=0.5, linewidth=0.8)
    axis.set_ylabel("loss (weighted terms)")
    axis.legend(loc="upper right", fontsize=8, ncol=4)
    axis.set_title(f"{title}: {len(records)} steps" + (f", {len(skipped)} skipped" if len(skipped) else "")
                   + (f"; bold: moving median over {smooth} steps" if smooth > 1 else ""))


def _plot_loop(axis, records, smooth) -> None:
    steps = _series(records, "step")
    loop = _series(records, "loop")
    on_loop_clips = _series(records, "loop_clips") > 0
    axis.plot(steps[on_loop_clips], loop[on_loop_clips], ".", color="tab:red", alpha=0.35, markersize=3)
    axis.plot(steps[on_loop_clips], moving_median(loop[on_loop_clips], smooth), color="tab:red",
              label="L_loop (loop clips)")
    axis.set_ylabel("loop loss")
    axis.legend(loc="upper right", fontsize=8)
    share = _series(records, "loop_grad_share")
    if np.isfinite(share).any():  # diagnostics: the loop term's share of the gradient norm
        share_axis = axis.twinx()
        share_axis.plot(steps, share, "o", color="tab:brown", markersize=3, label="‖∇ w·L_loop‖ / ‖∇ total‖")
        share_axis.set_ylabel("loop gradient share", color="tab:brown")
        share_axis.legend(loc="upper left", fontsize=8)


def schedule_series(records: list[dict]) -> list[str]:
    """What the schedule panel plots: ``w_loop`` and the learning rate, or the learning rate
    alone when ``w_loop`` is 0 (or unrecorded) at every step, where a flat line says nothing."""
    w_loop = _series(records, "w_loop")
    return ["w_loop", "lr"] if (np.nan_to_num(w_loop) != 0).any() else ["lr"]


def _plot_schedule(axis, records) -> None:
    steps = _series(records, "step")
    if "w_loop" in schedule_series(records):
        axis.step(steps, _series(records, "w_loop"), where="post", color="tab:purple", label="w_loop applied")
        axis.set_ylabel("w_loop")
        lr_axis, lr_label = axis.twinx(), "learning rate"
    else:
        lr_axis, lr_label = axis, "learning rate (w_loop = 0 throughout)"
    lr_axis.plot(steps, _series(records, "lr"), color="gray", linestyle="--", linewidth=0.8, label=lr_label)
    lr_axis.set_ylabel("lr", color="gray")
    handles = [h for ax in dict.fromkeys((axis, lr_axis)) for h in ax.get_legend_handles_labels()[0]]
    axis.legend(handles, [h.get_label() for h in handles], loc="upper right", fontsize=8)


def _read_validations(run_dir: Path) -> list[dict]:
    path = run_dir / "validation.jsonl"
    return read_jsonl(path) if path.is_file() else []


def _plot_validations(axis, validations: list[dict]) -> None:
    """The in-run validation: mean ATE (and each sequence's), the best step marked."""
    steps = np.array([v["step"] for v in validations], dtype=float)
    mean = np.array([np.nan if v.get("ate_mean") is None else v["ate_mean"] for v in validations])
    names = sorted({name for v in validations for name in (v.get("ate") or {})})
    for name in names:
        values = [np.nan if (v.get("ate") or {}).get(name) is None else v["ate"][name] for v in validations]
        axis.plot(steps, values, "-", alpha=0.35, linewidth=0.9, label=name if len(names) <= 6 else None)
    axis.plot(steps, mean, "o-", color="black", linewidth=1.6, label="mean ATE")
    best = validations[-1].get("best")
    if best:
        axis.axvline(best["step"], color="tab:green", linestyle=":", label=f"best (step {best['step']})")
    axis.set_ylabel("validation ATE (m)")
    axis.legend(loc="upper right", fontsize=7, ncol=2)


def build_parser() -> argparse.ArgumentParser:
    p = make_parser(__doc__)
    p.add_argument("run_dir", type=Path, nargs="+",
                   help="run folder holding metrics.jsonl (several: drawn as one run, in this order)")
    p.add_argument("--out", type=Path, default=None,
                   help="PNG path (default RUN_DIR/training.png; for several runs training.png beside them)")
    p.add_argument("--smooth", type=int, default=20, help="moving-median window in steps (default 20)")
    return p


def cli(argv=None) -> int:
    """``scripts/plot_training.py``; returns the exit status."""
    args = build_parser().parse_args(argv)
    return run_cli(lambda: print(plot_run(args.run_dir, args.out, args.smooth)), prog="plot_training")
