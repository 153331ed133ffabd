"""LoopDatabase: round trip, atomic per-sequence transactions (also under an injected SIGKILL), refusal, export."""

import csv
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from autoloop.loops.store.database import SCHEMA_VERSION, LoopDatabase, LoopDatabaseError, LoopPair, SequenceRecord
from autoloop.loops.store.export import export_csv, export_json
from autoloop.utils.faults import FAULT_ENV

META = {"config": json.dumps({"retrieval": {"top_k": 3}}), "config_fingerprint": "abc", "algorithm_version": "1",
        "autoloop_version": "0", "descriptor": "vlad-sift", "gt_loop_definition": "x"}


def _pairs(seq, n, with_gt=True):
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        rel = np.concatenate([rng.normal(size=3), [0, 0, 0, 1.0]])
        gt = np.concatenate([rng.normal(size=3), [0, 0, 0.6, 0.8]]) if with_gt else None
        out.append(LoopPair(seq, k, k + 100, 0.8 + k * 1e-3, 40 + k, 0.5, 80, rel, gt, 0.7 if with_gt else None))
    return out


def test_round_trip_and_summary(tmp_path):
    path = tmp_path / "loops.db"
    with LoopDatabase.create(path, META) as db:
        db.store_codebook({"centres": np.arange(12, dtype=np.float32).reshape(3, 4)})
        db.write_sequence(SequenceRecord("a/P000", "/x", "done", num_frames=300, num_pairs=3, time_s=2.0,
                                         timing={"sift": 1.5}, has_poses=True), _pairs("a/P000", 3))
        db.write_sequence(SequenceRecord("b/P001", "/y", "done", num_frames=100, num_pairs=2, timing={"sift": 0.5}),
                          _pairs("b/P001", 2, with_gt=False), bad_frames=[(7, "/y/image_left/7.png", "truncated")])
    with LoopDatabase.open(path) as db:
        assert db.meta["schema_version"] == str(SCHEMA_VERSION)
        np.testing.assert_array_equal(db.codebook()["centres"], np.arange(12, dtype=np.float32).reshape(3, 4))
        got = db.pairs_of("a/P000")
        ref = _pairs("a/P000", 3)
        assert [(p.i, p.j, p.num_inliers) for p in got] == [(p.i, p.j, p.num_inliers) for p in ref]
        np.testing.assert_allclose(got[1].relative_pose, ref[1].relative_pose)
        np.testing.assert_allclose(got[1].gt_relative_pose, ref[1].gt_relative_pose)
        b = db.pairs_of("b/P001")
        assert b[0].gt_relative_pose is None and b[0].gt_overlap is None
        assert len(list(db.pairs())) == 5 == len(db)
        assert len(list(db.pairs(min_gt_overlap=0.5))) == 3
        assert db.bad_frames() == [("b/P001", 7, "/y/image_left/7.png", "truncated")]
        s = db.summary()
        assert (s["sequences_done"], s["frames"], s["pairs"], s["bad_frames"]) == (2, 400, 5, 0)
        assert s["timing_s"]["sift"] == pytest.approx(2.0)


def test_rewriting_a_sequence_replaces_it(tmp_path):
    path = tmp_path / "loops.db"
    with LoopDatabase.create(path, META) as db:
        db.write_sequence(SequenceRecord("s", None, "done", num_pairs=5), _pairs("s", 5))
        db.write_sequence(SequenceRecord("s", None, "done", num_pairs=2), _pairs("s", 2))
        assert len(db.pairs_of("s")) == 2 and db.sequences()[0].num_pairs == 2


def test_failed_write_leaves_previous_state(tmp_path):
    path = tmp_path / "loops.db"
    with LoopDatabase.create(path, META) as db:
        db.write_sequence(SequenceRecord("s", None, "done", num_pairs=2), _pairs("s", 2))
        bad = _pairs("s", 3) + [LoopPair("s", 10, 5, 0.9, 50, 0.5, 60)]  # i > j violates CHECK (i < j)
        with pytest.raises(sqlite3.IntegrityError):
            db.write_sequence(SequenceRecord("s", None, "done", num_pairs=4), bad)
        assert len(db.pairs_of("s")) == 2 and db.sequences()[0].num_pairs == 2


@pytest.mark.parametrize("fatal_write", [1, 4])
def test_sigkill_inside_a_write_leaves_whole_sequences(tmp_path, fatal_write):
    """SIGKILL with a sequence's transaction open (pairs inserted, no COMMIT yet): that sequence is
    absent, every earlier one complete. The kill point is injected (AUTOLOOP_FAULT), not timed."""
    path = tmp_path / "loops.db"
    LoopDatabase.create(path, META).close()
    writer = textwrap.dedent(f"""
        from autoloop.loops.store.database import LoopDatabase, LoopPair, SequenceRecord
        db = LoopDatabase.open({str(path)!r})
        for k in range(10):
            name = f"seq{{k:05d}}"
            pairs = [LoopPair(name, i, i + 60, 0.9, 40, 0.5, 70) for i in range(2000)]
            db.write_sequence(SequenceRecord(name, None, "done", num_pairs=len(pairs)), pairs)
            print("committed", name, flush=True)
    """)
    env = {**os.environ, FAULT_ENV: f"loops.write:*:{fatal_write}"}
    proc = subprocess.run([sys.executable, "-c", writer], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    committed = [line.split()[1] for line in proc.stdout.splitlines()]
    assert committed == [f"seq{k:05d}" for k in range(fatal_write - 1)]  # died inside write number fatal_write
    with LoopDatabase.open(path) as db:
        assert db._conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        records = db.sequences()
        assert [r.name for r in records] == committed
        for r in records:
            assert len(db.pairs_of(r.name)) == r.num_pairs == 2000
        stray = db._conn.execute("SELECT DISTINCT sequence FROM pairs").fetchall()
        assert {s for (s,) in stray} == set(committed)  # nothing of the killed write survived
    # without the fault the same writer finishes: the kill above came from the injection point
    proc = subprocess.run([sys.executable, "-c", writer], capture_output=True, text=True, timeout=120,
                          env={k: v for k, v in os.environ.items() if k != FAULT_ENV})
    assert proc.returncode == 0 and proc.stdout.count("committed") == 10, proc.stderr


def test_refuses_other_config_schema_and_non_databases(tmp_path):
    path = tmp_path / "loops.db"
    LoopDatabase.create(path, META).close()
    other = {**META, "config": json.dumps({"retrieval": {"top_k": 5}}), "config_fingerprint": "def"}
    with pytest.raises(LoopDatabaseError, match=r"retrieval\.top_k: 3 in the database, 5 now.*--force"):
        LoopDatabase.create(path, other)
    with pytest.raises(LoopDatabaseError, match="loop-pipeline version"):
        LoopDatabase.create(path, {**META, "algorithm_version": "2"})
    with LoopDatabase.create(path, other, force=True) as db:  # --force rebuilds
        assert db.meta["config_fingerprint"] == "def"
    conn = sqlite3.connect(path)
    conn.execute("UPDATE meta SET value = '0' WHERE key = 'schema_version'")
    conn.commit()
    conn.close()
    with pytest.raises(LoopDatabaseError, match="schema version 0"):
        LoopDatabase.open(path)
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite at all" * 100)
    with pytest.raises(LoopDatabaseError, match="not an SQLite database"):
        LoopDatabase.open(junk)
    with pytest.raises(LoopDatabaseError, match="not found"):
        LoopDatabase.open(tmp_path / "missing.db")


def test_export_csv_and_json(tmp_path):
    path = tmp_path / "loops.db"
    with LoopDatabase.create(path, META) as db:
        db.write_sequence(SequenceRecord("s", None, "done", num_pairs=3), _pairs("s", 3))
        export_csv(db, tmp_path / "p.csv")
        export_json(db, tmp_path / "p.json")
    rows = list(csv.DictReader(open(tmp_path / "p.csv")))
    assert [(int(r["i"]), int(r["j"])) for r in rows] == [(0, 100), (1, 101), (2, 102)]
    assert float(rows[0]["gt_overlap"]) == pytest.approx(0.7)
    doc = json.load(open(tmp_path / "p.json"))
    assert doc["meta"]["config"] == {"retrieval": {"top_k": 3}}
    assert len(doc["pairs"]) == 3 and len(doc["pairs"][0]["relative_pose"]) == 7
