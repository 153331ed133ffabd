"""Evaluation results: per-trial and per-sequence records, and the files a run writes.

``results.json`` (everything), ``results.csv`` (one row per trial plus one ``median`` row per
sequence) and ``results.md`` (the paper's table layout: one row per method, one column per
sequence, the averages and FPS, DPVO's and AutoLoop's published numbers above this run's).
Every file is written atomically.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import statistics
from pathlib import Path
from typing import Any

from autoloop.eval.published import benchmark_for, published_table
from autoloop.utils.io import atomic_write_text

__all__ = ["TrialResult", "SequenceResult", "RunResult", "write_results", "markdown_table", "csv_text"]


@dataclasses.dataclass
class TrialResult:
    """One VO run on one sequence.

    Attributes:
        trial: 0-based trial index; ``seed`` the seed it ran with.
        status: ``"ok"`` or ``"failed"`` (then ``reason`` says why).
        ate: ATE RMSE in metres (None when failed); ``ate_stats`` the other evo statistics.
        frames: frames given to VO; ``vo_seconds`` wall time of ``track`` + ``finish`` only;
            ``fps = frames / vo_seconds`` (None when unknown, e.g. a resumed trial without timing).
        trajectory: the TUM file of the estimate (relative to the run folder).
        fingerprint: hash of what the result depends on (weights, configs, sequence, frames); a
            resumed trial is kept only when it matches.
    """

    trial: int
    seed: int
    status: str = "ok"
    reason: str = ""
    ate: float | None = None
    ate_stats: dict = dataclasses.field(default_factory=dict)
    frames: int = 0
    vo_seconds: float | None = None
    fps: float | None = None
    trajectory: str = ""
    fingerprint: str = ""


@dataclasses.dataclass
class SequenceResult:
    """All trials of one sequence; ``status`` is ``"failed"`` when any trial failed."""

    name: str
    column: str | None
    trials: list[TrialResult] = dataclasses.field(default_factory=list)
    status: str = "ok"
    reason: str = ""
    groundtruth: str = ""
    evo_command: str = ""
    plot: str = ""

    @property
    def ok_trials(self) -> list[TrialResult]:
        return [t for t in self.trials if t.status == "ok" and t.ate is not None]

    @property
    def median_ate(self) -> float | None:
        """Median ATE over the trials (None unless every trial succeeded)."""
        if self.status != "ok" or not self.ok_trials:
            return None
        return float(statistics.median(t.ate for t in self.ok_trials))

    @property
    def fps(self) -> float | None:
        """Mean frames/s over the timed trials (also those whose VO ran but whose scoring failed)."""
        values = [t.fps for t in self.trials if t.fps is not None]
        return float(sum(values) / len(values)) if values else None

    def finalize(self) -> None:
        """Set ``status``/``reason`` from the trials."""
        failed = [t for t in self.trials if t.status != "ok"]
        if failed:
            self.status = "failed"
            self.reason = "; ".join(f"trial {t.trial}: {t.reason}" for t in failed)
        elif not self.trials and self.status == "ok":
            self.status, self.reason = "failed", "no trials ran"


@dataclasses.dataclass
class RunResult:
    """A whole evaluation run."""

    dataset: str
    weights: str | None
    oracle: bool
    trials: int
    seed: int
    stride: int | None
    sequences: list[SequenceResult] = dataclasses.field(default_factory=list)
    config: dict = dataclasses.field(default_factory=dict)
    #: the baseline run instead of the network (autoloop.eval.baselines), or None
    baseline: str | None = None
    #: where the VO ran and the dtype it computed in (part of every trial's fingerprint)
    device: str = "cpu"
    precision: str = "float32"

    @property
    def random_weights(self) -> bool:
        return self.weights is None and not self.oracle and self.baseline is None

    @property
    def in_paper(self) -> bool:
        """Some sequence of this run is a column of the paper's table."""
        return any(s.column for s in self.sequences)

    def averages(self) -> dict[str, float | None]:
        """The paper's average columns (mean of per-sequence medians) over this run's sequences.

        With sequences of the paper's table, only those count (so the number is comparable); a
        run of other sequences (a validation split, generated data) has one ``average`` over all.
        ``None`` when a counted sequence failed (an average over fewer sequences would mislead).
        """
        if not self.in_paper:
            values = [s.median_ate for s in self.sequences]
            return {"average": float(sum(values) / len(values)) if values and None not in values else None}
        return {name: (mean if k == n else None) for name, (mean, k, n) in self.average_coverage().items()}

    def average_coverage(self) -> dict[str, tuple[float | None, int, int]]:
        """Per paper average column: ``(mean over the scored members, k scored, n in the paper)``.

        The paper's Avg columns stand for all their sequences: a run missing one (EuRoC without
        V203 moves the average by about the AutoLoop-vs-DPVO gap) gets no value in
        :meth:`averages`, and the table shows the partial mean marked ``k/n sequences``.
        """
        bench = benchmark_for(self.dataset)
        out: dict[str, tuple[float | None, int, int]] = {}
        for name, prefix in bench.averages:
            expected = [c for c in bench.columns if prefix is None or c.startswith(prefix)]
            scored = [s.median_ate for s in self.sequences if s.column in expected and s.median_ate is not None]
            out[name] = (float(sum(scored) / len(scored)) if scored else None, len(scored), len(expected))
        return out

    def fps(self) -> float | None:
        values = [s.fps for s in self.sequences if s.fps is not None]
        return float(sum(values) / len(values)) if values else None

    def to_dict(self) -> dict[str, Any]:
        seqs = []
        for s in self.sequences:
            d = dataclasses.asdict(s)
            d.update(median_ate=s.median_ate, fps=s.fps)
            seqs.append(d)
        return {"dataset": self.dataset, "weights": self.weights, "random_weights": self.random_weights,
                "oracle": self.oracle, "baseline": self.baseline, "device": self.device,
                "precision": self.precision, "trials": self.trials, "seed": self.seed,
                "stride": self.stride,
                "averages": self.averages(),
                "partial_averages": {name: {"mean": mean, "sequences": k, "of": n}
                                     for name, (mean, k, n) in (self.average_coverage().items() if self.in_paper else [])
                                     if k < n},
                "fps": self.fps(), "sequences": seqs, "config": self.config,
                "metric": "evo APE translation part, Sim(3) Umeyama alignment (align=True, correct_scale=True), "
                          "RMSE in metres; median over trials; averages = mean of per-sequence medians"}


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def _fmt_ours(value: float | None) -> str:
    """This run's ATE: the paper's 3 decimals, more digits for (oracle-size) values below 1 cm."""
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.3f}" if value >= 0.01 else f"{value:.2e}"


def _association_medians(run: RunResult) -> list[tuple[str, float, float]]:
    """``(column or name, exact median, dpvo median)`` of the sequences scored both ways."""
    out = []
    for seq in run.sequences:
        trials = [t for t in seq.ok_trials if "ate_dpvo_association" in t.ate_stats]
        if trials and len(trials) == len(seq.trials):
            out.append((seq.column or seq.name,
                        float(statistics.median(t.ate_stats["ate_exact_association"] for t in trials)),
                        float(statistics.median(t.ate_stats["ate_dpvo_association"] for t in trials))))
    return out


def _relative_medians(run: RunResult) -> list[tuple[str, float, float]]:
    """``(column or name, median ATE / extent, median scale drift)`` of the sequences whose every
    trial has both (``AteResult.summary``)."""
    out = []
    for seq in run.sequences:
        trials = [t for t in seq.ok_trials if t.ate_stats.get("ate_relative") is not None
                  and t.ate_stats.get("scale_drift") is not None]
        if trials and len(trials) == len(seq.trials):
            out.append((seq.column or seq.name, float(statistics.median(t.ate_stats["ate_relative"] for t in trials)),
                        float(statistics.median(t.ate_stats["scale_drift"] for t in trials))))
    return out


def markdown_table(run: RunResult, methods: tuple[str, ...] = ("DPVO", "AutoLoop")) -> str:
    """The paper's layout: methods as rows, sequences then averages (and FPS) as columns."""
    bench = benchmark_for(run.dataset)
    ours = {s.column: s for s in run.sequences if s.column}
    if run.in_paper:
        extra = [s for s in run.sequences if not s.column]  # not a paper column, shown after them
        columns = list(bench.columns) + [s.name for s in extra]
        title, published = bench.title, published_table(run.dataset, methods)
    else:  # e.g. the TartanAir validation split or generated sequences: nothing published to compare
        extra = list(run.sequences)
        columns = [s.name for s in extra]
        title, published = f"{run.dataset}: sequences outside the paper's table, ATE [m]", {}
    avg_names = list(run.averages())
    header = ["Method"] + columns + avg_names + ["FPS"]
    lines = [f"## {title}", ""]
    label = "this run (oracle update)" if run.oracle else f"this run (baseline: {run.baseline})" if run.baseline else (
        "this run (RANDOM WEIGHTS: numbers meaningless)" if run.random_weights else f"this run ({run.weights})")
    lines.append(f"Median of {run.trials} trial(s) per sequence, ATE in metres after Sim(3) alignment "
                 f"(evo `-as`); averages are means of the per-sequence medians"
                 + (" of the paper's sequences" if run.in_paper and extra else "")
                 + f"; `-` = not run / not reported; this run's FPS = frames / VO seconds on this machine "
                 f"(device {run.device}, VO precision {run.precision}).")
    lines += ["", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method, row in published.items():
        cells = [f"{method} (paper)"]
        for col in columns + avg_names:
            v = row.get(col)
            cells.append(_fmt(v.value) if v and v.value is not None else (v.note if v and v.note else "-"))
        fps = row.get("fps")
        cells.append(_fmt(fps.value, 0) if fps and fps.value is not None else "-")
        lines.append("| " + " | ".join(cells) + " |")
    footnotes = []
    cells = [f"**{label}**"]
    for col in columns:
        seq = ours.get(col) or next((s for s in extra if s.name == col), None)
        if seq is None:
            cells.append("-")
        elif seq.status != "ok":
            footnotes.append(f"{seq.name}: {seq.reason}")
            cells.append(f"failed[{len(footnotes)}]")
        else:
            cells.append(_fmt_ours(seq.median_ate))
    averages = run.averages()
    coverage = run.average_coverage() if run.in_paper else {}
    for name in avg_names:
        mean, k, n = coverage.get(name, (averages[name], 1, 1))
        if averages[name] is not None or mean is None:
            cells.append(_fmt_ours(averages[name]))
        else:  # never a partial mean in the paper's column unmarked
            cells.append(f"_{_fmt_ours(mean)} ({k}/{n} sequences)_")
    cells.append(_fmt(run.fps(), 1))
    lines.append("| " + " | ".join(cells) + " |")
    if footnotes:
        lines.append("")
        lines += [f"[{i}] failed: {text}" for i, text in enumerate(footnotes, start=1)]
    both = _association_medians(run)
    if both:
        lines += ["", "Both ICL-NUIM associations (median ATE [m], exact / upstream's dpvo: estimate frame s·j "
                  "dated as frame s·j + 1, first ceil(L/s) estimates only): "
                  + ", ".join(f"{name} {_fmt_ours(a)} / {_fmt_ours(b)}" for name, a, b in both)]
    relative = _relative_medians(run)
    if relative:
        lines += ["", "ATE relative to the trajectory's extent (RMS distance of the true positions from their centroid) "
                  "and scale drift (max / min of the estimate's scale over the trajectory's four quarters; 1 = none), "
                  "medians of the trials: "
                  + ", ".join(f"{name} {100 * rel:.1f} % / ×{drift:.2f}" for name, rel, drift in relative)]
    if run.random_weights:
        lines += ["", "**WARNING: random network weights (no --weights): these ATEs only show that the chain runs; "
                      "they say nothing about accuracy.**"]
    lines.append("")
    return "\n".join(lines)


CSV_FIELDS = ("sequence", "column", "trial", "seed", "status", "ate_rmse", "ate_mean", "ate_median", "ate_max",
              "scale", "extent", "ate_relative", "scale_drift", "num_matched", "num_estimated", "frames",
              "vo_seconds", "fps", "trajectory", "reason")


def csv_text(run: RunResult) -> str:
    """One row per trial, then a ``median`` row per sequence and an ``average`` row per average."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for s in run.sequences:
        for t in s.trials:
            row = {"sequence": s.name, "column": s.column or "", "trial": t.trial, "seed": t.seed,
                   "status": t.status, "frames": t.frames, "vo_seconds": t.vo_seconds, "fps": t.fps,
                   "trajectory": t.trajectory, "reason": t.reason}
            row.update({k: t.ate_stats.get(k) for k in CSV_FIELDS if k in t.ate_stats})
            writer.writerow(row)
        writer.writerow({"sequence": s.name, "column": s.column or "", "trial": "median", "status": s.status,
                         "ate_rmse": s.median_ate, "fps": s.fps, "reason": s.reason})
    for name, value in run.averages().items():
        writer.writerow({"sequence": name, "trial": "average", "ate_rmse": value, "fps": run.fps()})
    return buf.getvalue()


def write_results(run: RunResult, out_dir: str | Path,
                  methods: tuple[str, ...] = ("DPVO", "AutoLoop")) -> dict[str, Path]:
    """Write ``results.json``, ``results.csv`` and ``results.md`` into ``out_dir`` (atomically)."""
    out_dir = Path(out_dir)
    paths = {"json": out_dir / "results.json", "csv": out_dir / "results.csv", "markdown": out_dir / "results.md"}
    atomic_write_text(paths["json"], json.dumps(run.to_dict(), indent=2, default=str) + "\n")
    atomic_write_text(paths["csv"], csv_text(run))
    atomic_write_text(paths["markdown"], markdown_table(run, methods))
    return paths
