"""``LoopDatabase``: the verified loop pairs of a whole dataset in one SQLite file.

Schema (version ``SCHEMA_VERSION``)::

    meta(key PRIMARY KEY, value)          schema_version, config (JSON), config_fingerprint,
                                          algorithm_version, autoloop_version, descriptor,
                                          descriptor_dim, gt_loop_definition, created_at,
                                          root (absolute dataset root of the last build),
                                          root_from_database (the root relative to this file)
    codebook(name PRIMARY KEY, dtype, shape, data BLOB)
                                          the descriptor state (VLAD centres / NetVLAD layer)
    sequences(name PRIMARY KEY, path, status 'done'|'failed', num_frames, num_pairs,
              num_candidates, num_verified_attempts, num_bad_frames, num_gt_filtered,
              has_poses, has_depth, has_intrinsics, intrinsics (JSON [fx, fy, cx, cy]),
              image_size (JSON [w, h]), time_s, timing (JSON), stats (JSON), error, finished_at)
    pairs(sequence, i, j, similarity, num_inliers, inlier_ratio, num_matches,
          rel_tx, rel_ty, rel_tz, rel_qx, rel_qy, rel_qz, rel_qw,      verified T_ij (unit t) or NULL
          gt_tx, gt_ty, gt_tz, gt_qx, gt_qy, gt_qz, gt_qw,              ground-truth T_ij or NULL
          gt_overlap,                                                   or NULL without depth
          overlap_estimate,                                             share of i in j (homography)
          PRIMARY KEY(sequence, i, j), CHECK(i < j))
    bad_frames(sequence, frame, path, error, PRIMARY KEY(sequence, frame))

Paths are stored relative to the dataset root (``sequences.path`` is the sequence folder under
the root, ``bad_frames.path`` the file under the root), so a database moves with its data:
:attr:`LoopDatabase.root` finds the root again from the database's own location, and
:meth:`LoopDatabase.sequences` returns absolute paths resolved against it. ``has_intrinsics``
says the sequence has its own ``intrinsics.txt``; ``intrinsics`` are the ones used either way.

Poses are ``[tx, ty, tz, qx, qy, qz, qw]`` of ``T_ij = (T_w_ci)^-1 · T_w_cj`` (camera j in
camera i's frame; see ``autoloop.loops.truth.groundtruth``). A sequence's pairs, bad frames and
status row are written in one transaction, so a crash or Ctrl-C at any moment leaves a valid
database holding whole sequences only; a rerun redoes the sequences that are not 'done'.
"""

from __future__ import annotations

import itertools
import json
import os
import sqlite3
import time
from dataclasses import asdict
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np

from autoloop.errors import AutoLoopError
from autoloop.loops.store.records import _JSON_COLUMNS, _PAIR_COLUMNS, _POSE, _SEQ_COLUMNS, LoopPair, SequenceRecord

__all__ = ["SCHEMA_VERSION", "LoopDatabaseError", "LoopPair", "SequenceRecord", "LoopDatabase"]

SCHEMA_VERSION = 2  # 2: relative paths, per-sequence intrinsics and image size
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS codebook (name TEXT PRIMARY KEY, dtype TEXT NOT NULL, shape TEXT NOT NULL,
                                     data BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS sequences (
    name TEXT PRIMARY KEY, path TEXT, status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
    num_frames INTEGER, num_pairs INTEGER, num_candidates INTEGER, num_verified_attempts INTEGER,
    num_bad_frames INTEGER, num_gt_filtered INTEGER, has_poses INTEGER, has_depth INTEGER,
    has_intrinsics INTEGER, intrinsics TEXT, image_size TEXT, time_s REAL, timing TEXT, stats TEXT, error TEXT,
    finished_at TEXT);
CREATE TABLE IF NOT EXISTS pairs (
    sequence TEXT NOT NULL, i INTEGER NOT NULL, j INTEGER NOT NULL, similarity REAL NOT NULL,
    num_inliers INTEGER NOT NULL, inlier_ratio REAL NOT NULL, num_matches INTEGER NOT NULL,
    {", ".join(f"rel_{c} REAL" for c in _POSE)},
    {", ".join(f"gt_{c} REAL" for c in _POSE)},
    gt_overlap REAL, overlap_estimate REAL,
    PRIMARY KEY (sequence, i, j), CHECK (i < j));
CREATE TABLE IF NOT EXISTS bad_frames (sequence TEXT NOT NULL, frame INTEGER NOT NULL, path TEXT,
                                       error TEXT, PRIMARY KEY (sequence, frame));
"""


#: the tables holding one sequence's results: (table, sequence column, ORDER BY clause)
_SEQUENCE_TABLES = (("sequences", "name", ""), ("pairs", "sequence", " ORDER BY i, j"),
                    ("bad_frames", "sequence", " ORDER BY frame"))


class LoopDatabaseError(AutoLoopError, RuntimeError):
    """The database file is missing, not a loop database, or incompatible (message says why)."""


_WRITES = itertools.count(1)  # sequence writes of this process (fault-injection counter)


class LoopDatabase:
    """Read (and, for the builder, write) a loop database.

    Use ``LoopDatabase.open(path)`` to read an existing one. ``LoopDatabase.create(...)``
    (builder) makes a new one or checks that an existing one matches the config.
    """

    def __init__(self, path: str | Path, _conn: sqlite3.Connection):
        self.path = Path(path)
        self._conn = _conn

    # ------------------------------------------------------------------ opening
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(str(path), timeout=300.0, isolation_level=None)  # explicit transactions
        conn.execute("PRAGMA busy_timeout = 300000")
        conn.execute("PRAGMA foreign_keys = ON")
        return conn

    @classmethod
    def open(cls, path: str | Path) -> "LoopDatabase":
        """Open an existing database (checks that it is one, and its schema version)."""
        path = Path(path)
        if not path.is_file():
            raise LoopDatabaseError(f"{path}: loop database not found")
        conn = cls._connect(path)
        db = cls(path, conn)
        try:
            db._check_schema()
        except BaseException:
            conn.close()
            raise
        return db

    @classmethod
    def create(cls, path: str | Path, meta: dict, force: bool = False) -> "LoopDatabase":
        """Create ``path`` or reopen a compatible one (builder side).

        Args:
            path: database file.
            meta: ``config`` (JSON text), ``config_fingerprint``, ``algorithm_version``,
                ``autoloop_version``, ``descriptor``, ``gt_loop_definition``.
            force: replace an existing incompatible (or unreadable) database.

        Raises:
            LoopDatabaseError: the existing file is another schema, another config or code
                version, or not a loop database, and ``force`` is False.
        """
        path = Path(path)
        if path.exists():
            existing = None
            try:
                existing = cls.open(path)
                existing.check_compatible(meta)
                return existing
            except LoopDatabaseError as err:
                if existing is not None:
                    existing.close()
                if not force:
                    raise LoopDatabaseError(f"{err}; rerun with --force to discard it and rebuild") from None
                cls.remove(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        conn = cls._connect(path)
        db = cls(path, conn)
        with db.transaction():
            for stmt in filter(str.strip, _SCHEMA.split(";")):
                conn.execute(stmt)
            rows = {**meta, "schema_version": str(SCHEMA_VERSION), "created_at": time.strftime("%Y-%m-%dT%H:%M:%S")}
            conn.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                             [(k, str(v)) for k, v in rows.items()])
        return db

    @staticmethod
    def remove(path: str | Path) -> None:
        """Delete a database file and its SQLite side files."""
        for suffix in ("", "-journal", "-wal", "-shm"):
            Path(str(path) + suffix).unlink(missing_ok=True)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "LoopDatabase":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def transaction(self):
        """Context manager: ``BEGIN IMMEDIATE`` ... ``COMMIT`` (``ROLLBACK`` on any exception)."""
        conn = self._conn

        class _Tx:
            def __enter__(self_inner):
                conn.execute("BEGIN IMMEDIATE")
                return conn

            def __exit__(self_inner, exc_type, exc, tb):
                conn.execute("ROLLBACK" if exc_type is not None else "COMMIT")
                return False

        return _Tx()

    def _check_schema(self) -> None:
        try:
            tables = {r[0] for r in self._conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as err:
            raise LoopDatabaseError(f"{self.path}: not an SQLite database ({err})") from None
        if "meta" not in tables:
            raise LoopDatabaseError(f"{self.path}: not a loop database (no 'meta' table)")
        version = self.meta.get("schema_version")
        if version != str(SCHEMA_VERSION):
            raise LoopDatabaseError(
                f"{self.path}: database schema version {version}, this code reads version {SCHEMA_VERSION}"
            )

    def check_compatible(self, meta: dict) -> None:
        mine = self.meta
        if mine.get("config_fingerprint") != meta.get("config_fingerprint"):
            old = json.loads(mine.get("config", "{}"))
            new = json.loads(meta.get("config", "{}"))
            diff = dict_diff(old, new)
            raise LoopDatabaseError(
                f"{self.path}: built with a different configuration ({'; '.join(diff[:6]) or 'fingerprint differs'})"
            )
        if mine.get("algorithm_version") != str(meta.get("algorithm_version")):
            raise LoopDatabaseError(
                f"{self.path}: built by loop-pipeline version {mine.get('algorithm_version')}, "
                f"this code is version {meta.get('algorithm_version')}"
            )

    # ------------------------------------------------------------------ reading
    @property
    def meta(self) -> dict[str, str]:
        return dict(self._conn.execute("SELECT key, value FROM meta").fetchall())

    @property
    def root(self) -> Optional[Path]:
        """The dataset root: found from this file's location when the data moved with it."""
        meta = self.meta
        relative = meta.get("root_from_database")
        if relative is not None and (self.path.parent / relative).is_dir():
            return Path(os.path.normpath(self.path.parent.resolve() / relative))
        return Path(meta["root"]) if meta.get("root") else None

    def set_root(self, root: str | Path) -> None:
        """Record ``root`` as the dataset root (absolute, and relative to this file)."""
        root = Path(root).resolve()
        rel = os.path.relpath(root, self.path.parent.resolve())
        with self.transaction() as conn:
            conn.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                             [("root", str(root)), ("root_from_database", Path(rel).as_posix())])

    @property
    def config(self) -> dict:
        """The resolved configuration that built the database."""
        return json.loads(self.meta.get("config", "{}"))

    def codebook(self) -> dict[str, np.ndarray]:
        """The stored descriptor state (empty dict before the first build step stores it)."""
        out = {}
        for name, dtype, shape, data in self._conn.execute("SELECT name, dtype, shape, data FROM codebook"):
            out[name] = np.frombuffer(data, dtype=np.dtype(dtype)).reshape(json.loads(shape)).copy()
        return out

    def sequences(self, status: Optional[str] = None) -> list[SequenceRecord]:
        """Status rows, sorted by name (optionally only 'done' or 'failed')."""
        query = f"SELECT {', '.join(_SEQ_COLUMNS)} FROM sequences"
        args: tuple = ()
        if status is not None:
            query, args = query + " WHERE status = ?", (status,)
        out = []
        root = self.root
        for row in self._conn.execute(query + " ORDER BY name", args):
            rec = dict(zip(_SEQ_COLUMNS, row))
            for key in _JSON_COLUMNS:
                rec[key] = json.loads(rec[key]) if rec[key] else None
            rec["timing"], rec["stats"] = rec["timing"] or {}, rec["stats"] or {}
            if rec["path"] is not None and root is not None:
                rec["path"] = str(Path(os.path.normpath(root / rec["path"])))
            for key in ("has_poses", "has_depth", "has_intrinsics"):
                rec[key] = bool(rec[key])
            for key, value in list(rec.items()):
                if value is None and key not in ("path", "error", "finished_at", "intrinsics", "image_size"):
                    rec[key] = SequenceRecord.__dataclass_fields__[key].default
            out.append(SequenceRecord(**rec))
        return out

    def done_sequences(self) -> set[str]:
        return {r[0] for r in self._conn.execute("SELECT name FROM sequences WHERE status = 'done'")}

    def statuses(self) -> dict[str, str]:
        """``{sequence name: status}`` of every sequence row ('done' or 'failed')."""
        return dict(self._conn.execute("SELECT name, status FROM sequences ORDER BY name").fetchall())

    def stored_rows(self, sequence: str) -> dict[str, tuple[list[str], list[tuple]]]:
        """One sequence's rows as stored, ``{table: (columns, rows)}`` for its sequence row, its pairs
        (ordered by i, j) and its bad frames (by frame): what a merge copies and compares verbatim."""
        out = {}
        for table, key, order in _SEQUENCE_TABLES:
            cursor = self._conn.execute(f"SELECT * FROM {table} WHERE {key} = ?{order}", (sequence,))
            out[table] = ([d[0] for d in cursor.description], cursor.fetchall())
        return out

    def pairs(self, sequence: Optional[str] = None, min_gt_overlap: Optional[float] = None) -> Iterator[LoopPair]:
        """Iterate the pairs (of one sequence, or all), ordered by (sequence, i, j).

        Args:
            sequence: only this sequence.
            min_gt_overlap: only pairs whose ground-truth overlap is at least this (pairs
                without a ground-truth overlap are dropped too).
        """
        query = f"SELECT {', '.join(_PAIR_COLUMNS)} FROM pairs"
        clauses, args = [], []
        if sequence is not None:
            clauses.append("sequence = ?")
            args.append(sequence)
        if min_gt_overlap is not None:
            clauses.append("gt_overlap >= ?")
            args.append(float(min_gt_overlap))
        if clauses:
            query += " WHERE " + " AND ".join(clauses)
        for row in self._conn.execute(query + " ORDER BY sequence, i, j", args):
            yield LoopPair.from_row(dict(zip(_PAIR_COLUMNS, row)))

    def pairs_of(self, sequence: str) -> list[LoopPair]:
        """All pairs of one sequence, ordered by (i, j)."""
        return list(self.pairs(sequence))

    def bad_frames(self, sequence: Optional[str] = None) -> list[tuple[str, int, str, str]]:
        """``(sequence, frame, path, error)`` of the frames skipped with ``--skip-bad`` (absolute paths)."""
        query = "SELECT sequence, frame, path, error FROM bad_frames"
        args: tuple = ()
        if sequence is not None:
            query, args = query + " WHERE sequence = ?", (sequence,)
        root = self.root
        return [(s, f, str(Path(os.path.normpath(root / p))) if root is not None and p else p, e)
                for s, f, p, e in self._conn.execute(query + " ORDER BY sequence, frame", args)]

    def __len__(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM pairs").fetchone()[0])

    def summary(self) -> dict:
        """Counts and timing over the whole database (what the report prints)."""
        seqs = self.sequences()
        done = [s for s in seqs if s.status == "done"]
        timing: dict[str, float] = {}
        for s in done:
            for stage, secs in s.timing.items():
                timing[stage] = timing.get(stage, 0.0) + float(secs)
        meta = self.meta
        return {
            "path": str(self.path),
            "schema_version": int(meta.get("schema_version", 0)),
            "descriptor": meta.get("descriptor"),
            "sequences_done": len(done),
            "sequences_failed": len(seqs) - len(done),
            "frames": sum(s.num_frames for s in done),
            "pairs": len(self),
            "bad_frames": sum(s.num_bad_frames for s in done),
            "gt_filtered": sum(s.num_gt_filtered for s in done),
            "time_s": sum(s.time_s for s in done),
            "timing_s": timing,
        }

    # ------------------------------------------------------------------ writing
    def store_codebook(self, state: dict[str, np.ndarray]) -> None:
        """Store the descriptor state once (a second call with another state is an error)."""
        with self.transaction() as conn:
            if conn.execute("SELECT COUNT(*) FROM codebook").fetchone()[0]:
                raise LoopDatabaseError(f"{self.path}: a codebook is already stored")
            for name, arr in state.items():
                arr = np.ascontiguousarray(arr)
                conn.execute("INSERT INTO codebook (name, dtype, shape, data) VALUES (?, ?, ?, ?)",
                             (name, arr.dtype.str, json.dumps(list(arr.shape)), arr.tobytes()))

    def write_sequence(self, record: SequenceRecord, pairs: Sequence[LoopPair],
                       bad_frames: Sequence[tuple[int, str, str]] = ()) -> None:
        """Replace everything of one sequence, atomically (one transaction)."""
        from autoloop.utils.faults import fault_point

        rec = asdict(record)
        for key in _JSON_COLUMNS:
            rec[key] = None if rec[key] is None else json.dumps(list(rec[key]) if isinstance(rec[key], tuple)
                                                                else rec[key])
        write = next(_WRITES)
        with self.transaction() as conn:
            conn.execute("DELETE FROM pairs WHERE sequence = ?", (record.name,))
            conn.execute("DELETE FROM bad_frames WHERE sequence = ?", (record.name,))
            conn.executemany(f"INSERT INTO pairs ({', '.join(_PAIR_COLUMNS)}) VALUES "
                             f"({', '.join('?' * len(_PAIR_COLUMNS))})", [p.row() for p in pairs])
            conn.executemany("INSERT INTO bad_frames (sequence, frame, path, error) VALUES (?, ?, ?, ?)",
                             [(record.name, int(f), str(p), str(e)) for f, p, e in bad_frames])
            conn.execute(f"INSERT OR REPLACE INTO sequences ({', '.join(_SEQ_COLUMNS)}) VALUES "
                         f"({', '.join('?' * len(_SEQ_COLUMNS))})", [rec[c] for c in _SEQ_COLUMNS])
            fault_point("loops.write", record.name, write)  # tests: die with the transaction open

    def update_timing(self, name: str, timing: dict) -> None:
        """Replace the per-stage timing of a sequence (e.g. to add the database write)."""
        with self.transaction() as conn:
            conn.execute("UPDATE sequences SET timing = ? WHERE name = ?", (json.dumps(timing), name))


def dict_diff(old, new, prefix: str = "") -> list[str]:
    """Human-readable ``key: old -> new`` differences of two nested dicts."""
    out = []
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            out += dict_diff(old.get(key), new.get(key), f"{prefix}.{key}" if prefix else key)
    elif old != new:
        out.append(f"{prefix}: {old!r} in the database, {new!r} now")
    return out
