"""ICL-NUIM, the TUM-compatible release: ``living_room_traj0_frei_png/{rgb/, depth/, associations.txt}``
with ``livingRoom0.gt.freiburg`` (office room: ``traj0_frei_png/``, ``traj0.gt.freiburg``).

Layout (each ``*_frei_png.tar.gz`` unpacked under the root, its ``.gt.freiburg`` file put in
the sequence folder or in ``<root>/TrajectoryGT/``)::

    <root>/living_room_traj0_frei_png/rgb/0.png ...     640x480 colour
    <root>/living_room_traj0_frei_png/depth/0.png ...
    <root>/living_room_traj0_frei_png/associations.txt  'idx depth/idx.png idx rgb/idx.png'
    <root>/living_room_traj0_frei_png/livingRoom0.gt.freiburg   'idx tx ty tz qx qy qz qw'

* Frames: the ``rgb/...`` entries of ``associations.txt`` (the column is found by its ``rgb/``
  prefix), else ``rgb/*.png`` in numeric order (``10.png`` after ``9.png``).
* Timestamps: the dataset has no clock; the first column of both files is the frame index.
  Both become seconds as ``index / frame_rate_hz`` (30 Hz, the nominal rate), so frames and
  ground truth match exactly by index.
* Ground truth: TUM layout, camera-to-world, metres, quaternion scalar last.
* Calibration and the fy sign: ICL-NUIM publishes ``fx = 481.20, fy = -480.00, cx = 319.50,
  cy = 239.50`` (640x480, no distortion). The negative fy is the POV-Ray renderer's camera:
  x right, **y up**, z forward, so image rows grow with -y. The ``.gt.freiburg`` poses keep that
  camera frame: their frame-to-frame motions equal those of the POV-Ray render commands
  without any axis flip (checked on office kt0 against the living-room kt0 commands: 3.8 mm
  mean difference over 20-frame steps without a flip, 78 mm with y flipped). The project's
  camera is y-down with fy > 0, so with ``ground_truth_flip_y`` (default) this reader reflects
  the y axis of world and camera, ``C -> F C F`` with ``F = diag(1, -1, 1)`` (a proper rotation
  again), and uses ``fy = +480`` (configs/eval/calib/icl_nuim.txt, the file DPVO's
  ``evaluate_icl_nuim.py`` points to but never committed). The reflection is an isometry, so
  the ATE after Sim(3) alignment is the same as with the file's own poses and fy = -480.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autoloop.data.benchmarks.base import BenchmarkDataset, BenchmarkSequence, EvalDatasetConfig
from autoloop.data.image_stream import list_images
from autoloop.data.trajectory_io import DatasetError, read_tum

__all__ = ["IclNuimConfig", "IclNuimSequence", "IclNuimDataset", "ICL_SEQUENCES", "dpvo_association",
           "ground_truth_name", "sequence_key", "flip_y"]

ICL_SEQUENCES = ([f"living_room_traj{k}_frei_png" for k in range(4)] + [f"traj{k}_frei_png" for k in range(4)])


@dataclass(frozen=True)
class IclNuimConfig(EvalDatasetConfig):
    """ICL-NUIM options (see configs/eval/icl-nuim.yaml)."""

    sequences: list[str] = field(default_factory=lambda: list(ICL_SEQUENCES))
    stride: int = 2
    calibration: str | None = "calib/icl_nuim.txt"
    #: frames per second used to turn frame indices into seconds (ICL-NUIM renders at 30 Hz).
    frame_rate_hz: float = 30.0
    #: association file in the sequence folder (used when present).
    association_file: str = "associations.txt"
    #: reflect y of world and camera (C -> F C F): the files' y-up camera becomes the project's
    #: y-down camera that goes with fy = +480 (see the module docstring).
    ground_truth_flip_y: bool = True
    #: how estimates meet the ground truth: "exact" (each frame its own index) or "dpvo"
    #: (upstream's evaluate_icl_nuim.py: the strided estimates get the timestamps
    #: ``arange(1, L + 1, stride)``, so estimate frame ``s·j`` meets ground-truth frame ``s·j + 1``
    #: and only the first ``ceil(L / s)`` estimates are scored; see ``dpvo_association``)
    association: str = "exact"

    def __post_init__(self):
        super().__post_init__()
        if self.association not in ("exact", "dpvo"):
            raise ValueError(f"association must be 'exact' or 'dpvo', got {self.association!r}")
        if self.frame_rate_hz <= 0:
            raise ValueError(f"frame_rate_hz must be > 0, got {self.frame_rate_hz}")


_NAME = re.compile(r"(living_room_|office_room_)?traj(\d+)(_frei_png|_loop)?")


def sequence_key(sequence: str) -> tuple[str, int] | None:
    """``('lr' | 'of', k)`` of any ICL-NUIM folder name: the TUM-compatible release's
    ``living_room_trajK_frei_png`` / ``trajK_frei_png`` or DPVO's ``living_room_trajK_loop`` /
    ``office_room_trajK_loop``; None for other names."""
    match = _NAME.fullmatch(sequence)
    if match is None:
        return None
    return ("lr" if match.group(1) == "living_room_" else "of", int(match.group(2)))


def ground_truth_name(sequence: str) -> str:
    """``living_room_traj2_frei_png`` -> ``livingRoom2.gt.freiburg``; ``traj1_frei_png`` -> ``traj1.gt.freiburg``."""
    key = sequence_key(sequence)
    if key is None:
        return f"{sequence}.gt.freiburg"
    return f"livingRoom{key[1]}.gt.freiburg" if key[0] == "lr" else f"traj{key[1]}.gt.freiburg"


def flip_y(camera_to_world: np.ndarray) -> np.ndarray:
    """``(N, 7)`` poses ``C -> F C F``, ``F = diag(1, -1, 1)``: ``t -> (tx, -ty, tz)``,
    ``R -> F R F`` (quaternion ``(-qx, qy, -qz, qw)``; its own inverse)."""
    out = np.asarray(camera_to_world, dtype=np.float64).copy()
    out[:, [1, 3, 5]] *= -1.0
    return out


def dpvo_association(timestamps: np.ndarray, stride: int, frame_rate_hz: float) -> np.ndarray:
    """Upstream's ICL-NUIM estimate timestamps: ``arange(1, L + 1, stride)`` frame indices (in
    seconds at ``frame_rate_hz``) for the L strided estimates, so the j-th estimate (frame
    ``stride·j``) is dated as frame ``stride·j + 1`` and only the first ``ceil(L / stride)`` are
    dated at all. Returns those ``ceil(L / stride)`` timestamps."""
    count = len(np.asarray(timestamps))
    return np.arange(1, count + 1, stride, dtype=np.float64) / frame_rate_hz


def _index_of(path: Path, source: Path, number: int) -> int:
    try:
        return int(path.stem)
    except ValueError:
        raise DatasetError(f"{source}:{number}: image name {path.name!r} is not a frame index") from None


class IclNuimSequence(BenchmarkSequence):
    config: IclNuimConfig

    def __init__(self, name, path, config, root: Path):
        super().__init__(name, path, config)
        self.root = root

    def _read_frames(self):
        assoc = self.path / self.config.association_file
        indices, paths = [], []
        if assoc.is_file():
            for number, line in enumerate(assoc.read_text().splitlines(), start=1):
                parts = line.split()
                if not parts or parts[0].startswith("#"):
                    continue
                rgb = [i for i, p in enumerate(parts) if p.startswith("rgb/")]
                if len(parts) != 4 or len(rgb) != 1 or rgb[0] == 0:
                    raise DatasetError(f"{assoc}:{number}: expected 'idx depth/idx.png idx rgb/idx.png', got {line[:80]!r}")
                try:
                    indices.append(float(parts[rgb[0] - 1]))
                except ValueError:
                    raise DatasetError(f"{assoc}:{number}: frame index {parts[rgb[0] - 1]!r} is not a number") from None
                paths.append(self.path / parts[rgb[0]])
            missing = [p for p in paths if not p.is_file()]
            if missing:
                raise DatasetError(f"{missing[0]}: image listed in {assoc} not found ({len(missing)} missing)")
        else:  # rgb/*.png, or (DPVO's living_room_trajK_loop folders) the images in the folder itself
            folder = self.path / "rgb" if (self.path / "rgb").is_dir() else self.path
            images = list_images(folder)
            keyed = sorted((_index_of(p, folder, 0), p) for p in images)
            indices, paths = [float(k) for k, _ in keyed], [p for _, p in keyed]
        return np.asarray(indices) / self.config.frame_rate_hz, paths

    def ground_truth_file(self) -> Path:
        name = ground_truth_name(self.path.name if sequence_key(self.path.name) is not None else self.name)
        candidates = [self.path / name, self.root / "TrajectoryGT" / name]
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        inside = sorted(self.path.glob("*.gt.freiburg"))
        if len(inside) == 1:
            return inside[0]
        raise DatasetError(
            f"{self.path}: ICL-NUIM ground truth not found; expected {candidates[0]} or {candidates[1]} "
            f"('idx tx ty tz qx qy qz qw' per line)"
        )

    def _read_ground_truth(self):
        traj = read_tum(self.ground_truth_file())
        poses = traj.camera_to_world
        if self.config.ground_truth_flip_y:
            poses = flip_y(poses)
        return traj.timestamps / self.config.frame_rate_hz, poses


class IclNuimDataset(BenchmarkDataset):
    name = "icl-nuim"
    config_class = IclNuimConfig
    layout_help = ("<root>/living_room_trajK_frei_png/{rgb/*.png, associations.txt, livingRoomK.gt.freiburg} "
                   "(office: trajK_frei_png/, trajK.gt.freiburg)")

    paper_benchmark = "icl_nuim"

    def paper_name(self, name):
        """'living_room_traj0_frei_png' -> 'lr-kt0', 'traj2_frei_png' -> 'of-kt2'."""
        key = sequence_key(name)
        return f"{key[0]}-kt{key[1]}" if key is not None and key[1] <= 3 else None

    def _discover(self):
        found = {p.name: p for p in self.root.iterdir() if p.is_dir() and ((p / "rgb").is_dir() or (
            sequence_key(p.name) is not None and any(p.glob("*.png"))))}
        if (self.root / "rgb").is_dir():
            found[self.root.name] = self.root
        # a configured name also finds the same trajectory under the other naming convention
        # (DPVO's living_room_trajK_loop / office_room_trajK_loop)
        by_key: dict[tuple, list[str]] = {}
        for name in found:
            by_key.setdefault(sequence_key(name), []).append(name)
        for wanted in self.config.sequences:
            matches = by_key.get(sequence_key(wanted), []) if sequence_key(wanted) is not None else []
            if wanted not in found and len(matches) == 1:
                found[wanted] = found[matches[0]]
        return found

    def _make_sequence(self, name, path):
        return IclNuimSequence(name, path, self.config, self.root)
