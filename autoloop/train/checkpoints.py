"""Training checkpoints: written atomically, the newest K kept, exact resume.

A checkpoint ``RUN_DIR/checkpoints/step_0000100.pt`` is an AutoLoop checkpoint
(``autoloop.model.checkpoint``: ``format``, ``version``, ``state_dict``, ``config``,
``metadata``) with one more entry, ``training``: optimiser, scheduler, controller, every random
state, the next step, counters and the data fingerprint. ``state_dict`` is the plain DPVO
state dict (94 keys, no prefix), so ``autoloop.load_model`` reads the file; after each
checkpoint the same dict alone goes to ``RUN_DIR/model.pth``, which upstream DPVO's loader
(``torch.load`` + ``load_state_dict``) accepts as it is. Everything is plain tensors and
containers: ``torch.load(..., weights_only=True)`` reads it.
"""

from __future__ import annotations

import random
import re
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np
import torch

from autoloop.errors import AutoLoopError
from autoloop.model.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, normalize_state_dict_keys
from autoloop.utils.io import atomic_torch_save

__all__ = [
    "ResumeError",
    "capture_rng",
    "restore_rng",
    "model_state_dict",
    "save_checkpoint",
    "list_checkpoints",
    "load_latest",
    "config_differences",
]

_NAME = re.compile(r"^step_(\d+)\.pt$")


class ResumeError(AutoLoopError, RuntimeError):
    """A run cannot be resumed as asked; the message says what differs or is missing."""


def capture_rng() -> dict[str, Any]:
    """The global random states (torch CPU and CUDA, numpy, Python) as plain containers."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "python": [list(v) if isinstance(v, tuple) else v for v in random.getstate()],
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: Mapping[str, Any]) -> None:
    """Undo :func:`capture_rng`."""
    torch.set_rng_state(state["torch"])
    np_state = state["numpy"]
    np.random.set_state((np_state["kind"], np_state["keys"].numpy().astype(np.uint32), np_state["pos"],
                         np_state["has_gauss"], np_state["cached_gaussian"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def model_state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The plain DPVO state dict of ``model`` (DDP's ``module.`` removed), on CPU, cloned."""
    module = model.module if hasattr(model, "module") else model
    return normalize_state_dict_keys({k: v.detach().cpu().clone() for k, v in module.state_dict().items()})


def checkpoint_path(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"step_{step:07d}.pt"


def list_checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the run's checkpoints, oldest first."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return sorted(found)


def save_checkpoint(run_dir: Path, step: int, model: torch.nn.Module, config: Mapping[str, Any],
                    training: Mapping[str, Any], keep: int) -> Path:
    """Write the checkpoint after ``step`` steps, export ``model.pth``, delete all but the newest ``keep``.

    Args:
        run_dir: the run folder.
        step: optimiser steps done (the resumed run starts at this step).
        model: the network (or its DDP wrapper).
        config: the resolved config as plain values.
        training: the training state (plain tensors and containers).
        keep: checkpoints kept.

    Returns:
        The checkpoint path.
    """
    state_dict = model_state_dict(model)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "state_dict": state_dict,
        "config": dict(config),
        "metadata": {"step": int(step), "kind": "autoloop-finetune"},
        "training": dict(training),
    }
    path = atomic_torch_save(payload, checkpoint_path(run_dir, step))
    atomic_torch_save(state_dict, Path(run_dir) / "model.pth")
    for _, old in list_checkpoints(run_dir)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def load_latest(run_dir: Path) -> Optional[tuple[Path, dict[str, Any]]]:
    """The newest readable checkpoint of ``run_dir`` (None when there is none).

    A file that cannot be read (it cannot be half-written, but a disk can fail) is reported
    and the one before it is tried.
    """
    errors = []
    for _, path in reversed(list_checkpoints(run_dir)):
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 - try the previous one, report all at the end
            errors.append(f"{path}: {err}")
            continue
        if not isinstance(payload, dict) or "training" not in payload or payload.get("format") != CHECKPOINT_FORMAT:
            errors.append(f"{path}: not an AutoLoop training checkpoint")
            continue
        return path, payload
    if errors:
        raise ResumeError("no readable checkpoint in " + str(Path(run_dir) / "checkpoints") + ":\n  " + "\n  ".join(errors))
    return None


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flatten(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: value}


def config_differences(saved: Mapping[str, Any], current: Mapping[str, Any], free: tuple[str, ...] = (),
                       defaults: Mapping[str, Any] | None = None) -> list[str]:
    """``"key: checkpoint X, now Y"`` for every leaf that differs, skipping keys under ``free``.

    ``defaults``: the config's default values; a key the checkpoint does not have (added to
    the config after it was written) counts as its default there, so a run resumed after an
    upgrade is not refused for settings it ran with implicitly.
    """
    old, new = _flatten(saved), _flatten(current)
    implicit = _flatten(defaults) if defaults is not None else {}
    lines = []
    for key in sorted(set(old) | set(new)):
        if any(key == f or key.startswith(f + ".") for f in free):
            continue
        if key not in old and key in implicit and implicit[key] == new.get(key, "<absent>"):
            continue
        if old.get(key, "<absent>") != new.get(key, "<absent>"):
            lines.append(f"{key}: checkpoint {old.get(key, '<absent>')!r}, now {new.get(key, '<absent>')!r}")
    return lines
