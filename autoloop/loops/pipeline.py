"""One sequence through the whole loop pipeline: SIFT -> descriptor -> retrieval -> verification.

Frames stream through in blocks of ``retrieval.block_size``. Loading and SIFT run ahead, in
parallel (``autoloop.loops.extraction``: a thread, or a pool of processes; each call is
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
from autoloop.loops.database import LoopPair, SequenceRecord
from autoloop.loops.descriptors import GlobalDescriptor
from autoloop.loops.extraction import FrameExtractor
from autoloop.loops.features import FrameFeatures, single_threaded_math
from autoloop.loops.groundtruth import overlap, relative_pose
from autoloop.loops.retrieval import DescriptorRing, PairSuppressor, SimilarityCalibration, select_pairs
from autoloop.loops.sources import BadFrameError, LoopSequence
from autoloop.loops.verify import verify_pair

__all__ = ["SequenceResult", "process_sequence", "DepthCache"]

#: low-resolution factor of the depth kept per frame for measuring recall
DEPTH_LOWRES = 8


@dataclass
class SequenceResult:
    """What one sequence adds to the database."""

    record: SequenceRecord
    pairs: list[LoopPair]
    bad_frames: list[tuple[int, str, str]] = field(default_factory=list)


class DepthCache:
    """Small LRU of full-resolution depth maps read from disk."""

    def __init__(self, seq: LoopSequence, size: int = 8):
        self.seq, self.size = seq, size
        self._items: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()

    def get(self, frame: int) -> np.ndarray:
        if frame in self._items:
            self._items.move_to_end(frame)
            return self._items[frame]
        depth = self.seq.load_depth(frame)
        self._items[frame] = depth
        if len(self._items) > self.size:
            self._items.popitem(last=False)
        return depth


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
    rc, vc, gc = cfg.retrieval, cfg.verification, cfg.ground_truth
    n = len(seq)
    keep_image = descriptor.name != "vlad-sift"  # only image-based backends need the pixels
    evaluate = gc.evaluate and seq.has_poses and seq.has_depth
    timing = collections.defaultdict(float)
    ring = DescriptorRing(rc.buffer_size + rc.block_size, descriptor.dim)
    features: dict[int, FrameFeatures] = {}
    finder = None
    if evaluate:
        from autoloop.loops.evaluation import LoopQueryFinder

        finder = LoopQueryFinder(seq, cfg, DEPTH_LOWRES)
    verified_nms, failed_nms = PairSuppressor(rc.nms_radius), PairSuppressor(rc.nms_radius)
    accepted: list[tuple[int, int, float, object]] = []
    bad: list[tuple[int, str, str]] = []
    num_candidates = num_attempts = peak_frames = peak_bytes = 0

    pool = FrameExtractor(seq, cfg.features, max(1, threads), keep_image, DEPTH_LOWRES if evaluate else None,
                          prefetched)
    pending: collections.deque[tuple[int, Future]] = collections.deque()
    next_frame = 0
    lookahead = max(2 * rc.block_size, 4 * threads)

    def fill():
        nonlocal next_frame
        while next_frame < n and len(pending) < lookahead:
            pending.append((next_frame, pool.submit(next_frame)))
            next_frame += 1

    try:
        fill()
        done = 0
        while pending:
            block_frames, block_images, block_feats = [], [], []
            while pending and len(block_frames) < rc.block_size:
                frame, fut = pending.popleft()
                try:
                    image, feats, lowres, t_load, t_sift = fut.result()
                except BadFrameError as err:
                    if not skip_bad:
                        raise
                    bad.append((err.frame, _under_root(seq, err.path), str(err)))
                    continue
                finally:
                    fill()
                timing["load"] += t_load
                timing["sift"] += t_sift
                block_frames.append(frame)
                block_images.append(image)
                block_feats.append(feats)
                features[frame] = feats
                if finder is not None:
                    t_eval = time.perf_counter()
                    finder.add(frame, lowres)
                    if frame >= rc.min_frame_gap and frame % gc.recall_query_stride == 0:
                        finder.query(frame, lowres)
                    timing["evaluation"] += time.perf_counter() - t_eval
            done = next_frame - len(pending)
            if not block_frames:
                continue

            t0 = time.perf_counter()
            descs = descriptor.describe_batch(block_images, block_feats)
            for frame, d in zip(block_frames, descs):
                ring.add(frame, d)
            t1 = time.perf_counter()
            frames_arr = np.asarray(block_frames, np.int64)
            cands = ring.search(descs, frames_arr, buffer_size=rc.buffer_size, min_gap=rc.min_frame_gap,
                                top_k=rc.top_k, radius=rc.nms_radius, min_similarity=rc.min_similarity,
                                calibration=calibration if rc.calibrate_similarity else None)
            num_candidates += len(cands)
            t2 = time.perf_counter()

            def verify(i: int, j: int):
                result = verify_pair(features[i], features[j], seq.intrinsics, vc)
                # same place but little of i seen in j: let a neighbouring pair try (None)
                return (True if result.verified else (None if result.geometric else False)), result

            block_pairs, attempts = select_pairs(cands, verify, verified_nms, failed_nms, vc.max_attempts_per_block)
            accepted.extend(block_pairs)
            num_attempts += attempts
            t3 = time.perf_counter()
            timing["describe"] += t1 - t0
            timing["retrieval"] += t2 - t1
            timing["verify"] += t3 - t2

            peak_frames = max(peak_frames, len(features))
            peak_bytes = max(peak_bytes, sum(f.nbytes for f in features.values()))
            # forget what no later query can reach
            oldest = block_frames[-1] + 1 - rc.buffer_size
            for frame in [f for f in features if f < oldest]:
                del features[frame]
            verified_nms.forget_before(block_frames[0])
            failed_nms.forget_before(block_frames[0])
            if progress is not None:
                progress(done)
    finally:
        pool.close()

    t0 = time.perf_counter()
    pairs, filtered = _with_ground_truth(seq, cfg, accepted)
    timing["ground_truth"] += time.perf_counter() - t0
    stats = {}
    if finder is not None:
        from autoloop.loops.evaluation import evaluate_sequence

        t0 = time.perf_counter()
        stats = evaluate_sequence(pairs, cfg, finder)
        timing["evaluation"] += time.perf_counter() - t0
    stats.update(buffered_frames_peak=peak_frames, buffered_features_mb_peak=round(peak_bytes / 2**20, 2))
    elapsed = time.perf_counter() - started
    record = SequenceRecord(
        name=seq.name, path=seq.name, status="done", num_frames=n, num_pairs=len(pairs),
        num_candidates=num_candidates, num_verified_attempts=num_attempts, num_bad_frames=len(bad),
        num_gt_filtered=filtered, has_poses=seq.has_poses, has_depth=seq.has_depth,
        has_intrinsics=seq.has_intrinsics_file, intrinsics=list(seq.intrinsics), image_size=list(seq.image_size),
        time_s=elapsed,
        timing={k: round(v, 4) for k, v in timing.items()}, stats=stats, error=None,
        finished_at=time.strftime("%Y-%m-%dT%H:%M:%S"),
    )
    return SequenceResult(record, pairs, bad)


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
