#!/usr/bin/env python
"""Build the database of verified loop-closure pairs of a TartanAir-layout dataset:
``python scripts/precompute_loops.py --help`` (autoloop/apps/precompute_loops.py)."""

import sys

from autoloop.utils.cli import limit_blas_threads

# one BLAS thread: the pipeline is parallel across frames and sequences, and spinning BLAS
# pools slow the small matrix products down when every core is busy (set before numpy loads)
limit_blas_threads(1)

from autoloop.apps.precompute_loops import cli as main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
