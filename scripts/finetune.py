#!/usr/bin/env python
"""Fine-tune DPVO with the loop-closure loss; ``w_loop`` set by the DDPG curriculum agent.

    python scripts/finetune.py --config configs/finetune.yaml --data-root DATA --loops loops.db \
        [--weights dpvo.pth] [--out RUN_DIR] [--steps N] [--resume [--force]] [--set KEY=VALUE ...]
    torchrun --nproc_per_node 2 scripts/finetune.py --config ...      # data-parallel (gloo / NCCL)

A thin wrapper over ``autoloop.train.main``; ``--help`` lists every option.
"""

import os
import sys

# idle OpenMP threads sleep instead of spinning: on a busy machine spinning threads made a
# tiny-config step ~10x slower here (set before torch loads its OpenMP runtime)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from autoloop.apps.finetune import cli  # noqa: E402

if __name__ == "__main__":
    sys.exit(cli())
