"""The descriptor codebook and the similarity calibration of a loop database: fitted once over the
whole dataset, stored in the database, or read from another one.

``load_or_fit`` is what a build does: the codebook its database already holds; else the one of
``--codebook FILE`` (any loop database of the same configuration, e.g. from
``precompute_loops.py --fit-codebook-only``); else fitted on frames spread over every sequence
of the dataset and stored. Fitting is deterministic (single-threaded SIFT, seeded k-means), and a
resumed or sharded build reuses the stored one, so every part of a build uses the same bits.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Optional

import numpy as np

from autoloop.loops.config import LoopConfig
from autoloop.loops.errors import LoopBuildError
from autoloop.loops.pipeline.workers import CALIBRATION_KEY, Progress
from autoloop.loops.shards import codebook_digest
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError

__all__ = ["fit_codebook", "load_or_fit", "read_codebook", "fit_and_store", "worker_threads"]


def worker_threads(workers: int) -> int:
    """SIFT threads per worker: the CPU cores shared among the workers (and, under torchrun, among
    the ranks on this machine, ``LOCAL_WORLD_SIZE``: P ranks each taking every core oversubscribed
    the CPU P times)."""
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    local_ranks = max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(1, cores // (max(1, workers) * local_ranks))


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
    from autoloop.loops.pipeline.retrieval import SimilarityCalibration
    from autoloop.loops.pipeline.sources import BadFrameError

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
def load_or_fit(db: LoopDatabase, descriptor, found, cfg: LoopConfig, skip_bad: bool, log: Progress,
              fit: bool, source: Optional[str | Path] = None) -> tuple[dict, dict]:
    """The codebook of ``db`` loaded into ``descriptor``: the stored one; else the one of the
    database ``source``; else (when ``fit``) fitted on frames of every sequence of ``found`` and
    stored. Returns ``(codebook state, features extracted meanwhile)``."""
    prefetched: dict[str, dict] = {}  # features the codebook step already extracted
    state = db.codebook()
    given = read_codebook(source, db.meta) if source is not None else None
    if state and given is not None and codebook_digest(state) != codebook_digest(given):
        raise LoopBuildError(f"{db.path} already holds another codebook than {source} (a database keeps the "
                             "codebook it was started with; use a new --out)")
    if not state and given is not None:
        log.write(f"codebook and calibration from {source}")
        with LoopDatabase.open(source) as other:  # the fitting time travels with the codebook
            seconds = other.meta.get("codebook_time_s")
        _store_codebook(db, given, seconds=None if seconds is None else float(seconds))
        state = given
    if state:
        descriptor.load_state({k: v for k, v in state.items() if k != CALIBRATION_KEY})
        return state, prefetched
    if not fit:
        return state, prefetched
    state, prefetched = fit_and_store(db, descriptor, found, cfg, skip_bad, log)
    return state, prefetched


def _store_codebook(db: LoopDatabase, state: dict, seconds: Optional[float]) -> None:
    db.store_codebook(state)
    rows = [("codebook_sha256", codebook_digest(state))]
    if seconds is not None:
        rows.append(("codebook_time_s", f"{seconds:.3f}"))
    with db.transaction() as conn:
        conn.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", rows)


def read_codebook(path: str | Path, meta: dict) -> dict:
    """The codebook state stored in the loop database ``path``, refused (naming the difference)
    unless it was built with the configuration and pipeline version of ``meta``."""
    with LoopDatabase.open(path) as source:
        try:
            source.check_compatible(meta)
        except LoopDatabaseError as err:
            raise LoopBuildError(f"--codebook {path}: {err}") from None
        state = source.codebook()
    if not state:
        raise LoopBuildError(f"--codebook {path}: holds no codebook yet")
    return state


def fit_and_store(db: LoopDatabase, descriptor, found, cfg: LoopConfig, skip_bad: bool,
                   log: Progress) -> tuple[dict, dict]:
    """Fit the codebook over every sequence of ``found`` and store it in ``db``."""
    from autoloop.data.trajectory_io import DatasetError
    from autoloop.loops.pipeline.sources import BadFrameError, LoopSequence

    prefetched: dict[str, dict] = {}
    seqs = []
    for name, path in found:
        try:
            seqs.append(LoopSequence(name, path))
        except (DatasetError, BadFrameError) as err:
            if not skip_bad:
                raise LoopBuildError(f"{err} (use --skip-bad to skip it)") from None
    log.write(f"fitting the {cfg.descriptor.backend} codebook on frames of {len(seqs)} sequences ...")
    try:
        calibration, seconds, sampled = fit_codebook(descriptor, seqs, cfg, skip_bad, worker_threads(1))
    except BadFrameError as err:
        owner = next((s.name for s in seqs if err.path in s.image_paths), "?")
        raise LoopBuildError(f"{err} (frame {err.frame} of sequence {owner}); use --skip-bad to skip "
                             "unreadable frames") from None
    for (k, frame), feats in sampled.items():
        prefetched.setdefault(seqs[k].name, {})[frame] = feats
    _store_codebook(db, {**descriptor.state(), CALIBRATION_KEY: calibration.to_array()}, seconds)
    return db.codebook(), prefetched
