"""Splitting a loop-database build over processes, machines or scheduler array tasks.

A sequence is the unit of work: the pipeline's ring of the last 2000 frames runs along one
sequence, so a sequence is never split. ``shard_sequences(found, k, n)`` gives shard ``k`` of
``n`` its sequences, balanced by frame count (longest first, each to the shard with the fewest
frames so far; ties to the lower shard), the same on every machine for the same data. The
descriptor codebook and the similarity calibration are fitted over the whole dataset, never per
shard (``autoloop.loops.build``), and every shard stores the same one; ``codebook_digest``
names it, so a merge can tell.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from autoloop.utils.cli import parse_shard

__all__ = ["parse_shard", "shard_sequences", "shard_file", "codebook_digest", "frame_count"]

def frame_count(folder: Path) -> int:
    """Frames of a TartanAir-layout sequence folder (``image_left/*.png``)."""
    return sum(1 for _ in (Path(folder) / "image_left").glob("*.png"))


def shard_sequences(found: Sequence[tuple[str, Path]], shard: int, shards: int,
                    frames: Mapping[str, int] | None = None) -> list[tuple[str, Path]]:
    """The sequences of shard ``shard`` of ``shards``, in the order of ``found``.

    Args:
        found: ``(name, folder)`` of the whole dataset (``discover_sequences``).
        shard, shards: which shard, of how many.
        frames: frames per sequence name (default: counted in the folders).
    """
    if not 0 <= shard < shards:
        raise ValueError(f"shard {shard} of {shards}: expected 0 <= shard < shards")
    counts = {name: (frames[name] if frames is not None else frame_count(folder)) for name, folder in found}
    load = [0] * shards
    owner: dict[str, int] = {}
    for name, _ in sorted(found, key=lambda item: (-counts[item[0]], item[0])):
        target = min(range(shards), key=lambda s: (load[s], s))
        owner[name] = target
        load[target] += counts[name]
    return [(name, folder) for name, folder in found if owner[name] == shard]


def shard_file(out: Path, shard: int, shards: int) -> Path:
    """Where shard ``shard`` of a distributed build into ``out`` writes its own database."""
    out = Path(out)
    return out.with_name(out.name + ".shards") / f"shard-{shard:04d}-of-{shards:04d}.db"


def codebook_digest(state: Mapping[str, np.ndarray]) -> str:
    """sha256 of a stored descriptor state (codebook and calibration arrays: names, dtypes, shapes, bytes)."""
    digest = hashlib.sha256()
    for name in sorted(state):
        arr = np.ascontiguousarray(state[name])
        digest.update(f"{name}\0{arr.dtype.str}\0{list(arr.shape)}\0".encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()
