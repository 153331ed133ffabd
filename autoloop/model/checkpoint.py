"""Load upstream DPVO checkpoints and AutoLoop's own, with strict key and shape checking.

Accepted files (always read with ``torch.load(..., weights_only=True)``):

* an upstream ``dpvo.pth``: a plain state dict, keys optionally prefixed ``module.`` (saved
  from DistributedDataParallel); keys containing ``update.lmbda`` (a stray upstream buffer)
  are dropped;
* an AutoLoop checkpoint written by :func:`save_model`: a dict
  ``{"format": "autoloop", "version": 1, "state_dict": {...}, "config": {...} | None,
  "metadata": {...}}``.

Every mismatch is reported at once: one :class:`CheckpointError` lists all missing,
unexpected and shape-mismatched keys.
"""

from __future__ import annotations

import logging
import pickle
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from autoloop.config import BUILTIN_WEIGHTS
from autoloop.errors import AutoLoopError

__all__ = [
    "BUILTIN_WEIGHTS",
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "load_model",
    "load_state_dict_checked",
    "normalize_state_dict_keys",
    "read_checkpoint",
    "save_model",
]

logger = logging.getLogger(__name__)

#: Value of the ``format`` field of AutoLoop checkpoints.
CHECKPOINT_FORMAT = "autoloop"
#: Current version of the AutoLoop checkpoint layout.
CHECKPOINT_VERSION = 1
#: Key prefix added by DistributedDataParallel.
DDP_PREFIX = "module."
#: Substrings of upstream keys that are not parameters of the network and are discarded.
IGNORED_KEY_PARTS = ("update.lmbda",)


class CheckpointError(AutoLoopError, ValueError):
    """A checkpoint cannot be read or does not fit the model; the message says why."""


def normalize_state_dict_keys(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Strip DDP ``module.`` prefixes and drop upstream's ignored keys.

    Args:
        state_dict: key -> tensor.

    Returns:
        A new dict with clean keys, in the original order.
    """
    clean: dict[str, torch.Tensor] = {}
    for key, value in state_dict.items():
        name = key
        while name.startswith(DDP_PREFIX):
            name = name[len(DDP_PREFIX) :]
        if any(part in name for part in IGNORED_KEY_PARTS):
            continue
        if name in clean:
            raise CheckpointError(f"key {name!r} occurs twice once the {DDP_PREFIX!r} prefix is removed")
        clean[name] = value
    return clean


#: what every "cannot read" message says is expected
EXPECTED = ("a torch.save file holding a state dict (name -> tensor, e.g. upstream's dpvo.pth) "
            "or an AutoLoop checkpoint")
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's default format is a zip archive
_PICKLE_PROTO = 0x80  # a legacy torch.save file is a pickle stream, which starts with PROTO


def _load_weights_only(path: Path, map_location: Any):
    """``torch.load(weights_only=True)`` with the loader's own errors, naming the file and what was expected."""
    with open(path, "rb") as fh:
        head = fh.read(8)
    if not head:
        raise CheckpointError(f"{path}: the file is empty; expected {EXPECTED}")
    if not head.startswith(_ZIP_MAGIC) and head[0] != _PICKLE_PROTO:
        raise CheckpointError(f"{path}: not a torch checkpoint (it starts with {head!r}, neither a zip archive nor "
                              f"a pickle); expected {EXPECTED}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # torch's pickle-protocol notice
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        found = re.search(r"Unsupported (?:global|class): ?(?:GLOBAL )?([\w.]+)", str(err))
        what = f" (it contains a {found.group(1)})" if found else ""
        raise CheckpointError(
            f"{path}: holds pickled Python objects, not only tensors{what}, so torch.load(weights_only=True) "
            f"refuses it (pickled code is never run); expected {EXPECTED}. "
            "If it holds a whole module, save module.state_dict() instead"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError) as err:
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({type(err).__name__}: {err}); "
                              f"expected {EXPECTED}") from None


def read_checkpoint(path: str | Path, map_location: Any = "cpu") -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read a checkpoint file into a clean state dict.

    Args:
        path: upstream ``.pth`` or AutoLoop checkpoint.
        map_location: forwarded to ``torch.load``.

    Returns:
        ``(state_dict, info)``: clean keys (see :func:`normalize_state_dict_keys`) and
        ``info = {"format": "dpvo" | "autoloop", "version", "config", "metadata"}``.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: empty file, not a torch.save file, a pickle holding objects (refused by
            ``weights_only=True``, never executed), truncated archive, not a dict, unknown
            format/version, non-tensor entries in the state dict; each names the file and what
            was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    obj = _load_weights_only(path, map_location)
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{path}: expected a dict (a state dict or an AutoLoop checkpoint), got {type(obj).__name__}")

    if "format" in obj:
        if obj["format"] != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{path}: unknown checkpoint format {obj['format']!r} (expected {CHECKPOINT_FORMAT!r})")
        version = obj.get("version")
        if version != CHECKPOINT_VERSION:
            raise CheckpointError(
                f"{path}: AutoLoop checkpoint version {version!r} is not supported (this code reads version {CHECKPOINT_VERSION})"
            )
        if not isinstance(obj.get("state_dict"), Mapping):
            raise CheckpointError(f"{path}: AutoLoop checkpoint has no 'state_dict' dict")
        state_dict = obj["state_dict"]
        info = {
            "format": CHECKPOINT_FORMAT,
            "version": version,
            "config": obj.get("config"),
            "metadata": dict(obj.get("metadata") or {}),
        }
    else:
        state_dict = obj
        info = {"format": "dpvo", "version": None, "config": None, "metadata": {}}

    not_tensors = [str(k) for k, v in state_dict.items() if not isinstance(v, torch.Tensor) or not isinstance(k, str)]
    if not_tensors:
        shown = ", ".join(repr(k) for k in not_tensors[:10]) + (" ..." if len(not_tensors) > 10 else "")
        raise CheckpointError(
            f"{path}: expected a state dict (str key -> tensor); {len(not_tensors)} entries are not tensors: {shown}. "
            "A training checkpoint must be saved with autoloop.model.checkpoint.save_model or as net.state_dict()."
        )
    return normalize_state_dict_keys(state_dict), info


def load_state_dict_checked(
    model: nn.Module,
    state_dict: Mapping[str, torch.Tensor],
    strict: bool = True,
    source: str = "state dict",
) -> tuple[list[str], list[str]]:
    """Load parameters with a single, complete error report.

    Shape mismatches are always errors. Missing and unexpected keys are errors when
    ``strict``, else they are logged and skipped.

    Args:
        model: the module to fill (in place).
        state_dict: clean key -> tensor (see :func:`normalize_state_dict_keys`).
        strict: require exactly the model's keys.
        source: what to call the state dict in messages (e.g. the file name).

    Returns:
        ``(missing, unexpected)`` key lists (empty when strict).

    Raises:
        CheckpointError: listing all missing, unexpected and shape-mismatched keys.
    """
    expected = model.state_dict()
    missing = [k for k in expected if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected]
    mismatched = [
        (k, tuple(state_dict[k].shape), tuple(expected[k].shape))
        for k in expected
        if k in state_dict and tuple(state_dict[k].shape) != tuple(expected[k].shape)
    ]
    if mismatched or (strict and (missing or unexpected)):
        lines = [f"{source} does not fit {type(model).__name__}:"]
        if missing:
            lines.append(f"  {len(missing)} missing keys: " + ", ".join(missing))
        if unexpected:
            lines.append(f"  {len(unexpected)} unexpected keys: " + ", ".join(unexpected))
        if mismatched:
            lines.append(
                f"  {len(mismatched)} shape mismatches: "
                + ", ".join(f"{k} (checkpoint {list(got)}, model {list(want)})" for k, got, want in mismatched)
            )
        raise CheckpointError("\n".join(lines))
    if missing or unexpected:
        logger.warning("%s: %d missing keys left at their initial values, %d unexpected keys ignored", source, len(missing), len(unexpected))
    model.load_state_dict({k: v for k, v in state_dict.items() if k in expected}, strict=False)
    return missing, unexpected


def load_model(
    path: str | Path,
    map_location: Any = "cpu",
    strict: bool = True,
    model: nn.Module | None = None,
) -> nn.Module:
    """Load a DPVO or AutoLoop checkpoint into a model, in eval mode.

    Args:
        path: upstream ``dpvo.pth`` (plain or ``module.``-prefixed keys) or a file written by
            :func:`save_model`.
        map_location: forwarded to ``torch.load``; when it is a device (string or
            ``torch.device``) the model is moved there too.
        strict: require exactly the model's keys (shape mismatches are always errors).
        model: module to load into; a fresh :class:`~autoloop.model.dpvo_net.DPVONet`
            when omitted (a subclass with the same keys, e.g. ``AutoLoopNet``, also works).

    Returns:
        The model, in eval mode.

    Raises:
        FileNotFoundError, CheckpointError: see :func:`read_checkpoint` and
            :func:`load_state_dict_checked`.
    """
    state_dict, _ = read_checkpoint(path, map_location)
    if model is None:
        from autoloop.model.dpvo_net import DPVONet

        model = DPVONet()
    load_state_dict_checked(model, state_dict, strict=strict, source=str(path))
    if isinstance(map_location, (str, torch.device)):
        model.to(map_location)
    return model.eval()


def save_model(
    model: nn.Module,
    path: str | Path,
    config: Any = None,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write an AutoLoop checkpoint atomically.

    Args:
        model: the network; its ``state_dict()`` is stored on CPU (a DDP wrapper's
            ``module.`` prefix is removed).
        path: destination file.
        config: a dataclass or a mapping of plain values (str, numbers, bools, None, lists,
            dicts), stored for provenance; ``None`` to omit.
        metadata: further plain values (e.g. ``{"step": 1000}``).

    Returns:
        ``path``.
    """
    from autoloop.config import to_dict
    from autoloop.utils.io import atomic_torch_save

    # plain containers only, so that torch.load(weights_only=True) can read it back
    config = to_dict(config) if config is not None else None
    state_dict = normalize_state_dict_keys({k: v.detach().cpu() for k, v in model.state_dict().items()})
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "state_dict": state_dict,
        "config": config,
        "metadata": dict(metadata or {}),
    }
    return atomic_torch_save(payload, path)
