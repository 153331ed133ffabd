"""Validation inside a training run: the evaluation ``eval.py`` runs, on held-out sequences.

``Validator(cfg.validation, run_dir, data_roots)`` is the callable the trainer's run loop
calls at ``validation.every`` steps (``autoloop.train.main(..., validator=)``): it writes the
step's weights to ``RUN_DIR/validation/step_NNNNNNN/model.pth`` and runs
``autoloop.eval.main`` on them into that folder (its console report goes to ``eval.log``
there), so a validation is exactly an ``eval.py``
run (same readers, VO, evo ATE after Sim(3) alignment, medians over trials, results files)
and can be rerun or inspected as one. It lives on the evaluation floor; the training floor
only calls it.

The score of a validation is the mean over the sequences of their median ATE, and, for
each sequence, that ATE relative to the trajectory's extent (the RMS distance of its
ground-truth positions from their centroid), which makes scenes of different sizes
comparable.
"""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from autoloop.eval.metrics import trajectory_extent

__all__ = ["Validator"]


class Validator:
    """Scores a training run's weights on held-out sequences through ``autoloop.eval.main``.

    Args:
        config: the run's ``validation`` section (``autoloop.train.config.ValidationConfig``).
        run_dir: the run folder (validations go to ``run_dir/validation/``).
        data_roots: the run's data roots (``config.root`` defaults to the first).
        device: the VO's device (the trainer's ``model.device``; "auto": CUDA when available).
    """

    def __init__(self, config: Any, run_dir: str | Path, data_roots: Sequence[str | Path] = (),
                 device: str = "cpu") -> None:
        from autoloop.config import ConfigError

        root = config.root if config.root is not None else (Path(data_roots[0]) if data_roots else None)
        if root is None:
            raise ConfigError("validation: no root (set validation.root, or give the run a data root)")
        if device == "auto":
            import torch

            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.config, self.root, self.device = config, Path(root), str(device)
        self.folder = Path(run_dir) / "validation"

    def __call__(self, step: int, state_dict: Mapping[str, Any]) -> dict[str, Any]:
        """Validate ``state_dict`` (the weights after ``step`` optimiser steps); returns the record."""
        import torch

        from autoloop.eval.config import EvalConfig
        from autoloop.eval.runner import main as evaluate
        from autoloop.utils.io import atomic_torch_save

        cfg = self.config
        out = self.folder / f"step_{int(step):07d}"
        weights = out / "model.pth"
        atomic_torch_save(dict(state_dict), weights)
        started = time.perf_counter()
        eval_cfg = EvalConfig(dataset=cfg.dataset, root=self.root, out=out, weights=weights,
                              sequences=list(cfg.sequences), trials=cfg.trials, vo_config=cfg.vo_config,
                              vo_overrides=list(cfg.vo_overrides), device=self.device, max_frames=cfg.max_frames,
                              plots=False, resume=False, progress=False, table_methods=[])
        out.mkdir(parents=True, exist_ok=True)
        # the evaluation's own report goes to its folder, the run's console keeps one line
        with _quiet_threads(torch), open(out / "eval.log", "w") as log, contextlib.redirect_stdout(log):
            run = evaluate(eval_cfg)
        per_sequence, relative = {}, {}
        for seq in run.sequences:
            ate = seq.median_ate if seq.status == "ok" else None
            per_sequence[seq.name] = ate
            relative[seq.name] = _relative_ate(out, seq, ate)
        scored = [v for v in per_sequence.values() if v is not None and math.isfinite(v)]
        rel = [v for v in relative.values() if v is not None]
        return {
            "step": int(step),
            "ate_mean": float(np.mean(scored)) if scored and len(scored) == len(per_sequence) else None,
            "ate_relative_mean": float(np.mean(rel)) if rel and len(rel) == len(per_sequence) else None,
            "ate": per_sequence,
            "ate_relative": relative,
            "failed": sum(1 for v in per_sequence.values() if v is None),
            "sequences": len(per_sequence),
            "trials": cfg.trials,
            "seconds": time.perf_counter() - started,
            "folder": str(out),
        }


def _relative_ate(out: Path, seq: Any, ate: Optional[float]) -> Optional[float]:
    """``ate`` over the extent of the sequence's ground truth (written by the evaluation)."""
    if ate is None or not seq.groundtruth:
        return None
    from autoloop.data.trajectory_io import read_tum

    extent = trajectory_extent(read_tum(out / seq.groundtruth).camera_to_world[:, :3])
    return ate / extent if extent > 0 else None


class _quiet_threads:
    """Leave torch's thread count as the trainer set it (the evaluation may change it)."""

    def __init__(self, torch) -> None:
        self.torch, self.threads = torch, torch.get_num_threads()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.torch.set_num_threads(self.threads)
