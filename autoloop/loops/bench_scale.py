"""Benchmark of the loop database in parts: frames per second per process at 1 and P processes, and the merge.

    python scripts/bench.py loops-scale [--root DATA] [--sequences 4 --frames 150] [--processes 2] [--merge-pairs 100000]

The build runs as users run it: ``precompute_loops.py`` in a fresh interpreter, once as one
process with one worker, once under ``torchrun --nproc_per_node P ... --distributed`` (one worker
per rank); both wall times include start-up, the codebook fit (rank 0 alone) and, for the
torchrun build, the merge. The merge alone is timed on two generated databases holding
``--merge-pairs`` pairs between them. Without ``--root``, ``--sequences`` synthetic sequences are
generated once into ``--cache`` (640x480 by default: TartanAir's size, which the projection uses).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["add_arguments", "run", "time_merge"]


def _dataset(cache: Path, sequences: int, frames: int, width: int, height: int) -> Path:
    from autoloop.data.synthetic import SyntheticConfig, generate

    root = cache / f"scale_{sequences}x{frames}f_{width}x{height}"
    for k in range(sequences):
        generate(root / f"s{k}", SyntheticConfig(frames=frames, width=width, height=height, seed=40 + k,
                                                 world=("room", "street")[k % 2], path="loop", laps=2))
    return root


def _build(root: Path, out: Path, processes: int, extra: list[str]) -> float:
    from autoloop.config import REPO_ROOT

    script = str(REPO_ROOT / "scripts" / "precompute_loops.py")
    args = ["--root", str(root), "--out", str(out), "--workers", "1", "--no-progress", *extra]
    if processes == 1:
        cmd = [sys.executable, script, *args]
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(processes), "--master_port",
               str(29700 + os.getpid() % 200), script, *args, "--distributed"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if done.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return time.perf_counter() - t0


def _fake_database(path: Path, sequences: list[str], pairs_each: int, rng: np.random.Generator) -> None:
    from autoloop.loops.store.database import LoopDatabase
    from autoloop.loops.store.records import LoopPair, SequenceRecord

    meta = {"config": "{}", "config_fingerprint": "bench", "algorithm_version": "2", "autoloop_version": "bench",
            "descriptor": "vlad-sift", "root": "/bench"}
    with LoopDatabase.create(path, meta) as db:
        db.store_codebook({"centres": np.zeros((32, 128), np.float32)})
        for name in sequences:
            i = rng.integers(0, 3900, size=pairs_each)  # distinct (i, j), i < j
            j = i + 1 + np.arange(pairs_each) % 100
            pose = np.array([0, 0, 1, 0, 0, 0, 1.0])
            pairs = [LoopPair(name, int(a), int(b), 0.9, 50, 0.8, 60, pose, pose, 0.7, 0.6)
                     for a, b in sorted(set(zip(i.tolist(), j.tolist())))]
            db.write_sequence(SequenceRecord(name, name, "done", num_frames=4000, num_pairs=len(pairs)), pairs)


def time_merge(pairs: int, sequences: int = 20, seed: int = 0) -> dict:
    """Seconds to merge two databases with ``pairs`` pairs between them (``sequences`` sequences)."""
    from autoloop.loops.store.database import LoopDatabase
    from autoloop.loops.store.merge import merge_databases

    rng = np.random.default_rng(seed)
    names = [f"seq{k:03d}" for k in range(sequences)]
    with tempfile.TemporaryDirectory() as tmp:
        a, b, out = Path(tmp) / "a.db", Path(tmp) / "b.db", Path(tmp) / "merged.db"
        each = pairs // sequences
        _fake_database(a, names[: sequences // 2], each, rng)
        _fake_database(b, names[sequences // 2:], each, rng)
        t0 = time.perf_counter()
        merge_databases([a, b], out)
        seconds = time.perf_counter() - t0
        with LoopDatabase.open(out) as db:
            merged = len(db)
    return {"pairs": merged, "sequences": sequences, "merge_s": round(seconds, 3)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", default=None, help="dataset root (default: generated sequences)")
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--processes", type=int, default=2, help="torchrun processes of the parallel build")
    parser.add_argument("--merge-pairs", type=int, default=100_000)
    parser.add_argument("--cache", default="/tmp/autoloop_bench_loops", help="where generated sequences are kept")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def run(args: argparse.Namespace) -> dict:
    from autoloop.loops.pipeline.sources import discover_sequences
    from autoloop.loops.shards import frame_count

    root = Path(args.root) if args.root else _dataset(Path(args.cache), args.sequences, args.frames, args.width,
                                                       args.height)
    frames = sum(frame_count(folder) for _, folder in discover_sequences(root))
    extra = [a for o in args.overrides for a in ("--set", o)]
    with tempfile.TemporaryDirectory() as tmp:
        one = _build(root, Path(tmp) / "one.db", 1, extra)
        many = _build(root, Path(tmp) / "many.db", args.processes, extra)
    return {
        "benchmark": "loops-scale",
        "root": str(root),
        "frames": frames,
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "one_process_s": round(one, 2),
        "one_process_frames_per_s": round(frames / one, 3),
        f"{args.processes}_processes_s": round(many, 2),
        f"{args.processes}_processes_frames_per_s_per_process": round(frames / many / args.processes, 3),
        "speed_up": round(one / many, 3),
        "merge": time_merge(args.merge_pairs),
    }
