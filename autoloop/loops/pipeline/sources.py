"""The sequences the loop database reads: TartanAir-layout folders, poses optional.

``autoloop.data.tartanair`` requires ``pose_left.txt``; the loop database also processes
sequences without poses (they just get no ground-truth fields), and must name a bad frame
and go on past it with ``--skip-bad``. So this module indexes folders itself but uses the
TartanAir reader's own pieces for everything that carries a convention: the pose file is
read by ``read_tartanair_ned`` and converted by ``ned_to_camera_frame`` (the project's one
NED conversion), and the intrinsics come from ``sequence_intrinsics`` (the folder's
``intrinsics.txt`` when present, else the TartanAir defaults scaled to the image size), the
same function the reader and the trainer use.
"""

from __future__ import annotations

import fnmatch
import os
from pathlib import Path
from typing import Optional

import numpy as np

from autoloop.errors import AutoLoopError

__all__ = ["BadFrameError", "LoopSequence", "discover_sequences"]

IMAGE_DIR, DEPTH_DIR, POSE_FILE = "image_left", "depth_left", "pose_left.txt"


class BadFrameError(AutoLoopError, RuntimeError):
    """One frame's file is unreadable; ``path`` and ``frame`` say which."""

    def __init__(self, path: Path, frame: int, message: str):
        super().__init__(f"{path}: {message}")
        self.path, self.frame, self.message = Path(path), frame, message

    def __reduce__(self):  # picklable across extraction processes
        return BadFrameError, (self.path, self.frame, self.message)


def discover_sequences(root: str | Path, pattern: Optional[str] = None) -> list[tuple[str, Path]]:
    """``(name, folder)`` of every folder under ``root`` holding ``image_left/*.png``.

    ``name`` is the folder relative to ``root`` (``'.'`` when root is itself a sequence),
    with ``/`` separators; ``pattern`` (shell glob, e.g. ``'office*/*/Easy/*'``) selects names.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: dataset root is not a folder")
    found, seen = [], set()
    for current, dirs, _ in os.walk(root, followlinks=True):  # datasets are often symlinked together
        folder = Path(current)
        real = os.path.realpath(folder)
        if real in seen:  # a link cycle, or the same folder linked twice
            dirs[:] = []
            continue
        seen.add(real)
        image_dir = folder / IMAGE_DIR
        if image_dir.is_dir() and any(image_dir.glob("*.png")):
            found.append(folder)
            dirs[:] = []
        else:
            dirs.sort()
    out = []
    for folder in sorted(found):
        name = folder.relative_to(root).as_posix()
        if pattern is None or fnmatch.fnmatch(name, pattern) or fnmatch.fnmatch(folder.name, pattern):
            out.append((name, folder))
    return out


class LoopSequence:
    """Frames, optional depth and optional camera_to_world poses of one sequence folder.

    Attributes:
        name: name in the database (folder relative to the dataset root).
        path: the folder.
        image_paths: sorted ``image_left/*.png``.
        depth_paths: sorted ``depth_left/*.npy`` or None.
        camera_to_world: ``(N, 7)`` float64 ``[t, q_xyzw]`` in camera axes, or None.
        intrinsics: ``(fx, fy, cx, cy)``: ``intrinsics.txt`` of the folder, else the TartanAir
            defaults scaled to the image size.
        has_intrinsics_file: whether the folder has its own ``intrinsics.txt``.
        image_size: ``(width, height)`` of the first readable image.
    """

    def __init__(self, name: str, path: str | Path):
        from autoloop.data.tartanair import INTRINSICS_FILE, DatasetError, sequence_intrinsics
        from autoloop.data.trajectory_io import ned_to_camera_frame, read_tartanair_ned

        self.name, self.path = name, Path(path)
        self.image_paths = sorted((self.path / IMAGE_DIR).glob("*.png"))
        if not self.image_paths:
            raise DatasetError(f"{self.path / IMAGE_DIR}: no PNG images")
        depth_dir = self.path / DEPTH_DIR
        self.depth_paths = sorted(depth_dir.glob("*.npy")) if depth_dir.is_dir() else None
        if self.depth_paths is not None and len(self.depth_paths) != len(self.image_paths):
            raise DatasetError(f"{self.path}: {len(self.depth_paths)} depth maps in {DEPTH_DIR}/ but "
                               f"{len(self.image_paths)} images in {IMAGE_DIR}/; expected one .npy per image")
        self.camera_to_world: Optional[np.ndarray] = None
        pose_file = self.path / POSE_FILE
        if pose_file.is_file():
            poses_ned, _ = read_tartanair_ned(pose_file)
            if len(poses_ned) != len(self.image_paths):
                raise DatasetError(f"{pose_file}: {len(poses_ned)} poses for {len(self.image_paths)} images in "
                                   f"{IMAGE_DIR}/; expected one pose line per image")
            self.camera_to_world = ned_to_camera_frame(poses_ned)
        self.image_size = self._first_size()
        self.has_intrinsics_file = (self.path / INTRINSICS_FILE).is_file()
        self.intrinsics = tuple(float(v) for v in sequence_intrinsics(self.path, self.image_size[::-1]))

    def _first_size(self) -> tuple[int, int]:
        import cv2

        for path in self.image_paths:
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is not None:
                return int(image.shape[1]), int(image.shape[0])
        raise BadFrameError(self.image_paths[0], 0, "no image of the sequence can be read")

    def __len__(self) -> int:
        return len(self.image_paths)

    @property
    def has_poses(self) -> bool:
        return self.camera_to_world is not None

    @property
    def has_depth(self) -> bool:
        return self.depth_paths is not None

    def load_image(self, index: int) -> np.ndarray:
        """``(H, W, 3)`` uint8 BGR; raises ``BadFrameError`` naming the file."""
        import cv2

        path = self.image_paths[index]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise BadFrameError(path, index, "cannot read image (missing, truncated or not a PNG)")
        if (image.shape[1], image.shape[0]) != self.image_size:
            raise BadFrameError(path, index, f"image is {image.shape[1]}x{image.shape[0]}, expected "
                                             f"{self.image_size[0]}x{self.image_size[1]} like the first frame")
        return image

    def load_depth(self, index: int) -> np.ndarray:
        """``(H, W)`` float32 metric z-depth; raises ``BadFrameError`` naming the file."""
        if self.depth_paths is None:
            raise BadFrameError(self.path / DEPTH_DIR, index, "sequence has no depth")
        path = self.depth_paths[index]
        try:
            depth = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise BadFrameError(path, index, f"cannot read depth map ({err})") from None
        if depth.ndim != 2 or (depth.shape[1], depth.shape[0]) != self.image_size:
            raise BadFrameError(path, index, f"depth has shape {depth.shape}, expected "
                                             f"({self.image_size[1]}, {self.image_size[0]})")
        return depth.astype(np.float32, copy=False)
