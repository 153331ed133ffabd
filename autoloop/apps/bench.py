"""``scripts/bench.py NAME [options]``: run one benchmark of ``autoloop.bench.BENCHMARKS``, print its JSON.

    python scripts/bench.py kernels
    python scripts/bench.py vo --help          # a benchmark's own options
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from autoloop.bench import BENCHMARKS
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["cli"]


def cli(argv=None) -> int:
    """``scripts/bench.py``; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = make_parser(__doc__)
    parser.add_argument("name", choices=sorted(BENCHMARKS))
    if not argv or argv[0] not in BENCHMARKS:
        parser.parse_args(argv)  # prints the usage (or the error) and exits
    # everything after NAME belongs to that benchmark, so `bench.py NAME --help` shows its options
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(BENCHMARKS[name])
    sub = argparse.ArgumentParser(prog=f"bench.py {name}")
    if hasattr(module, "add_arguments"):
        module.add_arguments(sub)
    args = sub.parse_args(rest)
    return run_cli(lambda: print(json.dumps(module.run(args), indent=2)))
