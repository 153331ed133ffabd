"""The rows of a loop database: one verified pair (:class:`LoopPair`), one sequence (:class:`SequenceRecord`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Optional

import numpy as np

__all__ = ["LoopPair", "SequenceRecord", "PAIR_COLUMNS"]

_POSE = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")
_REL_COLUMNS = tuple(f"rel_{c}" for c in _POSE)
_GT_COLUMNS = tuple(f"gt_{c}" for c in _POSE)
_SCALAR_COLUMNS = ("sequence", "i", "j", "similarity", "num_inliers", "inlier_ratio", "num_matches")
#: the columns of the ``pairs`` table, in their SQL order
PAIR_COLUMNS = list(_SCALAR_COLUMNS + _REL_COLUMNS + _GT_COLUMNS + ("gt_overlap", "overlap_estimate"))
_PAIR_COLUMNS = PAIR_COLUMNS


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

    def columns(self) -> dict[str, Any]:
        """The pair as a row of the ``pairs`` table: column name -> SQL value."""
        def pose(names, p):
            return dict(zip(names, (float(v) for v in p) if p is not None else (None,) * 7))

        def optional(v):
            return None if v is None else float(v)

        return {"sequence": self.sequence, "i": int(self.i), "j": int(self.j), "similarity": float(self.similarity),
                "num_inliers": int(self.num_inliers), "inlier_ratio": float(self.inlier_ratio),
                "num_matches": int(self.num_matches), **pose(_REL_COLUMNS, self.relative_pose),
                **pose(_GT_COLUMNS, self.gt_relative_pose), "gt_overlap": optional(self.gt_overlap),
                "overlap_estimate": optional(self.overlap_estimate)}

    def row(self) -> tuple:
        """The values of :meth:`columns` in ``PAIR_COLUMNS`` order (for ``INSERT``)."""
        values = self.columns()
        return tuple(values[c] for c in PAIR_COLUMNS)

    @staticmethod
    def from_row(row: Mapping[str, Any]) -> "LoopPair":
        """The pair of a table row given by column name (``dict(zip(PAIR_COLUMNS, values))``)."""
        def pose(names):
            return None if row[names[0]] is None else np.array([row[c] for c in names], np.float64)

        return LoopPair(row["sequence"], int(row["i"]), int(row["j"]), float(row["similarity"]),
                        int(row["num_inliers"]), float(row["inlier_ratio"]), int(row["num_matches"]),
                        pose(_REL_COLUMNS), pose(_GT_COLUMNS), row["gt_overlap"], row["overlap_estimate"])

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
