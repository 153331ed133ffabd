"""KITTI odometry: ``sequences/NN/image_2/*.png``, ``calib.txt``, ``times.txt``, ``poses/NN.txt``.

Layout (the official ``data_odometry_color`` + ``data_odometry_calib`` + ``data_odometry_poses``
archives unpacked into one folder, usually called ``dataset/``)::

    <root>/sequences/00/image_2/000000.png ...   left colour camera, rectified
    <root>/sequences/00/calib.txt                lines 'P0: 12 numbers' ... 'P3:', 'Tr:'
    <root>/sequences/00/times.txt                one time (s since start) per frame
    <root>/poses/00.txt                          12 numbers per frame (sequences 00-10 only)

* Calibration: the row of the camera that is read (``P2`` for ``image_2``), intrinsics = its
  elements 0, 5, 2, 6 (``fx, fy, cx, cy``). DPVO reads row ``P0`` instead; in every KITTI
  odometry ``calib.txt`` the four rectified projection matrices share the same left 3x3 block,
  so the intrinsics are the same numbers, and reading the row of the camera actually used stays
  right if a file ever differs. Images are rectified: no distortion.
* Ground truth: ``poses/NN.txt`` is the pose of the *cam0* (left grey) camera, camera-to-world
  with world = cam0 of frame 0. The rectified cameras differ only by a translation:
  ``P_k = K [I | t_k]``, ``t_k = K^-1 P_k[:, 3]``, so a point has ``x_k = x_0 + t_k`` and the pose
  of camera k is ``C_k = C_0 [I | -t_k]`` (for ``image_2`` about 6 cm to the left of cam0).
  ``ground_truth_frame: camera`` (default) applies it; ``cam0`` gives the file as it is (what
  DPVO evaluates against; it moves every position by the same 6 cm in the camera frame).
* Timestamps: ``times.txt`` (seconds since the sequence start) for frames and ground truth
  alike (line k of ``poses/NN.txt`` is frame k).
* DPVO crops to multiples of 4 (right/bottom) and uses stride 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from autoloop.data.benchmarks.base import (
    BenchmarkDataset,
    BenchmarkSequence,
    EvalDatasetConfig,
)
from autoloop.data.image_stream import Calibration, list_images
from autoloop.data.trajectory_io import DatasetError, read_kitti
from autoloop.geometry.pose_rows import matrices_to_pose_rows, pose_rows_to_matrices

__all__ = ["KittiConfig", "KittiSequence", "KittiDataset", "read_kitti_calib", "read_kitti_times",
           "camera_offset"]

KITTI_SEQUENCES = [f"{i:02d}" for i in range(11)]
_CAMERA_ROW = {"image_0": "P0", "image_1": "P1", "image_2": "P2", "image_3": "P3"}


@dataclass(frozen=True)
class KittiConfig(EvalDatasetConfig):
    """KITTI odometry options (see configs/eval/kitti.yaml)."""

    sequences: list[str] = field(default_factory=lambda: list(KITTI_SEQUENCES))
    stride: int = 2
    multiple: int = 4
    #: camera folder read: image_2 (left colour, DPVO's choice), image_3, image_0 or image_1.
    camera: Literal["image_0", "image_1", "image_2", "image_3"] = "image_2"
    #: 'camera': ground truth moved to the camera read (cam0 pose composed with the rectified
    #: baseline from calib.txt); 'cam0': poses/NN.txt as published.
    ground_truth_frame: Literal["camera", "cam0"] = "camera"


def read_kitti_calib(path: Path) -> dict[str, np.ndarray]:
    """``calib.txt`` -> ``{'P0': (3, 4), ..., 'Tr': (3, 4)}`` (every 'NAME: 12 numbers' line)."""
    if not path.is_file():
        raise DatasetError(f"{path}: KITTI calib.txt not found (expected lines 'P0: 12 numbers' ... 'P3: ...')")
    rows: dict[str, np.ndarray] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        values = rest.split()
        if not sep or len(values) != 12:
            raise DatasetError(f"{path}:{number}: expected 'NAME: 12 numbers' (a 3x4 matrix row-major), got {line[:80]!r}")
        try:
            rows[key.strip()] = np.array([float(v) for v in values]).reshape(3, 4)
        except ValueError:
            raise DatasetError(f"{path}:{number}: not a number in {line[:80]!r}") from None
    return rows


def read_kitti_times(path: Path) -> np.ndarray:
    """``times.txt`` -> ``(N,)`` float64 seconds."""
    if not path.is_file():
        raise DatasetError(f"{path}: KITTI times.txt not found (expected one time in seconds per frame)")
    try:
        stamps = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except ValueError as err:
        raise DatasetError(f"{path}: expected one number (seconds) per line ({err})") from err
    if stamps.ndim != 1 or stamps.size == 0:
        raise DatasetError(f"{path}: expected one number (seconds) per line, got shape {stamps.shape}")
    return stamps


def camera_offset(projection: np.ndarray) -> np.ndarray:
    """``t_k = K^-1 P_k[:, 3]``: the translation from cam0 to rectified camera k coordinates."""
    return np.linalg.solve(projection[:, :3], projection[:, 3])


class KittiSequence(BenchmarkSequence):
    config: KittiConfig

    def __init__(self, name: str, path: Path, config: KittiConfig, poses_file: Path):
        super().__init__(name, path, config)
        self.poses_file = poses_file

    def _projection(self) -> np.ndarray:
        row = _CAMERA_ROW[self.config.camera]
        calib = read_kitti_calib(self.path / "calib.txt")
        if row not in calib:
            raise DatasetError(f"{self.path / 'calib.txt'}: no '{row}:' line (needed for {self.config.camera})")
        return calib[row]

    def _read_frames(self):
        images = list_images(self.path / self.config.camera)
        stamps = read_kitti_times(self.path / "times.txt")
        if stamps.size != len(images):
            raise DatasetError(
                f"{self.path / 'times.txt'}: {stamps.size} times for {len(images)} images in {self.config.camera}/; "
                f"expected one line per image"
            )
        return stamps, images

    def _native_calibration(self) -> Calibration:
        p = self._projection().reshape(-1)
        return Calibration(np.array([p[0], p[5], p[2], p[6]]), None)

    def _read_ground_truth(self):
        if not self.poses_file.is_file():
            raise DatasetError(
                f"{self.poses_file}: KITTI ground truth not found (expected poses/{self.name}.txt, 12 numbers per "
                f"frame; only sequences 00-10 have public ground truth)"
            )
        cam0 = read_kitti(self.poses_file).camera_to_world
        stamps = read_kitti_times(self.path / "times.txt")
        if stamps.size != len(cam0):
            raise DatasetError(f"{self.poses_file}: {len(cam0)} poses but {stamps.size} lines in {self.path / 'times.txt'}")
        if self.config.ground_truth_frame == "cam0":
            return stamps, cam0
        offset = np.eye(4)
        offset[:3, 3] = -camera_offset(self._projection())
        return stamps, matrices_to_pose_rows(pose_rows_to_matrices(cam0) @ offset)


class KittiDataset(BenchmarkDataset):
    name = "kitti"
    config_class = KittiConfig
    layout_help = "<root>/sequences/NN/{image_2/*.png, calib.txt, times.txt} and <root>/poses/NN.txt"
    paper_benchmark = "kitti"

    def paper_name(self, name):
        return name if name in KITTI_SEQUENCES else None

    def _base(self) -> Path:
        for base in (self.root, self.root / "dataset"):
            if (base / "sequences").is_dir():
                return base
        raise DatasetError(f"{self.root}: no sequences/ folder; expected {self.layout_help}")

    def _discover(self):
        base = self._base()
        camera = self.config.camera
        return {p.name: p for p in (base / "sequences").iterdir() if (p / camera).is_dir()}

    def _make_sequence(self, name, path):
        return KittiSequence(name, path, self.config, self._base() / "poses" / f"{name}.txt")
