"""Frames per second of the synthetic renderer (``python scripts/bench.py synthetic``).

Measures, for each world type: the planning time (path, world, textures), rendering alone, and
rendering plus writing (PNG + NPY, the way :func:`generate_sequence` does it), as wall-clock and
as CPU time of this process. The machine is shared, so the load average is reported too: wall
figures under load understate what an idle machine does.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from autoloop.data.synthetic.config import SyntheticConfig
from autoloop.data.synthetic.writer import plan_scene, write_scene

__all__ = ["add_arguments", "run", "benchmark"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=60, help="frames per world (default 60)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--worlds", default="room,street", help="comma-separated world types")
    parser.add_argument("--path", default="loop", help="path type")
    parser.add_argument("--seed", type=int, default=0)


def benchmark(frames: int = 60, width: int = 640, height: int = 480, world: str = "room", path: str = "loop",
              seed: int = 0) -> dict:
    """Time one world; returns a dict of figures (seconds and frames per second)."""
    cfg = SyntheticConfig(frames=frames, width=width, height=height, world=world, path=path, seed=seed)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    scene = plan_scene(cfg, 0)
    t1, c1 = time.perf_counter(), time.process_time()
    renderer = scene.renderer()
    for pose in scene.camera_to_world:
        renderer.render(pose)
    t2, c2 = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        write_scene(scene, Path(tmp) / "seq", cfg.png_compression)
        t3, c3 = time.perf_counter(), time.process_time()
        megabytes = sum(f.stat().st_size for f in (Path(tmp) / "seq").rglob("*") if f.is_file()) / 1e6
    return {
        "world": world, "path": path, "frames": frames, "size": f"{width}x{height}",
        "boxes": scene.world.num_boxes, "cylinders": scene.world.num_cylinders, "tiles": len(scene.faces),
        "texels": scene.atlas.texels,
        "plan_s": round(t1 - t0, 3),
        "render_fps": round(frames / (t2 - t1), 2),
        "render_fps_cpu": round(frames / max(c2 - c1, 1e-9), 2),
        "write_fps": round(frames / (t3 - t2), 2),
        "write_cpu_ms_per_frame": round(1000 * (c3 - c2) / frames, 1),
        "megabytes_written": round(megabytes, 1),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "cpus": os.cpu_count(),
    }


def run(args: argparse.Namespace) -> dict:
    """``scripts/bench.py synthetic`` entry point."""
    results = [benchmark(args.frames, args.width, args.height, w.strip(), args.path, args.seed)
               for w in args.worlds.split(",") if w.strip()]
    return {"benchmark": "synthetic", "results": results,
            "write_fps_min": float(np.min([r["write_fps"] for r in results])) if results else None}
