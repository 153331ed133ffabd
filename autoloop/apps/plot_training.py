"""``scripts/plot_training.py RUN_DIR``: the loss curves and ``w_loop`` over the steps of a run.

One PNG (``RUN_DIR/training.png`` unless ``--out``): top, the total loss and its weighted
terms (``flow_weight·L_flow``, ``pose_weight·L_pose``, ``w_loop·L_loop``) on a log axis, with
a moving average over ``--smooth`` steps; middle, the raw loop loss; bottom, ``w_loop`` at
each step (the paper's figure of the weight during fine-tuning), the agent's policy mean
when it acted, and the learning rate on a second axis. Skipped steps are marked.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from autoloop.train.metrics import read_jsonl, read_metrics
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["plot_run", "build_parser", "cli"]


def _series(records, key):
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in records], dtype=float)


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(values) < window:
        return values
    out = np.full_like(values, np.nan)
    for i in range(len(values)):
        chunk = values[max(0, i - window + 1): i + 1]
        chunk = chunk[np.isfinite(chunk)]
        out[i] = chunk.mean() if chunk.size else np.nan
    return out


def plot_run(run_dir: str | Path, out: str | Path | None = None, smooth: int = 20) -> Path:
    """Write the training figure of ``run_dir``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import yaml

    run_dir = Path(run_dir)
    records = read_metrics(run_dir)
    if not records:
        raise ValueError(f"{run_dir / 'metrics.jsonl'}: no step recorded yet")
    weights = {"flow_weight": 0.1, "pose_weight": 10.0}
    config_path = run_dir / "config.yaml"
    if config_path.is_file():
        weights.update((yaml.safe_load(config_path.read_text()) or {}).get("loss", {}))
    steps = _series(records, "step")
    w_loop = _series(records, "w_loop")
    terms = {
        "total": _series(records, "loss"),
        f"{weights['flow_weight']:g}·flow": weights["flow_weight"] * _series(records, "flow"),
        f"{weights['pose_weight']:g}·pose": weights["pose_weight"] * _series(records, "pose"),
        "w_loop·loop": w_loop * _series(records, "loop"),
    }
    validations = _read_validations(run_dir)
    panels = 4 if validations else 3
    fig, axes = plt.subplots(panels, 1, figsize=(9, 9 + 2.5 * (panels - 3)), sharex=True,
                             gridspec_kw={"height_ratios": [2, 1, 1.2, 1.4][:panels]})
    for (name, values), colour in zip(terms.items(), ["black", "tab:blue", "tab:green", "tab:red"]):
        positive = np.where(values > 0, values, np.nan)
        axes[0].plot(steps, positive, color=colour, alpha=0.25, linewidth=0.8)
        axes[0].plot(steps, _smooth(positive, smooth), color=colour, label=name, linewidth=1.6)
    if np.isfinite(terms["total"]).any() and (terms["total"] > 0).any():
        axes[0].set_yscale("log")
    skipped = steps[_series(records, "skipped") > 0]
    for s in skipped:
        axes[0].axvline(s, color="orange", alpha=0.5, linewidth=0.8)
    axes[0].set_ylabel("loss (weighted terms)")
    axes[0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[0].set_title(f"{run_dir.name}: {len(records)} steps" + (f", {len(skipped)} skipped" if len(skipped) else ""))

    loop = _series(records, "loop")
    loop_steps = _series(records, "loop_clips") > 0
    axes[1].plot(steps[loop_steps], loop[loop_steps], ".", color="tab:red", alpha=0.35, markersize=3)
    axes[1].plot(steps[loop_steps], _smooth(loop[loop_steps], smooth), color="tab:red", label="L_loop (loop clips)")
    axes[1].set_ylabel("loop loss")
    axes[1].legend(loc="upper right", fontsize=8)

    share = _series(records, "loop_grad_share")
    if np.isfinite(share).any():  # diagnostics: the loop term's share of the gradient norm
        share_axis = axes[1].twinx()
        share_axis.plot(steps, share, "o", color="tab:brown", markersize=3, label="‖∇ w·L_loop‖ / ‖∇ total‖")
        share_axis.set_ylabel("loop gradient share", color="tab:brown")
        share_axis.legend(loc="upper left", fontsize=8)

    axes[2].step(steps, w_loop, where="post", color="tab:purple", label="w_loop applied")
    axes[2].set_ylabel("w_loop")
    axes[panels - 1].set_xlabel("step")
    lr_axis = axes[2].twinx()
    lr_axis.plot(steps, _series(records, "lr"), color="gray", linestyle="--", linewidth=0.8, label="learning rate")
    lr_axis.set_ylabel("lr", color="gray")
    handles = axes[2].get_legend_handles_labels()[0] + lr_axis.get_legend_handles_labels()[0]
    axes[2].legend(handles, [h.get_label() for h in handles], loc="upper right", fontsize=8)
    if validations:
        _plot_validations(axes[3], validations)
    fig.tight_layout()
    out = Path(out) if out is not None else run_dir / "training.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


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
    p.add_argument("run_dir", type=Path, help="run folder holding metrics.jsonl")
    p.add_argument("--out", type=Path, default=None, help="PNG path (default RUN_DIR/training.png)")
    p.add_argument("--smooth", type=int, default=20, help="moving-average window in steps (default 20)")
    return p


def cli(argv=None) -> int:
    """``scripts/plot_training.py``; returns the exit status."""
    args = build_parser().parse_args(argv)
    return run_cli(lambda: print(plot_run(args.run_dir, args.out, args.smooth)), prog="plot_training")
