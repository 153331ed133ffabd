#!/usr/bin/env python
"""Evaluate VO on a benchmark (ATE, median of trials, FPS, the paper's tables):
``python scripts/eval.py --help`` (autoloop/apps/evaluate.py)."""

import sys

from autoloop.apps.evaluate import cli as main

if __name__ == "__main__":
    sys.exit(main())
