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
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Optional

import numpy as np

from autoloop.errors import AutoLoopError, Interrupted
from autoloop.loops.config import LoopConfig, config_fingerprint
from autoloop.loops.database import LoopDatabase, LoopDatabaseError
from autoloop.loops.workers import CALIBRATION_KEY, Progress, run_processes, run_sequence
from autoloop.version import __version__

__all__ = ["ALGORITHM_VERSION", "LoopBuildError", "check_data", "main", "fit_codebook", "worker_threads"]

#: bump when a change of the pipeline changes its pairs (older databases are then refused).
#: 2: verification and ground-truth overlap use the sequence's intrinsics.txt; paths relative to the root
ALGORITHM_VERSION = 2


class LoopBuildError(AutoLoopError, RuntimeError):
    """The build stopped (bad input, failed sequence); the message says which file or sequence."""


class LoopBuildInterrupted(LoopBuildError, Interrupted):
    """The build stopped on Ctrl-C / SIGTERM; the sequences finished so far are in the database."""


def worker_threads(workers: int) -> int:
    """SIFT threads per worker: the CPU cores shared among the workers."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // max(1, workers))


def _build_meta(cfg: LoopConfig, descriptor_dim: int) -> dict:
    from autoloop.config import to_dict
    from autoloop.loops.evaluation import RECALL_DEFINITION
    from autoloop.loops.groundtruth import GT_LOOP_DEFINITION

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
    from autoloop.loops.sources import IMAGE_DIR, LoopSequence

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


def fit_codebook(descriptor, sequences, cfg: LoopConfig, skip_bad: bool, threads: int):
    """See ``_fit_codebook`` (run with single-threaded math libraries)."""
    from autoloop.loops.features import single_threaded_math

    with single_threaded_math():
        return _fit_codebook(descriptor, sequences, cfg, skip_bad, threads)


def _fit_codebook(descriptor, sequences, cfg: LoopConfig, skip_bad: bool, threads: int):
    """Fit ``descriptor`` and the similarity calibration on frames spread over all sequences.

    ``codebook_frames`` frames are spread evenly over the concatenated sequences; for the
    calibration each also gets its neighbour ``calibration_gap`` frames later (earlier at the
    end of a sequence).

    Returns:
        ``(SimilarityCalibration, seconds, features)`` where ``features`` maps
        ``(sequence index, frame)`` to the ``FrameFeatures`` extracted here (the sequence pass
        reuses them instead of extracting those frames again).
    """
    from autoloop.loops.features import SiftExtractor
    from autoloop.loops.retrieval import SimilarityCalibration
    from autoloop.loops.sources import BadFrameError

    t0 = time.perf_counter()
    rc = cfg.retrieval
    lengths = np.array([len(s) for s in sequences])
    total = int(lengths.sum())
    count = min(cfg.descriptor.codebook_frames, total)
    flat = np.unique(np.linspace(0, total - 1, count).round().astype(np.int64))
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    owner = np.searchsorted(starts, flat, side="right") - 1
    picks = [(int(s), int(f - starts[s])) for s, f in zip(owner, flat)]
    calibrate = rc.calibrate_similarity
    neighbours = []
    if calibrate:
        for s, f in picks:
            g = f + rc.calibration_gap if f + rc.calibration_gap < lengths[s] else f - rc.calibration_gap
            neighbours.append((s, g) if 0 <= g < lengths[s] else None)
    extractor = SiftExtractor(cfg.features)
    keep_image = descriptor.name != "vlad-sift"

    def one(pick):
        if pick is None:
            return None
        seq = sequences[pick[0]]
        try:
            image = seq.load_image(pick[1])
        except BadFrameError:
            if skip_bad:
                return None
            raise
        return (image if keep_image else None), extractor.extract(image)

    with ThreadPoolExecutor(max_workers=threads) as pool:
        frames = list(pool.map(one, picks + neighbours))
    sampled, near = frames[: len(picks)], frames[len(picks):]
    descriptor.fit([s for s in sampled if s is not None])
    calibration = SimilarityCalibration()
    if calibrate:
        ok = [k for k, s in enumerate(sampled) if s is not None]
        desc = np.zeros((len(picks), descriptor.dim), np.float32)
        if ok:
            desc[ok] = descriptor.describe_batch([sampled[k][0] for k in ok], [sampled[k][1] for k in ok])
        both = [k for k in ok if near[k] is not None]
        ref = np.zeros(0)
        if both:
            near_desc = descriptor.describe_batch([near[k][0] for k in both], [near[k][1] for k in both])
            ref = (desc[both] * near_desc).sum(1)
        sims = desc[ok] @ desc[ok].T
        seq_of = np.array([picks[k][0] for k in ok])
        frame_of = np.array([picks[k][1] for k in ok])
        apart = (seq_of[:, None] != seq_of[None]) | (np.abs(frame_of[:, None] - frame_of[None]) >= rc.min_frame_gap)
        unrelated = sims[np.triu(apart, k=1)]
        calibration = SimilarityCalibration.fit(ref, unrelated)
    features = {pick: frame[1] for pick, frame in zip(picks + neighbours, frames)
                if pick is not None and frame is not None}
    return calibration, time.perf_counter() - t0, features


# ---------------------------------------------------------------------------------- main
def main(cfg: LoopConfig, root: str | Path, out: str | Path, *, workers: Optional[int] = None,
         sequences: Optional[str] = None, skip_bad: bool = False, force: bool = False,
         gt_filter: Optional[float] = None, report: bool = True, progress: bool = True) -> Path:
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

    Returns:
        The database path.

    Raises:
        LoopBuildError: bad input without ``skip_bad`` (the message names the file), or a
            sequence failed.
        LoopDatabaseError: existing database incompatible and ``force`` not given.
    """
    from autoloop.data.trajectory_io import DatasetError
    from autoloop.loops.descriptors import create_descriptor
    from autoloop.loops.sources import BadFrameError, LoopSequence, discover_sequences

    if gt_filter is not None:
        cfg = replace(cfg, ground_truth=replace(cfg.ground_truth, filter_min_overlap=float(gt_filter)))
    out = Path(out)
    found = discover_sequences(root, sequences)
    if not found:
        raise LoopBuildError(f"{root}: no sequences (folders with image_left/*.png)"
                             + (f" matching {sequences!r}" if sequences else ""))
    descriptor = create_descriptor(cfg.descriptor)  # fails early, e.g. netvlad without weights
    meta = _build_meta(cfg, descriptor.dim)
    db = LoopDatabase.create(out, meta, force=force)
    problems, moved_from = check_data(db, root, found if sequences is None else discover_sequences(root))
    if problems and force:
        db.close()
        LoopDatabase.remove(out)
        db = LoopDatabase.create(out, meta)
    elif problems:
        db.close()
        raise LoopDatabaseError(f"{out}: built from other data ({'; '.join(problems[:5])}"
                                + (f"; {len(problems) - 5} more" if len(problems) > 5 else "")
                                + "); rerun with --force to discard it and rebuild")
    db.set_root(root)
    done = db.done_sequences()
    todo = [(name, path) for name, path in found if name not in done]
    log = Progress(0, False)
    log.write(f"loop database {out}: {len(found)} sequences, {len(found) - len(todo)} already done"
              + (", resuming" if done else "")
              + (f" (the data moved from {moved_from}; sequences and frame counts match)" if moved_from else ""))

    prefetched: dict[str, dict] = {}  # features the codebook step already extracted
    state = db.codebook()
    if state:
        descriptor.load_state({k: v for k, v in state.items() if k != CALIBRATION_KEY})
    elif todo:
        seqs = []
        for name, path in found:
            try:
                seqs.append(LoopSequence(name, path))
            except (DatasetError, BadFrameError) as err:
                if not skip_bad:
                    db.close()
                    raise LoopBuildError(f"{err} (use --skip-bad to skip it)") from None
        log.write(f"fitting the {cfg.descriptor.backend} codebook on frames of {len(seqs)} sequences ...")
        try:
            calibration, seconds, sampled = fit_codebook(descriptor, seqs, cfg, skip_bad, worker_threads(1))
        except BadFrameError as err:
            db.close()
            owner = next((s.name for s in seqs if err.path in s.image_paths), "?")
            raise LoopBuildError(f"{err} (frame {err.frame} of sequence {owner}); use --skip-bad to skip "
                                 "unreadable frames") from None
        for (k, frame), feats in sampled.items():
            prefetched.setdefault(seqs[k].name, {})[frame] = feats
        db.store_codebook({**descriptor.state(), CALIBRATION_KEY: calibration.to_array()})
        with db.transaction() as conn:
            conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('codebook_time_s', ?)", (f"{seconds:.3f}",))
        state = db.codebook()
    db.close()

    if todo:
        n_workers = max(1, min(workers or worker_threads(1), len(todo)))
        _run_all(todo, cfg, state, out, n_workers, skip_bad, progress, prefetched)
    if report:
        from autoloop.loops.report import print_report

        print_report(out)
    return out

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
