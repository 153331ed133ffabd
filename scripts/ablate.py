#!/usr/bin/env python
"""The curriculum ablation (fine-tune under each w_loop curriculum, several seeds, score each):
``python scripts/ablate.py --help`` (autoloop/apps/ablate.py)."""

import os
import sys

# idle OpenMP threads sleep instead of spinning (set before torch loads): beside another busy
# process, spinning threads made the VO several times slower here
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from autoloop.apps.ablate import cli as main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
