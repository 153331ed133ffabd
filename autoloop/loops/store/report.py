"""Report of a loop database: pairs per sequence, timing per stage, precision / recall, PNG.

``print_report(db_path)`` prints the table and writes ``<db stem>_pairs_per_scene.png``
beside the database (the paper's figure: "N scenes processed, M loop closure pairs"). A
scene here is one sequence (trajectory), as in the paper's count.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional, TextIO

from autoloop.loops.store.database import LoopDatabase

__all__ = ["print_report", "report_text", "plot_pairs_per_scene", "aggregate_quality"]


def aggregate_quality(records) -> dict:
    """Precision / recall over all sequences (sums of the per-sequence counts)."""
    keys = ("pairs_with_gt", "true_pairs", "loop_queries", "recalled_queries", "gt_events", "recalled_events")
    tot = {k: 0 for k in keys}
    evaluated = 0
    for r in records:
        if r.status != "done" or not r.stats:
            continue
        evaluated += 1
        for k in keys:
            tot[k] += int(r.stats.get(k) or 0)
    return {
        "sequences_evaluated": evaluated,
        **tot,
        "precision": tot["true_pairs"] / tot["pairs_with_gt"] if tot["pairs_with_gt"] else None,
        "recall": tot["recalled_queries"] / tot["loop_queries"] if tot["loop_queries"] else None,
        "event_recall": tot["recalled_events"] / tot["gt_events"] if tot["gt_events"] else None,
    }


def _fmt(v, digits: int = 3) -> str:
    return "-" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def report_text(db: LoopDatabase) -> str:
    """The report as text."""
    meta, summary = db.meta, db.summary()
    records = db.sequences()
    lines = [f"Loop database {db.path}  (schema v{meta.get('schema_version')}, descriptor {meta.get('descriptor')}, "
             f"pipeline v{meta.get('algorithm_version')}, autoloop {meta.get('autoloop_version')})", ""]
    width = max([len("sequence")] + [len(r.name) for r in records])
    head = f"{'sequence':<{width}}  status  frames  pairs  bad  cand  verif  time_s  precision  recall"
    lines += [head, "-" * len(head)]
    for r in records:
        st = r.stats or {}
        lines.append(f"{r.name:<{width}}  {r.status:<6}  {r.num_frames:>6}  {r.num_pairs:>5}  {r.num_bad_frames:>3}  "
                     f"{r.num_candidates:>4}  {r.num_verified_attempts:>5}  {r.time_s:>6.1f}  "
                     f"{_fmt(st.get('precision')):>9}  {_fmt(st.get('recall')):>6}")
        if r.status == "failed" and r.error:
            lines.append(f"{'':<{width}}  error: {r.error.strip().splitlines()[-1]}")
    lines += ["", f"{summary['sequences_done']} scenes processed, {summary['pairs']} loop closure pairs "
                  f"({summary['frames']} frames, {summary['sequences_failed']} failed, "
                  f"{summary['bad_frames']} bad frames skipped, {summary['gt_filtered']} pairs dropped by the GT filter)"]
    timing = dict(summary["timing_s"])
    if "codebook_time_s" in meta:
        timing = {"codebook": float(meta["codebook_time_s"]), **timing}
    if timing:
        total = sum(timing.values())
        lines += ["", "time per stage (s, summed over sequences; load+sift run in parallel threads):"]
        lines += [f"  {stage:<13} {secs:9.2f}  {100 * secs / total:5.1f} %" for stage, secs in timing.items()]
        sift = timing.get("sift", 0.0)
        if sift > 0:
            rest = sum(v for k, v in timing.items() if k not in ("sift", "load", "codebook", "evaluation"))
            lines.append(f"  describe + retrieval + verification + GT fields + database: {rest:.2f} s = "
                         f"{rest / sift:.3f} x the SIFT thread-seconds")
    q = aggregate_quality(records)
    lines += ["", "quality against ground truth:"]
    if q["sequences_evaluated"]:
        lines += [f"  precision {_fmt(q['precision'])} ({q['true_pairs']} of {q['pairs_with_gt']} pairs are "
                  f"ground-truth loops)",
                  f"  recall    {_fmt(q['recall'])} ({q['recalled_queries']} of {q['loop_queries']} sampled loop "
                  f"query frames covered)",
                  f"  event recall {_fmt(q['event_recall'])} ({q['recalled_events']} of {q['gt_events']} revisits)"]
    else:
        lines.append("  not measured (needs sequences with poses and depth)")
    lines += ["", "definitions:", f"  {meta.get('gt_loop_definition', '')}", f"  {meta.get('recall_definition', '')}"]
    cfg = db.config
    if cfg:
        rc, gc = cfg.get("retrieval", {}), cfg.get("ground_truth", {})
        lines.append(f"  with min_frame_gap={rc.get('min_frame_gap')}, min_overlap={gc.get('min_overlap')}, "
                     f"depth_tolerance={gc.get('depth_tolerance')}, overlap_stride={gc.get('overlap_stride')}, "
                     f"buffer_size={rc.get('buffer_size')}, nms_radius={rc.get('nms_radius')}")
    return "\n".join(lines)


def plot_pairs_per_scene(db: LoopDatabase, png: str | Path) -> Path:
    """Bar chart of pairs per scene and histogram of that count, as a PNG (written atomically)."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from autoloop.utils.io import atomic_path

    records = [r for r in db.sequences() if r.status == "done"]
    counts = [r.num_pairs for r in records]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    ax1.bar(range(len(counts)), counts, color="tab:blue")
    ax1.set_xlabel("scene")
    ax1.set_ylabel("verified loop pairs")
    if len(records) <= 30:
        ax1.set_xticks(range(len(records)), [r.name for r in records], rotation=60, ha="right", fontsize=7)
    top = max(counts, default=0)
    ax2.hist(counts, bins=np.linspace(-0.5, top + 0.5, min(30, top + 1) + 1), color="tab:orange")
    ax2.yaxis.get_major_locator().set_params(integer=True)
    ax2.set_xlabel("loop pairs per scene")
    ax2.set_ylabel("scenes")
    fig.suptitle(f"{len(records)} scenes processed, {sum(counts)} loop closure pairs")
    fig.tight_layout()
    png = Path(png)
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return png


def print_report(db_path: str | Path, png: Optional[str | Path] = None, stream: Optional[TextIO] = None) -> Path:
    """Print the report of ``db_path`` (to ``stream``, default the current ``sys.stdout``) and write its PNG;
    returns the PNG path."""
    stream = sys.stdout if stream is None else stream  # looked up now: stdout may be redirected after import
    db_path = Path(db_path)
    png = Path(png) if png is not None else db_path.with_name(db_path.stem + "_pairs_per_scene.png")
    with LoopDatabase.open(db_path) as db:
        print(report_text(db), file=stream)
        plot_pairs_per_scene(db, png)
    print(f"\nhistogram: {png}", file=stream)
    return png
