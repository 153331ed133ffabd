"""One sequence through the whole loop pipeline: SIFT -> descriptor -> retrieval -> verification.

Frames stream through in blocks of ``retrieval.block_size``. Loading and SIFT run ahead, in
parallel (``autoloop.loops.pipeline.extraction``: a thread, or a pool of processes; each call is
single-threaded, so every frame's result is independent of the parallelism). For each
block: global descriptors, one similarity product against the ring buffer, top-k peaks per
query, then candidates in order of similarity are verified unless a verified (or failed)
pair lies within ``nms_radius`` in (i, j).

Memory is bounded by the ring buffer: the features (~136 KB per frame at 1000 keypoints) and
descriptors (16 KB for a 4096-D VLAD) of the last ``buffer_size + block_size`` frames, plus
~1 KB of coarse ground-truth points per frame of the window when recall is measured.
"""

from __future__ import annotations

import collections
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from autoloop.loops.config import LoopConfig
from autoloop.loops.store.database import LoopPair, SequenceRecord
from autoloop.loops.descriptors.base import GlobalDescriptor
from autoloop.loops.pipeline.extraction import FrameExtractor
from autoloop.loops.features import FrameFeatures, single_threaded_math
from autoloop.loops.truth.groundtruth import DepthCache, overlap, relative_pose
from autoloop.loops.pipeline.retrieval import DescriptorRing, PairSuppressor, SimilarityCalibration, select_pairs
from autoloop.loops.pipeline.sources import BadFrameError, LoopSequence
from autoloop.loops.pipeline.verify import verify_pair

__all__ = ["SequenceResult", "process_sequence"]

#: low-resolution factor of the depth kept per frame for measuring recall
DEPTH_LOWRES = 8


@dataclass
class SequenceResult:
    """What one sequence adds to the database."""

    record: SequenceRecord
    pairs: list[LoopPair]
    bad_frames: list[tuple[int, str, str]] = field(default_factory=list)


def process_sequence(seq: LoopSequence, cfg: LoopConfig, descriptor: GlobalDescriptor, *,
                     skip_bad: bool = False, threads: int = 1,
                     progress: Optional[Callable[[int], None]] = None,
                     calibration: Optional[SimilarityCalibration] = None,
                     prefetched: Optional[dict[int, FrameFeatures]] = None) -> SequenceResult:
    """Find the verified loop pairs of one sequence.

    Args:
        seq: the sequence.
        cfg: the whole config.
        descriptor: a fitted global-descriptor backend.
        skip_bad: skip (and record) unreadable frames instead of raising ``BadFrameError``.
        threads: load+SIFT threads (frames extracted in parallel).
        progress: called with the number of frames finished so far, once per block.
        calibration: similarity calibration (None or ``calibrate_similarity: false``: cosine).
        prefetched: features of some frames already extracted (by the codebook step).

    Returns:
        The sequence's status record, pairs (i < j) and skipped frames.
    """
    with single_threaded_math():  # parallel across frames (threads) and sequences (processes)
        return _process(seq, cfg, descriptor, skip_bad, threads, progress, calibration, prefetched or {})


def _process(seq, cfg, descriptor, skip_bad, threads, progress, calibration, prefetched) -> SequenceResult:
    started = time.perf_counter()
    run = _SequenceRun(seq, cfg, descriptor, skip_bad, calibration)
    rc = cfg.retrieval
    pool = FrameExtractor(seq, cfg.features, max(1, threads), run.keep_image,
                          DEPTH_LOWRES if run.finder is not None else None, prefetched)
    pending: collections.deque[tuple[int, Future]] = collections.deque()
    next_frame = 0
    lookahead = max(2 * rc.block_size, 4 * threads)

    def fill():
        nonlocal next_frame
        while next_frame < len(seq) and len(pending) < lookahead:
            pending.append((next_frame, pool.submit(next_frame)))
            next_frame += 1

    try:
        fill()
        while pending:
            block = run.take_block(pending, fill)
            done = next_frame - len(pending)
            if not block[0]:
                continue
            run.search_and_verify(*block)
            run.forget_before(block[0])
            if progress is not None:
                progress(done)
    finally:
        pool.close()
    return run.finish(started)


class _SequenceRun:
    """The state of one sequence going through the pipeline, block by block."""

    def __init__(self, seq, cfg, descriptor, skip_bad: bool, calibration) -> None:
        self.seq, self.cfg, self.descriptor, self.skip_bad, self.calibration = seq, cfg, descriptor, skip_bad, calibration
        rc, gc = cfg.retrieval, cfg.ground_truth
        self.keep_image = descriptor.name != "vlad-sift"  # only image-based backends need the pixels
        self.timing: collections.defaultdict[str, float] = collections.defaultdict(float)
        self.ring = DescriptorRing(rc.buffer_size + rc.block_size, descriptor.dim)
        self.features: dict[int, FrameFeatures] = {}
        self.finder = None
        if gc.evaluate and seq.has_poses and seq.has_depth:
            from autoloop.loops.truth.evaluation import LoopQueryFinder

            self.finder = LoopQueryFinder(seq, cfg, DEPTH_LOWRES)
        self.verified_nms, self.failed_nms = PairSuppressor(rc.nms_radius), PairSuppressor(rc.nms_radius)
        self.accepted: list[tuple[int, int, float, object]] = []
        self.bad: list[tuple[int, str, str]] = []
        self.num_candidates = self.num_attempts = self.peak_frames = self.peak_bytes = 0

    def take_block(self, pending, refill) -> tuple[list, list, list]:
        """The next ``block_size`` readable frames: ``(frames, images, features)``."""
        rc, gc = self.cfg.retrieval, self.cfg.ground_truth
        frames, images, feats_list = [], [], []
        while pending and len(frames) < rc.block_size:
            frame, fut = pending.popleft()
            try:
                image, feats, lowres, t_load, t_sift = fut.result()
            except BadFrameError as err:
                if not self.skip_bad:
                    raise
                self.bad.append((err.frame, _under_root(self.seq, err.path), str(err)))
                continue
            finally:
                refill()
            self.timing["load"] += t_load
            self.timing["sift"] += t_sift
            frames.append(frame)
            images.append(image)
            feats_list.append(feats)
            self.features[frame] = feats
            if self.finder is not None:
                t_eval = time.perf_counter()
                self.finder.add(frame, lowres)
                if frame >= rc.min_frame_gap and frame % gc.recall_query_stride == 0:
                    self.finder.query(frame, lowres)
                self.timing["evaluation"] += time.perf_counter() - t_eval
        return frames, images, feats_list

    def search_and_verify(self, frames: list, images: list, feats: list) -> None:
        """Describe the block, search the ring for candidates, verify them in order of similarity."""
        rc, vc = self.cfg.retrieval, self.cfg.verification
        t0 = time.perf_counter()
        descs = self.descriptor.describe_batch(images, feats)
        for frame, d in zip(frames, descs):
            self.ring.add(frame, d)
        t1 = time.perf_counter()
        cands = self.ring.search(descs, np.asarray(frames, np.int64), buffer_size=rc.buffer_size,
                                 min_gap=rc.min_frame_gap, top_k=rc.top_k, radius=rc.nms_radius,
                                 min_similarity=rc.min_similarity,
                                 calibration=self.calibration if rc.calibrate_similarity else None)
        self.num_candidates += len(cands)
        t2 = time.perf_counter()

        def verify(i: int, j: int):
            result = verify_pair(self.features[i], self.features[j], self.seq.intrinsics, vc)
            # same place but little of i seen in j: let a neighbouring pair try (None)
            return (True if result.verified else (None if result.geometric else False)), result

        block_pairs, attempts = select_pairs(cands, verify, self.verified_nms, self.failed_nms,
                                             vc.max_attempts_per_block)
        self.accepted.extend(block_pairs)
        self.num_attempts += attempts
        t3 = time.perf_counter()
        self.timing["describe"] += t1 - t0
        self.timing["retrieval"] += t2 - t1
        self.timing["verify"] += t3 - t2

    def forget_before(self, frames: list) -> None:
        """Drop what no later query can reach (after noting the peak memory)."""
        self.peak_frames = max(self.peak_frames, len(self.features))
        self.peak_bytes = max(self.peak_bytes, sum(f.nbytes for f in self.features.values()))
        oldest = frames[-1] + 1 - self.cfg.retrieval.buffer_size
        for frame in [f for f in self.features if f < oldest]:
            del self.features[frame]
        self.verified_nms.forget_before(frames[0])
        self.failed_nms.forget_before(frames[0])

    def finish(self, started: float) -> SequenceResult:
        """Ground truth of the accepted pairs, recall statistics, and the sequence's record."""
        seq, timing = self.seq, self.timing
        t0 = time.perf_counter()
        pairs, filtered = _with_ground_truth(seq, self.cfg, self.accepted)
        timing["ground_truth"] += time.perf_counter() - t0
        stats = {}
        if self.finder is not None:
            from autoloop.loops.truth.evaluation import evaluate_sequence

            t0 = time.perf_counter()
            stats = evaluate_sequence(pairs, self.cfg, self.finder)
            timing["evaluation"] += time.perf_counter() - t0
        stats.update(buffered_frames_peak=self.peak_frames,
                     buffered_features_mb_peak=round(self.peak_bytes / 2**20, 2))
        record = SequenceRecord(
            name=seq.name, path=seq.name, status="done", num_frames=len(seq), num_pairs=len(pairs),
            num_candidates=self.num_candidates, num_verified_attempts=self.num_attempts, num_bad_frames=len(self.bad),
            num_gt_filtered=filtered, has_poses=seq.has_poses, has_depth=seq.has_depth,
            has_intrinsics=seq.has_intrinsics_file, intrinsics=list(seq.intrinsics), image_size=list(seq.image_size),
            time_s=time.perf_counter() - started,
            timing={k: round(v, 4) for k, v in timing.items()}, stats=stats, error=None,
            finished_at=time.strftime("%Y-%m-%dT%H:%M:%S"),
        )
        return SequenceResult(record, pairs, self.bad)


def _under_root(seq: LoopSequence, path) -> str:
    """``path`` (inside the sequence folder) relative to the dataset root, as the database stores it."""
    from pathlib import Path, PurePosixPath

    try:
        inside = Path(path).relative_to(seq.path).as_posix()
    except ValueError:
        return str(path)
    return str(PurePosixPath(seq.name) / inside) if seq.name != "." else inside


def _with_ground_truth(seq: LoopSequence, cfg: LoopConfig, accepted) -> tuple[list[LoopPair], int]:
    """LoopPairs with ground-truth pose / overlap where the sequence has them; apply the GT filter."""
    gc = cfg.ground_truth
    cache = DepthCache(seq) if seq.has_depth else None
    pairs, filtered = [], 0
    for i, j, sim, res in sorted(accepted, key=lambda a: (a[0], a[1])):
        gt_pose = gt_overlap = None
        if seq.has_poses:
            gt_pose = relative_pose(seq.camera_to_world[i], seq.camera_to_world[j])
            if cache is not None:
                try:
                    gt_overlap = overlap(cache.get(i), cache.get(j), seq.camera_to_world[i],
                                         seq.camera_to_world[j], seq.intrinsics, gc.overlap_stride,
                                         gc.depth_tolerance)
                except BadFrameError:
                    gt_overlap = None  # a bad depth file only loses this field
        if gc.filter_min_overlap is not None and gt_overlap is not None and gt_overlap < gc.filter_min_overlap:
            filtered += 1
            continue
        pairs.append(LoopPair(seq.name, i, j, sim, res.num_inliers, res.inlier_ratio, res.num_matches,
                              res.relative_pose, gt_pose, gt_overlap, res.overlap_estimate))
    return pairs, filtered
