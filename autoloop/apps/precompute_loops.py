"""``scripts/precompute_loops.py``: build the database of verified loop-closure pairs of a TartanAir-layout dataset.

    python scripts/precompute_loops.py --root DATA --out loops.db
    python scripts/precompute_loops.py --root DATA --out loops.db --descriptor netvlad --weights effnet_b0.pth
    python scripts/precompute_loops.py --root DATA --out loops.db --report   # build (or resume), then report
    python scripts/precompute_loops.py --out loops.db --report          # report of an existing database
    python scripts/precompute_loops.py --out loops.db --export pairs.csv
    python scripts/precompute_loops.py --root DATA --out loops.db --config configs/loops_paper.yaml
                                                    # the paper's plain cosine >= 0.75, no overlap filter
Beyond one process (README: "The loop database on a cluster"):
    torchrun --nproc_per_node 2 scripts/precompute_loops.py --root DATA --out loops.db --distributed
    python scripts/precompute_loops.py --root DATA --out codebook.db --fit-codebook-only
    python scripts/precompute_loops.py --root DATA --out part3.db --shard 3/8 --codebook codebook.db
    python scripts/precompute_loops.py --merge part*.db --out loops.db

Rerunning the same command resumes an interrupted build (finished sequences are kept); a
database built from other data (sequence missing, frame count or intrinsics.txt changed) is
refused unless --force. Paths are stored relative to --root, so the database moves with its data.
Exit status: 0 success, 1 some sequence failed, 2 bad input / refused database, 130 interrupted.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from autoloop.utils.cli import add_config_arguments, make_parser, run_cli

__all__ = ["build_parser", "cli", "export_pairs", "loop_config"]

#: the shipped loop config, used when --config is not given and the repository is there
DEFAULT_CONFIG = Path("configs/loops.yaml")


def build_parser() -> argparse.ArgumentParser:
    p = make_parser(__doc__)
    p.add_argument("--root", type=Path, help="dataset root: any folder tree of sequences (image_left/*.png, "
                                             "optional pose_left.txt and depth_left/*.npy)")
    p.add_argument("--out", type=Path, required=True, help="database file (SQLite), e.g. loops.db")
    add_config_arguments(p, "the repository's configs/loops.yaml, else the LoopConfig defaults")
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
    parts = p.add_argument_group("building in parts (autoloop/loops/shards.py, autoloop/loops/distributed.py)")
    parts.add_argument("--shard", default=None, metavar="K/N",
                       help="build only shard K of N of the sequences (balanced by frames) into --out")
    parts.add_argument("--codebook", type=Path, default=None, metavar="FILE",
                       help="take codebook and calibration from this loop database (same config) instead of fitting")
    parts.add_argument("--fit-codebook-only", action="store_true",
                       help="fit codebook and calibration over the whole dataset into --out, and stop")
    parts.add_argument("--distributed", action="store_true",
                       help="under torchrun: rank r builds shard r/W, rank 0 merges them into --out")
    parts.add_argument("--merge", type=Path, nargs="+", default=None, metavar="DB",
                       help="merge these databases (parts of one build) into --out")
    return p


def _existing_database(path: Path) -> Path:
    from autoloop.loops.store.database import LoopDatabaseError

    if not path.is_file():
        raise LoopDatabaseError(f"{path}: loop database not found (pass --root DATA to build it)")
    return path


def export_pairs(db_path: Path, out: Path) -> None:
    """Write the pairs of ``db_path`` to ``out`` (``.csv`` or ``.json``)."""
    from autoloop.loops.store.database import LoopDatabase
    from autoloop.loops.store.export import export_csv, export_json

    suffix = out.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise ValueError(f"--export {out}: expected a .csv or .json file name")
    with LoopDatabase.open(_existing_database(db_path)) as db:
        (export_csv if suffix == ".csv" else export_json)(db, out)
        print(f"exported {len(db)} pairs to {out}")


def loop_config(args: argparse.Namespace):
    """The :class:`LoopConfig` of the command line: --config (default: the repository's
    configs/loops.yaml when present), --set, and the descriptor flags."""
    from autoloop.config import load_config, resolve_config_path
    from autoloop.loops.config import LoopConfig

    config = args.config
    if config is None:
        shipped = resolve_config_path(DEFAULT_CONFIG)
        config = shipped if Path(shipped).is_file() else None
    overrides = list(args.overrides)
    if args.descriptor:
        overrides.append(f"descriptor.backend={args.descriptor}")
    if args.weights:
        overrides.append(f"descriptor.weights={args.weights}")
    if args.netvlad_weights:
        overrides.append(f"descriptor.netvlad_weights={args.netvlad_weights}")
    return load_config(LoopConfig, config, overrides)


def _build(args: argparse.Namespace) -> int:
    from autoloop.loops.build import main as build_main

    if args.resume and not args.out.exists():
        raise ValueError(f"--resume: {args.out} does not exist (drop --resume to create it)")
    # the report follows every build (what --report asks for, also on a new --out)
    out = build_main(loop_config(args), args.root, args.out, workers=args.workers, sequences=args.sequences,
                     skip_bad=args.skip_bad, force=args.force, gt_filter=args.gt_filter,
                     progress=not args.no_progress, report=True, codebook=args.codebook)
    return _done(out)


def _build_in_parts(args: argparse.Namespace) -> int:
    """--fit-codebook-only, --shard or --distributed (a build that is one of several parts)."""
    from autoloop.loops.build import main as build_main, write_codebook
    from autoloop.loops.shards import parse_shard

    cfg = loop_config(args)
    if args.fit_codebook_only:
        write_codebook(cfg, args.root, args.out, sequences=args.sequences, skip_bad=args.skip_bad, force=args.force)
        print(f"codebook and calibration -> {args.out} (pass it to the parts with --codebook {args.out})")
        return 0
    if args.distributed:
        from autoloop.loops.distributed import build_distributed

        out = build_distributed(cfg, args.root, args.out, workers=args.workers, sequences=args.sequences,
                                skip_bad=args.skip_bad, force=args.force, gt_filter=args.gt_filter,
                                progress=not args.no_progress, codebook=args.codebook)
        return _done(out) if out is not None else 0
    out = build_main(cfg, args.root, args.out, workers=args.workers, sequences=args.sequences,
                     skip_bad=args.skip_bad, force=args.force, gt_filter=args.gt_filter,
                     progress=not args.no_progress, report=False, shard=parse_shard(args.shard),
                     codebook=args.codebook)
    return _done(out)


def _done(out: Path) -> int:
    from autoloop.loops.store.database import LoopDatabase

    with LoopDatabase.open(out) as db:
        summary = db.summary()
    print(f"done: {summary['sequences_done']} sequences, {summary['pairs']} pairs -> {out}")
    return 1 if summary["sequences_failed"] else 0


def _run(args: argparse.Namespace) -> int:
    if sum(map(bool, (args.shard, args.distributed, args.merge, args.fit_codebook_only))) > 1:
        raise ValueError("--shard, --distributed, --merge and --fit-codebook-only exclude each other")
    if args.merge:
        from autoloop.loops.store.merge import merge_databases
        from autoloop.loops.store.report import print_report

        print_report(merge_databases(args.merge, args.out))
        return 0
    if (args.shard or args.codebook or args.fit_codebook_only or args.distributed) and args.root is None:
        raise ValueError("--root DATA is required with --shard, --codebook, --fit-codebook-only and --distributed")
    if args.shard or args.fit_codebook_only or args.distributed:
        return _build_in_parts(args)
    if args.export or (args.report and args.root is None):
        if args.export:
            export_pairs(args.out, args.export)
        if args.report:
            from autoloop.loops.store.report import print_report

            print_report(_existing_database(args.out))
        return 0
    if args.root is None:
        raise ValueError("--root DATA is required to build (or pass --report / --export to read --out)")
    return _build(args)


def cli(argv=None) -> int:
    """``scripts/precompute_loops.py``; returns the exit status."""
    args = build_parser().parse_args(argv)
    return run_cli(lambda: _run(args), interrupted_message=(
        f"interrupted: finished sequences are saved in {args.out}; run the same command again to resume"))
