#!/usr/bin/env python
"""The DDPG loop-weight agent on a toy problem, its w_loop trace as a PNG:
``python scripts/plot_curriculum.py --help`` (autoloop/apps/plot_curriculum.py)."""

import sys

from autoloop.apps.plot_curriculum import cli as main

if __name__ == "__main__":
    sys.exit(main())
