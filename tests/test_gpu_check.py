"""scripts/gpu_check.sh in its dry mode (the GPU stages skipped): what runs on every machine runs,
every stage is in report.md, and the CPU-against-CPU kernel parity is exact."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STAGES = ["deps", "build", "backend", "pytest-cuda", "pytest-train", "parity", "vo-precision",
          "finetune-cuda", "torchrun-nccl"]
GPU_STAGES = {"build", "pytest-cuda", "pytest-train", "vo-precision", "finetune-cuda", "torchrun-nccl"}


def test_dry_run_reports_every_stage(tmp_path):
    env = dict(os.environ, PYTHON=sys.executable, OMP_NUM_THREADS="1")
    result = subprocess.run(["bash", str(REPO / "scripts" / "gpu_check.sh"), "--dry", str(tmp_path / "out")],
                            cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    rows = [line.split("\t") for line in (tmp_path / "out" / "stages.tsv").read_text().splitlines()]
    assert [r[0] for r in rows] == STAGES
    for name, status, seconds in rows:
        assert status == ("skipped (dry)" if name in GPU_STAGES else "passed"), (name, status)
        assert float(seconds) >= 0
    report = (tmp_path / "out" / "report.md").read_text()
    assert all(f"| {name} |" in report for name in STAGES)
    parity = json.loads((tmp_path / "out" / "parity.json").read_text())
    assert parity["ok"] and set(parity["ops"]) >= {"corr", "patchify_gmap", "ba", "soft_agg", "instance_norm"}
    assert all(entry["worst_rel"] == 0.0 for entry in parity["ops"].values())  # the same kernel twice


def test_usage_error_exits_2(tmp_path):
    result = subprocess.run(["bash", str(REPO / "scripts" / "gpu_check.sh")], cwd=REPO, capture_output=True,
                            text=True, timeout=30)
    assert result.returncode == 2 and "usage" in result.stderr
