"""What the curriculum ablation reports: per-arm statistics over the seeds, the paired comparison
with ``none``, ``results.md`` and the box plot (``autoloop.apps.ablate`` runs the arms).

Every arm of a seed is fine-tuned on the same clips in the same steps, so the seeds pair the
arms: the per-seed difference from ``none`` (no loop loss) removes what the seed alone does to
the result (which clips, which VO trial), and that is what says whether the loop term changed
anything at all.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

__all__ = ["PAPER_ORDER", "METRICS", "DIAGNOSTICS", "summarize", "paired_against", "results_markdown", "plot"]

#: the paper's claim, best first: the agent, then fixed schedules, then no loop loss
PAPER_ORDER = "ddpg < {constant-w0, constant-1, linear, cosine} < none"
#: scores of a run (lower is better), each a mean over the held-out sequences
METRICS = ("ate", "loop_rotation_deg", "loop_translation_rel")
#: from each run's metrics.jsonl: the w_loop it trained with, and the share of the gradient that
#: came from the loop term (autoloop/train/diagnostics.py) — why arms differ, or do not
DIAGNOSTICS = ("w_loop_mean", "loop_grad_share_median")
TITLES = {"ate": "ATE [m]", "loop_rotation_deg": "loop rotation error [deg]",
          "loop_translation_rel": "loop translation error / extent"}


def summarize(rows: list[dict], arms: list[str]) -> dict:
    """Per arm and metric: median, 25th and 75th percentile over the seeds, and the count."""
    summary = {}
    for arm in arms:
        entry = {}
        for metric in (*METRICS, *DIAGNOSTICS):
            values = np.array([r[metric] for r in rows if r["arm"] == arm and r.get(metric) is not None], float)
            entry[metric] = (None if len(values) == 0 else
                             {"median": float(np.median(values)), "p25": float(np.percentile(values, 25)),
                              "p75": float(np.percentile(values, 75)), "n": int(len(values))})
        summary[arm] = entry
    return summary


def paired_against(rows: list[dict], arms: list[str], baseline: str = "none") -> dict:
    """Per arm (not ``baseline``) and metric: the arm's score minus ``baseline``'s on the same seed.

    Returns ``{arm: {metric: {"differences": [...] (seed order), "median", "min", "max",
    "lower": seeds where the arm scored lower, "n": seeds with a nonzero difference,
    "sign_p": one-sided exact sign test, P(at least "lower" of "n" | no effect)}}}``; a metric
    with no seed that both ran is ``None``. With n seeds the smallest possible ``sign_p`` is
    0.5**n, so four seeds cannot pass p < 0.05 by this test however large the effect.
    """
    from scipy.stats import binomtest

    def by_seed(arm: str, metric: str) -> dict:
        return {r["seed"]: r[metric] for r in rows if r["arm"] == arm and r.get(metric) is not None}

    paired = {}
    for arm in arms:
        if arm == baseline:
            continue
        paired[arm] = {}
        for metric in METRICS:
            ours, theirs = by_seed(arm, metric), by_seed(baseline, metric)
            seeds = sorted(set(ours) & set(theirs))
            if not seeds:
                paired[arm][metric] = None
                continue
            differences = [float(ours[s] - theirs[s]) for s in seeds]
            lower = sum(d < 0 for d in differences)
            nonzero = sum(d != 0 for d in differences)
            paired[arm][metric] = {
                "seeds": seeds, "differences": differences, "median": float(np.median(differences)),
                "min": min(differences), "max": max(differences), "lower": lower, "n": nonzero,
                "sign_p": float(binomtest(lower, nonzero, 0.5, alternative="greater").pvalue) if nonzero else 1.0}
    return paired


def results_markdown(summary: dict, header: str, seconds: float, reference: Optional[dict] = None,
                     rows: tuple = (), paired: Optional[dict] = None) -> str:
    """The table (a ``start`` row first: the starting weights, not fine-tuned), the paired
    differences from ``none``, both orderings and the wall time; ``header`` opens it."""
    def cell(stat):
        return "-" if stat is None else f"{stat['median']:.4g} [{stat['p25']:.4g}, {stat['p75']:.4g}]"

    def plain(value):
        return "-" if value is None else f"{value:.4g}"

    lines = ["# Curriculum ablation", "", header, "",
             "| arm | ATE [m] | loop rotation error [deg] | loop translation error / extent "
             "| mean w_loop | loop gradient share |", "|---|---|---|---|---|---|"]
    if reference is not None:
        lines.append("| start (not fine-tuned) | " + " | ".join(plain(reference.get(m)) for m in METRICS)
                     + " | - | - |")
    for arm, entry in summary.items():
        lines.append(f"| {arm} | " + " | ".join(cell(entry[m]) for m in (*METRICS, *DIAGNOSTICS)) + " |")
    ranked = sorted((entry["ate"]["median"], arm) for arm, entry in summary.items() if entry["ate"])
    lines += ["", f"Paper's claimed ordering: {PAPER_ORDER}.",
              "Measured ordering by median ATE: " + " < ".join(arm for _, arm in ranked) + ".",
              "Arms whose interquartile ranges overlap cannot be told apart at this seed count.",
              "Loop gradient share: |w_loop * grad L_loop| / |grad of the total loss|, median over the steps "
              "the trainer diagnosed (`diagnostics.every`; `-` where it was off)."]
    if paired:
        lines += _paired_markdown(paired)
    lines += ["", f"Wall time: {seconds / 60:.1f} min in this process; "
              f"{sum(r.get('seconds', 0.0) for r in rows) / 60:.1f} min summed over the {len(rows)} runs "
              "(fine-tuning and scoring each, however many sittings and processes they took)."]
    return "\n".join(lines) + "\n"


def _paired_markdown(paired: dict) -> list[str]:
    def cell(entry):
        if entry is None:
            return "-"
        return (f"{entry['median']:+.3g} [{entry['min']:+.3g}, {entry['max']:+.3g}]; lower in "
                f"{entry['lower']}/{len(entry['differences'])}, p = {entry['sign_p']:.2g}")

    seeds = max((len(e["differences"]) for m in paired.values() for e in m.values() if e), default=0)
    lines = ["", "## Paired with `none` (the same clips: arm minus `none`, per seed)", "",
             "| arm | " + " | ".join(TITLES[m] for m in METRICS) + " |", "|---" * (len(METRICS) + 1) + "|"]
    lines += [f"| {arm} | " + " | ".join(cell(entry[m]) for m in METRICS) + " |" for arm, entry in paired.items()]
    lines += ["", "Cells: median [min, max] of the per-seed differences (negative: the loop term helped), "
              "the seeds where the arm scored lower than `none`, and the one-sided exact sign test's p "
              f"(no effect: lower or higher equally likely). With {seeds} seed{'' if seeds == 1 else 's'} the smallest "
              "possible p is "
              f"{0.5 ** seeds:.3g}."]
    return lines


def plot(rows: list[dict], arms: list[str], path: Path, reference: Optional[dict] = None) -> Path:
    """Box plots per metric over the seeds, the starting weights as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(5 * len(METRICS), 4))
    for axis, metric in zip(axes, METRICS):
        data = [[r[metric] for r in rows if r["arm"] == arm and r.get(metric) is not None] for arm in arms]
        axis.boxplot(data, tick_labels=arms)
        if reference is not None and reference.get(metric) is not None:
            axis.axhline(reference[metric], color="gray", linestyle="--", label="start (not fine-tuned)")
            axis.legend(loc="best", fontsize="small")
        axis.set_title(TITLES[metric])
        axis.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
