"""TartanAir sequence reader: images, metric depth, camera-to-world poses in camera axes.

A sequence is any folder holding ``image_left/*.png`` and ``pose_left.txt`` (``depth_left/*.npy``
optional); :func:`find_sequences` finds them recursively under a root, so both the official layout
``<root>/<scene>/<scene>/<Easy|Hard>/P###/`` and the synthetic scenes of
:mod:`autoloop.data.synthetic` work.

Conventions (see ``dpvo_facts.md`` section f):

* ``pose_left.txt`` rows are camera-to-world in TartanAir's NED axes; they are converted once,
  by :func:`autoloop.data.trajectory_io.ned_to_camera_frame` (upstream's column reorder
  ``[1, 2, 0, 4, 5, 3, 6]``), to camera axes x right, y down, z forward for world and body.
  Poses stay camera-to-world here; the model inverts them to world-to-camera.
* Images are returned exactly as OpenCV reads them: uint8 **BGR** (DPVO expects BGR).
* Depths are metric (metres, z along the optical axis) as stored. The training loader divides
  depths and translations by :data:`DEPTH_SCALE` and replaces ``inf`` by 1; this reader does not.
* Intrinsics default to fx = fy = 320, cx = 320, cy = 240 at 640x480, scaled with the resolution.
  An optional ``intrinsics.txt`` in the sequence folder (one line ``fx fy cx cy`` in pixels at the
  folder's image size) overrides them: :func:`sequence_intrinsics` is the one place that decides,
  used by this reader, the loop database and the trainer.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from autoloop.data.trajectory_io import DatasetError, ned_to_camera_frame, read_tartanair_ned

__all__ = [
    "DEPTH_SCALE",
    "DEFAULT_INTRINSICS",
    "DEFAULT_IMAGE_SIZE",
    "DatasetError",
    "TartanAirSequence",
    "find_sequences",
    "scaled_intrinsics",
    "sequence_intrinsics",
    "INTRINSICS_FILE",
]

#: Upstream DPVO divides TartanAir depths and translations by this factor when training
#: (applied by the training loader, not by this reader, which returns metres).
DEPTH_SCALE = 5.0

#: TartanAir pinhole intrinsics ``(fx, fy, cx, cy)`` at :data:`DEFAULT_IMAGE_SIZE`.
DEFAULT_INTRINSICS = (320.0, 320.0, 320.0, 240.0)

#: ``(width, height)`` at which :data:`DEFAULT_INTRINSICS` hold.
DEFAULT_IMAGE_SIZE = (640, 480)

IMAGE_DIR = "image_left"
DEPTH_DIR = "depth_left"
POSE_FILE = "pose_left.txt"
INTRINSICS_FILE = "intrinsics.txt"


def scaled_intrinsics(width: int, height: int, base=DEFAULT_INTRINSICS, base_size=DEFAULT_IMAGE_SIZE):
    """Intrinsics ``(fx, fy, cx, cy)`` of ``base`` rescaled from ``base_size`` to ``width x height``.

    x quantities scale with the width ratio, y quantities with the height ratio (what resizing
    the image does; the synthetic renderer uses the same numbers).
    """
    sx, sy = width / base_size[0], height / base_size[1]
    fx, fy, cx, cy = base
    return (fx * sx, fy * sy, cx * sx, cy * sy)


def read_intrinsics_file(path: str | Path) -> tuple[float, float, float, float]:
    """Parse an ``intrinsics.txt``: four numbers ``fx fy cx cy`` (pixels); ``#`` starts a comment.

    Raises:
        DatasetError: naming the file when it does not hold exactly four finite numbers with
            positive focal lengths.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: cannot read intrinsics file ({err})") from err
    tokens = [tok for line in text.splitlines() for tok in line.split("#", 1)[0].split()]
    try:
        values = [float(tok) for tok in tokens]
    except ValueError:
        values = []
    if len(values) != 4 or not all(np.isfinite(values)) or values[0] <= 0 or values[1] <= 0:
        raise DatasetError(
            f"{path}: expected one line 'fx fy cx cy' (four numbers in pixels, fx and fy > 0), got {text.strip()[:80]!r}"
        )
    return tuple(values)


def sequence_intrinsics(folder: str | Path, image_hw: tuple[int, int]) -> tuple[float, float, float, float]:
    """Pinhole intrinsics ``(fx, fy, cx, cy)`` of the sequence in ``folder`` at its image size.

    ``folder/intrinsics.txt`` (``fx fy cx cy`` at the folder's own image size) wins when present;
    otherwise the TartanAir defaults scaled to ``image_hw``.

    Args:
        folder: the sequence folder.
        image_hw: ``(height, width)`` of the sequence's images.
    """
    path = Path(folder) / INTRINSICS_FILE
    if path.is_file():
        return read_intrinsics_file(path)
    height, width = image_hw
    return scaled_intrinsics(int(width), int(height))


def _is_sequence(folder: Path) -> bool:
    image_dir = folder / IMAGE_DIR
    return (folder / POSE_FILE).is_file() and image_dir.is_dir() and any(image_dir.glob("*.png"))


def find_sequences(root: str | Path) -> list[Path]:
    """All sequence folders under ``root`` (``root`` itself included), sorted.

    A folder counts when it holds ``pose_left.txt`` and an ``image_left`` folder with at least one
    PNG; folders inside a sequence are not searched further.

    Args:
        root: a sequence folder or any folder above sequences.

    Returns:
        Sorted list of sequence folders (may be empty).
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset root is not a folder")
    found = []
    for current, dirs, _files in os.walk(root):
        folder = Path(current)
        if _is_sequence(folder):
            found.append(folder)
            dirs[:] = []  # a sequence's own sub-folders hold thousands of frames, not sequences
        else:
            dirs.sort()
    return sorted(found)


class TartanAirSequence:
    """One TartanAir-layout sequence.

    Attributes:
        path: the sequence folder.
        image_paths: sorted ``image_left/*.png`` paths, one per frame.
        depth_paths: sorted ``depth_left/*.npy`` paths or None when there is no depth folder.
        camera_to_world_np: ``(N, 7)`` float64 poses ``[t, q_xyzw]`` in camera axes.
        poses_ned: ``(N, 7)`` float64 rows as stored in ``pose_left.txt`` (quaternions normalised).
        image_size: ``(width, height)`` of the first image.
        intrinsics: ``(fx, fy, cx, cy)``: the ``intrinsics`` argument, else the folder's
            ``intrinsics.txt``, else the TartanAir defaults scaled to the image size.
    """

    def __init__(self, path: str | Path, intrinsics: tuple[float, float, float, float] | None = None):
        """Index a sequence and validate its files.

        Args:
            path: folder holding ``image_left/`` and ``pose_left.txt``.
            intrinsics: ``(fx, fy, cx, cy)`` overriding both ``intrinsics.txt`` and the default
                TartanAir intrinsics scaled to the image size.

        Raises:
            DatasetError: missing folder or pose file, malformed pose lines (file and line named),
                image/pose or depth/image count mismatch, unreadable first image, malformed
                ``intrinsics.txt``.
        """
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetError(f"{self.path}: sequence folder not found")
        image_dir = self.path / IMAGE_DIR
        if not image_dir.is_dir():
            raise DatasetError(f"{self.path}: no {IMAGE_DIR}/ folder (expected {IMAGE_DIR}/*.png)")
        self.image_paths = sorted(image_dir.glob("*.png"))
        if not self.image_paths:
            raise DatasetError(f"{image_dir}: no PNG images")
        pose_file = self.path / POSE_FILE
        if not pose_file.is_file():
            raise DatasetError(
                f"{self.path}: missing {POSE_FILE} (a TartanAir sequence needs {IMAGE_DIR}/*.png and {POSE_FILE})"
            )
        self.poses_ned, _ = read_tartanair_ned(pose_file)
        if len(self.poses_ned) != len(self.image_paths):
            raise DatasetError(
                f"{self.path}: {len(self.image_paths)} images in {IMAGE_DIR}/ but {len(self.poses_ned)} poses "
                f"in {POSE_FILE}; expected one pose line per image"
            )
        self.camera_to_world_np = ned_to_camera_frame(self.poses_ned)

        depth_dir = self.path / DEPTH_DIR
        self.depth_paths = sorted(depth_dir.glob("*.npy")) if depth_dir.is_dir() else None
        if self.depth_paths is not None and len(self.depth_paths) != len(self.image_paths):
            raise DatasetError(
                f"{self.path}: {len(self.depth_paths)} depth maps in {DEPTH_DIR}/ but {len(self.image_paths)} "
                f"images in {IMAGE_DIR}/; expected one .npy per image"
            )

        first = self.load_image(0)
        self.image_size = (int(first.shape[1]), int(first.shape[0]))
        if intrinsics is not None:
            self.intrinsics = tuple(float(v) for v in intrinsics)
        else:
            self.intrinsics = sequence_intrinsics(self.path, (self.image_size[1], self.image_size[0]))

    @property
    def name(self) -> str:
        return self.path.name

    def __len__(self) -> int:
        return len(self.image_paths)

    def __repr__(self) -> str:
        depth = "with depth" if self.depth_paths is not None else "no depth"
        return f"TartanAirSequence({str(self.path)!r}, {len(self)} frames, {self.image_size[0]}x{self.image_size[1]}, {depth})"

    @property
    def camera_to_world(self):
        """Camera-to-world poses as an ``SE3`` of batch shape ``(N,)`` (float64, CPU)."""
        import torch

        from autoloop.geometry import SE3

        return SE3(torch.from_numpy(self.camera_to_world_np.copy()))

    @property
    def world_to_camera(self):
        """The inverse poses (the convention inside the model, BA and losses), ``SE3`` of shape ``(N,)``."""
        return self.camera_to_world.inv()

    def intrinsics_tensor(self, dtype=None, device=None):
        """Intrinsics as a ``(4,)`` tensor ``[fx, fy, cx, cy]``."""
        import torch

        return torch.tensor(self.intrinsics, dtype=dtype or torch.float32, device=device)

    def load_image(self, index: int) -> np.ndarray:
        """Frame ``index`` as read by OpenCV: ``(H, W, 3)`` uint8, BGR channel order."""
        path = self.image_paths[index]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"{path}: cannot read image (missing, truncated or not a PNG)")
        size = getattr(self, "image_size", None)
        if size is not None and (image.shape[1], image.shape[0]) != size:
            raise DatasetError(
                f"{path}: image is {image.shape[1]}x{image.shape[0]}, expected {size[0]}x{size[1]} like the first frame"
            )
        return image

    def load_depth(self, index: int) -> np.ndarray:
        """Depth of frame ``index``: ``(H, W)`` float32 metres along the optical axis (unscaled)."""
        if self.depth_paths is None:
            raise DatasetError(f"{self.path}: no {DEPTH_DIR}/ folder, so no depth for frame {index}")
        path = self.depth_paths[index]
        try:
            depth = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path}: cannot read depth map ({err})") from err
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
            raise DatasetError(f"{path}: expected a 2-D numeric depth array, got {depth.dtype} {depth.shape}")
        if (depth.shape[1], depth.shape[0]) != self.image_size:
            raise DatasetError(
                f"{path}: depth is {depth.shape[1]}x{depth.shape[0]}, images are {self.image_size[0]}x{self.image_size[1]}"
            )
        return depth.astype(np.float32, copy=False)
