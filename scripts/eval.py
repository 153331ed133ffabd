#!/usr/bin/env python
"""Evaluate VO on a benchmark (ATE, median of trials, FPS, the paper's tables):
``python scripts/eval.py --help`` (autoloop/apps/evaluate.py)."""

import os
import sys

# idle OpenMP threads sleep instead of spinning (set before torch loads): beside another busy
# process, spinning threads made the VO several times slower here
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from autoloop.apps.evaluate import cli as main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
