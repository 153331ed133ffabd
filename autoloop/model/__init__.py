"""DPVO's network: encoders, patchifier, correlation block, update operator, checkpoints.

Submodules are imported on first attribute access (no import-time work).
"""

from __future__ import annotations

from autoloop.utils.lazy import lazy_exports

_LAZY = {
    "BasicEncoder4": "autoloop.model.encoder",
    "normalize_images": "autoloop.model.encoder",
    "Patchifier": "autoloop.model.patchifier",
    "PatchifierOutput": "autoloop.model.patchifier",
    "CorrBlock": "autoloop.model.corr_block",
    "Update": "autoloop.model.update",
    "DPVONet": "autoloop.model.dpvo_net",
    "BUILTIN_WEIGHTS": "autoloop.model.checkpoint",
    "CheckpointError": "autoloop.model.checkpoint",
    "load_model": "autoloop.model.checkpoint",
    "load_state_dict_checked": "autoloop.model.checkpoint",
    "save_model": "autoloop.model.checkpoint",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _LAZY)
