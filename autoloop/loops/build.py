"""Build (or resume) the loop database of a dataset: ``main(cfg, root, out) -> Path``.

Steps: find the sequences; open or create the database (refusing another schema or config
unless ``force``); fit the descriptor codebook on frames sampled over the dataset, once, and
store it (a resumed run reuses it, so its pairs equal an uninterrupted run's); run the
sequences that are not 'done' in worker processes, each writing its own sequence in one
transaction; print the report.

Failure handling: an unreadable frame stops the build with its file name unless
``skip_bad`` (then it is skipped and recorded). Ctrl-C or a killed process leaves whole
sequences only; rerunning the same command resumes. A worker that dies (e.g. killed) gets
its sequence marked 'failed' and the others go on.
"""

from __future__ import annotations

import collections
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Optional

import numpy as np

from autoloop.loops.codebook import fit_codebook, fit_and_store, load_or_fit, read_codebook, worker_threads
from autoloop.loops.config import LoopConfig, config_fingerprint
from autoloop.loops.errors import LoopBuildError, LoopBuildInterrupted
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError
from autoloop.loops.pipeline.workers import Progress, run_processes, run_sequence
from autoloop.version import __version__

__all__ = ["ALGORITHM_VERSION", "LoopBuildError", "check_data", "main", "fit_codebook", "read_codebook",
           "worker_threads", "write_codebook"]

#: bump when a change of the pipeline changes its pairs (older databases are then refused).
#: 2: verification and ground-truth overlap use the sequence's intrinsics.txt; paths relative to the root
ALGORITHM_VERSION = 2


def _build_meta(cfg: LoopConfig, descriptor_dim: int) -> dict:
    from autoloop.config import to_dict
    from autoloop.loops.truth.evaluation import RECALL_DEFINITION
    from autoloop.loops.truth.groundtruth import GT_LOOP_DEFINITION

    return {
        "config": json.dumps(to_dict(cfg), sort_keys=True),
        "config_fingerprint": config_fingerprint(cfg),
        "algorithm_version": str(ALGORITHM_VERSION),
        "autoloop_version": __version__,
        "descriptor": cfg.descriptor.backend,
        "descriptor_dim": str(descriptor_dim),
        "gt_loop_definition": GT_LOOP_DEFINITION,
        "recall_definition": RECALL_DEFINITION,
    }


def check_data(db: LoopDatabase, root: str | Path, found: list[tuple[str, Path]]) -> tuple[list[str], Optional[str]]:
    """Does the data under ``root`` still match the sequences the database has finished?

    Every 'done' sequence must still be under the root with the same frame count and the same
    intrinsics (an ``intrinsics.txt`` added, changed or removed changes its pairs). A database
    whose data moved (another root, same relative layout) passes.

    Args:
        db: the open database.
        root: the dataset root of this run.
        found: ``(name, folder)`` of every sequence under ``root`` (``discover_sequences``).

    Returns:
        ``(problems, moved_from)``: one line per mismatch naming the sequence (empty when the data
        match), and the previous root when the data moved (else None).
    """
    from autoloop.data.tartanair import sequence_intrinsics
    from autoloop.loops.pipeline.sources import IMAGE_DIR, LoopSequence

    folders = dict(found)
    old_root = db.meta.get("root")
    problems = []
    for rec in db.sequences("done"):
        folder = folders.get(rec.name)
        if folder is None:
            problems.append(f"sequence {rec.name!r} is in the database but not under {root}")
            continue
        frames = len(list((folder / IMAGE_DIR).glob("*.png")))
        if frames != rec.num_frames:
            problems.append(f"sequence {rec.name!r}: {rec.num_frames} frames in the database, {frames} now")
            continue
        if rec.intrinsics is not None:
            size = tuple(rec.image_size) if rec.image_size else LoopSequence(rec.name, folder).image_size
            now = sequence_intrinsics(folder, (size[1], size[0]))
            if not np.allclose(now, rec.intrinsics, rtol=0, atol=1e-9):
                problems.append(f"sequence {rec.name!r}: intrinsics {tuple(rec.intrinsics)} in the database, "
                                f"{tuple(now)} now (intrinsics.txt added, changed or removed)")
    moved = old_root is not None and Path(old_root) != Path(root).resolve()
    if problems and moved:
        problems.append(f"the database was built under {old_root}")
    return problems, (old_root if moved and not problems else None)


def main(cfg: LoopConfig, root: str | Path, out: str | Path, *, workers: Optional[int] = None,
         sequences: Optional[str] = None, skip_bad: bool = False, force: bool = False,
         gt_filter: Optional[float] = None, report: bool = True, progress: bool = True,
         shard: Optional[tuple[int, int]] = None, codebook: Optional[str | Path] = None) -> Path:
    """Build or resume the loop database ``out`` from the sequences under ``root``.

    Args:
        cfg: the loop config (``configs/loops.yaml``).
        root: dataset root (any folder tree of TartanAir-layout sequences).
        out: the database file (created, or resumed when it exists with the same config).
        workers: worker processes (default: one per CPU core, at most one per sequence).
        sequences: shell glob selecting sequence names (relative paths under ``root``).
        skip_bad: skip and record unreadable frames instead of stopping.
        force: discard an existing database built with another schema, config or code.
        gt_filter: drop pairs with ground-truth overlap below this (overrides
            ``ground_truth.filter_min_overlap``).
        report: print the report (and write its PNG) at the end.
        progress: show progress bars.
        shard: ``(k, n)``: build only shard k of n of the sequences (``autoloop.loops.shards``);
            the codebook is still fitted over all of them (or read from ``codebook``).
        codebook: take the codebook and calibration from this database (any loop database of the
            same configuration, e.g. one written by :func:`write_codebook`) instead of fitting.

    Returns:
        The database path.

    Raises:
        LoopBuildError: bad input without ``skip_bad`` (the message names the file), or a
            sequence failed.
        LoopDatabaseError: existing database incompatible and ``force`` not given.
    """
    from autoloop.loops.descriptors.base import create_descriptor
    from autoloop.loops.pipeline.sources import discover_sequences
    from autoloop.loops.shards import shard_sequences

    if gt_filter is not None:
        cfg = replace(cfg, ground_truth=replace(cfg.ground_truth, filter_min_overlap=float(gt_filter)))
    out = Path(out)
    found = discover_sequences(root, sequences)  # the dataset: what the codebook is fitted over
    if not found:
        raise LoopBuildError(f"{root}: no sequences (folders with image_left/*.png)"
                             + (f" matching {sequences!r}" if sequences else ""))
    mine = found if shard is None else shard_sequences(found, *shard)
    descriptor = create_descriptor(cfg.descriptor)  # fails early, e.g. netvlad without weights
    meta = _build_meta(cfg, descriptor.dim)
    if shard is not None:
        meta.update(shard=f"{shard[0]}/{shard[1]}", shard_sequences=json.dumps([name for name, _ in mine]))
    db, moved_from = _open_database(out, meta, force, root, found, sequences)
    done = db.done_sequences()
    todo = [(name, path) for name, path in mine if name not in done]
    log = Progress(0, False)
    log.write(f"loop database {out}: {len(mine)} sequences" + (f" (shard {shard[0]}/{shard[1]} of {len(found)})"
                                                                 if shard is not None else "")
              + f", {len(mine) - len(todo)} already done" + (", resuming" if done else "")
              + (f" (the data moved from {moved_from}; sequences and frame counts match)" if moved_from else ""))
    try:
        state, prefetched = load_or_fit(db, descriptor, found, cfg, skip_bad, log, fit=bool(todo), source=codebook)
    finally:
        db.close()

    if todo:
        n_workers = max(1, min(workers or worker_threads(1), len(todo)))
        _run_all(todo, cfg, state, out, n_workers, skip_bad, progress, prefetched)
    if report:
        from autoloop.loops.store.report import print_report

        print_report(out)
    return out


def _open_database(out: Path, meta: dict, force: bool, root, found, sequences) -> tuple[LoopDatabase, Optional[str]]:
    """Create or reopen ``out`` for this build; ``(database, the root the data moved from)``.

    A database built from other data is refused (``LoopDatabaseError``) or, with ``force``,
    discarded and created anew."""
    from autoloop.loops.pipeline.sources import discover_sequences

    db = LoopDatabase.create(out, meta, force=force)
    held = db.meta.get("shard")
    if held != meta.get("shard") and not force:
        db.close()
        raise LoopDatabaseError(f"{out}: holds shard {held or 'none (a whole build)'}, this run builds "
                                f"shard {meta.get('shard') or 'none (a whole build)'}; use another --out, or --force")
    problems, moved_from = check_data(db, root, found if sequences is None else discover_sequences(root))
    if (problems or held != meta.get("shard")) and force:
        db.close()
        LoopDatabase.remove(out)
        db = LoopDatabase.create(out, meta)
    elif problems:
        db.close()
        raise LoopDatabaseError(f"{out}: built from other data ({'; '.join(problems[:5])}"
                                + (f"; {len(problems) - 5} more" if len(problems) > 5 else "")
                                + "); rerun with --force to discard it and rebuild")
    db.set_root(root)
    return db, moved_from


def write_codebook(cfg: LoopConfig, root: str | Path, out: str | Path, *, sequences: Optional[str] = None,
                   skip_bad: bool = False, force: bool = False) -> Path:
    """Fit the codebook and calibration over the dataset and store them alone in the database
    ``out`` (``precompute_loops.py --fit-codebook-only``), for shards to read with ``--codebook``."""
    from autoloop.loops.descriptors.base import create_descriptor
    from autoloop.loops.pipeline.sources import discover_sequences

    found = discover_sequences(root, sequences)
    if not found:
        raise LoopBuildError(f"{root}: no sequences (folders with image_left/*.png)")
    descriptor = create_descriptor(cfg.descriptor)
    db, _ = _open_database(Path(out), _build_meta(cfg, descriptor.dim), force, root, found, sequences)
    try:
        if db.codebook():
            Progress(0, False).write(f"{out}: the codebook is already there")
        else:
            fit_and_store(db, descriptor, found, cfg, skip_bad, Progress(0, False))
    finally:
        db.close()
    return Path(out)


def _run_all(todo, cfg: LoopConfig, state, out: Path, n_workers: int, skip_bad: bool, show: bool,
             prefetched: dict) -> None:
    """Run the sequences (in-process for one worker, else worker processes)."""
    from autoloop.config import to_dict

    threads = worker_threads(n_workers)
    base = {"config": to_dict(cfg), "state": state, "db": str(out), "skip_bad": skip_bad, "threads": threads}
    jobs = collections.deque({**base, "name": name, "path": str(path), "prefetched": prefetched.get(name, {})}
                             for name, path in todo)
    total = sum(len(list((Path(p) / "image_left").glob("*.png"))) for _, p in todo)
    bars = Progress(total, show)
    failures: list[str] = []
    stop: Optional[str] = None

    def handle(msg: tuple) -> None:
        nonlocal stop
        kind, name = msg[0], msg[1]
        if kind == "start":
            bars.start(name, msg[2])
        elif kind == "progress":
            bars.update(name, msg[2])
        elif kind == "done":
            info = msg[2]
            bars.finish(name, bars.bars[name].total if name in bars.bars else None)
            st = info.get("stats") or {}
            extra = (f", precision {st['precision']:.3f}" if st.get("precision") is not None else "") + (
                f", recall {st['recall']:.3f}" if st.get("recall") is not None else "")
            bars.write(f"  {name}: {info['pairs']} pairs in {info['time_s']:.1f} s"
                       + (f", {info['bad']} bad frames skipped" if info["bad"] else "") + extra)
        elif kind == "failed":
            bars.finish(name)
            failures.append(f"{name}: {msg[2].strip()}")
            if msg[3] == "error" or not skip_bad:
                stop = msg[2].strip()
            else:
                bars.write(f"  {name}: FAILED ({msg[2].strip()}), skipped")

    try:
        if n_workers == 1:
            while jobs and stop is None:
                run_sequence(jobs.popleft(), handle)
        else:
            run_processes(jobs, n_workers, handle, lambda: stop is not None, out, bars, failures)
    except KeyboardInterrupt:
        bars.close()
        raise LoopBuildInterrupted(f"interrupted: finished sequences are saved in {out}; run the same command "
                             "again to resume") from None
    bars.close()
    if stop is not None:
        raise LoopBuildError(f"{stop}; use --skip-bad to skip unreadable frames (the sequences finished so far "
                             "are kept: fix the input or add --skip-bad, then rerun to resume)")
    if failures:
        print(f"{len(failures)} sequence(s) failed and will be retried by a rerun:\n  " + "\n  ".join(failures),
              file=sys.stderr)
