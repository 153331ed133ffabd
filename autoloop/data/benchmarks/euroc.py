"""EuRoC MAV (ASL layout): ``<seq>/mav0/cam0/{data/*.png, data.csv, sensor.yaml}`` and
``<seq>/mav0/state_groundtruth_estimate0/data.csv``.

Layout (each ``*.zip`` of the ASL release unpacked into a folder named after the sequence)::

    <root>/MH_01_easy/mav0/cam0/data/1403636579763555584.png ...
    <root>/MH_01_easy/mav0/cam0/data.csv          '#timestamp [ns],filename' then 'ns,ns.png'
    <root>/MH_01_easy/mav0/cam0/sensor.yaml       T_BS (cam0 -> body), intrinsics, distortion
    <root>/MH_01_easy/mav0/state_groundtruth_estimate0/data.csv   17 columns, 200 Hz
    <root>/MH_01_easy/mav0/state_groundtruth_estimate0/sensor.yaml T_BS of the GT frame (identity)

* Timestamps are integer nanoseconds; this reader gives seconds (``ns / 1e9``, float64: 0.24 µs
  resolution at 1.4e9 s) for frames and ground truth alike.
* Calibration: ``sensor.yaml`` ``intrinsics: [fu, fv, cu, cv]`` and the radial-tangential
  ``distortion_coefficients: [k1, k2, p1, p2]`` (OpenCV's order), undistorted by
  ``cv2.undistort`` with the same K as DPVO (whose ``calib/euroc.txt`` holds the same numbers).
* Ground truth: ``p_RS_R``, ``q_RS`` (**w, x, y, z**, scalar first) is the pose of the body/IMU
  frame in the world. The camera pose is ``T_W_C = T_W_S · T_BS_gt^-1 · T_BS_cam`` with ``T_BS_cam``
  from ``cam0/sensor.yaml`` (camera -> body) and ``T_BS_gt`` from the ground-truth sensor.yaml
  (identity in every EuRoC sequence; applied when present). DPVO evaluates against its own
  converted files (``datasets/euroc_groundtruth``: cam0 positions at image times); translations
  agree with this to < 1e-5 m.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from autoloop.data.benchmarks.base import (
    BenchmarkDataset,
    BenchmarkSequence,
    EvalDatasetConfig,
)
from autoloop.data.image_stream import Calibration
from autoloop.data.trajectory_io import QUATERNION_TOLERANCE, DatasetError
from autoloop.geometry.pose_rows import matrices_to_pose_rows, pose_rows_to_matrices

__all__ = ["EurocConfig", "EurocSequence", "EurocDataset", "read_sensor_yaml", "read_image_csv",
           "read_groundtruth_csv", "EUROC_SEQUENCES"]

EUROC_SEQUENCES = ["MH_01_easy", "MH_02_easy", "MH_03_medium", "MH_04_difficult", "MH_05_difficult",
                   "V1_01_easy", "V1_02_medium", "V1_03_difficult", "V2_01_easy", "V2_02_medium", "V2_03_difficult"]


@dataclass(frozen=True)
class EurocConfig(EvalDatasetConfig):
    """EuRoC options (see configs/eval/euroc.yaml)."""

    sequences: list[str] = field(default_factory=lambda: list(EUROC_SEQUENCES))
    stride: int = 2
    #: camera folder under mav0/ (cam0 = left, DPVO's choice).
    camera: str = "cam0"
    #: ground-truth folder under mav0/.
    ground_truth_folder: str = "state_groundtruth_estimate0"
    #: the frame the ground truth is taken in: "camera" (the body/IMU pose moved to the camera
    #: by the two T_BS, the imaged camera's path) or "body" (the state estimate as published,
    #: the IMU's path, ~6.5 cm from cam0); the convention guard scores both
    ground_truth_frame: str = "camera"

    def __post_init__(self):
        super().__post_init__()
        if self.ground_truth_frame not in ("camera", "body"):
            raise ValueError(f"ground_truth_frame must be 'camera' or 'body', got {self.ground_truth_frame!r}")


def read_sensor_yaml(path: Path) -> dict:
    """A EuRoC ``sensor.yaml`` (OpenCV ``%YAML:1.0`` header) as a dict, ``T_BS`` as a ``(4, 4)`` array."""
    if not path.is_file():
        raise DatasetError(f"{path}: EuRoC sensor.yaml not found (expected T_BS, intrinsics, distortion_coefficients)")
    text = path.read_text()
    if text.startswith("%YAML"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as err:
        raise DatasetError(f"{path}: not valid YAML ({err})") from err
    if "T_BS" in data:
        block = data["T_BS"]
        try:
            matrix = np.asarray(block["data"], dtype=np.float64).reshape(int(block["rows"]), int(block["cols"]))
        except (KeyError, TypeError, ValueError) as err:
            raise DatasetError(f"{path}: T_BS must be 'rows: 4, cols: 4, data: [16 numbers]' ({err})") from err
        if matrix.shape != (4, 4):
            raise DatasetError(f"{path}: T_BS must be 4x4, got {matrix.shape}")
        rot = matrix[:3, :3]
        if np.abs(rot.T @ rot - np.eye(3)).max() > 1e-3 or np.linalg.det(rot) <= 0:
            raise DatasetError(f"{path}: T_BS rotation block is not a rotation")
        data["T_BS"] = matrix
    return data


def read_image_csv(path: Path) -> tuple[np.ndarray, list[str]]:
    """``cam0/data.csv`` -> ``(int64 ns (N,), file names)``."""
    if not path.is_file():
        raise DatasetError(f"{path}: EuRoC image list not found (expected '#timestamp [ns],filename' then 'ns,name.png')")
    stamps, names = [], []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) != 2:
            raise DatasetError(f"{path}:{number}: expected 'timestamp_ns,filename', got {line[:80]!r}")
        try:
            stamps.append(int(parts[0]))
        except ValueError:
            raise DatasetError(f"{path}:{number}: timestamp {parts[0]!r} is not an integer (nanoseconds)") from None
        names.append(parts[1])
    if not names:
        raise DatasetError(f"{path}: no images listed")
    return np.asarray(stamps, dtype=np.int64), names


def read_groundtruth_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``state_groundtruth_estimate0/data.csv`` -> ``(int64 ns (M,), (M, 7) [p, q_xyzw] sensor-to-world)``.

    Columns: ``timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z`` then velocities and biases (ignored;
    at least the first 8 are required).
    """
    if not path.is_file():
        raise DatasetError(
            f"{path}: EuRoC ground truth not found (expected '#timestamp, p_RS_R_x [m], ..., q_RS_w [], q_RS_x [], ...' CSV)"
        )
    stamps, rows = [], []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(",")
        if len(parts) < 8:
            raise DatasetError(f"{path}:{number}: expected at least 8 comma-separated values "
                               f"'timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z', got {len(parts)}")
        try:
            stamps.append(int(parts[0]))
            rows.append([float(v) for v in parts[1:8]])
        except ValueError:
            raise DatasetError(f"{path}:{number}: not a number in {line[:80]!r}") from None
    if not rows:
        raise DatasetError(f"{path}: no ground-truth rows")
    values = np.asarray(rows)
    norms = np.linalg.norm(values[:, 3:7], axis=1)
    bad = np.flatnonzero(np.abs(norms - 1) > QUATERNION_TOLERANCE)
    if bad.size:
        raise DatasetError(f"{path}: row {int(bad[0]) + 1}: quaternion (w x y z) norm {norms[bad[0]]:.6g}, expected 1")
    quat_xyzw = values[:, [4, 5, 6, 3]] / norms[:, None]
    stamps = np.asarray(stamps, dtype=np.int64)
    if np.any(np.diff(stamps) <= 0):
        raise DatasetError(f"{path}: timestamps must increase")
    return stamps, np.concatenate([values[:, :3], quat_xyzw], axis=1)


def ns_to_seconds(ns: np.ndarray) -> np.ndarray:
    """Integer nanoseconds -> float64 seconds (whole seconds and remainder added separately)."""
    ns = np.asarray(ns, dtype=np.int64)
    return (ns // 1_000_000_000).astype(np.float64) + (ns % 1_000_000_000).astype(np.float64) * 1e-9


class EurocSequence(BenchmarkSequence):
    config: EurocConfig

    @property
    def mav0(self) -> Path:
        return self.path / "mav0"

    @property
    def camera_folder(self) -> Path:
        return self.mav0 / self.config.camera

    def _read_frames(self):
        stamps_ns, names = read_image_csv(self.camera_folder / "data.csv")
        paths = [self.camera_folder / "data" / n for n in names]
        missing = [p for p in paths if not p.is_file()]
        if missing:
            raise DatasetError(f"{missing[0]}: image listed in {self.camera_folder / 'data.csv'} not found "
                               f"({len(missing)} of {len(paths)} missing)")
        self.timestamps_ns = stamps_ns
        return ns_to_seconds(stamps_ns), paths

    def camera_to_body(self) -> np.ndarray:
        """``(4, 4)`` ``T_BS`` of the camera (camera -> body) from its sensor.yaml."""
        data = read_sensor_yaml(self.camera_folder / "sensor.yaml")
        if "T_BS" not in data:
            raise DatasetError(f"{self.camera_folder / 'sensor.yaml'}: no T_BS (camera extrinsics)")
        return data["T_BS"]

    def _native_calibration(self) -> Calibration:
        path = self.camera_folder / "sensor.yaml"
        data = read_sensor_yaml(path)
        try:
            intrinsics = np.asarray(data["intrinsics"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{path}: expected 'intrinsics: [fu, fv, cu, cv]'") from None
        model = data.get("distortion_model", "radial-tangential")
        if model not in ("radial-tangential", "radtan", "plumb_bob"):
            raise DatasetError(f"{path}: distortion_model {model!r} not supported (expected radial-tangential)")
        coeffs = data.get("distortion_coefficients")
        distortion = np.asarray(coeffs, dtype=np.float64) if coeffs is not None else None
        resolution = data.get("resolution")
        if resolution is not None and tuple(int(v) for v in resolution) != self.image_size_hw[::-1]:
            raise DatasetError(
                f"{path}: resolution {list(resolution)} (width, height) but the images are "
                f"{self.image_size_hw[1]}x{self.image_size_hw[0]}; the calibration does not belong to them"
            )
        try:
            return Calibration(intrinsics, distortion)
        except ValueError as err:
            raise DatasetError(f"{path}: {err}") from err

    def _read_ground_truth(self):
        folder = self.mav0 / self.config.ground_truth_folder
        stamps_ns, sensor_to_world = read_groundtruth_csv(folder / "data.csv")
        world_sensor = pose_rows_to_matrices(sensor_to_world)
        gt_yaml = folder / "sensor.yaml"
        sensor_to_body = read_sensor_yaml(gt_yaml).get("T_BS", np.eye(4)) if gt_yaml.is_file() else np.eye(4)
        world_body = world_sensor @ np.linalg.inv(sensor_to_body)
        world_camera = world_body @ self.camera_to_body() if self.config.ground_truth_frame == "camera" else world_body
        return ns_to_seconds(stamps_ns), matrices_to_pose_rows(world_camera)


class EurocDataset(BenchmarkDataset):
    name = "euroc"
    config_class = EurocConfig
    paper_benchmark = "euroc"

    def paper_name(self, name):
        """'MH_01_easy' -> 'MH01', 'V1_02_medium' -> 'V102'."""
        match = re.fullmatch(r"(MH|V[12])_(\d\d)_[a-z]+", name)
        return f"{match.group(1)}{match.group(2)}" if match else None

    layout_help = ("<root>/<sequence>/mav0/cam0/{data/*.png, data.csv, sensor.yaml} and "
                   "<root>/<sequence>/mav0/state_groundtruth_estimate0/data.csv (ASL format)")

    def _discover(self):
        camera = self.config.camera
        found = {p.name: p for p in self.root.iterdir() if (p / "mav0" / camera / "data.csv").is_file()}
        if (self.root / "mav0" / camera / "data.csv").is_file():
            found[self.root.name] = self.root
        return found

    def _make_sequence(self, name, path):
        return EurocSequence(name, path, self.config)
