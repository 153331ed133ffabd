#!/usr/bin/env python
"""The curriculum ablation (fine-tune under each w_loop curriculum, several seeds, score each):
``python scripts/ablate.py --help`` (autoloop/apps/ablate.py)."""

import sys

from autoloop.apps.ablate import cli as main

if __name__ == "__main__":
    sys.exit(main())
