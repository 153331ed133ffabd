#!/usr/bin/env python
"""Visual odometry on an image folder or a video: ``python scripts/run_vo.py --help`` (autoloop/apps/run_vo.py)."""

import sys

from autoloop.apps.run_vo import cli as main

if __name__ == "__main__":
    sys.exit(main())
