#!/usr/bin/env python
"""Visual odometry on an image folder or a video: ``python scripts/run_vo.py --help`` (autoloop/apps/run_vo.py)."""

import os
import sys

# idle OpenMP threads sleep instead of spinning (set before torch loads): beside another busy
# process, spinning threads made the VO several times slower here
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from autoloop.apps.run_vo import cli as main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
