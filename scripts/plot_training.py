#!/usr/bin/env python
"""Plot a fine-tuning run: ``python scripts/plot_training.py RUN_DIR [--out FILE.png] [--smooth N]``
(autoloop/apps/plot_training.py)."""

import sys

from autoloop.apps.plot_training import cli as main

if __name__ == "__main__":
    sys.exit(main())
