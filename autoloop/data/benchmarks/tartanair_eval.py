"""TartanAir for evaluation: DPVO's 32 validation trajectories and the ECCV 2020 test split.

Layouts::

    validation  <root>/<scene>/<scene>/<Easy|Hard>/P###/{image_left/*.png, pose_left.txt[, depth_left/]}
    test        <root>/mono/MH000/*.png ... and <root>/mono/mono_gt/MH000.txt   (or <root> = mono/)

* Poses: ``tx ty tz qx qy qz qw`` per image, camera-to-world in NED axes, converted once by
  :func:`autoloop.data.trajectory_io.ned_to_camera_frame` (DPVO's ``[1, 2, 0, 4, 5, 3, 6]``).
* Timestamps: none in the dataset; frames and ground truth both get ``index / frame_rate_hz``
  (default 1: the frame index, as DPVO's ``evaluate_tartan.py``).
* Calibration ``320 320 320 240`` at 640x480, no distortion, no crop.
* Depth for the oracle: ``depth_autoloop/<stem>.npy`` if present, else TartanAir's own
  ``depth_left/<stem>_depth.npy`` (real validation trajectories carry it).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from autoloop.data.benchmarks.base import BenchmarkDataset, BenchmarkSequence, EvalDatasetConfig
from autoloop.data.image_stream import list_images
from autoloop.data.trajectory_io import DatasetError, ned_to_camera_frame, read_tartanair_ned

__all__ = ["TartanAirEvalConfig", "TartanAirEvalSequence", "TartanAirEvalDataset", "VALIDATION_SEQUENCES",
           "TEST_SEQUENCES"]

_VALIDATION = {
    "abandonedfactory": ("Easy/P011", "Hard/P011"), "abandonedfactory_night": ("Easy/P013", "Hard/P014"),
    "amusement": ("Easy/P008", "Hard/P007"), "carwelding": ("Easy/P007",), "endofworld": ("Easy/P009",),
    "gascola": ("Easy/P008", "Hard/P009"), "hospital": ("Easy/P036", "Hard/P049"),
    "japanesealley": ("Easy/P007", "Hard/P005"), "neighborhood": ("Easy/P021", "Hard/P017"),
    "ocean": ("Easy/P013", "Hard/P009"), "office2": ("Easy/P011", "Hard/P010"), "office": ("Hard/P007",),
    "oldtown": ("Easy/P007", "Hard/P008"), "seasidetown": ("Easy/P009",),
    "seasonsforest": ("Easy/P011", "Hard/P006"), "seasonsforest_winter": ("Easy/P009", "Hard/P018"),
    "soulcity": ("Easy/P012", "Hard/P009"), "westerndesert": ("Easy/P013", "Hard/P007"),
}
#: DPVO's 32 held-out trajectories (``tartan_test.txt``), as ``scene/scene/Difficulty/P###``.
VALIDATION_SEQUENCES = [f"{s}/{s}/{t}" for s, ts in _VALIDATION.items() for t in ts]
#: The ECCV 2020 SLAM challenge monocular test split.
TEST_SEQUENCES = [f"ME{i:03d}" for i in range(8)] + [f"MH{i:03d}" for i in range(8)]


@dataclass(frozen=True)
class TartanAirEvalConfig(EvalDatasetConfig):
    """TartanAir options (see configs/eval/tartanair.yaml)."""

    #: 'validation' (DPVO's 32 held-out trajectories) or 'test' (ECCV 2020 mono/ME000-MH007).
    split: Literal["validation", "test"] = "validation"
    #: empty = the split's default list (VALIDATION_SEQUENCES or TEST_SEQUENCES).
    sequences: list[str] = field(default_factory=list)
    calibration: str | None = "320.0 320.0 320.0 240.0"
    #: timestamps are index / frame_rate_hz (1 = the frame index, as DPVO).
    frame_rate_hz: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        if self.frame_rate_hz <= 0:
            raise ValueError(f"frame_rate_hz must be > 0, got {self.frame_rate_hz}")


def _trajectory_key(name: str) -> tuple[str, str, str] | None:
    """``(scene, difficulty, P###)`` of a path ending in ``scene/[scene/]<Easy|Hard>/P###``, else None."""
    parts = [p for p in name.split("/") if p]
    if len(parts) < 3 or parts[-2] not in ("Easy", "Hard"):
        return None
    return (parts[-3], parts[-2], parts[-1])


class TartanAirEvalSequence(BenchmarkSequence):
    config: TartanAirEvalConfig

    def __init__(self, name, path, config, pose_file: Path, image_folder: Path):
        super().__init__(name, path, config)
        self.pose_file = pose_file
        self.image_folder = image_folder

    def _read_frames(self):
        images = list_images(self.image_folder)
        return np.arange(len(images), dtype=np.float64) / self.config.frame_rate_hz, images

    def _read_ground_truth(self):
        if not self.pose_file.is_file():
            raise DatasetError(f"{self.pose_file}: TartanAir poses not found (expected 'tx ty tz qx qy qz qw' NED per image)")
        ned, _ = read_tartanair_ned(self.pose_file)
        count = len(self)
        if len(ned) != count:
            raise DatasetError(f"{self.pose_file}: {len(ned)} poses for {count} images in {self.image_folder}; "
                               f"expected one line per image")
        return np.arange(count, dtype=np.float64) / self.config.frame_rate_hz, ned_to_camera_frame(ned)

    @property
    def depth_paths(self):
        own = super().depth_paths
        if own is not None:
            return own
        folder = self.path / "depth_left"
        if not folder.is_dir():
            return None
        paths = [folder / f"{p.stem}_depth.npy" for p in self.image_paths]
        missing = [p for p in paths if not p.is_file()]
        if missing:
            raise DatasetError(f"{folder}: {len(missing)} depth maps missing (first: {missing[0].name})")
        return paths

    @property
    def has_depth(self) -> bool:
        return super().has_depth or (self.path / "depth_left").is_dir()


class TartanAirEvalDataset(BenchmarkDataset):
    name = "tartanair"
    config_class = TartanAirEvalConfig
    layout_help = ("validation: <root>/<scene>/<scene>/<Easy|Hard>/P###/{image_left/*.png, pose_left.txt}; "
                   "test: <root>/mono/<ME000..MH007>/*.png with <root>/mono/mono_gt/<name>.txt")

    paper_benchmark = "tartanair_test"

    def __init__(self, root, config=None):
        super().__init__(root, config)
        self._split_default = not self.config.sequences
        if self._split_default:
            default = VALIDATION_SEQUENCES if self.config.split == "validation" else TEST_SEQUENCES
            import dataclasses

            self.config = dataclasses.replace(self.config, sequences=list(default))

    def paper_name(self, name):
        return name if name in TEST_SEQUENCES else None

    def found(self) -> dict[str, Path]:
        """Found sequences; a validation trajectory is also found under its configured name
        ``scene/scene/Difficulty/P###`` when the folders above it differ (``scene/Difficulty/P###``,
        or an extra parent folder): the last three path parts, with the scene, must agree."""
        if self._found is None:
            found = dict(sorted(self._discover().items()))
            if self.config.split == "validation":
                by_key: dict[tuple, list[str]] = {}
                for name in found:
                    by_key.setdefault(_trajectory_key(name), []).append(name)
                for wanted in self.config.sequences:
                    matches = by_key.get(_trajectory_key(wanted), [])
                    if wanted not in found and len(matches) == 1:
                        found[wanted] = found[matches[0]]
            self._found = found
        return self._found

    def sequence_names(self) -> list[str]:
        """As the base class; but when ``sequences`` was left empty and the root holds no folder
        shaped like a TartanAir trajectory (``.../<Easy|Hard>/P###``; e.g. generated scenes),
        every sequence found."""
        found = self.found()
        if self._split_default and self.config.split == "validation" and found and not any(
                _trajectory_key(n) is not None for n in found):
            return list(found)
        return super().sequence_names()

    def _mono(self) -> Path:
        return self.root / "mono" if (self.root / "mono").is_dir() else self.root

    def _discover(self):
        found: dict[str, Path] = {}
        if self.config.split == "test":
            mono = self._mono()
            for p in mono.iterdir():
                if p.is_dir() and p.name != "mono_gt" and any(q.suffix.lower() == ".png" for q in p.iterdir()):
                    found[p.name] = p
            return found
        for current, dirs, _files in os.walk(self.root):
            folder = Path(current)
            if (folder / "pose_left.txt").is_file() and (folder / "image_left").is_dir():
                found[folder.relative_to(self.root).as_posix() if folder != self.root else self.root.name] = folder
                dirs[:] = []
        return found

    def _make_sequence(self, name, path):
        if self.config.split == "test":
            return TartanAirEvalSequence(name, path, self.config, self._mono() / "mono_gt" / f"{name}.txt", path)
        return TartanAirEvalSequence(name, path, self.config, path / "pose_left.txt", path / "image_left")
