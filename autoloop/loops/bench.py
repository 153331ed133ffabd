"""Benchmark of the loop database: the whole pipeline vs SIFT extraction alone, same frames, same run.

    python scripts/bench.py loops [--root DATA] [--frames 2000] [--width 640 --height 480]

Without ``--root`` a synthetic 'loop' sequence is generated once into ``--cache`` and reused.
SIFT alone runs here with the pipeline's extractor and parallelism; the pipeline runs as users
run it, ``scripts/precompute_loops.py`` in a fresh interpreter (start-up included); the file cache
is warmed first so neither run pays for the disk. Other processes share the CPU, so the ratio
``pipeline_s / sift_only_s`` is the robust figure (the issue asks for <= 1.5).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path
from typing import Optional

__all__ = ["bench_loops", "add_arguments", "run"]


def _synthetic_root(cache: Path, frames: int, width: int, height: int, seed: int) -> Path:
    from autoloop.data.synthetic import SyntheticConfig, generate

    root = cache / f"loop_{frames}f_{width}x{height}_s{seed}"
    laps = max(2, frames // 400)
    generate(root, SyntheticConfig(frames=frames, width=width, height=height, seed=seed, path="loop",
                                   world="room", laps=laps))
    return root


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children (all threads)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _sift_only(sequences, cfg, workers: int) -> tuple[float, int]:
    """Load + SIFT every frame exactly as the pipeline does (same extractor, same parallelism)."""
    import collections

    from autoloop.loops.pipeline.extraction import FrameExtractor
    from autoloop.loops.features import single_threaded_math

    keypoints = 0
    t0 = time.perf_counter()
    with single_threaded_math():
        for seq in sequences:
            with FrameExtractor(seq, cfg.features, workers, keep_image=False, lowres_factor=None) as pool:
                pending = collections.deque()
                for frame in range(len(seq)):
                    pending.append(pool.submit(frame))
                    if len(pending) > 4 * workers:
                        keypoints += len(pending.popleft().result()[1])
                while pending:
                    keypoints += len(pending.popleft().result()[1])
    return time.perf_counter() - t0, keypoints


def _run_cli(root: Path, db_path: Path, config, workers: Optional[int]) -> None:
    """The pipeline as users run it: ``scripts/precompute_loops.py`` in a fresh interpreter."""
    import subprocess
    import sys

    from autoloop.config import REPO_ROOT

    script = REPO_ROOT / "scripts" / "precompute_loops.py"
    if not script.is_file():
        raise FileNotFoundError(f"{script} not found (the bench runs the command of a source checkout)")
    cmd = [sys.executable, str(script), "--root", str(root), "--out", str(db_path), "--no-progress"]
    if config is not None:
        cmd += ["--config", str(config)]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")


def bench_loops(root: Optional[str | Path] = None, *, frames: int = 2000, width: int = 640, height: int = 480,
                seed: int = 0, cache: str | Path = "/tmp/autoloop_bench_loops", config: Optional[str | Path] = None,
                workers: Optional[int] = None) -> dict:
    """Time SIFT alone and the whole loop pipeline on the same frames.

    Args:
        root: dataset root; None generates (once) a synthetic sequence of ``frames`` frames.
        frames, width, height, seed: the synthetic sequence.
        cache: where the synthetic sequence is kept.
        config: loop config YAML (default: built-in defaults = configs/loops.yaml).
        workers: worker processes of the pipeline run (default as the CLI).

    Returns:
        Times in seconds, their ratio, the pipeline's per-stage times, pairs and quality.
    """
    from autoloop.config import load_config
    from autoloop.loops.build import worker_threads
    from autoloop.loops.config import LoopConfig
    from autoloop.loops.store.database import LoopDatabase
    from autoloop.loops.pipeline.sources import LoopSequence, discover_sequences

    cfg = load_config(LoopConfig, config)
    t_gen = time.perf_counter()
    root = Path(root) if root is not None else _synthetic_root(Path(cache), frames, width, height, seed)
    t_gen = time.perf_counter() - t_gen
    sequences = [LoopSequence(name, path) for name, path in discover_sequences(root)]
    n_frames = sum(len(s) for s in sequences)
    for seq in sequences:  # warm the file cache for both runs
        for path in seq.image_paths + list(seq.depth_paths or []):
            path.read_bytes()
    n_workers = max(1, min(workers or worker_threads(1), len(sequences)))
    threads = worker_threads(n_workers)
    c0 = _cpu_seconds()
    sift_s, keypoints = _sift_only(sequences, cfg, worker_threads(1))  # all cores, like the pipeline
    sift_cpu = _cpu_seconds() - c0
    with tempfile.TemporaryDirectory() as tmp:
        db_path = Path(tmp) / "bench_loops.db"
        c0, t0 = _cpu_seconds(), time.perf_counter()
        _run_cli(root, db_path, config, workers)
        pipeline_s = time.perf_counter() - t0
        pipeline_cpu = _cpu_seconds() - c0
        with LoopDatabase.open(db_path) as db:
            summary = db.summary()
            codebook_s = float(db.meta.get("codebook_time_s", 0.0))
            stats = [r.stats for r in db.sequences() if r.stats]
    from autoloop.loops.store.report import aggregate_quality

    class _R:  # aggregate_quality reads records with .status and .stats
        def __init__(self, st):
            self.status, self.stats = "done", st

    quality = aggregate_quality([_R(s) for s in stats])
    timing = summary["timing_s"]
    per_query_ms = 1000.0 * timing.get("retrieval", 0.0) / max(1, n_frames)
    return {
        "root": str(root),
        "sequences": len(sequences),
        "frames": n_frames,
        "image_size": list(sequences[0].image_size),
        "workers": n_workers,
        "sift_threads": threads,
        "keypoints_per_frame": keypoints / max(1, n_frames),
        "sift_only_s": round(sift_s, 3),
        "pipeline_s": round(pipeline_s, 3),
        "ratio": round(pipeline_s / sift_s, 3),
        "sift_only_cpu_s": round(sift_cpu, 3),
        "pipeline_cpu_s": round(pipeline_cpu, 3),
        "cpu_ratio": round(pipeline_cpu / max(sift_cpu, 1e-9), 3),
        "pipeline_stage_s": {"codebook": round(codebook_s, 3), **{k: round(v, 3) for k, v in timing.items()}},
        "retrieval_ms_per_query": round(per_query_ms, 3),
        "pairs": summary["pairs"],
        "precision": quality["precision"],
        "recall": quality["recall"],
        "peak_rss_mb": round(max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                                 resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024, 1),
        "generate_s": round(t_gen, 1),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", default=None, help="dataset root (default: a generated synthetic sequence)")
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", default="/tmp/autoloop_bench_loops", help="where the synthetic sequence is kept")
    parser.add_argument("--config", default=None, help="loop config YAML")
    parser.add_argument("--workers", type=int, default=None)


def run(args: argparse.Namespace) -> dict:
    return bench_loops(args.root, frames=args.frames, width=args.width, height=args.height, seed=args.seed,
                       cache=args.cache, config=args.config, workers=args.workers)
