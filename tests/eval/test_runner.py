"""eval.py end to end on generated TartanAir-layout data: failed sequences, NaN weights, resume, files written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from autoloop.testing import load_module
from autoloop.data.synthetic.config import SyntheticConfig
from autoloop.data.synthetic.writer import generate_sequence

REPO = Path(__file__).resolve().parents[2]
FAST = ["--set", "patches_per_frame=16", "--no-progress", "--trials", "2"]


def _eval_script():
    return load_module(REPO / "scripts" / "eval.py", "eval_script")


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Three 16-frame sequences: good, one with a truncated image, one with a malformed pose file."""
    base = tmp_path_factory.mktemp("tartan")
    cfg = SyntheticConfig(frames=16, width=160, height=128, world="room", path="loop", seed=7, speed=0.25)
    good = generate_sequence(base, cfg, 0)
    broken_image = base / "broken_image"
    shutil.copytree(good, broken_image)
    (broken_image / "image_left" / "000010_left.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    broken_gt = base / "broken_gt"
    shutil.copytree(good, broken_gt)
    lines = (broken_gt / "pose_left.txt").read_text().splitlines()
    lines[3] = "0.1 0.2 nonsense"
    (broken_gt / "pose_left.txt").write_text("\n".join(lines) + "\n")
    return base, good.name


def _run(argv, capsys):
    status = _eval_script().main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out + captured.err


def test_failed_sequences_are_reported_and_the_others_still_run(root, tmp_path, capsys):
    base, good = root
    out = tmp_path / "run"
    argv = ["--dataset", "tartanair", "--root", base, "--sequences", good, "broken_image", "broken_gt", "missing_seq",
            "--oracle", "--out", out] + FAST
    status, text = _run(argv, capsys)
    assert status == 1, text  # some sequence failed
    data = json.loads((out / "results.json").read_text())
    seqs = {s["name"]: s for s in data["sequences"]}
    assert seqs[good]["status"] == "ok" and seqs[good]["median_ate"] is not None
    assert [t["seed"] for t in seqs[good]["trials"]] == [1234, 1235]
    assert seqs["broken_image"]["status"] == "failed" and "000010_left.png" in seqs["broken_image"]["reason"]
    assert seqs["broken_gt"]["status"] == "failed" and "pose_left.txt" in seqs["broken_gt"]["reason"]
    assert seqs["missing_seq"]["status"] == "failed" and "missing_seq" in seqs["missing_seq"]["reason"]
    table = (out / "results.md").read_text()
    assert table.count("failed[") == 3 and "000010_left.png" in table
    for k in (0, 1):
        assert (out / good / f"trial_{k:02d}.tum").is_file() and (out / good / f"trial_{k:02d}.json").is_file()
    assert not (out / "broken_image" / "trial_00.tum").exists()  # nothing half-written for a failed trial
    assert (out / good / "top_view.png").is_file() and (out / "results.csv").is_file()
    assert (out / "config.yaml").is_file()

    # rerun: finished trials are resumed (same numbers, no VO), failed ones retried
    status2, text2 = _run(argv, capsys)
    assert status2 == 1
    assert text2.count("resumed") == 2
    again = {s["name"]: s for s in json.loads((out / "results.json").read_text())["sequences"]}
    assert again[good]["median_ate"] == seqs[good]["median_ate"]
    assert again["broken_image"]["status"] == "failed"

    # another VO configuration: the stored trials do not match it and run again
    status3, text3 = _run([a if a != "patches_per_frame=16" else "patches_per_frame=12" for a in argv], capsys)
    assert text3.count("files from another configuration") == 2 and "resumed" not in text3


def test_nan_weights_mark_the_sequence_failed(root, tmp_path, capsys):
    base, good = root
    from autoloop.model.dpvo_net import DPVONet

    weights = tmp_path / "nan.pth"
    state = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
             for k, v in DPVONet().state_dict().items()}
    torch.save(state, weights)
    out = tmp_path / "run"
    status, text = _run(["--dataset", "tartanair", "--root", base, "--sequences", good, "--weights", weights,
                         "--out", out, "--max-frames", "12"] + FAST, capsys)
    assert status == 1, text
    (seq,) = json.loads((out / "results.json").read_text())["sequences"]
    assert seq["status"] == "failed"
    # the VO either returns non-finite poses or (guarding its BA) poses that never move
    assert "non-finite" in seq["reason"] or "does not move" in seq["reason"], seq["reason"]
    assert "RANDOM" not in text


def test_random_weights_say_so(root, tmp_path, capsys):
    base, good = root
    out = tmp_path / "run"
    status, text = _run(["--dataset", "tartanair", "--root", base, "--sequences", good, "--out", out,
                         "--max-frames", "10", "--no-plots"] + FAST, capsys)
    data = json.loads((out / "results.json").read_text())
    assert data["random_weights"] is True
    assert text.count("RANDOM weights") >= 2  # before and after the run
    assert "RANDOM WEIGHTS" in (out / "results.md").read_text()
    assert status in (0, 1)  # random weights may or may not give a scorable trajectory
    (seq,) = data["sequences"]
    if seq["status"] == "ok":
        assert np.isfinite(seq["median_ate"])
