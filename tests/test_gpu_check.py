"""scripts/gpu_check.sh and scripts/gpu_pretrain.sh in their dry modes (GPU-only stages skipped,
tiny sizes on the CPU): what runs on every machine runs, every stage is reported, and what a
device call would bring back (at most 8 plain files in OUT_DIR, no folders) is all there."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[1]
STAGES = ["deps", "build", "backend", "pytest-cuda", "pytest-train", "parity", "vo-precision",
          "finetune-cuda", "torchrun-nccl"]
GPU_STAGES = {"build", "pytest-cuda", "pytest-train", "vo-precision", "finetune-cuda", "torchrun-nccl"}
PRETRAIN_STAGES = ["deps", "data", "build", "probe", "train", "heldout", "baseline"]


def _run(script: str, *args, tmp_path: Path, timeout: int = 300, **env_vars: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHON=sys.executable, OMP_NUM_THREADS="1", AUTOLOOP_GPU_WORK=str(tmp_path / "work"),
               **env_vars)
    return subprocess.run(["bash", str(REPO / "scripts" / script), *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _stages(out: Path) -> list[list[str]]:
    return [line.split("\t") for line in (out / "stages.tsv").read_text().splitlines()]


def _comes_back_whole(out: Path, names: set[str]) -> None:
    """What a device call returns: at most 8 files, plain, directly in OUT_DIR."""
    entries = sorted(p.name for p in out.iterdir())
    assert set(entries) == names and len(entries) <= 8, entries
    assert all((out / name).is_file() for name in entries)


def test_dry_run_reports_every_stage(tmp_path):
    out = tmp_path / "out"
    result = _run("gpu_check.sh", "--dry", out, tmp_path=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    rows = _stages(out)
    assert [r[0] for r in rows] == STAGES
    for name, status, seconds in rows:
        assert status == ("skipped (dry)" if name in GPU_STAGES else "passed"), (name, status)
        assert float(seconds) >= 0
    report = (out / "report.md").read_text()
    assert all(f"| {name} |" in report for name in STAGES)
    parity = json.loads((out / "parity.json").read_text())
    assert parity["ok"] and set(parity["ops"]) >= {"corr", "patchify_gmap", "ba", "soft_agg", "instance_norm"}
    assert all(entry["worst_rel"] == 0.0 for entry in parity["ops"].values())  # the same kernel twice
    _comes_back_whole(out, {"report.md", "stages.tsv", "parity.json", "logs.tar.gz"})
    with tarfile.open(out / "logs.tar.gz") as logs:
        assert {Path(m).name for m in logs.getnames() if m.endswith(".log")} == {
            f"{name}.log" for name in STAGES if name not in GPU_STAGES}


def test_usage_error_exits_2(tmp_path):
    result = subprocess.run(["bash", str(REPO / "scripts" / "gpu_check.sh")], cwd=REPO, capture_output=True,
                            text=True, timeout=30)
    assert result.returncode == 2 and "usage" in result.stderr


@pytest.mark.parametrize("start", ["weights", "scratch"])
def test_pretrain_dry_run_trains_evaluates_and_returns_five_files(tmp_path, start):
    """The GPU pretraining call, tiny and on the CPU: it generates both scene sets, probes the
    step time, trains from the given weights (or stage 1 from random weights, then stage 2 from
    stage 1's model), scores the result and the baseline on the held-out scenes, and leaves the
    trained weights (loadable with strict keys) in OUT_DIR. From weights it also takes PATCHES,
    the training clips' patches per frame, over the dry run's own 4, and IMAGE_SCALE, their resize."""
    from autoloop.model.checkpoint import load_model
    from autoloop.model.network import AutoLoopNet

    torch.manual_seed(0)
    reference = AutoLoopNet()  # the start weights, or a random draw that training must leave
    weights = tmp_path / "start.pth"
    torch.save(reference.state_dict(), weights)
    out = tmp_path / "out"
    patches = {"PATCHES": "6", "IMAGE_SCALE": "2"} if start == "weights" else {}
    result = _run("gpu_pretrain.sh", "--dry", out, weights if start == "weights" else "scratch", 1, tmp_path=tmp_path,
                  **patches)
    assert result.returncode == 0, result.stdout + result.stderr
    rows = _stages(out)
    assert [r[0] for r in rows] == PRETRAIN_STAGES
    assert all(status == ("skipped (dry)" if name == "build" else "passed") for name, status, _ in rows), rows
    _comes_back_whole(out, {"model.pth", "report.md", "run.tar.gz", "stages.tsv", "logs.tar.gz"})
    trained = load_model(out / "model.pth", model=AutoLoopNet())  # strict keys
    changed = [k for k, v in trained.state_dict().items() if not torch.equal(v, reference.state_dict()[k])]
    assert changed, "training left every weight as it was"
    runs = ["run"] + (["run_stage1"] if start == "scratch" else [])
    with tarfile.open(out / "run.tar.gz") as run:
        assert set(run.getnames()) == {f"{r}/{f}" for r in runs for f in ("metrics.jsonl", "config.yaml")} | {
            "heldout/results.json", "baseline/results.json"}
        metrics = {r: [json.loads(line) for line in run.extractfile(f"{r}/metrics.jsonl").read().splitlines()]
                   for r in runs}
        configs = {r: yaml.safe_load(run.extractfile(f"{r}/config.yaml")) for r in runs}
    assert len(metrics["run"]) == 2 and all(r["pose"] > 0 for r in metrics["run"])
    report = (out / "report.md").read_text()
    assert "Probe, stage2: median" in report and "| room_loop_000 |" in report
    assert configs["run"]["model"]["patches_per_image"] == (6 if start == "weights" else 4)
    patches_line = "6" if start == "weights" else "each config's own"
    assert f"Patches per frame in training: {patches_line}." in report
    assert configs["run"]["image_scale"] == (2.0 if start == "weights" else 1.0)
    assert f"Training clips resized by: {2 if start == 'weights' else 1} " in report
    if start == "scratch":
        # stage 1 from random weights with one structure-only step, stage 2 from stage 1's model
        assert "Probe, stage1: median" in report and "Run, stage 1: 2 steps" in report
        assert configs["run_stage1"]["weights"] == "scratch"
        assert configs["run_stage1"]["model"]["structure_only_steps"] == 1
        assert configs["run"]["weights"].endswith("run_stage1/model.pth")
        # poses held at the truth (no pose loss) in the warm-up step, then free
        assert [(r["structure_only"], r["pose"] > 0) for r in metrics["run_stage1"]] == [(1, False), (0, True)]


def test_pretrain_refuses_missing_weights_and_bad_minutes(tmp_path):
    missing = _run("gpu_pretrain.sh", tmp_path / "out", tmp_path / "none.pth", 5, tmp_path=tmp_path, timeout=30)
    assert missing.returncode == 2 and "none.pth: no such weights file (or 'scratch'" in missing.stderr
    weights = tmp_path / "w.pth"
    weights.write_bytes(b"")
    bad = _run("gpu_pretrain.sh", tmp_path / "out", weights, "soon", tmp_path=tmp_path, timeout=30)
    assert bad.returncode == 2 and "MINUTES must be a positive number" in bad.stderr
    patches = _run("gpu_pretrain.sh", tmp_path / "out", weights, 5, tmp_path=tmp_path, timeout=30, PATCHES="4.5")
    assert patches.returncode == 2 and "PATCHES must be a positive whole number" in patches.stderr
    scale = _run("gpu_pretrain.sh", tmp_path / "out", weights, 5, tmp_path=tmp_path, timeout=30, IMAGE_SCALE="big")
    assert scale.returncode == 2 and "IMAGE_SCALE must be a positive number" in scale.stderr
    env = dict(os.environ, STAGE1_SHARE="1")
    share = subprocess.run(["bash", str(REPO / "scripts" / "gpu_pretrain.sh"), str(tmp_path / "out"), "scratch", "5"],
                           cwd=REPO, env=env, capture_output=True, text=True, timeout=30)
    assert share.returncode == 2 and "STAGE1_SHARE must be a number strictly between 0 and 1" in share.stderr
