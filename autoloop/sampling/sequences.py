"""Finding training sequences under several roots and matching them to the loop database.

Names are the loop database's: a sequence folder relative to its root (``'.'`` when the root
is itself a sequence), found by :func:`autoloop.loops.pipeline.sources.discover_sequences`, so the
database built from a root matches the same root here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from autoloop.loops.pipeline.sources import discover_sequences
from autoloop.sampling.config import DPVO_TEST_SEQUENCES, DataError

__all__ = ["FoundSequence", "find_training_sequences", "is_excluded"]


@dataclass(frozen=True)
class FoundSequence:
    """A sequence folder under one of the roots."""

    name: str
    path: Path
    root: Path


def is_excluded(found: FoundSequence, suffixes: Iterable[str]) -> bool:
    """True when the folder's path (or its name under the root) ends with one of ``suffixes``
    at a path-component boundary (``office/office/Hard/P007`` does not match ``office2/...``)."""
    full = found.path.resolve().as_posix()
    for suffix in suffixes:
        suffix = suffix.strip("/")
        if not suffix:
            continue
        if found.name == suffix or full == suffix or full.endswith("/" + suffix) \
                or found.name.endswith("/" + suffix) or found.path.as_posix().endswith("/" + suffix):
            return True
    return False


def find_training_sequences(roots: Sequence[str | Path], exclude_dpvo_test: bool = True,
                            exclude: Sequence[str] = ()) -> tuple[list[FoundSequence], list[FoundSequence]]:
    """``(kept, excluded)`` sequence folders under ``roots``.

    Raises:
        DataError: a root is not a folder, or no root holds any sequence.
    """
    if not roots:
        raise DataError("no data root given (expected one or more folders of TartanAir-layout sequences)")
    suffixes = list(exclude) + (list(DPVO_TEST_SEQUENCES) if exclude_dpvo_test else [])
    kept, excluded = [], []
    for root in roots:
        root = Path(root)
        try:
            found = discover_sequences(root)
        except FileNotFoundError as err:
            raise DataError(str(err)) from err
        for name, folder in found:
            item = FoundSequence(name, Path(folder), root)
            (excluded if is_excluded(item, suffixes) else kept).append(item)
    if not kept and not excluded:
        raise DataError(f"no sequences (folders with image_left/*.png) under {', '.join(map(str, roots))}")
    return kept, excluded
