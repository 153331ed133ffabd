"""Helpers of the trainer tests: the finetune command line, the data builder (see conftest.py).

Two 100-frame 160x120 sequences with revisits (a room lap, a street back-and-forth) and the
database ``scripts/precompute_loops.py`` would build (tiny-scene overrides as in
tests/loops); ``TEST_SETS`` shrinks ``configs/finetune_tiny.yaml`` further (8 frames, 6
patches, 4 iterations) so one step takes about a second here.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TINY_CONFIG = REPO / "configs" / "finetune_tiny.yaml"

#: overrides of configs/finetune_tiny.yaml used by every test run
TEST_SETS = ["sampling.num_frames=8", "model.patches_per_image=6", "model.iterations=4",
             "logging.progress=false"]


def finetune_command(data, out, *extra, steps=2, sets=()):
    """The ``scripts/finetune.py`` command line for a test run on ``data``."""
    args = [sys.executable, str(REPO / "scripts" / "finetune.py"), "--config", str(TINY_CONFIG),
            "--data-root", str(data["root"]), "--out", str(out), "--steps", str(steps)]
    if data.get("db") is not None:  # None: a run without a loop database
        args += ["--loops", str(data["db"])]
    for item in [*TEST_SETS, *sets]:
        args += ["--set", item]
    return args + list(extra)


def run_env() -> dict:
    """Environment of test subprocesses: one intra-op thread each (2 cores, several processes)."""
    env = dict(os.environ)
    env.update({"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE", "PYTHONPATH": str(REPO)})
    return env


def run_finetune(data, out, *extra, steps=2, sets=(), check=True, timeout=300):
    result = subprocess.run(finetune_command(data, out, *extra, steps=steps, sets=sets), cwd=REPO,
                            env=run_env(), capture_output=True, text=True, timeout=timeout)
    if check and result.returncode != 0:
        raise AssertionError(f"finetune failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


def _build_database(root: Path, db: Path) -> None:
    code = ("from autoloop.config import load_config\n"
            "from autoloop.loops.config import LoopConfig\n"
            "from autoloop.loops.build import main\n"
            "if __name__ == '__main__':\n"
            f"    cfg = load_config(LoopConfig, {str(REPO / 'configs' / 'loops.yaml')!r},"
            " ['retrieval.min_frame_gap=20', 'descriptor.codebook_frames=16'])\n"
            f"    main(cfg, {str(root)!r}, {str(db)!r}, workers=1, report=False, progress=False)\n")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, env=run_env(), check=True, capture_output=True, timeout=600)


