"""Which reduced precision the network's dense layers may use, chosen by the hardware.

* ``"fp32"``: no autocast (the default of the model: the numbers the tests pin down).
* ``"bf16"`` / ``"fp16"``: autocast to that dtype.
* ``"auto"``: on CUDA fp16 (as DPVO runs on GPUs); on a CPU bf16 only where it has native
  bf16 matrix units (``amx_bf16`` or ``avx512_bf16`` among the ``/proc/cpuinfo`` flags: there
  bf16 products run several times faster than fp32) AND a short timed product confirms it,
  else fp32. The VO (``autoloop.inference.config.resolve_precision``) uses the same rule. A CPU without them
  emulates bf16 products at a fraction of the fp32 rate, so ``auto`` never picks it there.

Autocast covers the encoders and the update operator only; geometry (coordinates, poses, BA)
stays float32 or better.
"""

from __future__ import annotations

import functools
import time
from contextlib import nullcontext

import torch

__all__ = ["PRECISIONS", "cpu_bf16_flags", "cpu_has_native_bf16", "autocast_dtype", "autocast_context"]

PRECISIONS = ("fp32", "bf16", "fp16", "auto")
_NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_bf16_flags(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether this CPU lists a native bf16 matrix/dot-product unit among its flags."""
    try:
        with open(cpuinfo) as handle:
            for line in handle:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return any(flag in flags for flag in _NATIVE_BF16_FLAGS)
    except OSError:
        pass
    return False


@functools.lru_cache(maxsize=None)
def cpu_has_native_bf16() -> bool:
    """Native bf16 here: the flags (necessary) and bf16 products measurably faster than fp32.

    A virtual machine may list the flags without enabling the AMX state; torch then emulates
    bf16 at a fraction of the fp32 rate, so a short timed 512² product decides (once, ~0.1 s).
    """
    if not cpu_bf16_flags():
        return False

    def rate(dtype):
        a = torch.randn(512, 512, generator=torch.Generator().manual_seed(0)).to(dtype)
        torch.mm(a, a)
        best = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            for _ in range(4):
                torch.mm(a, a)
            best = min(best, time.perf_counter() - start)
        return 1.0 / best

    return rate(torch.bfloat16) > 1.3 * rate(torch.float32)


def autocast_dtype(precision: str, device: torch.device | str) -> torch.dtype | None:
    """The autocast dtype for ``precision`` on ``device`` (None: run in float32)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    kind = torch.device(device).type
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    if precision == "fp16":
        return torch.float16
    if kind == "cuda":
        return torch.float16
    return torch.bfloat16 if kind == "cpu" and cpu_has_native_bf16() else None


def autocast_context(precision: str, device: torch.device | str):
    """``torch.autocast`` for :func:`autocast_dtype`, or a no-op context in float32."""
    dtype = autocast_dtype(precision, device)
    if dtype is None:
        return nullcontext()
    return torch.autocast(torch.device(device).type, dtype=dtype)
