#!/usr/bin/env python
"""Render synthetic loop scenes (TartanAir's or a benchmark's layout):
``python scripts/make_synthetic.py --help`` (autoloop/apps/make_synthetic.py)."""

import sys

from autoloop.apps.make_synthetic import cli as main

if __name__ == "__main__":
    sys.exit(main())
