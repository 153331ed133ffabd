"""The loop database built in parts: torchrun ranks, --shard K/N + --merge, a killed shard rerun, and
every merge that must be refused. The reference is a single-process build of the same scenes."""

from __future__ import annotations

import os
import re
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autoloop.loops.shards import codebook_digest, shard_file, shard_sequences
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError
from autoloop.loops.store.merge import MergeError, merge_databases
from autoloop.loops.store.report import report_text
from autoloop.utils.faults import FAULT_ENV

REPO = Path(__file__).resolve().parents[2]


def _content(path):
    """Everything a build decides: pairs (all columns), sequence results, bad frames, codebook."""
    with LoopDatabase.open(path) as db:
        pairs = [p.row() for p in db.pairs()]
        seqs = [(s.name, s.status, s.num_frames, s.num_pairs, s.num_candidates, s.num_verified_attempts, s.stats)
                for s in db.sequences()]
        book = db.codebook()
        return pairs, seqs, db.bad_frames(), codebook_digest(book), book


def _script(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, str(REPO / "scripts" / "precompute_loops.py"), *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=timeout)


def _sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


@pytest.fixture(scope="module")
def single(tiny_database):
    path = tiny_database
    content = _content(path)
    assert len({p[0] for p in content[0]}) >= 2  # the scenes do have loops
    return path, content


def test_shards_are_balanced_by_frames_and_deterministic():
    found = [(f"s{k}", Path(f"/x/s{k}")) for k in range(5)]
    frames = {"s0": 900, "s1": 100, "s2": 500, "s3": 450, "s4": 50}
    parts = [shard_sequences(found, k, 2, frames) for k in range(2)]
    assert [n for n, _ in parts[0]] == ["s0", "s1"] and [n for n, _ in parts[1]] == ["s2", "s3", "s4"]  # 1000 each
    assert sorted(n for p in parts for n, _ in p) == [n for n, _ in found]  # each sequence exactly once
    assert parts == [shard_sequences(list(reversed(found)), k, 2, frames)[::-1] for k in range(2)]
    with pytest.raises(ValueError, match="0 <= shard < shards"):
        shard_sequences(found, 2, 2, frames)


def test_torchrun_two_ranks_give_the_single_process_database(tiny_scenes, tiny_overrides, single, tmp_path):
    out = tmp_path / "loops.db"
    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                           str(29600 + os.getpid() % 300), str(REPO / "scripts" / "precompute_loops.py"),
                           "--root", str(tiny_scenes), "--out", str(out), "--distributed", "--workers", "1",
                           "--no-progress", *_sets(tiny_overrides)],
                          capture_output=True, text=True, cwd=REPO, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    merged = _content(out)
    assert merged[:4] == single[1][:4]  # pairs, sequences, bad frames and the codebook + calibration digest
    for name, array in single[1][4].items():
        assert np.array_equal(merged[4][name], array), name
    with LoopDatabase.open(out) as db, LoopDatabase.open(single[0]) as ref:
        strip = lambda text: [re.sub(r"\s*\d+\.\d+", " #", line) for line in text.splitlines()[1:]]  # noqa: E731
        assert strip(report_text(db)) == strip(report_text(ref))
    assert shard_file(out, 1, 2).is_file() and (out.parent / "loops.db.shards" / "codebook.db").is_file()


def test_shards_then_merge_and_a_killed_shard_rerun(tiny_scenes, tiny_overrides, single, tmp_path):
    """--shard 0/2 and 1/2 (codebook taken from another database), shard 1 killed mid-way and
    rerun, then --merge: the single-process pairs."""
    common = ["--root", tiny_scenes, "--no-progress", "--workers", "1", "--codebook", single[0], *_sets(tiny_overrides)]
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    assert _script(*common, "--out", a, "--shard", "0/2").returncode == 0
    assert _content(a)[3] == single[1][3]  # the codebook of --codebook, bit for bit
    names = [s[0] for s in single[1][1]]
    mine = [n for n, _ in shard_sequences([(n, tiny_scenes / n) for n in names], 1, 2)]
    env = {**os.environ, FAULT_ENV: f"loops.progress:{mine[-1]}:40"}
    killed = _script(*common, "--out", b, "--shard", "1/2", env=env)
    assert killed.returncode != 0
    with pytest.raises(MergeError, match="has not built sequence|is not finished"):
        merge_databases([a, b], tmp_path / "early.db")
    env.pop(FAULT_ENV)
    rerun = _script(*common, "--out", b, "--shard", "1/2", env=env)
    assert rerun.returncode == 0, rerun.stderr
    merged = _script("--merge", a, b, "--out", tmp_path / "all.db")
    assert merged.returncode == 0, merged.stderr
    assert _content(tmp_path / "all.db")[:4] == single[1][:4]
    wrong = _script(*common, "--out", a, "--shard", "1/2")  # a shard database keeps its shard
    assert wrong.returncode == 2 and "holds shard 0/2" in wrong.stderr


def _copy(single_path, tmp_path, name):
    path = tmp_path / name
    shutil.copyfile(single_path, path)
    return path


def _sql(path, *statements):
    conn = sqlite3.connect(path)
    with conn:
        for statement, args in statements:
            conn.execute(statement, args)
    conn.close()


def _half(path, keep_first: bool):
    """Keep one half of the sequences (as a shard would hold)."""
    with LoopDatabase.open(path) as db:
        names = [s.name for s in db.sequences()]
    drop = names[len(names) // 2:] if keep_first else names[: len(names) // 2]
    for name in drop:
        _sql(path, ("DELETE FROM sequences WHERE name = ?", (name,)), ("DELETE FROM pairs WHERE sequence = ?", (name,)))
    return path


@pytest.mark.parametrize("case, change, message", [
    ("config", ("UPDATE meta SET value = 'x' WHERE key = 'config_fingerprint'", ()), "another configuration"),
    ("pipeline", ("UPDATE meta SET value = '1' WHERE key = 'algorithm_version'", ()), "loop-pipeline version 1"),
    ("root", ("UPDATE meta SET value = '/elsewhere' WHERE key = 'root'", ()), "data root /elsewhere"),
    ("codebook", ("UPDATE codebook SET data = zeroblob(length(data)) WHERE name != 'similarity_calibration'", ()),
     "another codebook"),
    ("calibration", ("UPDATE codebook SET data = zeroblob(length(data)) WHERE name = 'similarity_calibration'", ()),
     "another similarity calibration"),
    ("unfinished", ("UPDATE sequences SET status = 'failed' WHERE rowid = (SELECT MIN(rowid) FROM sequences)", ()),
     "is not finished"),
    ("twice", ("UPDATE pairs SET num_inliers = num_inliers + 1 WHERE rowid = (SELECT MIN(rowid) FROM pairs)", ()),
     "with different results"),
    ("schema", ("UPDATE meta SET value = '99' WHERE key = 'schema_version'", ()), "schema version"),
])
def test_merges_that_cannot_be_one_build_are_refused(single, tmp_path, case, change, message):
    first = _half(_copy(single[0], tmp_path, "first.db"), keep_first=True)
    other = _copy(single[0], tmp_path, "other.db")
    if case != "twice":  # "twice": the same sequences in both, one with another result
        _half(other, keep_first=False)
    _sql(other, change)
    with pytest.raises(LoopDatabaseError, match=message):  # MergeError, or the schema check of opening
        merge_databases([first, other], tmp_path / "merged.db")
    assert not (tmp_path / "merged.db").exists()  # nothing half written


def test_a_merge_of_the_halves_is_the_whole(single, tmp_path):
    first = _half(_copy(single[0], tmp_path, "first.db"), keep_first=True)
    other = _half(_copy(single[0], tmp_path, "other.db"), keep_first=False)
    merge_databases([first, other, _copy(single[0], tmp_path, "again.db")], tmp_path / "merged.db")  # overlap: same
    assert _content(tmp_path / "merged.db")[:4] == single[1][:4]


def test_ranks_on_one_machine_share_its_cores(monkeypatch):
    from autoloop.loops.codebook import worker_threads

    cores = len(os.sched_getaffinity(0))
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    assert worker_threads(1) == cores
    monkeypatch.setenv("LOCAL_WORLD_SIZE", str(cores))
    assert worker_threads(1) == 1 and worker_threads(2) == 1
