"""The DDPG loop-weight agent on a toy problem, plotted: its w_loop trace against the known optimum.

What ``scripts/plot_curriculum.py`` runs. The toy (:class:`autoloop.curriculum.toy.QuadraticToy`)
makes the loop loss a known function of the weight, so the PNG shows whether and how fast the
agent settles -- like the paper's figure of w_loop over training, with the optimum drawn in.
One row of panels per optimum: left the weight applied (with exploration noise) and the policy's
mean, right the loop loss and the EMA the agent sees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autoloop.curriculum.config import CurriculumConfig, build_controller
from autoloop.curriculum.toy import QuadraticToy, run_toy

__all__ = ["ToyPlotOptions", "main"]


@dataclass(frozen=True)
class ToyPlotOptions:
    """What to run and where to write it (the curriculum itself is a ``CurriculumConfig``)."""

    #: optimal weight(s) of the toy; one row of panels per value.
    optimum: tuple[float, ...] = (0.55,)
    #: seed of the agent; the toy's noise uses ``seed + 1000``.
    seed: int = 0
    #: training steps (the paper's fine-tuning budget: 3360).
    steps: int = 3360
    #: response lag of the toy in [0, 1) (0: the loss follows the weight at once).
    lag: float = 0.0
    #: standard deviation of the toy's loss noise.
    noise: float = 0.02
    #: the PNG written (atomically).
    out: Path = field(default_factory=lambda: Path("runs/curriculum_toy.png"))


def main(cfg: CurriculumConfig, options: ToyPlotOptions) -> Path:
    """Run the controller of ``cfg`` on one toy per optimum and write the PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from autoloop.utils.io import atomic_path

    rows = len(options.optimum)
    fig, axes = plt.subplots(rows, 2, figsize=(12, 3.2 * rows), squeeze=False, gridspec_kw={"width_ratios": [3, 2]})
    steps = np.arange(options.steps)
    lo, hi = min(cfg.w0, cfg.wF), max(cfg.w0, cfg.wF)
    for row, optimum in enumerate(options.optimum):
        ctrl = build_controller(cfg, total_steps=options.steps, seed=options.seed)
        toy = QuadraticToy(optimum=optimum, noise=options.noise, lag=options.lag, seed=options.seed + 1000)
        trace = run_toy(ctrl, toy, options.steps)
        best = min(max(optimum, lo), hi)
        tail = trace["weight"][-500:]
        ax = axes[row, 0]
        ax.plot(steps, trace["weight"], lw=0.5, color="tab:blue", alpha=0.45, label="w_loop applied (with noise)")
        if "policy_weight" in trace:
            ax.plot(steps, trace["policy_weight"], lw=1.2, color="tab:blue", label="w_loop policy mu(s)")
        ax.axhline(best, color="tab:red", ls="--", lw=1, label=f"optimum {best:.2f}")
        if cfg.kind == "ddpg":
            ax.axvspan(0, cfg.exploration_steps, color="0.9", label="exploration stage")
        ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.3 * (hi - lo))  # headroom for the legend
        ax.set_xlabel("training step")
        ax.set_ylabel("w_loop")
        ax.set_title(f"{cfg.kind}: optimum {optimum:g}, lag {options.lag:g}, seed {options.seed}; "
                     f"last 500 steps {tail.mean():.3f} +- {tail.std():.3f}", fontsize=9)
        ax.legend(loc="upper right", fontsize=7, framealpha=0.9, ncol=2)
        ax = axes[row, 1]
        ax.plot(steps, trace["loop_loss"], lw=0.4, color="0.6", label="L_loop")
        if "loop_ema" in trace:
            ax.plot(steps, trace["loop_ema"], lw=1.0, color="tab:green", label="EMA |L_loop| (agent state)")
        ax.axhline(toy.offset, color="tab:red", ls="--", lw=1, label="loss at the optimum")
        ax.set_xlabel("training step")
        ax.set_ylabel("loop loss")
        ax.legend(loc="upper right", fontsize=7)
        print(f"optimum {optimum:g}: mean w_loop over the last 500 steps {tail.mean():.4f} (std {tail.std():.4f})")
    fig.tight_layout()
    with atomic_path(options.out) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    print(f"wrote {options.out}")
    return Path(options.out)
