"""Resume after a SIGKILL injected mid-sequence: the database stays valid, the rerun gives the uninterrupted pairs."""

import os
import signal
import subprocess
import sys

import pytest
from pathlib import Path

from autoloop.loops.store.database import LoopDatabase
from autoloop.utils.faults import FAULT_ENV

REPO = Path(__file__).resolve().parents[2]


def _rows(db_path):
    with LoopDatabase.open(db_path) as db:
        assert db._conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        return [(p.sequence, p.i, p.j, p.num_inliers, p.num_matches, round(p.similarity, 6)) for p in db.pairs()]


@pytest.fixture(scope="module")
def reference(tiny_database):
    rows = _rows(tiny_database)
    assert len({r[0] for r in rows}) >= 2  # the scenes do have loops
    return rows


def _start(root, db, workers, overrides, fault=None):
    sets = [a for o in overrides for a in ("--set", o)]
    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}
    if fault:
        env[FAULT_ENV] = fault
    return subprocess.run([sys.executable, str(REPO / "scripts" / "precompute_loops.py"), "--root", str(root),
                           "--out", str(db), "--no-progress", "--workers", str(workers), *sets],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=300)


@pytest.mark.parametrize("victim", ["main", "worker"])
def test_kill_then_rerun_gives_the_uninterrupted_pairs(tiny_scenes, tiny_overrides, reference, tmp_path, victim):
    """The process working on s1 is SIGKILLed after 50 of its 100 frames (injected at that point:
    AUTOLOOP_FAULT): with one worker that is the build itself, with two a worker process."""
    db = tmp_path / "loops.db"
    fault = "loops.progress:s1/street_back_and_forth_000:50"
    killed = _start(tiny_scenes, db, 1 if victim == "main" else 2, tiny_overrides, fault)
    if victim == "main":
        assert killed.returncode == -signal.SIGKILL, killed.stderr
    else:
        assert killed.returncode == 1 and "worker process died (signal 9)" in killed.stderr, killed.stderr
    with LoopDatabase.open(db) as d:
        status = {r.name: r.status for r in d.sequences()}
    assert status.get("s0/room_loop_000") == "done"  # finished before the kill
    # the killed sequence has no pairs: it was mid-work (50 of 100 frames) when it died
    assert status.get("s1/street_back_and_forth_000") in (None, "failed")
    partial = _rows(db)  # valid database, whole sequences only
    assert set(partial) <= set(reference)
    assert not any(r[0].startswith("s1/") for r in partial)
    rerun = _start(tiny_scenes, db, 2, tiny_overrides)
    assert rerun.returncode == 0, rerun.stderr
    assert "already done" in rerun.stderr
    assert _rows(db) == reference
