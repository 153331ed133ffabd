"""The one base of every error AutoLoop raises on purpose, and what the command line does with it.

Bad input (a config key, a data file, a checkpoint, a refused resume) raises a subclass of
:class:`AutoLoopError` whose message names the file, line or key and what was expected. Each
subclass keeps the builtin base it always had (``ConfigError`` is a ``ValueError`` too), so
existing ``except ValueError`` code still works. The command-line layer
(:func:`autoloop.utils.cli.run_cli`) catches the base, prints ``error: <message>`` on one line
and exits with the error's ``exit_status``: 2 for bad input, 130 for a job stopped on request
that saved its work (:class:`Interrupted`).
"""

from __future__ import annotations

__all__ = ["AutoLoopError", "Interrupted", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED"]

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class AutoLoopError(Exception):
    """Base class of the package's errors; ``exit_status`` is what a script exits with."""

    exit_status: int = EXIT_BAD_INPUT


class Interrupted(AutoLoopError):
    """A long job stopped on Ctrl-C / SIGTERM after saving what it finished; rerun to resume."""

    exit_status = EXIT_INTERRUPTED
