#!/usr/bin/env python
"""Benchmarks; each prints one JSON object.  python scripts/bench.py {kernels,train-step,vo,loops,synthetic} [options]"""

import argparse
import importlib
import json
import sys

from autoloop.bench import BENCHMARKS
from autoloop.ops._backend import format_backend_info


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("name", choices=sorted(BENCHMARKS))
    if not argv or argv[0] not in BENCHMARKS:
        parser.parse_args(argv)  # prints the usage (or the error) and exits
    # everything after NAME belongs to that benchmark, so `bench.py NAME --help` shows its options
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(BENCHMARKS[name])
    sub = argparse.ArgumentParser(prog=f"bench.py {name}")
    if hasattr(module, "add_arguments"):
        module.add_arguments(sub)
    print(format_backend_info(), file=sys.stderr)
    result = module.run(sub.parse_args(rest))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
