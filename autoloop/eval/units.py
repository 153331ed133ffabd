"""A shard's share of an evaluation: which (sequence, trial) units it runs, and its manifest.

Shard ``k`` of ``n`` runs units ``k, k + n, ...`` of the list a single run takes in order
(sequences in order, trials 0..T-1); see ``autoloop.eval.shards`` for the gather.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

__all__ = ["shard_units", "write_manifest"]


def shard_units(names: Sequence[str], trials: int, shard: int, shards: int) -> dict[str, list[int]]:
    """The trials of each sequence that shard ``shard`` of ``shards`` runs (sequences without any left out)."""
    units = [(name, k) for name in names for k in range(trials)]
    mine: dict[str, list[int]] = {}
    for index, (name, k) in enumerate(units):
        if index % shards == shard:
            mine.setdefault(name, []).append(k)
    return mine


def write_manifest(out: Path, shard: tuple[int, int], results) -> Path:
    """``out/shards/shard-K-of-N.json``: the units a shard ran and how each ended."""
    from autoloop.utils.io import atomic_write_text

    units = [{"sequence": s.name, "trial": t.trial, "status": t.status} for s in results for t in s.trials]
    path = Path(out) / "shards" / f"shard-{shard[0]:04d}-of-{shard[1]:04d}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, json.dumps({"shard": f"{shard[0]}/{shard[1]}", "units": units}, indent=1) + "\n")
