#!/usr/bin/env python
"""Benchmarks; each prints one JSON object: ``python scripts/bench.py {kernels,train-step,vo,loops,synthetic,...}``
(autoloop/apps/bench.py)."""

import sys

from autoloop.apps.bench import cli as main

if __name__ == "__main__":
    sys.exit(main())
