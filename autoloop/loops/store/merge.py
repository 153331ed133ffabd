"""Merging loop databases built in parts (shards of one dataset) into one, exactly.

``merge_databases([a.db, b.db, ...], out)`` copies every row of the inputs (sequences with their
timing and statistics, pairs keyed by ``(sequence, i, j)``, bad frames) into a new database
``out``, written beside it and renamed into place, so a merge that stops leaves nothing half
written. It refuses, naming the input and the difference, when the parts cannot be one build:
another configuration, codebook or similarity calibration, pipeline or schema version, data root,
a sequence built twice with different results, or a sequence not finished (a shard that has not
done all the sequences it was given, or one that failed).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Sequence

from autoloop.loops.pipeline.workers import CALIBRATION_KEY
from autoloop.loops.shards import codebook_digest
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError, dict_diff

__all__ = ["MergeError", "merge_databases"]

#: meta keys that describe one part, not the build (left out of the merged database)
_PART_KEYS = ("shard", "shard_sequences", "created_at")
#: sequence columns that are the same for the same results (timing and clock times may differ)
_TIMING_COLUMNS = ("time_s", "timing", "finished_at")


class MergeError(LoopDatabaseError):
    """The inputs cannot be merged into one database; the message names the input and the difference."""


def _check_same_build(first: LoopDatabase, other: LoopDatabase) -> None:
    a, b = first.meta, other.meta
    if a.get("schema_version") != b.get("schema_version"):
        raise MergeError(f"{other.path}: schema version {b.get('schema_version')}, {first.path} has "
                         f"{a.get('schema_version')}")
    if a.get("algorithm_version") != b.get("algorithm_version"):
        raise MergeError(f"{other.path}: built by loop-pipeline version {b.get('algorithm_version')}, "
                         f"{first.path} by version {a.get('algorithm_version')}")
    if a.get("config_fingerprint") != b.get("config_fingerprint"):
        diff = dict_diff(json.loads(a.get("config", "{}")), json.loads(b.get("config", "{}")))
        raise MergeError(f"{other.path}: built with another configuration than {first.path} "
                         f"({'; '.join(diff[:6]) or 'fingerprint differs'})")
    if a.get("root") != b.get("root"):
        raise MergeError(f"{other.path}: built from data root {b.get('root')}, {first.path} from {a.get('root')}")
    book_a, book_b = first.codebook(), other.codebook()
    for name in sorted(set(book_a) | set(book_b)):
        if name not in book_a or name not in book_b or codebook_digest({name: book_a[name]}) != codebook_digest(
                {name: book_b[name]}):
            what = "similarity calibration" if name == CALIBRATION_KEY else f"codebook ({name})"
            raise MergeError(f"{other.path}: another {what} than {first.path}; every part must use the same one "
                             "(fit it once: precompute_loops.py --fit-codebook-only, then --codebook FILE)")


def _check_finished(db: LoopDatabase) -> None:
    statuses = db.statuses()
    failed = sorted(name for name, status in statuses.items() if status != "done")
    if failed:
        raise MergeError(f"{db.path}: sequence {failed[0]!r} is not finished (status {statuses[failed[0]]}; "
                         f"{len(failed)} in all); rerun that part to finish it, then merge")
    assigned = json.loads(db.meta.get("shard_sequences", "[]"))
    missing = [name for name in assigned if name not in statuses]
    if missing:
        raise MergeError(f"{db.path}: shard {db.meta.get('shard')} has not built sequence {missing[0]!r} "
                         f"({len(missing)} of its {len(assigned)} missing); rerun that shard, then merge")


def _sequence_content(db: LoopDatabase, name: str) -> tuple:
    """What a sequence's results are, for comparing two builds of it (timing left out)."""
    stored = db.stored_rows(name)
    columns, rows = stored["sequences"]
    keep = [i for i, c in enumerate(columns) if c not in _TIMING_COLUMNS]
    record = tuple(rows[0][i] for i in keep)
    return record, stored["pairs"][1], stored["bad_frames"][1]


def merge_databases(inputs: Sequence[str | Path], out: str | Path) -> Path:
    """Merge the loop databases ``inputs`` into the new database ``out`` (replaced if it exists).

    Raises:
        MergeError: the inputs are not parts of one build (see the module docstring).
    """
    inputs = [Path(p) for p in inputs]
    out = Path(out)
    if not inputs:
        raise MergeError("merge: no input databases given")
    if out.resolve() in {p.resolve() for p in inputs}:
        raise MergeError(f"merge: --out {out} is one of the inputs; write the merge to a new file")
    dbs = [LoopDatabase.open(p) for p in inputs]
    try:
        for db in dbs:
            _check_finished(db)
        for db in dbs[1:]:
            _check_same_build(dbs[0], db)
        owner: dict[str, LoopDatabase] = {}
        for db in dbs:
            for name in db.statuses():
                if name in owner and _sequence_content(owner[name], name) != _sequence_content(db, name):
                    raise MergeError(f"sequence {name!r} is in {owner[name].path} and in {db.path} with different "
                                     "results (built from other data or code); rebuild one of them")
                owner.setdefault(name, db)
        return _write_merged(dbs[0], owner, out)
    finally:
        for db in dbs:
            db.close()


def _write_merged(first: LoopDatabase, owner: dict[str, LoopDatabase], out: Path) -> Path:
    tmp = out.with_name(out.name + f".merging-{os.getpid()}")
    LoopDatabase.remove(tmp)
    meta = {k: v for k, v in first.meta.items()
            if k not in _PART_KEYS and k not in ("schema_version", "root", "root_from_database")}
    meta["root"] = first.meta.get("root", "")
    meta["merged_from"] = json.dumps(sorted({str(db.path) for db in owner.values()}))
    merged = LoopDatabase.create(tmp, meta)
    try:
        if meta.get("root"):
            merged.set_root(meta["root"])
        merged.store_codebook(first.codebook())
        with merged.transaction() as conn:
            conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('merged_at', ?)",
                         (time.strftime("%Y-%m-%dT%H:%M:%S"),))
            for name in sorted(owner):
                for table, (columns, rows) in owner[name].stored_rows(name).items():
                    conn.executemany(f"INSERT INTO {table} ({', '.join(columns)}) VALUES "
                                     f"({', '.join('?' * len(columns))})", rows)
    finally:
        merged.close()
    LoopDatabase.remove(out)
    os.replace(tmp, out)
    return out
