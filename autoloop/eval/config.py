"""``EvalConfig``: one evaluation run (``scripts/eval.py``'s options).

The dataset's own protocol (sequences, stride, calibration, crop, association tolerance) lives
in ``configs/eval/<dataset>.yaml`` (read by the dataset reader); the VO settings in
``configs/vo/*.yaml``. This config only says what to run, how often and where to write.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

__all__ = ["EvalConfig", "INDEX_PROTOCOL_DATASETS"]

#: benchmarks whose protocol associates estimate and ground truth frame by frame (DPVO gives
#: both the same frame ids): every estimated pose must find its ground-truth pose.
INDEX_PROTOCOL_DATASETS = ("kitti", "tartanair")


@dataclass(frozen=True)
class EvalConfig:
    """What one ``eval.py`` run does."""

    #: benchmark reader: kitti, euroc, tum, icl-nuim or tartanair
    dataset: str
    #: the benchmark's root folder, in its own layout (see the README)
    root: Path
    #: run folder for trajectories, results and plots
    out: Path = Path("runs/eval")
    #: network checkpoint (dpvo.pth or AutoLoop's); None = random weights (numbers meaningless)
    weights: Optional[Path] = None
    #: sequences to run (reader names); empty = the dataset config's list
    sequences: list[str] = field(default_factory=list)
    #: VO runs per sequence; the reported ATE is their median (the paper: 5)
    trials: int = 5
    #: trial k runs with seed + k (see autoloop/eval/runner.py for why not one stream)
    seed: int = 1234
    #: VO settings (DPVO's default.yaml); None = the VOConfig defaults
    vo_config: Optional[Path] = Path("configs/vo/default.yaml")
    #: KEY=VALUE overrides of the VO config
    vo_overrides: list[str] = field(default_factory=list)
    #: the dataset's protocol YAML; None = configs/eval/<dataset>.yaml
    dataset_config: Optional[Path] = None
    #: KEY=VALUE overrides of the dataset config
    dataset_overrides: list[str] = field(default_factory=list)
    #: frame stride; None = the dataset config's (DPVO: KITTI/EuRoC/ICL 2, TUM/TartanAir 1)
    stride: Optional[int] = None
    #: replace the network's update by the ground-truth oracle (needs the depth side folder
    #: of generated data): proves the reader + VO + metric chain
    oracle: bool = False
    #: run a baseline instead of the network: "constant-velocity" (the motion model alone from
    #: the first 8 frames' ground-truth poses, autoloop.eval.baselines); None: the VO
    baseline: Optional[str] = None
    #: torch device of the VO
    device: str = "cpu"
    #: only the first N frames (after the stride) of each sequence; None = all (quick checks)
    max_frames: Optional[int] = None
    #: write a top-view PNG per sequence
    plots: bool = True
    #: skip trials whose trajectory and record files exist in ``out``
    resume: bool = True
    #: tqdm progress bars
    progress: bool = True
    #: published methods shown beside this run in results.md
    table_methods: list[str] = field(default_factory=lambda: ["DPVO", "AutoLoop"])
    #: "K/N": run only shard K of N of the (sequence, trial) units and write no results files
    #: (autoloop.eval.shards gathers them); None: every unit
    shard: Optional[str] = None

    def __post_init__(self):
        if self.baseline is not None and self.baseline not in ("constant-velocity",):
            raise ValueError(f"baseline must be 'constant-velocity' or null, got {self.baseline!r}")
        if self.baseline is not None and self.oracle:
            raise ValueError("baseline and oracle exclude each other")
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if self.stride is not None and self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if self.shard is not None:
            from autoloop.utils.cli import parse_shard

            parse_shard(self.shard)
        if self.max_frames is not None and self.max_frames < 8:
            raise ValueError(f"max_frames must be >= 8 (VO initialises on 8 frames), got {self.max_frames}")
