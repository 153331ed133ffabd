"""When a run validates, what it keeps of each validation, and the best weights.

The trainer does not know how to validate (that is the evaluation floor's job,
``autoloop.eval.Validator``); it calls a ``validator(step, state_dict) -> record`` at
``validation.every`` steps and after the last one, and this module:

* keeps the global random state untouched around the call (the VO draws from its own seeded
  generators, but a validation must not shift the training stream by one number);
* appends the record to ``RUN_DIR/validation.jsonl`` and writes TensorBoard ``val/*`` scalars.
  On resume at step S the lines of steps after S are dropped first (written by the stopped run
  after its last checkpoint). The line of step S itself is kept: a record's step counts the
  steps taken, and the validation after step S ran before checkpoint S was written, so it
  belongs to the resumed weights, which are not validated again (``metrics.jsonl`` counts from
  0, hence its ``>= S``);
* keeps ``RUN_DIR/best.pth`` (a plain DPVO state dict, like ``model.pth``) and
  ``best.json`` for the lowest score so far: the mean relative ATE when every sequence has
  one, else the mean ATE.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

from autoloop.train.checkpoints import capture_rng, restore_rng
from autoloop.utils.io import atomic_torch_save, atomic_write_text

__all__ = ["ValidationLog", "Validate", "score_of"]

#: ``validator(step, state_dict) -> record`` (``autoloop.eval.Validator``)
Validate = Callable[[int, Mapping[str, Any]], dict]


def score_of(record: Mapping[str, Any]) -> Optional[float]:
    """The number a validation is ranked by (lower is better), or None when it has none."""
    for key in ("ate_relative_mean", "ate_mean"):
        value = record.get(key)
        if value is not None and math.isfinite(value):
            return float(value)
    return None


class ValidationLog:
    """Runs the validations of a run (rank 0) and keeps their records and the best weights.

    Args:
        run_dir: the run folder.
        every: validate after every this many steps (and after the last); 0: never.
        total_steps: the run's steps.
        validator: the callable, or None (no validation).
        start_step: the step the run starts or resumes at.
        best: ``{"step", "score"}`` of the best validation before a resume, or None.
        writer: a TensorBoard ``SummaryWriter`` for ``val/*`` scalars, or None.
    """

    def __init__(self, run_dir: Path, every: int, total_steps: int, validator: Optional[Validate],
                 start_step: int = 0, best: Optional[Mapping[str, Any]] = None, writer: Any = None) -> None:
        self.run_dir, self.every, self.total_steps = Path(run_dir), int(every), int(total_steps)
        self.validator = validator if every > 0 else None
        self.best = dict(best) if best else None
        self.writer = writer
        self.path = self.run_dir / "validation.jsonl"
        if self.validator is not None and self.path.exists():
            kept = [line for line in self.path.read_text().splitlines()
                    if (step := _step_of(line)) is not None and step <= start_step]
            atomic_write_text(self.path, "".join(line + "\n" for line in kept))

    def due(self, step: int) -> bool:
        """Whether to validate after ``step`` steps have been taken."""
        return self.validator is not None and (step % self.every == 0 or step == self.total_steps)

    def run(self, step: int, state_dict: Mapping[str, Any]) -> dict:
        """Validate the weights after ``step`` steps; returns the record (with ``best``)."""
        rng = capture_rng()
        try:
            record = dict(self.validator(step, state_dict))
        finally:
            restore_rng(rng)
        score = score_of(record)
        record["score"] = score
        improved = score is not None and (self.best is None or score < self.best["score"])
        if improved:
            self.best = {"step": int(step), "score": score}
            atomic_torch_save(dict(state_dict), self.run_dir / "best.pth")
            atomic_write_text(self.run_dir / "best.json", json.dumps(dict(record, best=self.best), indent=2) + "\n")
        record["best"] = dict(self.best) if self.best else None
        with open(self.path, "a") as handle:
            handle.write(json.dumps(record, default=str) + "\n")
        if self.writer is not None:
            for key in ("ate_mean", "ate_relative_mean", "seconds"):
                if record.get(key) is not None:
                    self.writer.add_scalar(f"val/{key}", record[key], step)
            for name, value in (record.get("ate") or {}).items():
                if value is not None:
                    self.writer.add_scalar(f"val/ate/{name}", value, step)
            self.writer.flush()
        return record


def _step_of(line: str) -> Optional[int]:
    try:
        return int(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return None


def describe(record: Mapping[str, Any]) -> str:
    """One line for the console."""
    parts = [f"validation after step {record['step']}:"]
    if record.get("ate_mean") is not None:
        parts.append(f"ATE mean {record['ate_mean']:.4f} m")
    if record.get("ate_relative_mean") is not None:
        parts.append(f"({100 * record['ate_relative_mean']:.1f} % of extent)")
    if record.get("failed"):
        parts.append(f"{record['failed']} of {record['sequences']} sequence(s) failed")
    best = record.get("best")
    if best:
        parts.append(f"| best: step {best['step']}")
    parts.append(f"| {record.get('seconds', 0.0):.0f} s for {record['sequences']} sequence(s) x {record['trials']} trial(s)")
    return " ".join(parts)
