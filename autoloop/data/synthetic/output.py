"""Rendering a planned scene frame by frame into files: the one loop every layout writes through.

``render_frames`` renders each camera pose (a lens image, distorted when the calibration has
distortion, and the pinhole z-depth) and hands it to the layout's ``write_frame(i, image, depth)``
on a writer thread, so PNG encoding (which releases the GIL) overlaps the next render.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
from pathlib import Path
from typing import Callable, Optional, Sequence

import cv2
import numpy as np

from autoloop.data.synthetic.render import Renderer
from autoloop.data.trajectory_io import DatasetError

__all__ = ["render_frames", "write_png", "save_depth"]


def write_png(path: Path, image: np.ndarray, compression: int) -> None:
    """``image`` (uint8 or uint16, grey or BGR) as a PNG at ``path``."""
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, compression,
                                           cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP])
    if not ok:
        raise DatasetError(f"{path}: PNG encoding failed")
    path.write_bytes(buf.tobytes())


def save_depth(folder: Path, stem: str, depth: np.ndarray) -> None:
    """float32 z-depth (metres) as ``folder/<stem>.npy``."""
    np.save(folder / f"{stem}.npy", depth.astype(np.float32, copy=False))


def render_frames(scene, intrinsics: Sequence[float], write_frame: Callable[[int, np.ndarray, np.ndarray], None],
                  progress: bool = False, distortion: Optional[Sequence[float]] = None) -> None:
    """Render every pose of ``scene`` and pass ``(i, image, depth)`` to ``write_frame``.

    Args:
        scene: a planned scene (``autoloop.data.synthetic.writer.Scene``).
        intrinsics: ``(fx, fy, cx, cy)`` of the pinhole camera the depth belongs to.
        write_frame: writes frame ``i``; runs on one writer thread, in frame order.
        progress: a tqdm bar over the frames.
        distortion: lens distortion of the written images (the depth stays pinhole); None: none.
    """
    width, height = scene.size
    intrinsics = tuple(intrinsics)
    pinhole = Renderer(scene.world, scene.faces, scene.atlas, width, height, intrinsics)
    lens = None
    if distortion is not None:
        lens = Renderer(scene.world, scene.faces, scene.atlas, width, height, intrinsics, distortion=distortion)
    frames = range(len(scene.camera_to_world))
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc=scene.name, unit="frame", leave=False)
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool, contextlib.closing(pinhole):
        pending: list[concurrent.futures.Future] = []
        for i in frames:
            image, depth = pinhole.render(scene.camera_to_world[i])
            if lens is not None:
                image, _ = lens.render(scene.camera_to_world[i])
            pending.append(pool.submit(write_frame, i, image, depth))
            while len(pending) > 2:
                pending.pop(0).result()
        for future in pending:
            future.result()
    if lens is not None:
        lens.close()
