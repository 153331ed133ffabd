"""TUM RGB-D: ``rgbd_dataset_freiburg1_xyz/{rgb.txt, rgb/*.png, groundtruth.txt}``.

Layout (each ``*.tgz`` of the TUM RGB-D benchmark unpacked under the root)::

    <root>/rgbd_dataset_freiburg1_xyz/rgb.txt          3 '#' lines, then 'timestamp rgb/<timestamp>.png'
    <root>/rgbd_dataset_freiburg1_xyz/rgb/1305031102.175304.png ...
    <root>/rgbd_dataset_freiburg1_xyz/groundtruth.txt  3 '#' lines, then 'timestamp tx ty tz qx qy qz qw'

* Timestamps: seconds since the Unix epoch, from ``rgb.txt`` (= the image file names); the
  ground truth (100 Hz motion capture, its own timestamps) is returned as it is, and matched to
  frames by the evaluator's association (nearest within ``association_max_diff``).
* Ground truth is already the colour camera's optical frame, camera-to-world.
* Calibration (not in the archive; from the TUM RGB-D site, as DPVO's ``evaluate_tum.py``):
  freiburg1 ``K = 517.3, 516.5, 318.6, 255.3`` with OpenCV distortion
  ``0.2624 -0.9531 -0.0054 0.0026 1.1633`` (k1 k2 p1 p2 k3), undistorted with the same K, then
  8 px cropped top/bottom and 16 px left/right (640x480 -> 608x464, ``cx -= 16``, ``cy -= 8``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autoloop.data.benchmarks.base import BenchmarkDataset, BenchmarkSequence, EvalDatasetConfig
from autoloop.data.trajectory_io import DatasetError, read_tum

__all__ = ["TumConfig", "TumSequence", "TumDataset", "read_image_list", "TUM_FR1_SEQUENCES"]

TUM_FR1_SEQUENCES = [f"rgbd_dataset_freiburg1_{s}" for s in
                     ("360", "desk", "desk2", "floor", "plant", "room", "rpy", "teddy", "xyz")]


@dataclass(frozen=True)
class TumConfig(EvalDatasetConfig):
    """TUM RGB-D options (see configs/eval/tum.yaml)."""

    sequences: list[str] = field(default_factory=lambda: list(TUM_FR1_SEQUENCES))
    vo_time: str = "timestamp"  # upstream's evaluate_tum.py feeds the images' seconds
    calibration: str | None = "517.3 516.5 318.6 255.3 0.2624 -0.9531 -0.0054 0.0026 1.1633"
    crop: tuple[int, int, int, int] | None = (8, 8, 16, 16)
    #: image list file in the sequence folder.
    image_list: str = "rgb.txt"
    #: ground-truth file in the sequence folder.
    ground_truth_file: str = "groundtruth.txt"


def read_image_list(path: Path) -> tuple[np.ndarray, list[Path]]:
    """A TUM ``rgb.txt``: ``(timestamps (N,) s, image paths relative to its folder)``."""
    if not path.is_file():
        raise DatasetError(f"{path}: TUM image list not found (expected '# ...' lines, then 'timestamp rgb/<name>.png')")
    stamps, paths = [], []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2:
            raise DatasetError(f"{path}:{number}: expected 'timestamp rgb/<name>.png', got {line[:80]!r}")
        try:
            stamps.append(float(parts[0]))
        except ValueError:
            raise DatasetError(f"{path}:{number}: timestamp {parts[0]!r} is not a number (seconds)") from None
        paths.append(path.parent / parts[1])
    if not paths:
        raise DatasetError(f"{path}: no images listed")
    return np.asarray(stamps, dtype=np.float64), paths


class TumSequence(BenchmarkSequence):
    config: TumConfig

    def _read_frames(self):
        stamps, paths = read_image_list(self.path / self.config.image_list)
        missing = [p for p in paths if not p.is_file()]
        if missing:
            raise DatasetError(f"{missing[0]}: image listed in {self.path / self.config.image_list} not found "
                               f"({len(missing)} of {len(paths)} missing)")
        return stamps, paths

    def _read_ground_truth(self):
        path = self.path / self.config.ground_truth_file
        if not path.is_file():
            raise DatasetError(f"{path}: TUM ground truth not found (expected 'timestamp tx ty tz qx qy qz qw' lines)")
        traj = read_tum(path)
        return traj.timestamps, traj.camera_to_world


class TumDataset(BenchmarkDataset):
    name = "tum"
    config_class = TumConfig
    layout_help = "<root>/rgbd_dataset_freiburg1_<name>/{rgb.txt, rgb/*.png, groundtruth.txt}"
    paper_benchmark = "tum_fr1"

    def paper_name(self, name):
        """'rgbd_dataset_freiburg1_xyz' -> 'xyz' (the paper's fr1 rows)."""
        prefix = "rgbd_dataset_freiburg1_"
        return name[len(prefix):] if name in TUM_FR1_SEQUENCES else None

    def _discover(self):
        listing = self.config.image_list
        found = {p.name: p for p in self.root.iterdir() if p.is_dir() and (p / listing).is_file()}
        if (self.root / listing).is_file():
            found[self.root.name] = self.root
        return found

    def _make_sequence(self, name, path):
        return TumSequence(name, path, self.config)
