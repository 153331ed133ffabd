"""``TrainingSet``: the sequences, loop pairs and frame graphs a fine-tuning run samples from.

``TrainingSet.build`` checks everything before training starts and raises :class:`DataError`
naming the problem: a database built from other data (a sequence with pairs missing from the
roots, or with another frame count, image size or intrinsics), a sequence without depth,
malformed poses, a truncated image or unreadable depth map, no usable pair at all. ``sample(generator)`` draws one clip with every random choice (loop or plain
clip, which pair or start frame, the walk, the augmentation) from that generator, so a run
resumed with the generator's saved state draws the same clips.

Sequences used: those under the roots that hold at least one database pair surviving the
filters (held-out DPVO test trajectories excluded); plain clips come from the same sequences.
Without a database (DPVO's own training, e.g. pretraining): every sequence under the roots,
plain clips only.
Pairs used: pairs with a ground-truth pose whose stored ground-truth overlap is at least
``min_gt_overlap`` and whose frames are not among the database's bad frames.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from autoloop.data.tartanair import DatasetError, TartanAirSequence
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError, LoopPair
from autoloop.sampling.clips import Clip, load_clip
from autoloop.sampling.config import DataError, SamplingConfig
from autoloop.sampling.frame_graph import FrameGraph, load_frame_graph
from autoloop.sampling.sequences import find_training_sequences
from autoloop.sampling.walk import loop_clip_frames, plain_clip_frames, randint

__all__ = ["TrainingSet", "TrainingSequence", "check_frame_files"]

_log = logging.getLogger(__name__)


@dataclass
class TrainingSequence:
    """One sequence in use, with its kept pairs and its frame graph.

    Attributes:
        name: database name.
        sequence: the reader.
        pairs: kept loop pairs (i < j).
        usable: (N,) bool, frames a walk may choose (False: the database's bad frames).
        graph: the frame graph (distances in this sequence's pixels).
        band: ``(low, high)`` walk band in this sequence's pixels.
    """

    name: str
    sequence: TartanAirSequence
    pairs: list
    usable: np.ndarray
    graph: Optional[FrameGraph] = None
    band: tuple = (10.0, 75.0)

    def plain_starts(self, margin: int) -> np.ndarray:
        """Start frames of plain clips: usable i < N − margin (first half when that is empty)."""
        n = len(self.usable)
        limit = n - margin if n - margin > 0 else max(1, n // 2)
        return np.flatnonzero(self.usable[:limit])


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"


def check_frame_files(seq: TartanAirSequence, skip: set[int]) -> None:
    """Cheap whole-sequence check before training: every image is a complete PNG (signature at
    the start, IEND chunk at the end: catches empty, truncated and non-PNG files) and every depth
    map's ``.npy`` header gives the image size. Frames in ``skip`` (the database's bad frames)
    are not checked, since walks never use them.

    Raises:
        DataError: naming the first bad file and the frame.
    """
    for k, path in enumerate(seq.image_paths):
        if k in skip:
            continue
        try:
            with open(path, "rb") as fh:
                head = fh.read(8)
                fh.seek(0, 2)
                size = fh.tell()
                fh.seek(max(0, size - 8))
                tail = fh.read(8)
        except OSError as err:
            raise DataError(f"{path}: frame {k} cannot be read ({err})") from err
        if head != _PNG_SIGNATURE or tail != _PNG_END:
            raise DataError(f"{path}: frame {k} is not a complete PNG image (empty, truncated or another format); "
                            f"fix or remove the frame (and rebuild the loop database)")
    for k, path in enumerate(seq.depth_paths or []):
        if k in skip:
            continue
        try:
            depth = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as err:
            raise DataError(f"{path}: frame {k} depth map cannot be read ({err})") from err
        if depth.ndim != 2 or (depth.shape[1], depth.shape[0]) != seq.image_size:
            raise DataError(f"{path}: frame {k} depth map is {depth.shape}, expected (H, W) = "
                            f"({seq.image_size[1]}, {seq.image_size[0]}) like the images")


def _pair_filter(pairs: list[LoopPair], bad: set[int], cfg: SamplingConfig, counts: dict) -> list[LoopPair]:
    kept = []
    for p in pairs:
        if p.gt_relative_pose is None or not np.isfinite(p.gt_relative_pose).all():
            counts["pairs_without_gt_pose"] += 1
        elif cfg.min_gt_overlap is not None and p.gt_overlap is None:
            counts["pairs_without_gt_overlap"] += 1
        elif cfg.min_gt_overlap is not None and p.gt_overlap < cfg.min_gt_overlap:
            counts["pairs_below_min_gt_overlap"] += 1
        elif p.i in bad or p.j in bad:
            counts["pairs_on_bad_frames"] += 1
        else:
            kept.append(p)
    return kept


class TrainingSet:
    """See the module docstring. Build with :meth:`build`."""

    def __init__(self, config: SamplingConfig, sequences: list[TrainingSequence], summary: dict, fingerprint: str):
        self.config = config
        self.sequences = sequences
        self.summary = summary
        self._fingerprint = fingerprint
        self._pair_index = [(s, k) for s, seq in enumerate(sequences) for k in range(len(seq.pairs))]
        starts = [seq.plain_starts(config.plain_start_margin) for seq in sequences]
        self._start_index = [(s, int(f)) for s, st in enumerate(starts) for f in st]

    # ------------------------------------------------------------------ building
    @classmethod
    def build(cls, roots: Sequence[str | Path], loops_db: str | Path | None, config: SamplingConfig, rank: int = 0,
              world_size: int = 1, progress: bool = True) -> "TrainingSet":
        """Find the sequences, match and filter the database's pairs, compute or load frame graphs.

        Args:
            roots: folders of TartanAir-layout sequences (searched recursively).
            loops_db: the loop database (``scripts/precompute_loops.py``), or None for DPVO's
                own training: every sequence under the roots, plain clips only (needs
                ``loop_clip_share: 0``).
            config: sampling options.
            rank, world_size: with ``torch.distributed`` initialised, each rank computes the
                uncached frame graphs of its share of the sequences, then all ranks wait
                and read the caches.
            progress: tqdm bar over the frame graphs (rank 0, only on a terminal).

        Raises:
            DataError: see the module docstring.
        """
        roots = [Path(r) for r in roots]
        kept, excluded = find_training_sequences(roots, config.exclude_dpvo_test, config.exclude)
        if loops_db is None:
            used, counts, digest = _all_sequences(kept, excluded, config)
            source = "every sequence under " + ", ".join(map(str, roots)) + " (no loop database)"
        else:
            used, counts, digest = _database_sequences(roots, kept, excluded, loops_db, config)
            source = str(loops_db)
        _log.info("training set from %s: %s", source, _describe(counts))
        cls._load_graphs(used, config, rank, world_size, progress)
        for s in used:
            digest.update(f"seq {s.name} {len(s.sequence)} {len(s.sequence.depth_paths)}".encode())
        return cls(config, used, counts, digest.hexdigest())

    @staticmethod
    def _load_graphs(used: list[TrainingSequence], config: SamplingConfig, rank: int, world_size: int,
                     progress: bool) -> None:
        import torch.distributed as dist

        distributed = world_size > 1 and dist.is_available() and dist.is_initialized()
        if distributed:  # each rank fills the caches of its share, then everyone reads them
            for k, s in enumerate(used):
                if k % world_size == rank:
                    load_frame_graph(s.sequence, config)
            dist.barrier()
        items = used
        if progress and rank == 0:
            from tqdm import tqdm

            items = tqdm(used, desc="frame graphs", unit="seq", disable=None)  # None: off when not a tty
        for s in items:
            s.graph = load_frame_graph(s.sequence, config)

    # ------------------------------------------------------------------ use
    def fingerprint(self) -> str:
        """Hash of the database (config fingerprint, pairs, bad frames) and of the data used
        (sequence names and frame counts); a resumed run must see the same one."""
        return self._fingerprint

    def __len__(self) -> int:
        """Number of kept loop pairs."""
        return len(self._pair_index)

    def sample(self, generator: torch.Generator) -> Clip:
        """One clip; every random choice comes from ``generator``.

        With probability ``loop_clip_share`` a loop clip (a uniformly chosen kept pair, frames
        walked around both of its frames), otherwise a plain clip (DPVO's forward walk from a
        uniformly chosen start frame of any used sequence), without loop pairs.
        """
        cfg = self.config
        loop = bool(torch.rand((), generator=generator, dtype=torch.float64) < cfg.loop_clip_share)
        if loop:
            s, k = self._pair_index[randint(len(self._pair_index), generator)]
            seq = self.sequences[s]
            pair = seq.pairs[k]
            frames, (ka, kb) = loop_clip_frames(seq.graph, pair.i, pair.j, cfg.num_frames, *seq.band, generator,
                                                seq.usable, with_positions=True)
            anchor = [(ka, kb, pair.gt_relative_pose)]
            in_clip = [(p.i, p.j, p.gt_relative_pose) for p in seq.pairs]
        else:
            s, start = self._start_index[randint(len(self._start_index), generator)]
            seq = self.sequences[s]
            frames = plain_clip_frames(seq.graph, start, cfg.num_frames, *seq.band, generator, seq.usable)
            anchor, in_clip = [], []
        return load_clip(seq.sequence, frames, in_clip, augment=cfg.augment, generator=generator, name=seq.name,
                         is_loop_clip=loop, local_pairs=anchor)

    def describe(self) -> str:
        """One line of the summary counts (for logs)."""
        return _describe(self.summary)


def _require_depth(seq: TartanAirSequence, folder: Path) -> None:
    if seq.depth_paths is None:
        raise DataError(f"{folder}: no depth_left/*.npy; training needs metric depth (float32 .npy z-depth "
                        f"in metres, one per image)")


def _by_name(kept: list) -> dict[str, list]:
    """The found sequences grouped by name (a name may exist under several roots)."""
    by_name: dict[str, list] = {}
    for item in kept:
        by_name.setdefault(item.name, []).append(item)
    return by_name


def _training_sequence(name: str, seq: TartanAirSequence, pairs: list[LoopPair], bad: set[int],
                       config: SamplingConfig) -> TrainingSequence:
    check_frame_files(seq, bad)
    usable = np.ones(len(seq), dtype=bool)
    usable[[f for f in bad if 0 <= f < len(seq)]] = False
    factor = config.size_factor(*seq.image_size)
    return TrainingSequence(name, seq, pairs, usable, band=(config.walk_min_flow * factor, config.walk_max_flow * factor))


def _open_sequence(name: str, folder: Path) -> TartanAirSequence:
    try:
        return TartanAirSequence(folder)
    except DatasetError as err:
        raise DataError(f"sequence {name!r}: {err}") from err


def _all_sequences(kept: list, excluded: list, config: SamplingConfig):
    """``(used, counts, digest)`` without a loop database: every found sequence, no pairs."""
    if config.loop_clip_share > 0:
        raise DataError(f"sampling.loop_clip_share = {config.loop_clip_share}: loop clips need a loop database "
                        "(--loops FILE); without one set it to 0 (DPVO's plain clips)")
    by_name = _by_name(kept)
    counts = _initial_counts(len(kept), len(excluded), 0, 0, config.min_gt_overlap)
    used = []
    for name in sorted(by_name):
        folder = _sequence_folder(name, by_name[name], None)
        seq = _open_sequence(name, folder)
        _require_depth(seq, folder)
        used.append(_training_sequence(name, seq, [], set(), config))
    counts["sequences_used"] = len(used)
    counts["frames_used"] = sum(len(s.sequence) for s in used)
    if not used:
        raise DataError(f"no training sequence left ({counts['sequences_excluded']} excluded as held out)")
    digest = hashlib.sha256(b"no loop database")
    return used, counts, digest


def _database_sequences(roots: list[Path], kept: list, excluded: list, loops_db: str | Path, config: SamplingConfig):
    """``(used, counts, digest)``: the sequences holding a database pair that survives the filters."""
    records, pairs_by_seq, bad_by_seq, digest = _read_database(loops_db)
    by_name = _by_name(kept)
    excluded_names = {item.name for item in excluded}
    counts = _initial_counts(len(kept), len(excluded), len(records),
                             sum(len(v) for v in pairs_by_seq.values()), config.min_gt_overlap)
    problems: list[str] = []
    used: list[TrainingSequence] = []
    for name in sorted(pairs_by_seq):
        pairs = pairs_by_seq[name]
        counts["database_sequences_with_pairs"] += 1
        if name not in by_name:
            if name in excluded_names:
                counts["sequences_with_pairs_excluded"] += 1
                continue
            counts["sequences_missing"] += 1
            problems.append(f"sequence {name!r} of the database (with {len(pairs)} pairs) is not under "
                            f"{', '.join(map(str, roots))}")
            continue
        record = records.get(name)
        folder = _sequence_folder(name, by_name[name], record)
        seq = _open_sequence(name, folder)
        problem = _mismatch(seq, folder, name, record, pairs, counts)
        if problem:
            problems.append(problem)
            continue
        _require_depth(seq, folder)
        counts["pairs_of_used_sequences"] += len(pairs)
        bad = bad_by_seq.get(name, set())
        good = _pair_filter(pairs, bad, config, counts)
        if not good:
            counts["sequences_without_kept_pairs"] += 1
            continue
        used.append(_training_sequence(name, seq, good, bad, config))
    if problems and not config.allow_missing_sequences:
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        raise DataError(f"{loops_db}: the loop database does not match the data: " + "; ".join(problems[:5]) + more
                        + " (set sampling.allow_missing_sequences=true to skip such sequences)")
    counts["pairs_kept"] = sum(len(s.pairs) for s in used)
    counts["sequences_used"] = len(used)
    counts["frames_used"] = sum(len(s.sequence) for s in used)
    if not used:
        raise DataError(f"{loops_db}: no usable loop pair for training ({_describe(counts)})")
    return used, counts, digest


def _describe(counts: dict) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in counts.items())


def _read_database(loops_db: str | Path):
    """``(finished sequence records by name, pairs by sequence, bad frames by sequence, digest)``
    of the loop database; the digest (sha256, updated further by the caller) fingerprints what
    training reads from it."""
    try:
        db = LoopDatabase.open(loops_db)
    except LoopDatabaseError as err:
        raise DataError(str(err)) from err
    with db:
        records = {r.name: r for r in db.sequences(status="done")}
        pairs_by_seq: dict[str, list[LoopPair]] = {}
        for p in db.pairs():
            pairs_by_seq.setdefault(p.sequence, []).append(p)
        bad_by_seq: dict[str, set[int]] = {}
        for name, frame, _path, _err in db.bad_frames():
            bad_by_seq.setdefault(name, set()).add(int(frame))
        digest = hashlib.sha256()
        digest.update(db.meta.get("config_fingerprint", "").encode())
    for name in sorted(pairs_by_seq):
        for p in pairs_by_seq[name]:
            digest.update(repr(p.row()).encode())
    for name in sorted(bad_by_seq):
        digest.update(f"bad {name} {sorted(bad_by_seq[name])}".encode())
    return records, pairs_by_seq, bad_by_seq, digest


def _initial_counts(found: int, excluded: int, in_database: int, pairs: int, min_gt_overlap) -> dict:
    """The training set's bookkeeping, before any sequence is looked at (see ``TrainingSet.counts``)."""
    zero = dict.fromkeys(("database_sequences_with_pairs", "sequences_with_pairs_excluded", "sequences_missing",
                          "sequences_frame_count_differs", "sequences_image_size_differs",
                          "sequences_intrinsics_differ"), 0)
    counts = dict(sequences_found=found + excluded, sequences_excluded=excluded, sequences_in_database=in_database,
                  **zero, pairs_in_database=pairs, pairs_of_used_sequences=0, pairs_without_gt_pose=0,
                  pairs_without_gt_overlap=0, pairs_below_min_gt_overlap=0, pairs_on_bad_frames=0, pairs_kept=0,
                  sequences_used=0, sequences_without_kept_pairs=0, frames_used=0, min_gt_overlap=min_gt_overlap)
    return counts


def _sequence_folder(name: str, candidates: list, record) -> Path:
    """The folder of database sequence ``name`` among the found ones of that name."""
    if len(candidates) > 1:
        stored = Path(record.path).resolve() if record is not None and record.path else None
        match = [c for c in candidates if stored is not None and c.path.resolve() == stored]
        if len(match) != 1:
            raise DataError(f"sequence name {name!r} exists under several roots "
                            f"({', '.join(str(c.root) for c in candidates)}); give each its own name, or use "
                            "one root per database")
        candidates = match
    return candidates[0].path


def _mismatch(seq: TartanAirSequence, folder: Path, name: str, record, pairs: list, counts: dict) -> str | None:
    """Why the folder is not the data the database was built from (counted), or None."""
    expected = record.num_frames if record is not None else None
    top = max(p.j for p in pairs)
    if (expected is not None and expected != len(seq)) or top >= len(seq):
        counts["sequences_frame_count_differs"] += 1
        return (f"{folder}: {len(seq)} frames, but the database has {expected} frames for {name!r} "
                f"(pairs up to frame {top}); it was built from other data")
    stored_size = getattr(record, "image_size", None)
    if stored_size and tuple(int(v) for v in stored_size) != tuple(seq.image_size):
        counts["sequences_image_size_differs"] += 1
        return (f"{folder}: images are {seq.image_size[0]}x{seq.image_size[1]}, the database was "
                f"built from {stored_size[0]}x{stored_size[1]} images for {name!r}")
    stored_k = getattr(record, "intrinsics", None)
    if stored_k and not np.allclose(stored_k, seq.intrinsics, rtol=1e-6, atol=1e-6):
        counts["sequences_intrinsics_differ"] += 1
        return (f"{folder}: intrinsics {list(seq.intrinsics)} (intrinsics.txt or defaults), but the "
                f"database verified {name!r} with {list(stored_k)}; rebuild the loop database")
    return None
