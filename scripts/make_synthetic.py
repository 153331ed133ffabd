#!/usr/bin/env python
"""Render synthetic loop scenes in the TartanAir layout (image_left/, depth_left/, pose_left.txt)
or in a benchmark's own layout (--layout kitti|euroc|tum|icl-nuim), with depth in depth_autoloop/.

    python scripts/make_synthetic.py --out DIR --frames 300
    python scripts/make_synthetic.py --out DIR --layout euroc --width 376 --height 240 --frames 200 \\
        --trajectory ../shared/data/trajectories/euroc/V2_02_medium/V2_02_medium.csv \\
        --trajectory-format euroc --trajectory-stride 10
    python scripts/make_synthetic.py --out DIR --config configs/synthetic.yaml --num-sequences 8 --world mixed --path mixed
    python scripts/make_synthetic.py --out DIR --trajectory ../shared/data/trajectories/kitti/00/00.txt \\
        --trajectory-format kitti --trajectory-stride 5 --frames 400 --world street --trajectory-extent 80

Options given on the command line override the config file; anything else can be set with
--set KEY=VALUE (see autoloop/data/synthetic/config.py). Rerunning the same command skips the
sequences already written. Exit status: 0 success, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# command-line flag -> SyntheticConfig field
_FIELDS = {
    "num_sequences": int, "frames": int, "width": int, "height": int, "seed": int, "world": str, "path": str,
    "speed": float, "laps": int, "camera_height": float, "clearance": float, "wobble": float,
    "trajectory_format": str, "trajectory_stride": int, "trajectory_extent": float, "trajectory_up": str,
    "texture_density": float, "max_texels": int, "png_compression": int, "layout": str, "sequence_name": str,
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output folder (sequences are written under it)")
    p.add_argument("--config", type=Path, default=None, help="YAML config (default: the SyntheticConfig defaults)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. --set wobble=0.5 (repeatable)")
    for field, kind in _FIELDS.items():
        p.add_argument("--" + field.replace("_", "-"), dest=field, type=kind, default=None)
    p.add_argument("--trajectory", type=Path, default=None, help="follow this trajectory file (TUM, KITTI or TartanAir)")
    fit = p.add_mutually_exclusive_group()
    fit.add_argument("--fit-trajectory", dest="fit_trajectory", action="store_true", default=None,
                     help="rotate upright, scale to --trajectory-extent and centre the trajectory (default)")
    fit.add_argument("--no-fit-trajectory", dest="fit_trajectory", action="store_false",
                     help="use the trajectory's poses unchanged")
    p.add_argument("--overwrite", action="store_true", help="replace sequences made with another config")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _print_backend() -> None:
    try:
        from autoloop.ops._backend import format_backend_info

        print(format_backend_info(), file=sys.stderr)
    except Exception:  # noqa: BLE001 - informational only
        pass


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _print_backend()
    from autoloop.config import ConfigError, load_config
    from autoloop.data.synthetic import SyntheticConfig, main as synthetic_main
    from autoloop.data.trajectory_io import DatasetError

    overrides = list(args.overrides)
    for field in _FIELDS:
        value = getattr(args, field)
        if value is not None:
            overrides.append(f"{field}={json.dumps(value)}")
    if args.trajectory is not None:
        overrides.append(f"trajectory_file={json.dumps(str(args.trajectory))}")
    if args.fit_trajectory is not None:
        overrides.append(f"fit_trajectory={json.dumps(args.fit_trajectory)}")
    if args.overwrite:
        overrides.append("overwrite=true")
    try:
        cfg = load_config(SyntheticConfig, args.config, overrides)
        synthetic_main(cfg, args.out, progress=not args.no_progress)
    except (ConfigError, DatasetError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
