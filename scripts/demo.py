#!/usr/bin/env python
"""The whole AutoLoop chain on the built-in synthetic data (what ``make demo`` runs):
``python scripts/demo.py --help`` (autoloop/apps/demo.py)."""

import os
import sys

# idle OpenMP threads sleep instead of spinning (set before torch loads): beside another busy
# process, spinning threads made the VO several times slower here
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from autoloop.apps.demo import cli as main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
