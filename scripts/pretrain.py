#!/usr/bin/env python
"""The synthetic pretraining recipe, every stage, resumable: ``python scripts/pretrain.py --help``
(autoloop/apps/pretrain.py)."""

import os
import sys

# idle OpenMP threads sleep instead of spinning (set before torch loads its OpenMP runtime)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from autoloop.apps.pretrain import cli as main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
