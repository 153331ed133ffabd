"""Errors of a loop-database build (each an :class:`autoloop.errors.AutoLoopError`)."""

from __future__ import annotations

from autoloop.errors import AutoLoopError, Interrupted

__all__ = ["LoopBuildError", "LoopBuildInterrupted"]


class LoopBuildError(AutoLoopError, RuntimeError):
    """The build stopped (bad input, failed sequence); the message says which file or sequence."""


class LoopBuildInterrupted(LoopBuildError, Interrupted):
    """The build stopped on Ctrl-C / SIGTERM; the sequences finished so far are in the database."""
