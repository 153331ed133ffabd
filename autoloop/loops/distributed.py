"""A loop-database build over ``torchrun`` processes (one or several machines): one command, one database.

    torchrun --nnodes 4 --nproc_per_node 8 --rdzv_backend c10d --rdzv_endpoint HOST:29500 \\
        scripts/precompute_loops.py --root DATA --out loops.db --distributed --workers 4

Rank 0 fits the codebook and calibration over the whole dataset into ``<out>.shards/codebook.db``
(or every rank takes ``--codebook FILE``); after a barrier, rank ``r`` of ``W`` builds shard
``r/W`` (``autoloop.loops.shards``) into ``<out>.shards/shard-r-of-W.db`` with its own worker
processes; after a second barrier rank 0 merges the shards into ``out`` and prints the report.
Every file is under ``out``'s folder, so with several machines it must be on a file system
they all see (as a cluster's home or scratch space is). Rerunning the same command resumes:
each shard keeps the sequences it finished, and a dead rank's shard is simply rerun.
The process group is gloo (CPU), used only for the barriers; its timeout (``timeout_hours``)
must cover the longest shard.
"""

from __future__ import annotations

import datetime
from dataclasses import replace
from pathlib import Path
from typing import Optional

from autoloop.loops.build import main as build_main, write_codebook
from autoloop.loops.config import LoopConfig
from autoloop.loops.shards import shard_file
from autoloop.loops.store.merge import merge_databases
from autoloop.utils.cli import torchrun_world

__all__ = ["build_distributed"]


def build_distributed(cfg: LoopConfig, root: str | Path, out: str | Path, *, workers: Optional[int] = None,
                      sequences: Optional[str] = None, skip_bad: bool = False, force: bool = False,
                      gt_filter: Optional[float] = None, progress: bool = False,
                      codebook: Optional[str | Path] = None, report: bool = True,
                      timeout_hours: float = 72.0) -> Optional[Path]:
    """Build the shard of this rank and (rank 0) merge all shards into ``out``; returns ``out`` on rank 0."""
    import torch.distributed as dist

    rank, world = torchrun_world("scripts/precompute_loops.py")
    out = Path(out)
    if gt_filter is not None:  # into the config once, so the codebook file and the shards agree on it
        cfg = replace(cfg, ground_truth=replace(cfg.ground_truth, filter_min_overlap=float(gt_filter)))
    dist.init_process_group("gloo", timeout=datetime.timedelta(hours=timeout_hours))
    try:
        shared = codebook
        if shared is None:
            shared = shard_file(out, 0, world).with_name("codebook.db")
            if rank == 0:
                write_codebook(cfg, root, shared, sequences=sequences, skip_bad=skip_bad, force=force)
        dist.barrier()
        build_main(cfg, root, shard_file(out, rank, world), workers=workers, sequences=sequences,
                   skip_bad=skip_bad, force=force, report=False, progress=progress,
                   shard=(rank, world), codebook=shared)
        dist.barrier()
        if rank != 0:
            return None
        merged = merge_databases([shard_file(out, r, world) for r in range(world)], out)
        if report:
            from autoloop.loops.store.report import print_report

            print_report(merged)
        return merged
    finally:
        dist.destroy_process_group()
