"""Frames from any image folder or video, in order with timestamps (what ``run_vo.py`` tracks).

Order and timestamps: when every file name (without extension) is a number, frames are ordered by
that number and it is the timestamp (seconds; integers of 16 digits or more are nanoseconds, as
EuRoC names its files, and are divided by 1e9); otherwise frames are sorted by name (as DPVO) and
the timestamp is the frame index. A video gives the container's frame times. A TartanAir-layout
sequence folder is read through its ``image_left/``.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from autoloop.data.trajectory_io import DatasetError

__all__ = ["FrameSource", "open_frames", "timestamps_from_names", "VIDEO_EXTENSIONS"]

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")

_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


def timestamps_from_names(paths: list[Path]) -> tuple[list[Path], np.ndarray, str]:
    """Order frames and give their timestamps (see the module docstring of ``autoloop.data.frame_source``).

    Returns:
        ``(ordered paths, (N,) float64 timestamps, how)`` with ``how`` one of ``"seconds"``,
        ``"nanoseconds"``, ``"index"``.

    Raises:
        DatasetError: two files carry the same number (timestamps would not increase).
    """
    stems = [p.stem for p in paths]
    if stems and all(_NUMBER.match(s) for s in stems):
        nanoseconds = all(s.lstrip("+-").isdigit() and len(s.lstrip("+-")) >= 16 for s in stems)
        values = [int(s) for s in stems] if nanoseconds else [float(s) for s in stems]
        order = sorted(range(len(paths)), key=lambda i: values[i])
        paths = [paths[i] for i in order]
        ordered = [values[i] for i in order]
        for a, b, pa, pb in zip(ordered, ordered[1:], paths, paths[1:]):
            if b <= a:
                raise DatasetError(f"{pb}: timestamp {pb.stem} does not increase after {pa.name} (timestamps "
                                   f"taken from the file names must be distinct)")
        stamps = np.array([v / 1e9 if nanoseconds else v for v in ordered], dtype=np.float64)
        return paths, stamps, "nanoseconds" if nanoseconds else "seconds"
    return list(paths), np.arange(len(paths), dtype=np.float64), "index"


@dataclasses.dataclass
class FrameSource:
    """Frames to track: ``(timestamp, raw uint8 BGR image, name)`` in order.

    Attributes:
        description: what was opened (for messages).
        count: number of frames after the stride (None for a video: unknown until read).
        timestamps_from: ``"seconds"``, ``"nanoseconds"``, ``"index"`` or ``"video"``.
    """

    description: str
    count: Optional[int]
    timestamps_from: str
    _iterate: object = dataclasses.field(repr=False, default=None)
    frame_paths: Optional[list[Path]] = None

    def __iter__(self) -> Iterator[tuple[float, np.ndarray, str]]:
        return self._iterate()


def _image_folder(path: Path) -> Path:
    """The folder holding the images (``image_left/`` of a TartanAir-layout sequence)."""
    from autoloop.data.image_stream import IMAGE_EXTENSIONS

    has_images = any(p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS for p in path.iterdir())
    if not has_images and (path / "image_left").is_dir():
        return path / "image_left"
    return path


def open_frames(images: Path, stride: int = 1, max_frames: int | None = None) -> FrameSource:
    """A :class:`FrameSource` over an image folder or a video file (frames read lazily)."""
    from autoloop.data.image_stream import iter_video, list_images, read_image

    images = Path(images)
    if images.is_dir():
        folder = _image_folder(images)
        paths, stamps, how = timestamps_from_names(list_images(folder))
        keep = list(range(0, len(paths), stride))[:max_frames] if max_frames else list(range(0, len(paths), stride))

        def iterate():
            for i in keep:
                yield float(stamps[i]), read_image(paths[i]), paths[i].name

        return FrameSource(f"{folder} ({len(paths)} images)", len(keep), how, iterate, [paths[i] for i in keep])
    if images.is_file():
        if images.suffix.lower() not in VIDEO_EXTENSIONS:
            raise DatasetError(f"{images}: not a folder of images nor a video file (expected a folder, or a file "
                               f"ending in {', '.join(VIDEO_EXTENSIONS)})")

        def iterate_video():
            for n, (stamp, frame) in enumerate(iter_video(images, stride)):
                if max_frames and n >= max_frames:
                    break
                yield stamp, frame, f"{images.name} frame {n * stride}"

        return FrameSource(f"video {images}", None, "video", iterate_video)
    raise DatasetError(f"{images}: no such folder or video file")
