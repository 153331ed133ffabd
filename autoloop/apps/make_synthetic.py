"""``scripts/make_synthetic.py``: render synthetic loop scenes in the TartanAir layout (image_left/,
depth_left/, pose_left.txt) or in a benchmark's own layout (--layout kitti|euroc|tum|icl-nuim), with depth in depth_autoloop/.

    python scripts/make_synthetic.py --out DIR --frames 300
    python scripts/make_synthetic.py --out DIR --layout euroc --width 376 --height 240 --frames 200 \\
        --trajectory ../shared/data/trajectories/euroc/V2_02_medium/V2_02_medium.csv \\
        --trajectory-format euroc --trajectory-stride 10
    python scripts/make_synthetic.py --out DIR --config configs/synthetic.yaml --num-sequences 8 --world mixed --path mixed
    python scripts/make_synthetic.py --out DIR --trajectory ../shared/data/trajectories/kitti/00/00.txt \\
        --trajectory-format kitti --trajectory-stride 5 --frames 400 --world street --trajectory-extent 80

Every field of SyntheticConfig (autoloop/data/synthetic/config.py) is a flag; flags and
--set KEY=VALUE override the config file. Rerunning the same command skips the
sequences already written. Exit status: 0 success, 2 bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from autoloop.config_flags import add_field_flags, flag_overrides
from autoloop.data.synthetic.config import SyntheticConfig
from autoloop.utils.cli import add_config_arguments, make_parser, run_cli

__all__ = ["build_parser", "cli"]


def build_parser() -> tuple[argparse.ArgumentParser, list[str]]:
    """The parser and the SyntheticConfig fields it has flags for."""
    p = make_parser(__doc__)
    p.add_argument("--out", type=Path, required=True, help="output folder (sequences are written under it)")
    add_config_arguments(p, "the SyntheticConfig defaults")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    fields = add_field_flags(p, SyntheticConfig, aliases={"trajectory_file": ["--trajectory"]})
    return p, fields


def cli(argv=None) -> int:
    """``scripts/make_synthetic.py``; returns the exit status."""
    parser, fields = build_parser()
    args = parser.parse_args(argv)

    def body() -> None:
        from autoloop.config import load_config
        from autoloop.data.synthetic import main as synthetic_main

        cfg = load_config(SyntheticConfig, args.config, list(args.overrides) + flag_overrides(args, fields))
        synthetic_main(cfg, args.out, progress=not args.no_progress)

    return run_cli(body)
