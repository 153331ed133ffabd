"""Candidate retrieval: cosine similarity against a ring buffer, top-k, and NMS in (i, j).

Query frame j is compared with the frames i of the same sequence that satisfy
``j - buffer_size <= i <= j - min_frame_gap`` (the ring buffer of the most recent frames,
minus the temporal neighbours). Similarities of a whole block of queries against the whole
buffer are one matrix product ``(B, D) @ (D, C)``.

Per query, the top-k candidates are peaks along i (after taking the best i, the frames
within ``nms_radius`` of it are masked before taking the next), so that a frame that sees
two earlier visits of a place gets one candidate from each rather than k adjacent frames.
Across queries, ``PairSuppressor`` keeps a pair only when no better accepted pair lies
within ``nms_radius`` in both i and j, so one revisit gives a pair every few frames instead
of hundreds of redundant ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

__all__ = ["SimilarityCalibration", "Candidates", "DescriptorRing", "PairSuppressor", "top_k_peaks", "order_candidates", "select_pairs"]


@dataclass(frozen=True)
class Candidates:
    """Candidate pairs, i < j.

    Attributes:
        i: ``(M,)`` int64 earlier frame.
        j: ``(M,)`` int64 query frame.
        similarity: ``(M,)`` float32 cosine similarity.
    """

    i: np.ndarray
    j: np.ndarray
    similarity: np.ndarray

    def __len__(self) -> int:
        return int(self.i.shape[0])

    @staticmethod
    def empty() -> "Candidates":
        return Candidates(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))


@dataclass(frozen=True)
class SimilarityCalibration:
    """Puts the cosine similarity of any backend on one scale: 0 = unrelated, 1 = same place.

    ``similarity = (cos - unrelated) / (reference - unrelated)`` where, on frames sampled over
    the dataset, ``unrelated`` is the median cosine of frames of different places (other
    sequences, or at least ``min_frame_gap`` apart) and ``reference`` the median cosine of a
    frame and the frame ``calibration_gap`` later (the same place seen from a step away).

    Why: a bag-of-features descriptor's cosine for two views grows roughly with their shared
    content times the repeatability of the features; for VLAD-RootSIFT, views with 50 %
    overlap score about 0.2-0.5 and unrelated ones about 0 +- 0.05, so the paper's threshold
    of 0.75, set for NetVLAD, would only pass near-duplicates. On the calibrated scale 0.75
    means "three quarters of the way from an unrelated frame to a neighbouring view".
    """

    unrelated: float = 0.0
    reference: float = 1.0

    def apply(self, cos):
        return (cos - self.unrelated) / (self.reference - self.unrelated)

    def to_array(self) -> np.ndarray:
        return np.array([self.unrelated, self.reference], np.float64)

    @staticmethod
    def from_array(values) -> "SimilarityCalibration":
        values = np.asarray(values, np.float64).ravel()
        return SimilarityCalibration(float(values[0]), float(values[1]))

    @staticmethod
    def fit(reference_cos: np.ndarray, unrelated_cos: np.ndarray) -> "SimilarityCalibration":
        """Medians of the two samples; the identity when they don't separate (degenerate data)."""
        if len(reference_cos) == 0 or len(unrelated_cos) == 0:
            return SimilarityCalibration()
        ref, unrel = float(np.median(reference_cos)), float(np.median(unrelated_cos))
        if not ref - unrel > 1e-3:
            return SimilarityCalibration()
        return SimilarityCalibration(unrel, ref)


def top_k_peaks(sims: np.ndarray, frames: np.ndarray, k: int, radius: int, min_similarity: float):
    """The k best peaks of each row of a similarity matrix, ``radius`` apart along i.

    Args:
        sims: ``(B, C)`` similarities, ``-inf`` where not allowed.
        frames: ``(C,)`` frame index of each column.
        k: peaks per row.
        radius: after a peak at frame f, columns with ``|frame - f| <= radius`` are masked.
        min_similarity: peaks below this are dropped.

    Returns:
        ``(rows, cols, values)`` of the kept peaks, sorted by row then rank.
    """
    work = sims.copy()
    rows_all = np.arange(work.shape[0])
    out_r, out_c, out_v = [], [], []
    for _ in range(k):
        if work.shape[1] == 0:
            break
        col = work.argmax(1)
        val = work[rows_all, col]
        keep = val >= min_similarity
        if not keep.any():
            break
        out_r.append(rows_all[keep])
        out_c.append(col[keep])
        out_v.append(val[keep])
        near = np.abs(frames[None, :] - frames[col][:, None]) <= radius
        work[near] = -np.inf
    if not out_r:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
    r, c, v = np.concatenate(out_r), np.concatenate(out_c), np.concatenate(out_v)
    order = np.lexsort((-v, r))
    return r[order], c[order], v[order].astype(np.float32)


class DescriptorRing:
    """Fixed-capacity ring of global descriptors of the most recent frames.

    Args:
        capacity: slots (at least the buffer size plus one block of queries).
        dim: descriptor length D.

    Memory: ``capacity * dim * 4`` bytes (32 MB for 2064 slots of a 4096-D VLAD).
    """

    def __init__(self, capacity: int, dim: int):
        self.capacity = capacity
        self.descriptors = np.zeros((capacity, dim), np.float32)
        self.frames = np.full(capacity, -1, np.int64)  # -1: empty slot
        self._next = 0

    def add(self, frame: int, descriptor: np.ndarray) -> None:
        slot = self._next % self.capacity
        self.descriptors[slot] = descriptor
        self.frames[slot] = frame
        self._next += 1

    def search(self, queries: np.ndarray, query_frames: np.ndarray, *, buffer_size: int, min_gap: int,
               top_k: int, radius: int, min_similarity: float,
               calibration: "SimilarityCalibration | None" = None) -> Candidates:
        """Candidates of a block of queries against the ring.

        Args:
            queries: ``(B, D)`` unit descriptors.
            query_frames: ``(B,)`` their frame indices.
            buffer_size: only frames ``i >= j - buffer_size`` are searched.
            min_gap: only frames ``i <= j - min_gap`` are searched.
            top_k: candidates per query (peaks along i).
            radius: peak separation along i.
            min_similarity: similarity threshold (on the calibrated similarity).
            calibration: maps cosine to the calibrated similarity (None: raw cosine).

        Returns:
            The candidates, sorted by query then rank.
        """
        import torch  # torch's GEMM: fast and thread-controlled (numpy's BLAS may spin on busy CPUs)

        if not (self.frames >= 0).any() or len(queries) == 0:
            return Candidates.empty()
        frames = self.frames
        q = torch.from_numpy(np.ascontiguousarray(queries, np.float32))
        sims = (q @ torch.from_numpy(self.descriptors).T).numpy()  # (B, C): the whole search
        sims = calibration.apply(sims) if calibration is not None else sims
        gap = query_frames[:, None] - frames[None, :]
        sims[(frames[None, :] < 0) | (gap < min_gap) | (gap > buffer_size)] = -np.inf
        rows, cols, vals = top_k_peaks(sims, frames, top_k, radius, min_similarity)
        return Candidates(frames[cols], query_frames[rows].astype(np.int64), vals)


def order_candidates(c: Candidates) -> np.ndarray:
    """Processing order: highest similarity first, ties by (j, i) so runs are reproducible."""
    return np.lexsort((c.i, c.j, -c.similarity))


class PairSuppressor:
    """Non-maximum suppression of pairs in (i, j) against pairs already decided.

    A pair (i, j) is suppressed when a kept pair (i', j') has ``|i - i'| <= radius`` and
    ``|j - j'| <= radius``. Only pairs with ``j' >= j_min - radius`` can suppress the current
    block, so old pairs are dropped and memory stays bounded.
    """

    def __init__(self, radius: int):
        self.radius = radius
        self._i = np.zeros(0, np.int64)
        self._j = np.zeros(0, np.int64)

    def add(self, i: int, j: int) -> None:
        self._i = np.append(self._i, i)
        self._j = np.append(self._j, j)

    def is_suppressed(self, i: int, j: int) -> bool:
        if self._i.size == 0:
            return False
        return bool(np.any((np.abs(self._i - i) <= self.radius) & (np.abs(self._j - j) <= self.radius)))

    def forget_before(self, j_min: int) -> None:
        keep = self._j >= j_min - self.radius
        self._i, self._j = self._i[keep], self._j[keep]


def select_pairs(cands: Candidates, verify: Callable[[int, int], tuple[Optional[bool], object]],
                 verified: PairSuppressor, failed: PairSuppressor,
                 max_attempts: int) -> tuple[list[tuple[int, int, float, object]], int]:
    """Greedy NMS with verification over one block of candidates.

    Candidates are visited best first (``order_candidates``); one within the suppression
    radius of a verified or of a failed pair is skipped, any other is verified (at most
    ``max_attempts``). Verified pairs suppress their neighbourhood for this and later blocks;
    failed ones too, so that a look-alike place is not verified again and again. A pair
    that is the same place but rejected for another reason (``ok is None``: too little of i
    seen in j) suppresses nothing: a neighbour with a better view may still pass.

    Args:
        cands: the block's candidates.
        verify: ``(i, j) -> (ok, payload)`` with ok True, False or None (see above).
        verified: suppressor of verified pairs (updated).
        failed: suppressor of failed pairs (updated).
        max_attempts: verification budget of the block.

    Returns:
        ``([(i, j, similarity, payload) of verified pairs], attempts)``.
    """
    accepted, attempts = [], 0
    for idx in order_candidates(cands):
        i, j, sim = int(cands.i[idx]), int(cands.j[idx]), float(cands.similarity[idx])
        if verified.is_suppressed(i, j) or failed.is_suppressed(i, j):
            continue
        if attempts >= max_attempts:
            break
        attempts += 1
        ok, payload = verify(i, j)
        if ok:
            verified.add(i, j)
            accepted.append((i, j, sim, payload))
        elif ok is not None:
            failed.add(i, j)
    return accepted, attempts
