"""Stand-in for the ``autoloop.sampling`` training-set API until that package provides it.

Only used when ``autoloop.sampling`` does not export ``TrainingSet`` / ``SamplingConfig`` /
``DataError``. It implements the same interface on top of ``autoloop.sampling.clips``: loop
clips around a database pair (two runs of consecutive frames), pairs filtered by their
ground-truth overlap, a share of plain clips of consecutive frames.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from autoloop.sampling.config import DataError, SamplingConfig

__all__ = ["DataError", "SamplingConfig", "TrainingSet"]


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
        from autoloop.sampling.clips import load_clip

        plain = float(torch.rand((), generator=generator)) >= self.config.loop_clip_share
        pair = self.pairs[int(torch.randint(len(self.pairs), (), generator=generator))]
        sequence = self.sequences[pair.sequence]
        n, length = self.config.num_frames, len(sequence)
        if plain:
            start = int(torch.randint(max(length - n, 1), (), generator=generator))
            frames = [min(start + k, length - 1) for k in range(n)]
            in_clip = []
        else:  # consecutive runs from a and from b
            half = n // 2
            frames = [min(pair.i + k, pair.j - 1) for k in range(half)]
            frames += [min(pair.j + k, length - 1) for k in range(n - half)]
            in_clip = [(p.i, p.j, p.gt_relative_pose) for p in self.pairs if p.sequence == pair.sequence]
        return load_clip(sequence, frames, in_clip, augment=self.config.augment, generator=generator,
                         name=pair.sequence, is_loop_clip=not plain)
