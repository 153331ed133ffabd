"""eval.py in parts: two torchrun ranks, and --shard K/N + --merge, write the results of one process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from autoloop.data.synthetic.config import SyntheticConfig
from autoloop.data.synthetic.writer import generate_sequence
from autoloop.eval.shards import EvalMergeError, shard_units
from autoloop.testing import load_module

REPO = Path(__file__).resolve().parents[2]
TIMING = ("vo_seconds", "fps", "fps_mean", "fps_median", "seconds")


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    base = tmp_path_factory.mktemp("tartan_shards")
    for k in range(2):
        generate_sequence(base, SyntheticConfig(frames=16, width=160, height=128, world="room", path="loop",
                                                seed=30 + k, speed=0.25), k)
    return base


def _argv(root, out, *extra):
    return ["--dataset", "tartanair", "--root", str(root), "--oracle", "--trials", "3", "--no-progress",
            "--no-plots", "--set", "patches_per_frame=16", "--out", str(out), *map(str, extra)]


def _main(argv):
    return load_module(REPO / "scripts" / "eval.py", "eval_script").main(argv)


def _results(out: Path):
    """results.json without what depends on the clock or the folder."""
    def clean(value):
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items() if k not in TIMING and "fps" not in k}
        if isinstance(value, list):
            return [clean(v) for v in value]
        return value

    data = clean(json.loads((out / "results.json").read_text()))
    data.pop("config", None)
    return data


@pytest.fixture(scope="module")
def single(root, tmp_path_factory):
    out = tmp_path_factory.mktemp("single")
    assert _main(_argv(root, out)) == 0
    results = _results(out)
    assert [s["status"] for s in results["sequences"]] == ["ok", "ok"]
    assert all(t["ate"] is not None for s in results["sequences"] for t in s["trials"])
    return results


def test_units_are_dealt_round_robin_and_keep_their_trial_index():
    units = [shard_units(["a", "b"], 3, k, 4) for k in range(4)]
    assert units == [{"a": [0], "b": [1]}, {"a": [1], "b": [2]}, {"a": [2]}, {"b": [0]}]


def test_two_torchrun_ranks_write_the_results_of_one_process(root, single, tmp_path):
    out = tmp_path / "dist"
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                           str(29300 + os.getpid() % 300), str(REPO / "scripts" / "eval.py"),
                           *_argv(root, out, "--distributed")], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert _results(out) == single
    assert [t["seed"] for t in _results(out)["sequences"][0]["trials"]] == [1234, 1235, 1236]


def test_shards_then_merge_write_the_results_of_one_process(root, single, tmp_path):
    parts = [tmp_path / f"part{k}" for k in range(2)]
    for k, part in enumerate(parts):
        assert _main(_argv(root, part, "--shard", f"{k}/2")) == 0
        assert not (part / "results.md").exists() and (part / "shards" / f"shard-{k:04d}-of-0002.json").is_file()
    assert _main(_argv(root, tmp_path / "merged", "--merge", *parts)) == 0
    assert _results(tmp_path / "merged") == single


def test_a_merge_of_another_evaluation_is_refused(root, tmp_path):
    part = tmp_path / "part"
    assert _main(_argv(root, part, "--shard", "0/2", "--max-frames", "12")) == 0
    with pytest.raises(EvalMergeError, match="max_frames"):
        from autoloop.eval.config import EvalConfig
        from autoloop.eval.shards import merge_shards

        merge_shards(EvalConfig(dataset="tartanair", root=root, out=tmp_path / "m", trials=3, oracle=True,
                                vo_overrides=["patches_per_frame=16"], plots=False, progress=False), [part])
    assert _main(_argv(root, tmp_path / "m2", "--merge", part)) == 2  # the CLI: one error line, status 2
