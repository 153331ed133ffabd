#!/usr/bin/env python
"""Plot a fine-tuning run: ``python scripts/plot_training.py RUN_DIR [--out FILE.png] [--smooth N]``.

Writes the loss curves and w_loop over the steps (default ``RUN_DIR/training.png``); a thin
wrapper over ``autoloop.train.plot.main``.
"""

import sys

from autoloop.train.plot import main

if __name__ == "__main__":
    sys.exit(main())
