"""Loads the compiled extension ``autoloop._C`` once, lazily, and records why when it can't.

Every op in ``autoloop.ops`` asks ``extension_for(tensor)`` whether the half of the extension
it needs (CPU or CUDA) is there; when it is not, the op runs its pure-PyTorch reference twin
and says so once in the log. ``backend_info()`` reports the whole picture, and the scripts
print it at start.

Set ``AUTOLOOP_DISABLE_EXT=1`` to force the references at run time (e.g. to compare speed).
"""

from __future__ import annotations

import functools
import logging
import os
import platform

import torch

__all__ = ["backend_info", "extension_for", "load_extension", "format_backend_info", "register_op", "log_fallback",
           "opmath_dtype", "HALF_DTYPES", "debug_checks"]

#: Reduced-precision dtypes the corr and patchify kernels read natively (sums in float32).
HALF_DTYPES = (torch.float16, torch.bfloat16)

log = logging.getLogger("autoloop.ops")

_state: dict = {"loaded": None, "error": None}
_warned: set = set()


def load_extension():
    """Import ``autoloop._C`` (registers ``torch.ops.autoloop.*``); None when unavailable."""
    if _state["loaded"] is None:
        if os.environ.get("AUTOLOOP_DISABLE_EXT", "0").lower() in ("1", "true", "yes"):
            _state["loaded"], _state["error"] = False, "disabled by AUTOLOOP_DISABLE_EXT"
        else:
            try:
                from autoloop import _C  # noqa: F401

                _state["loaded"], _state["module"] = True, _C
            except ImportError as err:  # not built, or built against another torch
                _state["loaded"], _state["error"] = False, f"{type(err).__name__}: {err}"
    return _state.get("module") if _state["loaded"] else None


@functools.lru_cache(maxsize=None)
def _cuda_compiled() -> bool:
    ext = load_extension()
    return bool(ext is not None and ext.cuda_compiled())


def extension_for(tensor: torch.Tensor, op: str) -> bool:
    """Whether op ``op`` can run in the extension for ``tensor``'s device; logs the fallback once."""
    ext = load_extension()
    device = tensor.device.type
    if ext is not None and (device == "cpu" or (device == "cuda" and _cuda_compiled())):
        return True
    why = _state["error"] if ext is None else f"the {device} half of autoloop._C was not compiled"
    log_fallback(op, f"on {device}: {why}")
    return False


def log_fallback(op: str, reason: str, level: int = logging.WARNING) -> None:
    """Log, once per (op, reason), that ``op`` runs its pure-PyTorch reference and why."""
    key = (op, reason)
    if key not in _warned:
        _warned.add(key)
        log.log(level, "autoloop.ops.%s uses the pure-PyTorch reference (%s)", op, reason)


def opmath_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype sums and coordinates are kept in: float32 for the half types, else ``dtype``."""
    return torch.float32 if dtype in HALF_DTYPES else dtype


def debug_checks() -> bool:
    """``AUTOLOOP_DEBUG_CHECKS=1``: also run the checks that cost a host sync on CUDA (index ranges)."""
    return os.environ.get("AUTOLOOP_DEBUG_CHECKS", "0").lower() in ("1", "true", "yes")


def needs_range_check(tensor: torch.Tensor) -> bool:
    """Index-range checks run on CPU always (no sync there) and on other devices only in debug mode."""
    return tensor.device.type == "cpu" or debug_checks()


_registered: set = set()


def register_op(name: str, fake=None, backward=None, setup_context=None) -> None:
    """Register the fake (meta) and autograd implementations of ``autoloop::<name>``, once.

    Done lazily, after the extension has defined the schema, so importing ``autoloop.ops``
    costs nothing and works without the extension.
    """
    if name in _registered:
        return
    _registered.add(name)
    qualname = f"autoloop::{name}"
    if fake is not None:
        torch.library.register_fake(qualname)(fake)
    if backward is not None:
        torch.library.register_autograd(qualname, backward, setup_context=setup_context)


def backend_info() -> dict:
    """Which backend the ops use: extension loaded, CUDA half compiled, versions, and why not."""
    ext = load_extension()
    return {
        "extension_loaded": ext is not None,
        "extension_error": _state["error"],
        "cpu_kernels": ext is not None,
        "cuda_kernels": _cuda_compiled(),
        "openmp": bool(ext is not None and getattr(ext, "openmp_compiled", lambda: False)()),
        "torch": torch.__version__,
        "torch_cuda": torch.version.cuda,
        "cuda_available": torch.cuda.is_available(),
        "threads": torch.get_num_threads(),
        "python": platform.python_version(),
    }


def format_backend_info(info: dict | None = None) -> str:
    """One line for the scripts to print at start."""
    info = info or backend_info()
    if info["extension_loaded"]:
        ops = "C++ CPU kernels" + (" + CUDA kernels" if info["cuda_kernels"] else " (no CUDA half)")
    else:
        ops = f"pure-PyTorch reference ops ({info['extension_error']})"
    cuda = f"CUDA {info['torch_cuda']}, GPU {'available' if info['cuda_available'] else 'not available'}"
    return f"autoloop backend: {ops}; torch {info['torch']} ({cuda if info['torch_cuda'] else 'CPU build'}), {info['threads']} threads"
