"""What a run reports, one record per step (rank 0 only).

* ``RUN_DIR/metrics.jsonl``: one JSON object per step (see :data:`RECORD_KEYS`), flushed and
  fsynced as it is written; non-finite numbers are written as ``null``. On resume the lines
  of steps at or after the resumed step (written after the last checkpoint by the run that
  stopped) are dropped first, so the file always equals an uninterrupted run's.
* ``RUN_DIR/tensorboard/``: the same numbers as TensorBoard scalars (``purge_step`` on
  resume drops the stale events).
* a tqdm bar with the current losses, ``w_loop`` and the ETA.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

from autoloop.utils.io import atomic_write_text

__all__ = ["RECORD_KEYS", "TENSORBOARD_TAGS", "MetricsLog", "read_jsonl", "read_metrics"]

#: keys of every metrics.jsonl record. ``loss``, ``flow``, ``pose``: means over the step's clips
#: (all ranks); ``loop``: mean over the clips whose loop loss was computed (``loop_clips``; 0
#: when none, and during the structure-only warm-up); ``w_loop``: the weight applied in this
#: step, ``next_w_loop``: the one for the next; ``lr``: the learning rate of this step;
#: ``grad_norm``: before clipping; ``loop_pairs_per_clip``: what the clips held; the agent keys
#: (``action`` .. ``q_value``) are null on steps the agent did not act (``agent_stepped`` 0).
RECORD_KEYS = (
    "step", "loss", "flow", "pose", "loop", "w_loop", "next_w_loop", "lr", "grad_norm", "skipped",
    "skipped_total", "structure_only", "clips", "loop_clips", "loop_pairs_per_clip", "agent_stepped",
    "action", "noise", "reward", "critic_loss", "q_value",
    # per-term gradient diagnostics (autoloop.train.diagnostics), null except every diagnostics.every steps
    "grad_flow", "grad_pose", "grad_loop", "grad_total", "grad_cos_flow_total", "grad_cos_pose_total",
    "grad_cos_loop_total", "loop_grad_share", "grad_sum_residual",
    # the validation after this step (validation.every; the weights after step + 1 steps), else null
    "val_ate_mean", "val_ate_relative_mean",
    "step_time",
)

#: record key -> TensorBoard tag
TENSORBOARD_TAGS = {
    "loss": "loss/total", "flow": "loss/flow", "pose": "loss/pose", "loop": "loss/loop",
    "w_loop": "curriculum/w_loop", "action": "curriculum/action", "noise": "curriculum/noise",
    "reward": "curriculum/reward", "critic_loss": "curriculum/critic_loss", "q_value": "curriculum/q_value",
    "lr": "optim/lr", "grad_norm": "optim/grad_norm", "skipped_total": "optim/skipped_steps",
    "loop_pairs_per_clip": "data/loop_pairs_per_clip", "loop_clips": "data/loop_clips",
    "step_time": "time/step_s",
    "grad_flow": "grad/flow", "grad_pose": "grad/pose", "grad_loop": "grad/loop", "grad_total": "grad/total",
    "grad_cos_loop_total": "grad/cos_loop_total", "grad_cos_flow_total": "grad/cos_flow_total",
    "grad_cos_pose_total": "grad/cos_pose_total", "loop_grad_share": "grad/loop_share",
    "grad_sum_residual": "grad/sum_residual",
}


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def read_jsonl(path: str | Path) -> list[dict]:
    """The JSON records of a ``.jsonl`` file, one per line (a torn last line, from a kill, is ignored)."""
    records = []
    for line in Path(path).read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def read_metrics(run_dir: str | Path) -> list[dict]:
    """The records of ``RUN_DIR/metrics.jsonl``."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics (is {run_dir} a fine-tuning run folder?)")
    return read_jsonl(path)


class MetricsLog:
    """Writer of the per-step records (a no-op object on ranks other than 0).

    Args:
        run_dir: the run folder.
        start_step: first step this process will log (the resumed step, or 0).
        total_steps: steps of the run (the bar's length).
        enabled: False on ranks other than 0.
        tensorboard, progress: write TensorBoard events / show the bar.
    """

    def __init__(self, run_dir: Path, start_step: int, total_steps: int, enabled: bool = True,
                 tensorboard: bool = True, progress: bool = True) -> None:
        self.enabled = enabled
        self._file = self._writer = self._bar = None
        if not enabled:
            return
        run_dir = Path(run_dir)
        path = run_dir / "metrics.jsonl"
        if path.exists():
            kept = [r for r in read_metrics(run_dir) if r.get("step", -1) < start_step]
            atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in kept))
        self._file = open(path, "a")
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(run_dir / "tensorboard"), purge_step=start_step if start_step else None)
        if progress:
            from tqdm import tqdm

            self._bar = tqdm(total=total_steps, initial=start_step, desc="fine-tuning", unit="step", dynamic_ncols=True)

    def write(self, record: Mapping[str, Any]) -> None:
        if not self.enabled:
            return
        line = json.dumps({k: _plain(v) for k, v in record.items()})
        self._file.write(line + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        step = int(record["step"])
        if self._writer is not None:
            for key, tag in TENSORBOARD_TAGS.items():
                value = record.get(key)
                if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                    self._writer.add_scalar(tag, value, step)
        if self._bar is not None:
            self._bar.set_postfix(loss=f"{record['loss']:.3g}", flow=f"{record['flow']:.3g}",
                                  pose=f"{record['pose']:.3g}", loop=f"{record['loop']:.3g}",
                                  w=f"{record['w_loop']:.3f}", refresh=False)
            self._bar.update(1)

    @property
    def writer(self):
        """The TensorBoard ``SummaryWriter`` (None without TensorBoard or on other ranks)."""
        return self._writer

    def message(self, text: str) -> None:
        """A line printed above the bar."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(text)
        else:
            print(text, flush=True)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self._writer is not None:
            self._writer.close()
        if self._bar is not None:
            self._bar.close()
        self._file = self._writer = self._bar = None

