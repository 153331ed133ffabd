"""The evaluation over several processes or scheduler array tasks: (sequence, trial) units, then one gather.

The unit of work is one trial of one sequence. ``shard_units`` deals them round robin in the
order a single run takes them (sequences in order, trials 0..T-1), so shard ``k`` of ``n`` gets
units ``k, k + n, ...``. A trial keeps its seed wherever it runs (trial k is seeded
``seed + k``), and writes its trajectory and record into the sequence folder under ``out`` as a
single run would. The gather is a single run over the same folder: it resumes every finished
trial (same fingerprint) and writes ``results.md`` / ``.csv`` / ``.json`` exactly as one process
would have.

* ``eval.py ... --shard K/N`` runs shard K's units (no results files; a ``shards/`` manifest);
* ``torchrun ... eval.py ... --distributed``: every rank runs its shard into ``--out`` (one file
  system for all ranks), then rank 0 gathers;
* ``eval.py ... --merge DIR ...`` copies the trials of shard folders (array tasks that wrote to
  their own ``--out``) into ``--out`` and gathers, refusing folders made with another evaluation
  config or two different results for one trial.
"""

from __future__ import annotations

import datetime
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import yaml

from autoloop.config import to_dict
from autoloop.eval.config import EvalConfig
from autoloop.errors import AutoLoopError
from autoloop.eval.units import shard_units  # noqa: F401 - re-exported: the units are part of the shards API
from autoloop.utils.cli import torchrun_world

__all__ = ["EvalMergeError", "shard_units", "evaluate_distributed", "merge_shards", "SHARD_INDEPENDENT_KEYS"]

#: EvalConfig fields that may differ between the shards of one evaluation
SHARD_INDEPENDENT_KEYS = ("out", "shard", "resume", "progress", "plots")


class EvalMergeError(AutoLoopError, ValueError):
    """Shard folders that are not parts of one evaluation; the message names the folder and the difference."""


def evaluate_distributed(config: EvalConfig, timeout_hours: float = 72.0):
    """Under torchrun: rank r runs shard r/W into ``config.out``, then rank 0 gathers; rank 0 returns the results."""
    import torch.distributed as dist

    from autoloop.eval.runner import main

    rank, world = torchrun_world("scripts/eval.py")
    dist.init_process_group("gloo", timeout=datetime.timedelta(hours=timeout_hours))
    try:
        main(replace(config, shard=f"{rank}/{world}", plots=False))
        dist.barrier()
        return main(replace(config, shard=None, resume=True)) if rank == 0 else None
    finally:
        dist.destroy_process_group()


def _shard_config(folder: Path) -> dict:
    path = folder / "config.yaml"
    if not path.is_file():
        raise EvalMergeError(f"--merge {folder}: no config.yaml (not an eval.py output folder)")
    return yaml.safe_load(path.read_text())["eval"]


def _comparable(eval_section: dict) -> dict:
    return {k: v for k, v in eval_section.items() if k not in SHARD_INDEPENDENT_KEYS}


def merge_shards(config: EvalConfig, folders: Sequence[str | Path]):
    """Copy the trials of the shard ``folders`` into ``config.out`` and gather; returns the results."""
    from autoloop.eval.runner import main

    out = Path(config.out)
    # this command's config through the same YAML round trip as the shards' config.yaml
    mine = _comparable(yaml.safe_load(yaml.safe_dump(to_dict(config))))
    copies: dict[Path, Path] = {}
    for folder in map(Path, folders):
        theirs = _comparable(_shard_config(folder))
        differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        if differ:
            key = differ[0]
            raise EvalMergeError(f"--merge {folder}: made with another evaluation config: {key} = {theirs.get(key)!r}, "
                                 f"this command has {mine.get(key)!r}")
        for record in sorted(folder.glob("*/trial_*.json")):
            for source in (record, record.with_suffix(".tum")):
                if not source.is_file():
                    continue
                target = out / source.relative_to(folder)
                if target in copies and copies[target].read_bytes() != source.read_bytes():
                    raise EvalMergeError(f"{source.relative_to(folder)}: {copies[target].parents[1]} and {folder} "
                                         "hold different results for this trial")
                copies[target] = source
    for target, source in copies.items():
        if target.resolve() != source.resolve():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)
    return main(replace(config, shard=None, resume=True))
