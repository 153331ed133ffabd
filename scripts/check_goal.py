#!/usr/bin/env python
"""The learning goal, scene by scene, from eval.py's results: ``python scripts/check_goal.py --help``
(autoloop/apps/check_goal.py)."""

import sys

from autoloop.apps.check_goal import cli as main

if __name__ == "__main__":
    sys.exit(main())
