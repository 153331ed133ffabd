"""Stand-in for the ``autoloop.sampling`` training-set API until that package provides it.

Only used when ``autoloop.sampling`` does not export ``TrainingSet`` / ``SamplingConfig`` /
``DataError``. It implements the same interface on top of ``autoloop.sampling.clips``: loop
clips around a database pair (two runs of consecutive frames), pairs filtered by their
ground-truth overlap, a share of plain clips of consecutive frames.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import torch

__all__ = ["DataError", "SamplingConfig", "TrainingSet"]


class DataError(ValueError):
    """The training data cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class SamplingConfig:
    """Which clips the trainer sees."""

    #: frames per clip (DPVO: 15)
    num_frames: int = 15
    #: share of plain clips (no loop pair, no loop loss)
    plain_fraction: float = 0.0
    #: train only on pairs whose ground-truth overlap is at least this (null: every pair)
    min_gt_overlap: float | None = 0.3

    def __post_init__(self) -> None:
        if self.num_frames < 2:
            raise ValueError(f"num_frames must be >= 2, got {self.num_frames}")
        if not 0.0 <= self.plain_fraction <= 1.0:
            raise ValueError(f"plain_fraction must be in [0, 1], got {self.plain_fraction}")


class TrainingSet:
    """Loop pairs of the database's sequences under the given roots."""

    def __init__(self, sequences, pairs, config, summary, fingerprint):
        self.sequences, self.pairs, self.config = sequences, pairs, config
        self.summary, self._fingerprint = summary, fingerprint

    @classmethod
    def build(cls, roots, loops_db, config: SamplingConfig, rank: int = 0, world_size: int = 1) -> "TrainingSet":
        from autoloop.data.tartanair import TartanAirSequence
        from autoloop.loops import LoopDatabase

        loops_db = Path(loops_db)
        if not loops_db.is_file():
            raise DataError(f"loop database {loops_db} does not exist")
        roots = [Path(r).resolve() for r in roots]
        with LoopDatabase.open(loops_db) as db:
            records = db.sequences(status="done")
            all_pairs = {r.name: db.pairs_of(r.name) for r in records}
        sequences, pairs = {}, []
        kept = {"sequences": 0, "pairs_total": 0, "pairs_with_gt": 0, "pairs_overlap": 0}
        for record in records:
            path = Path(record.path).resolve()
            if roots and not any(path == r or r in path.parents for r in roots):
                continue
            kept["pairs_total"] += len(all_pairs[record.name])
            usable = [p for p in all_pairs[record.name] if p.gt_relative_pose is not None]
            kept["pairs_with_gt"] += len(usable)
            if config.min_gt_overlap is not None:
                usable = [p for p in usable if p.gt_overlap is not None and p.gt_overlap >= config.min_gt_overlap]
            kept["pairs_overlap"] += len(usable)
            if not usable:
                continue
            if not path.is_dir():
                raise DataError(f"{loops_db}: sequence {record.name} is missing at {path}")
            sequences[record.name] = TartanAirSequence(path)
            if len(sequences[record.name]) != record.num_frames:
                raise DataError(f"{loops_db}: sequence {record.name} has {len(sequences[record.name])} frames, "
                                f"the database was built with {record.num_frames}")
            pairs.extend(usable)
        kept["sequences"] = len(sequences)
        if not pairs:
            raise DataError(f"{loops_db}: no usable loop pair under {[str(r) for r in roots]} ({kept})")
        digest = hashlib.sha256(loops_db.read_bytes())
        for name in sorted(sequences):
            digest.update(f"{name}:{len(sequences[name])}".encode())
        return cls(sequences, pairs, config, kept, digest.hexdigest())

    def fingerprint(self) -> str:
        return self._fingerprint

    def sample(self, generator: torch.Generator):
        from autoloop.sampling.clips import crop_to_multiple, load_clip, loop_clip_frames

        plain = float(torch.rand((), generator=generator)) < self.config.plain_fraction
        pair = self.pairs[int(torch.randint(len(self.pairs), (), generator=generator))]
        sequence = self.sequences[pair.sequence]
        n = self.config.num_frames
        if plain:
            start = int(torch.randint(max(len(sequence) - n, 1), (), generator=generator))
            frames = list(range(start, start + n))
            in_clip = []
        else:
            frames = loop_clip_frames(pair.i, pair.j, n, len(sequence))
            in_clip = [(p.i, p.j, p.gt_relative_pose) for p in self.pairs if p.sequence == pair.sequence]
        clip = crop_to_multiple(load_clip(sequence, frames, in_clip))
        clip.is_loop_clip = bool(clip.loop_pairs.shape[0] > 0)
        return clip
