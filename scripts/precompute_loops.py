#!/usr/bin/env python
"""Build the database of verified loop-closure pairs of a TartanAir-layout dataset.

    python scripts/precompute_loops.py --root DATA --out loops.db
    python scripts/precompute_loops.py --root DATA --out loops.db --descriptor netvlad --weights effnet_b0.pth
    python scripts/precompute_loops.py --root DATA --out loops.db --report   # build (or resume), then report
    python scripts/precompute_loops.py --out loops.db --report          # report of an existing database
    python scripts/precompute_loops.py --out loops.db --export pairs.csv
    python scripts/precompute_loops.py --root DATA --out loops.db --config configs/loops_paper.yaml
                                                    # the paper's plain cosine >= 0.75, no overlap filter

Rerunning the same command resumes an interrupted build (finished sequences are kept); a
database built from other data (sequence missing, frame count or intrinsics.txt changed) is
refused unless --force. Paths are stored relative to --root, so the database moves with its data.
Exit status: 0 success, 1 some sequence failed, 2 bad input / refused database, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from autoloop.utils.cli import add_config_arguments, limit_blas_threads, make_parser, run_cli

# one BLAS thread: the pipeline is parallel across frames and sequences, and spinning BLAS
# pools slow the small matrix products down when every core is busy (set before numpy loads)
limit_blas_threads(1)


def build_parser() -> argparse.ArgumentParser:
    p = make_parser(__doc__)
    p.add_argument("--root", type=Path, help="dataset root: any folder tree of sequences (image_left/*.png, "
                                             "optional pose_left.txt and depth_left/*.npy)")
    p.add_argument("--out", type=Path, required=True, help="database file (SQLite), e.g. loops.db")
    add_config_arguments(p, "configs/loops.yaml when run from the repository, else the LoopConfig defaults")
    p.add_argument("--descriptor", choices=["vlad-sift", "netvlad"], default=None,
                   help="global descriptor backend (overrides descriptor.backend)")
    p.add_argument("--weights", type=Path, default=None,
                   help="netvlad: torchvision EfficientNet-B0 ImageNet state dict (.pth)")
    p.add_argument("--netvlad-weights", type=Path, default=None, help="netvlad: optional NetVLAD layer state dict")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU cores)")
    p.add_argument("--sequences", default=None, metavar="GLOB",
                   help="only sequences whose path under --root matches this shell glob")
    p.add_argument("--resume", action="store_true",
                   help="continue an existing database (the default when its config matches; "
                        "with --resume a missing database is an error)")
    p.add_argument("--force", action="store_true",
                   help="discard an existing database built with another schema, config, code or data, and rebuild")
    p.add_argument("--skip-bad", action="store_true",
                   help="skip unreadable frames / sequences (recorded in the database) instead of stopping")
    p.add_argument("--gt-filter", type=float, default=None, metavar="X",
                   help="drop pairs whose ground-truth overlap is below X (needs depth and poses)")
    p.add_argument("--report", action="store_true",
                   help="print the report of --out (with --root: build or resume it first; without: it must exist)")
    p.add_argument("--export", type=Path, default=None, metavar="FILE",
                   help="export the pairs of --out to FILE (.csv or .json) and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _run(args), interrupted_message=(
        f"interrupted: finished sequences are saved in {args.out}; run the same command again to resume"))


def _run(args) -> int:
    from autoloop.config import load_config
    from autoloop.loops.build import LoopBuildError, main as build_main
    from autoloop.loops.config import LoopConfig
    from autoloop.loops.database import LoopDatabase, LoopDatabaseError

    try:
        if args.export or (args.report and args.root is None):
            if not args.out.is_file():
                raise LoopDatabaseError(f"{args.out}: loop database not found (pass --root DATA to build it)")
            if args.export:
                suffix = args.export.suffix.lower()
                if suffix not in (".csv", ".json"):
                    raise ValueError(f"--export {args.export}: expected a .csv or .json file name")
                with LoopDatabase.open(args.out) as db:
                    (db.export_csv if suffix == ".csv" else db.export_json)(args.export)
                    print(f"exported {len(db)} pairs to {args.export}")
            if args.report:
                from autoloop.loops.report import print_report

                print_report(args.out)
            return 0

        if args.root is None:
            raise ValueError("--root DATA is required to build (or pass --report / --export to read --out)")
        if args.resume and not args.out.exists():
            raise ValueError(f"--resume: {args.out} does not exist (drop --resume to create it)")
        config = args.config
        if config is None and Path("configs/loops.yaml").is_file():
            config = Path("configs/loops.yaml")
        overrides = list(args.overrides)
        if args.descriptor:
            overrides.append(f"descriptor.backend={args.descriptor}")
        if args.weights:
            overrides.append(f"descriptor.weights={args.weights}")
        if args.netvlad_weights:
            overrides.append(f"descriptor.netvlad_weights={args.netvlad_weights}")
        cfg = load_config(LoopConfig, config, overrides)
        # the report follows every build (what --report asks for, also on a new --out)
        out = build_main(cfg, args.root, args.out, workers=args.workers, sequences=args.sequences,
                         skip_bad=args.skip_bad, force=args.force, gt_filter=args.gt_filter,
                         progress=not args.no_progress, report=True)
        with LoopDatabase.open(out) as db:
            summary = db.summary()
        print(f"done: {summary['sequences_done']} sequences, {summary['pairs']} pairs -> {out}")
        return 1 if summary["sequences_failed"] else 0
    except (LoopDatabaseError, LoopBuildError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 130 if str(err).startswith("interrupted") else 2


if __name__ == "__main__":
    sys.exit(main())
