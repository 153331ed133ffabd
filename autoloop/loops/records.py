"""The rows of a loop database: one verified pair (:class:`LoopPair`), one sequence (:class:`SequenceRecord`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Optional, Sequence

import numpy as np

__all__ = ["LoopPair", "SequenceRecord"]

_POSE = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")
_PAIR_COLUMNS = (["sequence", "i", "j", "similarity", "num_inliers", "inlier_ratio", "num_matches"]
                 + [f"rel_{c}" for c in _POSE] + [f"gt_{c}" for c in _POSE] + ["gt_overlap", "overlap_estimate"])


@dataclass(frozen=True)
class LoopPair:
    """One verified loop pair (i < j) of a sequence.

    Attributes:
        relative_pose: ``(7,)`` verified ``T_ij`` with unit-norm translation, or None.
        gt_relative_pose: ``(7,)`` ground-truth ``T_ij`` (metres), or None without poses.
        gt_overlap: ground-truth overlap of i in j, or None without depth.
        overlap_estimate: GT-free estimate of that overlap from the verified matches.
    """

    sequence: str
    i: int
    j: int
    similarity: float
    num_inliers: int
    inlier_ratio: float
    num_matches: int
    relative_pose: Optional[np.ndarray] = None
    gt_relative_pose: Optional[np.ndarray] = None
    gt_overlap: Optional[float] = None
    overlap_estimate: Optional[float] = None

    def row(self) -> tuple:
        def pose(p):
            return tuple(float(v) for v in p) if p is not None else (None,) * 7

        return ((self.sequence, int(self.i), int(self.j), float(self.similarity), int(self.num_inliers),
                 float(self.inlier_ratio), int(self.num_matches)) + pose(self.relative_pose)
                + pose(self.gt_relative_pose) + (None if self.gt_overlap is None else float(self.gt_overlap),
                                                 None if self.overlap_estimate is None else float(self.overlap_estimate)))

    @staticmethod
    def from_row(row: Sequence) -> "LoopPair":
        rel = None if row[7] is None else np.array(row[7:14], np.float64)
        gt = None if row[14] is None else np.array(row[14:21], np.float64)
        return LoopPair(row[0], int(row[1]), int(row[2]), float(row[3]), int(row[4]), float(row[5]),
                        int(row[6]), rel, gt, row[21], row[22])

    def to_dict(self) -> dict:
        d = asdict(self)
        for key in ("relative_pose", "gt_relative_pose"):
            d[key] = None if d[key] is None else [float(v) for v in d[key]]
        return d


@dataclass(frozen=True)
class SequenceRecord:
    """Status row of one sequence (``timing``, ``stats``, ``intrinsics``, ``image_size`` decoded JSON).

    ``path`` is written relative to the dataset root; read back through
    :meth:`LoopDatabase.sequences` it is the absolute folder under :attr:`LoopDatabase.root`.
    """

    name: str
    path: Optional[str]
    status: str
    num_frames: int = 0
    num_pairs: int = 0
    num_candidates: int = 0
    num_verified_attempts: int = 0
    num_bad_frames: int = 0
    num_gt_filtered: int = 0
    has_poses: bool = False
    has_depth: bool = False
    has_intrinsics: bool = False
    intrinsics: Optional[list] = None
    image_size: Optional[list] = None
    time_s: float = 0.0
    timing: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    error: Optional[str] = None
    finished_at: Optional[str] = None


_SEQ_COLUMNS = [f for f in SequenceRecord.__dataclass_fields__]
_JSON_COLUMNS = ("timing", "stats", "intrinsics", "image_size")
