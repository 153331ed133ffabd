#!/usr/bin/env python
"""The whole AutoLoop chain on the built-in synthetic data (what ``make demo`` runs):
``python scripts/demo.py --help`` (autoloop/apps/demo.py)."""

import sys

from autoloop.apps.demo import cli as main

if __name__ == "__main__":
    sys.exit(main())
