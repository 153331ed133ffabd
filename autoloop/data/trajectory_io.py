"""Trajectory files: TUM, KITTI and TartanAir readers and writers, and the NED axis conversion.

All readers return a :class:`Trajectory` whose ``camera_to_world`` rows are
``[tx, ty, tz, qx, qy, qz, qw]`` (Hamilton quaternion, scalar last), float64, in the file's own
world frame with the project's camera axes (x right, y down, z forward).

Formats (one pose per line, whitespace separated):

* ``tum``: ``timestamp tx ty tz qx qy qz qw``; lines starting with ``#`` are comments.
* ``kitti``: 12 numbers, the row-major 3x4 matrix ``[R | t]`` (camera-to-world, no timestamps).
* ``tartanair``: ``tx ty tz qx qy qz qw`` in TartanAir's NED axes (x forward, y right, z down),
  for both the world and the camera body. :func:`ned_to_camera_frame` is the only place in the
  project that converts these rows; :func:`camera_frame_to_ned` is its inverse.

Every error names the file and the line (1-based) and says what was expected.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from autoloop.errors import AutoLoopError
from autoloop.geometry.pose_rows import matrix_to_quaternion, quaternion_to_matrix

__all__ = [
    "DatasetError",
    "TrajectoryFormatError",
    "Trajectory",
    "TRAJECTORY_FORMATS",
    "QUATERNION_TOLERANCE",
    "ned_to_camera_frame",
    "camera_frame_to_ned",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "read_tum",
    "read_kitti",
    "read_tartanair",
    "read_trajectory",
    "write_tum",
    "write_kitti",
    "write_tartanair",
    "format_tartanair_rows",
]

#: File formats understood by :func:`read_trajectory` (and ``--trajectory-format``).
TRAJECTORY_FORMATS = ("tum", "kitti", "tartanair")

#: Largest accepted deviation of a quaternion norm from 1 (files store ~4-18 digits).
QUATERNION_TOLERANCE = 1e-3

#: Largest accepted entry of ``R^T R - I`` for KITTI rotation matrices.
ROTATION_TOLERANCE = 1e-3

# TartanAir NED axes (x forward, y right, z down) -> camera axes (x right, y down, z forward):
# camera x = NED y, camera y = NED z, camera z = NED x. The same cyclic permutation (a proper
# rotation, det = +1) is applied to world and body, so it permutes translation and quaternion
# vector columns alike; the scalar part is unchanged.
_NED_TO_CAMERA_COLUMNS = (1, 2, 0, 4, 5, 3, 6)
_CAMERA_TO_NED_COLUMNS = (2, 0, 1, 5, 3, 4, 6)


class DatasetError(AutoLoopError, ValueError):
    """A dataset file or folder is missing or malformed; the message names it (and the line)."""


class TrajectoryFormatError(DatasetError):
    """A trajectory file does not follow its declared format."""


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Poses read from a trajectory file.

    Attributes:
        camera_to_world: ``(N, 7)`` float64 rows ``[tx, ty, tz, qx, qy, qz, qw]``, unit
            quaternions, camera axes x right, y down, z forward.
        timestamps: ``(N,)`` float64 seconds (TUM files) or None (KITTI, TartanAir).
        path: the file the poses came from.
    """

    camera_to_world: np.ndarray
    timestamps: np.ndarray | None
    path: Path

    def __len__(self) -> int:
        return int(self.camera_to_world.shape[0])


def ned_to_camera_frame(poses_ned: np.ndarray) -> np.ndarray:
    """Convert TartanAir NED pose rows to the project's camera axes (upstream DPVO's reorder).

    TartanAir writes camera-to-world poses with NED axes (x forward, y right, z down) for both
    the world and the camera body. Relabelling the axes of both frames to x right, y down,
    z forward is the cyclic permutation ``v_cam = P v_ned`` with ``P`` taking (y, z, x); for a
    pose ``(R, t)`` it gives ``(P R P^T, P t)``, i.e. the columns ``[1, 2, 0, 4, 5, 3, 6]``.

    Args:
        poses_ned: ``(..., 7)`` rows ``[tx, ty, tz, qx, qy, qz, qw]`` in NED axes.

    Returns:
        ``(..., 7)`` rows in camera axes (a new array, same dtype).
    """
    poses_ned = np.asarray(poses_ned)
    if poses_ned.shape[-1] != 7:
        raise ValueError(f"ned_to_camera_frame: expected (..., 7) pose rows, got shape {poses_ned.shape}")
    return poses_ned[..., list(_NED_TO_CAMERA_COLUMNS)].copy()


def camera_frame_to_ned(poses_camera: np.ndarray) -> np.ndarray:
    """Inverse of :func:`ned_to_camera_frame`: camera-axes pose rows to TartanAir NED rows.

    Args:
        poses_camera: ``(..., 7)`` rows ``[tx, ty, tz, qx, qy, qz, qw]`` in camera axes.

    Returns:
        ``(..., 7)`` rows in NED axes, as written to ``pose_left.txt``.
    """
    poses_camera = np.asarray(poses_camera)
    if poses_camera.shape[-1] != 7:
        raise ValueError(f"camera_frame_to_ned: expected (..., 7) pose rows, got shape {poses_camera.shape}")
    return poses_camera[..., list(_CAMERA_TO_NED_COLUMNS)].copy()


# ----------------------------------------------------------------------------------- parsing


def _read_rows(path: Path, columns: int, layout: str, comments: bool) -> tuple[np.ndarray, list[int]]:
    """Parse a whitespace-separated numeric file; returns ``(N, columns)`` values and line numbers."""
    path = Path(path)
    if not path.is_file():
        raise TrajectoryFormatError(f"{path}: trajectory file not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise TrajectoryFormatError(f"{path}: cannot read as text ({err})") from err
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or (comments and stripped.startswith("#")):
            continue
        fields = stripped.split()
        if len(fields) != columns:
            raise TrajectoryFormatError(
                f"{path}:{number}: expected {columns} values '{layout}', got {len(fields)}: {stripped[:80]!r}"
            )
        try:
            values = [float(f) for f in fields]
        except ValueError as err:
            raise TrajectoryFormatError(f"{path}:{number}: not a number ({err}): {stripped[:80]!r}") from err
        bad = [i for i, v in enumerate(values) if not math.isfinite(v)]
        if bad:
            names = layout.split()
            raise TrajectoryFormatError(
                f"{path}:{number}: non-finite value in column(s) {', '.join(names[i] for i in bad)}: {stripped[:80]!r}"
            )
        rows.append(values)
        line_numbers.append(number)
    if not rows:
        raise TrajectoryFormatError(f"{path}: no poses found (expected lines '{layout}')")
    return np.asarray(rows, dtype=np.float64), line_numbers


def _check_quaternions(path: Path, quaternions: np.ndarray, line_numbers: list[int]) -> np.ndarray:
    """Reject non-unit quaternions (naming the line) and return them normalised."""
    norms = np.linalg.norm(quaternions, axis=-1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUATERNION_TOLERANCE)
    if bad.size:
        i = int(bad[0])
        raise TrajectoryFormatError(
            f"{path}:{line_numbers[i]}: quaternion (qx qy qz qw) has norm {norms[i]:.6g}, expected a unit "
            f"quaternion (|norm - 1| <= {QUATERNION_TOLERANCE:g}); {bad.size} such line(s) in the file"
        )
    return quaternions / norms[:, None]


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM RGB-D trajectory ``timestamp tx ty tz qx qy qz qw`` (camera-to-world).

    Args:
        path: text file; ``#`` lines are comments. Timestamps must increase strictly.

    Returns:
        The trajectory with ``timestamps`` set.
    """
    path = Path(path)
    values, lines = _read_rows(path, 8, "timestamp tx ty tz qx qy qz qw", comments=True)
    steps = np.diff(values[:, 0])
    if steps.size and np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise TrajectoryFormatError(
            f"{path}:{lines[i]}: timestamp {float(values[i, 0])!r} does not increase (previous line {lines[i - 1]}: "
            f"{float(values[i - 1, 0])!r}); TUM trajectories must be sorted by time"
        )
    quats = _check_quaternions(path, values[:, 4:8], lines)
    poses = np.concatenate([values[:, 1:4], quats], axis=1)
    return Trajectory(camera_to_world=poses, timestamps=values[:, 0].copy(), path=path)


def read_kitti(path: str | Path) -> Trajectory:
    """Read a KITTI odometry pose file (12 numbers per line: row-major ``[R | t]``, camera-to-world).

    Args:
        path: text file, one frame per line.

    Returns:
        The trajectory (``timestamps`` is None).
    """
    path = Path(path)
    layout = "r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz"
    values, lines = _read_rows(path, 12, layout, comments=False)
    mats = values.reshape(-1, 3, 4)
    rot = mats[:, :, :3]
    ortho = np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rot)
    bad = np.flatnonzero((ortho > ROTATION_TOLERANCE) | (det <= 0))
    if bad.size:
        i = int(bad[0])
        raise TrajectoryFormatError(
            f"{path}:{lines[i]}: the 3x3 block is not a rotation (max |R^T R - I| = {ortho[i]:.3g}, "
            f"det = {det[i]:.6g}; expected orthonormal within {ROTATION_TOLERANCE:g} and det > 0)"
        )
    poses = np.concatenate([mats[:, :, 3], matrix_to_quaternion(rot)], axis=1)
    return Trajectory(camera_to_world=poses, timestamps=None, path=path)


def read_tartanair_ned(path: str | Path) -> tuple[np.ndarray, list[int]]:
    """Raw NED rows of a TartanAir pose file, validated; also returns their line numbers.

    Args:
        path: ``pose_left.txt``-style file, ``tx ty tz qx qy qz qw`` per line.

    Returns:
        ``(N, 7)`` float64 NED rows (quaternions normalised) and the 1-based line numbers.
    """
    path = Path(path)
    values, lines = _read_rows(path, 7, "tx ty tz qx qy qz qw", comments=False)
    values[:, 3:] = _check_quaternions(path, values[:, 3:], lines)
    return values, lines


def read_tartanair(path: str | Path) -> Trajectory:
    """Read a TartanAir pose file and convert it to camera axes with :func:`ned_to_camera_frame`.

    Args:
        path: ``pose_left.txt``-style file (NED camera-to-world rows).

    Returns:
        The trajectory in camera axes (``timestamps`` is None).
    """
    values, _ = read_tartanair_ned(path)
    return Trajectory(camera_to_world=ned_to_camera_frame(values), timestamps=None, path=Path(path))


def read_trajectory(path: str | Path, fmt: str) -> Trajectory:
    """Read ``path`` in the format ``fmt`` (one of :data:`TRAJECTORY_FORMATS`)."""
    readers = {"tum": read_tum, "kitti": read_kitti, "tartanair": read_tartanair}
    if fmt not in readers:
        raise TrajectoryFormatError(f"{path}: unknown trajectory format {fmt!r}; expected one of {list(readers)}")
    return readers[fmt](path)


# ----------------------------------------------------------------------------------- writing


def _check_poses(poses: np.ndarray, who: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ValueError(f"{who}: expected (N, 7) pose rows [tx ty tz qx qy qz qw], got shape {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError(f"{who}: poses contain NaN or inf")
    return poses


def format_tartanair_rows(camera_to_world: np.ndarray) -> str:
    """Text of a ``pose_left.txt`` for camera-axes poses (converted to NED, ``%.18e`` like TartanAir)."""
    poses = _check_poses(camera_to_world, "format_tartanair_rows")
    ned = camera_frame_to_ned(poses)
    return "".join(" ".join(f"{v:.18e}" for v in row) + "\n" for row in ned)


def write_tartanair(path: str | Path, camera_to_world: np.ndarray) -> Path:
    """Write camera-axes camera-to-world poses ``(N, 7)`` as a TartanAir NED pose file (atomic)."""
    from autoloop.utils.io import atomic_write_text

    return atomic_write_text(path, format_tartanair_rows(camera_to_world))


def write_tum(path: str | Path, camera_to_world: np.ndarray, timestamps: np.ndarray) -> Path:
    """Write a TUM trajectory ``timestamp tx ty tz qx qy qz qw`` (atomic).

    Args:
        path: destination file.
        camera_to_world: ``(N, 7)`` pose rows.
        timestamps: ``(N,)`` seconds, strictly increasing.
    """
    from autoloop.utils.io import atomic_write_text

    poses = _check_poses(camera_to_world, "write_tum")
    stamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if stamps.shape[0] != poses.shape[0]:
        raise ValueError(f"write_tum: {stamps.shape[0]} timestamps for {poses.shape[0]} poses")
    lines = ["# timestamp tx ty tz qx qy qz qw\n"]
    lines += [f"{s:.9f} " + " ".join(f"{v:.12g}" for v in row) + "\n" for s, row in zip(stamps, poses)]
    return atomic_write_text(path, "".join(lines))


def write_kitti(path: str | Path, camera_to_world: np.ndarray) -> Path:
    """Write a KITTI pose file (row-major ``[R | t]``, 12 numbers per line; atomic)."""
    from autoloop.utils.io import atomic_write_text

    poses = _check_poses(camera_to_world, "write_kitti")
    mats = np.concatenate([quaternion_to_matrix(poses[:, 3:]), poses[:, :3, None]], axis=2)
    text = "".join(" ".join(f"{v:.12e}" for v in m.reshape(-1)) + "\n" for m in mats)
    return atomic_write_text(path, text)
