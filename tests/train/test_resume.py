"""Exact resume: a run killed with SIGKILL and resumed reproduces the uninterrupted run's records."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from tests.train._helpers import REPO, finetune_command, run_env, run_finetune

STEPS = 5
SETS = ["checkpoint.every=2", "checkpoint.keep=2", "model.structure_only_steps=0"]


def _records(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _without_timing(records):
    return [{k: v for k, v in r.items() if k != "step_time"} for r in records]


@pytest.fixture(scope="module")
def reference_run(train_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("resume_reference") / "run"
    run_finetune(train_data, out, steps=STEPS, sets=SETS)
    return out


def test_sigkill_then_resume_reproduces_the_uninterrupted_run(train_data, reference_run, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(finetune_command(train_data, out, steps=STEPS, sets=SETS), cwd=REPO, env=run_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = out / "metrics.jsonl"
    deadline = time.monotonic() + 240
    # kill after step 2 was logged (a checkpoint after step 2 exists, step 3 or 4 is running)
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = len(_records(out))
    assert killed_at < STEPS

    result = run_finetune(train_data, out, "--resume", steps=STEPS, sets=SETS)
    assert "resumed from" in result.stdout
    resumed, reference = _records(out), _records(reference_run)
    assert [r["step"] for r in resumed] == list(range(STEPS))
    # same losses, weights, learning rates and agent outputs, bit for bit (JSON keeps the float repr)
    assert _without_timing(resumed) == _without_timing(reference)
    assert any(r["agent_stepped"] for r in resumed[2:])  # the agent acted after the resume point


def test_resume_with_changed_config_is_refused(train_data, reference_run, tmp_path):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(reference_run, run)
    result = run_finetune(train_data, run, "--resume", steps=STEPS + 1, sets=[*SETS, "optimizer.lr=1e-4"], check=False)
    assert result.returncode == 2
    assert "optimizer.lr: checkpoint 8e-05, now 0.0001" in result.stderr and "steps: checkpoint 5, now 6" in result.stderr
    # --force resumes anyway (one more step)
    result = run_finetune(train_data, run, "--resume", "--force", steps=STEPS + 1,
                          sets=[*SETS, "optimizer.lr=1e-4"], check=False)
    assert result.returncode == 0, result.stderr
    assert [r["step"] for r in _records(run)] == list(range(STEPS + 1))


def test_resume_with_changed_database_is_refused(train_data, reference_run, tmp_path):
    import shutil
    import sqlite3

    run, db = tmp_path / "copy", tmp_path / "loops.db"
    shutil.copytree(reference_run, run)
    shutil.copy(train_data["db"], db)
    with sqlite3.connect(db) as conn:  # one pair less: another database
        conn.execute("DELETE FROM pairs WHERE rowid = (SELECT MIN(rowid) FROM pairs)")
    data = {"root": train_data["root"], "db": db}
    result = run_finetune(data, run, "--resume", steps=STEPS, sets=SETS, check=False)
    assert result.returncode == 2
    assert "data: the loop database or the sequences changed" in result.stderr


def test_a_key_added_after_the_checkpoint_counts_as_its_default():
    """A run written before a config key existed resumes when the key keeps its default, and is
    refused, naming the key, when the key is set to something else."""
    from autoloop.config import to_dict
    from autoloop.train.checkpoints import config_differences
    from autoloop.train.config import TrainConfig

    current = to_dict(TrainConfig())
    saved = to_dict(TrainConfig())
    del saved["loss"]["loop_iterations"]  # written by an older version
    assert config_differences(saved, current, defaults=current) == []
    current["loss"]["loop_iterations"] = "all"
    assert config_differences(saved, current, defaults=to_dict(TrainConfig())) == [
        "loss.loop_iterations: checkpoint '<absent>', now 'all'"]
