"""Deterministic fault injection for the crash / resume tests.

A long job calls :func:`fault_point` at the places where a crash must be survivable (after each
block of frames, inside a database transaction before its commit). Normally it does nothing.
When the environment variable ``AUTOLOOP_FAULT`` names that point, the process kills itself
with SIGKILL there: the test then knows exactly where the kill landed (mid-sequence,
mid-transaction), instead of hoping that a fixed sleep hit the right moment.

``AUTOLOOP_FAULT`` is ``POINT:KEY:AT``: the point's name, the key it is called with (a sequence
name, or ``*`` for any) and a count; the process dies the first time the point is reached with
that key and a count of at least ``AT``::

    AUTOLOOP_FAULT=loops.progress:s2:50     # the process running sequence s2 dies after >= 50 frames
    AUTOLOOP_FAULT=loops.write:*:5          # the 5th sequence write dies before its COMMIT
"""

from __future__ import annotations

import os
import signal

__all__ = ["FAULT_ENV", "fault_point"]

FAULT_ENV = "AUTOLOOP_FAULT"


def fault_point(point: str, key: str, count: int) -> None:
    """SIGKILL this process if ``AUTOLOOP_FAULT`` is ``point:key:at`` (or ``point:*:at``) and ``count >= at``."""
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    name, _, rest = spec.partition(":")
    want_key, _, at = rest.rpartition(":")
    if name != point or want_key not in ("*", key):
        return
    try:
        threshold = int(at)
    except ValueError:
        raise ValueError(f"{FAULT_ENV}={spec!r}: expected POINT:KEY:COUNT, e.g. loops.progress:s2:50") from None
    if count >= threshold:
        os.kill(os.getpid(), signal.SIGKILL)
