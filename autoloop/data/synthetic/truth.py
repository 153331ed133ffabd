"""The renderer's truth beside a generated sequence: the files the oracle checks a reader against.

The ground-truth oracle (``eval.py --oracle``, ``autoloop.inference.sequence_oracle``) must not
take its truth through the reader under test, or the run would reproduce whatever the reader
says (an EuRoC reader that forgot the camera extrinsics would still score zero). So the
generator writes it into the depth side folder itself, keyed by image name and independent of
the reader's timestamps, calibration and ground-truth parsing:

* ``<depth_folder>/<image stem>.npy``: z-depth (m) of the undistorted image (the reader crops it);
* ``<depth_folder>/oracle_camera_to_world.txt``: ``<image stem> tx ty tz qx qy qz qw`` per image,
  the renderer's camera pose (camera axes, any world frame);
* ``<depth_folder>/oracle_intrinsics.txt``: ``fx fy cx cy`` of the undistorted image before the crop.

(In the TartanAir layout, whose depth is ``depth_left/``, both files sit in the sequence folder.)
Without them, a sequence that ``make_synthetic.py`` wrote carries ``synthetic.yaml``; planning
that scene again gives the same truth (``autoloop.data.synthetic.writer.renderer_truth_from_metadata``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from autoloop.data.trajectory_io import DatasetError
from autoloop.utils.io import atomic_write_text

__all__ = ["POSES_FILE", "INTRINSICS_FILE", "truth_folder", "write_oracle_truth", "read_stem_poses",
           "read_truth_intrinsics", "depth_stems"]

POSES_FILE = "oracle_camera_to_world.txt"
INTRINSICS_FILE = "oracle_intrinsics.txt"


def truth_folder(sequence_folder: Path, depth_folder: str) -> Path:
    """Where the renderer's truth lives: the depth side folder, else the sequence folder (TartanAir layout)."""
    side = Path(sequence_folder) / depth_folder
    return side if side.is_dir() else Path(sequence_folder)


def write_oracle_truth(folder: Path, image_stems: list[str], camera_to_world: np.ndarray,
                       intrinsics) -> tuple[Path, Path]:
    """Write the renderer's truth for :func:`oracle_truth` (the generator's side of the contract).

    Args:
        folder: the depth side folder of a generated sequence (or the sequence folder).
        image_stems: ``(N,)`` image file names without extension, in rendering order.
        camera_to_world: ``(N, 7)`` rendered camera poses ``[t, q_xyzw]`` (camera axes).
        intrinsics: ``(fx, fy, cx, cy)`` of the undistorted image the depth belongs to, before any crop.
    """
    rows = np.asarray(camera_to_world, dtype=np.float64).reshape(-1, 7)
    if len(image_stems) != len(rows):
        raise ValueError(f"write_oracle_truth: {len(image_stems)} image names for {len(rows)} poses")
    poses = atomic_write_text(Path(folder) / POSES_FILE, "# image_stem tx ty tz qx qy qz qw (renderer camera_to_world)\n"
                              + "".join(f"{stem} " + " ".join(f"{v:.17g}" for v in row) + "\n"
                                        for stem, row in zip(image_stems, rows)))
    intr = atomic_write_text(Path(folder) / INTRINSICS_FILE, " ".join(f"{float(v):.17g}" for v in intrinsics) + "\n")
    return poses, intr


def read_stem_poses(path: Path) -> dict[str, np.ndarray]:
    """``<stem> tx ty tz qx qy qz qw`` lines -> ``{stem: (7,) float64}``."""
    poses: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(Path(path).read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            if len(parts) != 8:
                raise ValueError(f"{len(parts)} fields")
            row = np.array([float(v) for v in parts[1:]], dtype=np.float64)
        except ValueError as err:
            raise DatasetError(f"{path}:{lineno}: expected '<image stem> tx ty tz qx qy qz qw' ({err})") from None
        if not np.isfinite(row).all() or abs(np.linalg.norm(row[3:]) - 1) > 1e-3:
            raise DatasetError(f"{path}:{lineno}: non-finite values or a quaternion whose norm is not 1")
        poses[parts[0]] = row
    return poses


def read_truth_intrinsics(path: Path) -> list[float]:
    """``fx fy cx cy`` of an ``oracle_intrinsics.txt``."""
    values = [float(v) for v in Path(path).read_text().split() if not v.startswith("#")]
    if len(values) != 4:
        raise DatasetError(f"{path}: expected 'fx fy cx cy', got {len(values)} numbers")
    return values


def _leading_number(stem: str):
    match = re.match(r"[0-9]+(\.[0-9]+)?", stem)
    return (0, float(match.group(0)), stem) if match else (1, 0.0, stem)


def depth_stems(sequence_folder: Path, depth_folder: str) -> list[str]:
    """The image stems of a generated sequence's depth maps, in rendering (numeric) order:
    ``<depth_folder>/<stem>.npy``, or in the TartanAir layout ``depth_left/<stem>_depth.npy``."""
    side = Path(sequence_folder) / depth_folder
    if side.is_dir():
        stems = [p.stem for p in side.glob("*.npy")]
    else:
        stems = [p.stem[: -len("_depth")] for p in (Path(sequence_folder) / "depth_left").glob("*_depth.npy")]
    return sorted(stems, key=_leading_number)
