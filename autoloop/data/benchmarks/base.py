"""The one interface of every benchmark reader: config, dataset (list of sequences), sequence.

A reader reads a benchmark's *own* on-disk layout. Per sequence it gives

* ``frames(stride)``: ``(timestamp_seconds, image_path)`` pairs, timestamps in seconds (EuRoC
  nanoseconds are divided by 1e9; datasets without a clock use ``index / frame_rate_hz``);
* ``calibration`` (raw camera + distortion), ``preprocessor`` (undistort, crop) and
  ``intrinsics`` (after undistortion and crop); ``iter_images(stride)`` yields preprocessed
  uint8 BGR images;
* ``ground_truth()``: ``(timestamps (M,), camera_to_world SE3 (M,))`` of *the camera whose images
  are read* (extrinsics applied where the benchmark's ground truth is another frame), at the
  ground truth's own timestamps (association is the evaluator's job);
* ``depth(i)`` / ``depth_paths``: only on generated data, z-depth of the undistorted image in
  the side folder ``config.depth_folder`` (``<image stem>.npy``, float32 metres).

Calibration precedence: the per-sequence file ``config.calibration_override_file`` when present
(only the synthetic generator writes one), else ``config.calibration`` (numbers or a file), else
the calibration the benchmark's own files carry (KITTI ``calib.txt``, EuRoC ``sensor.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Iterator, Optional

import numpy as np

from autoloop.data.image_stream import Calibration, ImagePreprocessor, parse_calibration, read_image
from autoloop.data.trajectory_io import DatasetError

__all__ = [
    "CONFIG_DIR",
    "EvalDatasetConfig",
    "BenchmarkSequence",
    "BenchmarkDataset",
]

#: ``configs/eval`` of the repository: default configs and relative calibration paths live here.
CONFIG_DIR = Path(__file__).resolve().parents[3] / "configs" / "eval"


@dataclass(frozen=True)
class EvalDatasetConfig:
    """Fields shared by every benchmark (each benchmark's YAML documents its values)."""

    #: sequences to evaluate, by the names ``sequence_names()`` uses; empty = every one found.
    sequences: list[str] = field(default_factory=list)
    #: keep every ``stride``-th frame (DPVO's evaluation default for the benchmark).
    stride: int = 1
    #: raw-camera calibration ``"fx fy cx cy [k1 k2 p1 p2 [k3]]"`` or a file with that line
    #: (relative paths: to configs/eval/); None = from the benchmark's own files.
    calibration: Optional[str] = None
    #: a file of that name in the sequence folder overrides the calibration (the synthetic
    #: generator writes it when it renders at another resolution); None = never look.
    calibration_override_file: Optional[str] = "autoloop_calibration.txt"
    #: pixels removed after undistortion, ``[top, bottom, left, right]``; None = none.
    crop: Optional[tuple[int, int, int, int]] = None
    #: then crop right/bottom to multiples of this (DPVO: KITTI 4, others 16).
    multiple: int = 16
    #: side folder (in the sequence folder) with per-frame z-depth ``<image stem>.npy`` (generated data only).
    depth_folder: str = "depth_autoloop"
    #: largest timestamp difference (s) when the evaluator associates estimate and ground truth.
    association_max_diff: float = 0.01
    #: the clock the VO's motion model sees: "index" (the k-th tracked frame at time k, so the
    #: gap ratio is exactly 1: upstream DPVO for EuRoC, KITTI, ICL-NUIM and TartanAir) or
    #: "timestamp" (the frames' own seconds: upstream for TUM). The trajectory is written with
    #: the frames' timestamps either way.
    vo_time: str = "index"
    #: score trial 0 also under the other value of the benchmark's frame-convention setting
    #: (ICL-NUIM ``ground_truth_flip_y``, KITTI ``ground_truth_frame``) and fail the sequence,
    #: naming the setting, when that one aligns clearly better (autoloop.eval.conventions)
    convention_check: bool = True

    def __post_init__(self):
        if self.vo_time not in ("index", "timestamp"):
            raise ValueError(f"vo_time must be 'index' or 'timestamp', got {self.vo_time!r}")
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if self.multiple < 1:
            raise ValueError(f"multiple must be >= 1, got {self.multiple}")
        if self.crop is not None and min(self.crop) < 0:
            raise ValueError(f"crop [top, bottom, left, right] must be >= 0, got {list(self.crop)}")
        if self.association_max_diff <= 0:
            raise ValueError(f"association_max_diff must be > 0, got {self.association_max_diff}")


class BenchmarkSequence:
    """One sequence of a benchmark. Subclasses implement ``_read_frames``, ``_read_ground_truth``
    and, where the benchmark's files carry one, ``_native_calibration``."""

    def __init__(self, name: str, path: Path, config: EvalDatasetConfig):
        self.name = name
        self.path = Path(path)
        self.config = config
        self._frames: tuple[np.ndarray, list[Path]] | None = None
        self._calibration: Calibration | None = None
        self._preprocessor: ImagePreprocessor | None = None
        self._image_size_hw: tuple[int, int] | None = None

    # ------------------------------------------------------------------ to implement

    def _read_frames(self) -> tuple[np.ndarray, list[Path]]:
        """``(timestamps (N,) float64 seconds, image paths)`` of every frame, in time order."""
        raise NotImplementedError

    def _read_ground_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """``(timestamps (M,) seconds, (M, 7) camera-to-world rows of the imaged camera)``."""
        raise NotImplementedError

    def _native_calibration(self) -> Calibration:
        raise DatasetError(
            f"{self.path}: this benchmark's files carry no calibration; set 'calibration' in its configs/eval YAML"
        )

    # ------------------------------------------------------------------ frames

    def _all_frames(self) -> tuple[np.ndarray, list[Path]]:
        if self._frames is None:
            stamps, paths = self._read_frames()
            stamps = np.asarray(stamps, dtype=np.float64)
            if len(paths) == 0:
                raise DatasetError(f"{self.path}: sequence has no frames")
            if stamps.shape != (len(paths),):
                raise DatasetError(f"{self.path}: {stamps.shape[0]} timestamps for {len(paths)} images")
            steps = np.diff(stamps)
            if steps.size and np.any(steps <= 0):
                i = int(np.flatnonzero(steps <= 0)[0])
                raise DatasetError(
                    f"{self.path}: frame timestamps must increase; frame {i + 1} ({paths[i + 1].name}, "
                    f"{stamps[i + 1]!r}) is not after frame {i} ({paths[i].name}, {stamps[i]!r})"
                )
            self._frames = (stamps, list(paths))
        return self._frames

    def frames(self, stride: int | None = None) -> list[tuple[float, Path]]:
        """``(timestamp_seconds, image_path)`` of every ``stride``-th frame (default: the config's)."""
        stride = self.config.stride if stride is None else int(stride)
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        stamps, paths = self._all_frames()
        return [(float(stamps[i]), paths[i]) for i in range(0, len(paths), stride)]

    def frame_indices(self, stride: int | None = None) -> list[int]:
        """Indices (into the stride-1 frame list, as :meth:`depth` takes them) of :meth:`frames`."""
        stride = self.config.stride if stride is None else int(stride)
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        return list(range(0, len(self), stride))

    @property
    def timestamps(self) -> np.ndarray:
        """``(N,)`` float64 seconds of every frame (stride 1)."""
        return self._all_frames()[0].copy()

    @property
    def image_paths(self) -> list[Path]:
        return list(self._all_frames()[1])

    def __len__(self) -> int:
        return len(self._all_frames()[1])

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {str(self.path)!r})"

    @property
    def image_size_hw(self) -> tuple[int, int]:
        """``(H, W)`` of the raw images (read from the first frame)."""
        if self._image_size_hw is None:
            first = read_image(self._all_frames()[1][0])
            self._image_size_hw = (int(first.shape[0]), int(first.shape[1]))
        return self._image_size_hw

    # ------------------------------------------------------------------ camera

    @property
    def calibration(self) -> Calibration:
        """The raw camera (see the module docstring for where it comes from)."""
        if self._calibration is None:
            override = self.config.calibration_override_file
            if override and (self.path / override).is_file():
                self._calibration = parse_calibration(self.path / override)
            elif self.config.calibration is not None:
                self._calibration = self._configured_calibration(self.config.calibration)
            else:
                self._calibration = self._native_calibration()
        return self._calibration

    @staticmethod
    def _configured_calibration(value: str) -> Calibration:
        text = value.strip()
        if text and (text[0].isdigit() or text[0] in "+-."):
            return parse_calibration(text)
        path = Path(text)
        return parse_calibration(path if path.is_absolute() else CONFIG_DIR / path)

    @property
    def preprocessor(self) -> ImagePreprocessor:
        """Undistortion and crop for this sequence's raw images."""
        if self._preprocessor is None:
            self._preprocessor = ImagePreprocessor(self.calibration, self.image_size_hw, self.config.crop,
                                                   self.config.multiple)
        return self._preprocessor

    @property
    def intrinsics(self) -> np.ndarray:
        """``(4,)`` float64 ``[fx, fy, cx, cy]`` of the preprocessed images."""
        return self.preprocessor.intrinsics.copy()

    def load_image(self, index: int) -> np.ndarray:
        """Frame ``index`` (stride 1), preprocessed: ``(H', W', 3)`` uint8 BGR."""
        return self.preprocessor(read_image(self._all_frames()[1][index]))

    def iter_images(self, stride: int | None = None) -> Iterator[tuple[float, np.ndarray]]:
        """Yields ``(timestamp_seconds, preprocessed (H', W', 3) uint8 BGR)`` for every ``stride``-th frame."""
        prep = self.preprocessor
        for stamp, path in self.frames(stride):
            yield stamp, prep(read_image(path))

    # ------------------------------------------------------------------ ground truth

    def ground_truth_np(self) -> tuple[np.ndarray, np.ndarray]:
        """``(timestamps (M,) float64 s, camera_to_world (M, 7) float64)`` of the imaged camera."""
        stamps, poses = self._read_ground_truth()
        return np.asarray(stamps, dtype=np.float64), np.asarray(poses, dtype=np.float64)

    def ground_truth(self):
        """``(timestamps (M,) numpy float64 s, camera_to_world SE3 of batch shape (M,), float64)``."""
        import torch

        from autoloop.geometry import SE3

        stamps, poses = self.ground_truth_np()
        return stamps, SE3(torch.from_numpy(poses.copy()))

    # ------------------------------------------------------------------ side-folder depth

    @property
    def depth_paths(self) -> list[Path] | None:
        """``<depth_folder>/<image stem>.npy`` per frame (stride 1), or None when the folder is absent."""
        folder = self.path / self.config.depth_folder
        if not folder.is_dir():
            return None
        paths = [folder / f"{p.stem}.npy" for p in self._all_frames()[1]]
        missing = [p for p in paths if not p.is_file()]
        if missing:
            raise DatasetError(
                f"{folder}: {len(missing)} of {len(paths)} depth maps missing (first: {missing[0].name}); expected "
                f"one <image stem>.npy per image"
            )
        return paths

    @property
    def has_depth(self) -> bool:
        return (self.path / self.config.depth_folder).is_dir()

    def depth(self, frame_index: int) -> np.ndarray:
        """z-depth (m) of frame ``frame_index`` (stride 1), cropped like the images: ``(H', W')`` float32."""
        paths = self.depth_paths
        if paths is None:
            raise DatasetError(
                f"{self.path}: no {self.config.depth_folder}/ folder (only generated sequences carry depth)"
            )
        path = paths[frame_index]
        try:
            depth = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path}: cannot read depth map ({err})") from err
        if depth.shape != self.image_size_hw:
            raise DatasetError(f"{path}: depth is {depth.shape}, images are {self.image_size_hw} (H, W)")
        return np.ascontiguousarray(self.preprocessor.crop_array(depth).astype(np.float32, copy=False))


class BenchmarkDataset:
    """A benchmark root. Subclasses set ``name``, ``config_class`` and implement ``_discover``."""

    name: ClassVar[str] = ""
    config_class: ClassVar[type] = EvalDatasetConfig
    #: where to get the data and the layout expected under ``root`` (used in error messages).
    layout_help: ClassVar[str] = ""
    #: the ``benchmark`` column of the paper's result tables (published_results.csv).
    paper_benchmark: ClassVar[str] = ""

    def __init__(self, root: str | Path, config: EvalDatasetConfig | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: {self.name} root is not a folder; expected {self.layout_help}")
        self.config = config if config is not None else self.config_class()
        if not isinstance(self.config, self.config_class):
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got {type(self.config).__name__}")
        self._found: dict[str, Path] | None = None

    def _discover(self) -> dict[str, Path]:
        """Every sequence found under the root: name -> folder."""
        raise NotImplementedError

    def _make_sequence(self, name: str, path: Path) -> BenchmarkSequence:
        raise NotImplementedError

    def found(self) -> dict[str, Path]:
        if self._found is None:
            self._found = dict(sorted(self._discover().items()))
        return self._found

    def sequence_names(self) -> list[str]:
        """The configured sequences that exist under the root (config order), or all found ones
        when ``config.sequences`` is empty.

        Raises:
            DatasetError: none found (the message gives the expected layout).
        """
        found = self.found()
        names = [n for n in self.config.sequences if n in found] if self.config.sequences else list(found)
        if not names:
            wanted = f" (configured: {', '.join(self.config.sequences)})" if self.config.sequences else ""
            raise DatasetError(f"{self.root}: no {self.name} sequence found{wanted}; expected {self.layout_help}")
        return names

    def missing_sequences(self) -> list[str]:
        """Configured sequences absent from the root."""
        found = self.found()
        return [n for n in self.config.sequences if n not in found]

    def sequence(self, name: str) -> BenchmarkSequence:
        found = self.found()
        if name not in found:
            raise DatasetError(
                f"{self.root}: no {self.name} sequence {name!r} (found: {', '.join(found) or 'none'}); "
                f"expected {self.layout_help}"
            )
        return self._make_sequence(name, found[name])

    def paper_name(self, name: str) -> str | None:
        """The row name of sequence ``name`` in the paper's tables (e.g. EuRoC 'MH_01_easy' -> 'MH01'),
        None when the paper has no such row."""
        return None

    def sequences(self) -> list[BenchmarkSequence]:
        return [self.sequence(n) for n in self.sequence_names()]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r})"

