"""The set-up every command-line script in ``scripts/`` shares.

A script is a thin wrapper: build a parser with :func:`make_parser` (plus :func:`add_config_arguments`
for ``--config FILE`` / ``--set KEY=VALUE``), then hand its package ``main`` to :func:`run_cli`,
which prints the backend line, turns SIGTERM into Ctrl-C, and maps the project's input errors to
one ``error: ...`` line and exit status 2 (130 when interrupted) instead of a traceback::

    from autoloop.utils.cli import add_config_arguments, make_parser, run_cli

    def main(argv=None) -> int:
        parser = make_parser(__doc__)
        add_config_arguments(parser)
        args = parser.parse_args(argv)
        return run_cli(lambda: package_main(args))
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import threading
from pathlib import Path
from typing import Callable, Iterable

from autoloop.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, AutoLoopError

__all__ = [
    "EXIT_OK",
    "EXIT_BAD_INPUT",
    "EXIT_INTERRUPTED",
    "add_config_arguments",
    "input_errors",
    "limit_blas_threads",
    "make_parser",
    "parse_shard",
    "print_backend",
    "run_cli",
    "sigterm_as_interrupt",
    "torchrun_world",
]

EXIT_OK = 0


_SHARD = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` (0 <= K < N) -> ``(K, N)``; ValueError naming the value otherwise."""
    match = _SHARD.match(str(text))
    if not match or not 0 <= int(match.group(1)) < int(match.group(2)):
        raise ValueError(f"--shard {text!r}: expected K/N with 0 <= K < N, e.g. 0/4 (SLURM: "
                         f"$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT)")
    return int(match.group(1)), int(match.group(2))


def torchrun_world(script: str) -> tuple[int, int]:
    """``(rank, world size)`` from torchrun's environment; ValueError (naming ``script``) outside torchrun."""
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        raise ValueError(f"--distributed: RANK / WORLD_SIZE are not set; start it with torchrun "
                         f"(torchrun --nproc_per_node N {script} ... --distributed)")
    return int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])


def limit_blas_threads(threads: int = 1) -> None:
    """Cap the BLAS/OpenMP pools of numpy (call before numpy is imported to take effect).

    For scripts that are parallel across processes: spinning BLAS pools then only slow the
    small matrix products down. Values already set in the environment are kept.
    """
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, str(threads))


def make_parser(doc: str | None, prog: str | None = None) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` whose help is the script's docstring, kept as written."""
    return argparse.ArgumentParser(prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


def add_config_arguments(parser: argparse.ArgumentParser, default_help: str = "the dataclass defaults") -> None:
    """``--config FILE`` and repeatable ``--set KEY=VALUE`` (read by :func:`autoloop.config.load_config`)."""
    parser.add_argument("--config", type=Path, default=None, help=f"YAML config (default: {default_help})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override, e.g. --set a.b=3 (repeatable)")


def print_backend(stream=None) -> None:
    """Print :func:`autoloop.ops._backend.format_backend_info` (which kernels run) to ``stream``."""
    stream = sys.stderr if stream is None else stream
    try:
        from autoloop.ops._backend import format_backend_info

        print(format_backend_info(), file=stream)
    except Exception as err:  # noqa: BLE001 - informational only, never stops a script
        print(f"autoloop backend: unknown ({type(err).__name__}: {err})", file=stream)


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt


def sigterm_as_interrupt() -> None:
    """Make SIGTERM behave like Ctrl-C, so workers stop and files are cleaned up the same way."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)


def input_errors() -> tuple[type[BaseException], ...]:
    """The exception types that mean bad input, not a bug: the package's own errors (every one
    derives from :class:`autoloop.errors.AutoLoopError`), a missing file, a rejected value."""
    return (AutoLoopError, FileNotFoundError, ValueError)


def run_cli(body: Callable[[], int | None], *, backend: bool = True, extra_errors: Iterable[type] = (),
            interrupted_message: str | None = None, prog: str | None = None) -> int:
    """Run a script's body with the shared conventions; returns the exit status.

    Args:
        body: the work; returns an exit status (``None`` means 0).
        backend: print the backend line first (every script does).
        extra_errors: more exception types to report as bad input.
        interrupted_message: printed on Ctrl-C / SIGTERM (default: ``interrupted``).
        prog: prefix of the printed lines (``finetune: error: ...``); none by default.

    Returns:
        0 on success (or what ``body`` returned), 2 after an input error (one ``error: ...`` line on
        stderr; an :class:`~autoloop.errors.AutoLoopError` exits with its ``exit_status``), 130 when
        interrupted.
    """
    sigterm_as_interrupt()
    if backend:
        print_backend()
    errors = input_errors() + tuple(extra_errors)
    prefix = f"{prog}: " if prog else ""
    try:
        status = body()
    except KeyboardInterrupt:
        print(prefix + (interrupted_message or "interrupted"), file=sys.stderr)
        return EXIT_INTERRUPTED
    except errors as err:
        print(f"{prefix}error: {err}", file=sys.stderr)
        return getattr(err, "exit_status", EXIT_BAD_INPUT)
    return EXIT_OK if status is None else int(status)
