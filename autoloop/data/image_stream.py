"""Image streams: pinhole calibration with distortion, undistort + crop, image folders and videos.

One preprocessing path serves every benchmark reader and ``run_vo.py`` on any folder of images or
video, and it follows DPVO's evaluation scripts:

1. ``cv2.undistort(image, K, distortion)`` with the *same* ``K`` as output camera matrix (only
   when distortion coefficients are given), so the intrinsics are unchanged by this step;
2. an optional fixed crop ``(top, bottom, left, right)`` (TUM: 8, 8, 16, 16);
3. a crop of the right and bottom edges down to multiples of ``multiple`` (KITTI 4, others 16).

Cropping moves the principal point by the pixels removed at the top and left (``cx -= left``,
``cy -= top``); nothing is resized, so ``fx, fy`` stay. Images are uint8 BGR ``(H, W, 3)``.

Calibration text (DPVO's ``calib/*.txt`` format): ``fx fy cx cy [k1 k2 p1 p2 [k3 [k4 k5 k6 ...]]]``
on one or more lines, ``#`` starts a comment. The coefficient order is OpenCV's.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

from autoloop.data.trajectory_io import DatasetError

__all__ = [
    "Calibration",
    "parse_calibration",
    "IMAGE_EXTENSIONS",
    "list_images",
    "read_image",
    "iter_video",
    "ImagePreprocessor",
    "distort_normalized",
    "undistort_normalized",
]

#: File name endings accepted as images by :func:`list_images` (case-insensitive).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm")

#: Numbers of distortion coefficients ``cv2.undistort`` accepts.
_DISTORTION_COUNTS = (4, 5, 8, 12, 14)


@dataclasses.dataclass(frozen=True)
class Calibration:
    """A pinhole camera with optional OpenCV distortion.

    Attributes:
        intrinsics: ``(4,)`` float64 ``[fx, fy, cx, cy]`` in pixels of the raw image.
        distortion: ``(k,)`` float64 OpenCV coefficients ``[k1, k2, p1, p2[, k3, ...]]`` or None
            (no distortion). ``k`` is one of 4, 5, 8, 12, 14.
    """

    intrinsics: np.ndarray
    distortion: np.ndarray | None = None

    def __post_init__(self):
        k = np.asarray(self.intrinsics, dtype=np.float64).reshape(-1)
        if k.shape != (4,) or not np.all(np.isfinite(k)):
            raise ValueError(f"Calibration: intrinsics must be 4 finite numbers fx fy cx cy, got {self.intrinsics!r}")
        if k[0] == 0 or k[1] == 0:
            raise ValueError(f"Calibration: fx and fy must be non-zero, got {k.tolist()}")
        object.__setattr__(self, "intrinsics", k)
        if self.distortion is not None:
            d = np.asarray(self.distortion, dtype=np.float64).reshape(-1)
            if d.size not in _DISTORTION_COUNTS or not np.all(np.isfinite(d)):
                raise ValueError(
                    f"Calibration: distortion must be {', '.join(map(str, _DISTORTION_COUNTS))} finite OpenCV "
                    f"coefficients [k1 k2 p1 p2 k3 ...], got {d.size}: {d.tolist()}"
                )
            object.__setattr__(self, "distortion", d)

    @property
    def has_distortion(self) -> bool:
        """True when there are coefficients and at least one is non-zero."""
        return self.distortion is not None and bool(np.any(self.distortion != 0))

    def camera_matrix(self) -> np.ndarray:
        """``(3, 3)`` float64 ``K``."""
        fx, fy, cx, cy = self.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def scaled(self, sx: float, sy: float) -> "Calibration":
        """The calibration of the image resized by ``(sx, sy)`` (distortion is resolution-free)."""
        fx, fy, cx, cy = self.intrinsics
        return Calibration(np.array([fx * sx, fy * sy, cx * sx, cy * sy]), self.distortion)

    def to_text(self) -> str:
        """One line ``fx fy cx cy [k1 ...]`` that :func:`parse_calibration` reads back exactly."""
        values = list(self.intrinsics) + (list(self.distortion) if self.distortion is not None else [])
        return " ".join(repr(float(v)) for v in values) + "\n"

    def __eq__(self, other):
        if not isinstance(other, Calibration):
            return NotImplemented
        same_d = (self.distortion is None and other.distortion is None) or (
            self.distortion is not None and other.distortion is not None
            and np.array_equal(self.distortion, other.distortion))
        return bool(np.array_equal(self.intrinsics, other.intrinsics)) and same_d

    __hash__ = None


def _parse_numbers(text: str, source: str) -> list[float]:
    values: list[float] = []
    for number, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0]
        for token in re.split(r"[\s,]+", body.strip()):
            if not token:
                continue
            try:
                values.append(float(token))
            except ValueError:
                raise DatasetError(
                    f"{source}:{number}: {token!r} is not a number; expected calibration 'fx fy cx cy [k1 k2 p1 p2 [k3]]'"
                ) from None
    return values


def parse_calibration(text_or_path: str | Path | Sequence[float]) -> Calibration:
    """Read ``fx fy cx cy [k1 k2 p1 p2 [k3 ...]]`` from a file, a string or a list of numbers.

    A :class:`~pathlib.Path`, or a string naming an existing file, is read as a file; any other
    string is parsed as the numbers themselves.

    Raises:
        DatasetError: missing file, a non-number, or a count other than 4 + (0, 4, 5, 8, 12, 14),
            naming the source and the expected format.
    """
    if isinstance(text_or_path, (list, tuple, np.ndarray)):
        values, source = [float(v) for v in np.asarray(text_or_path).reshape(-1)], "<calibration values>"
    else:
        path = Path(text_or_path) if isinstance(text_or_path, Path) else None
        if path is None and isinstance(text_or_path, str) and "\n" not in text_or_path:
            candidate = Path(text_or_path.strip())
            looks_like_numbers = re.fullmatch(r"[\s,0-9eE+.\-]*", text_or_path) is not None
            if candidate.is_file() or not looks_like_numbers:
                path = candidate
        if path is not None:
            if not path.is_file():
                raise DatasetError(f"{path}: calibration file not found (expected one line 'fx fy cx cy [k1 k2 p1 p2 [k3]]')")
            values, source = _parse_numbers(path.read_text(), str(path)), str(path)
        else:
            values, source = _parse_numbers(str(text_or_path), "<calibration text>"), "<calibration text>"
    if len(values) < 4 or (len(values) - 4) not in (0,) + _DISTORTION_COUNTS:
        raise DatasetError(
            f"{source}: {len(values)} numbers; expected 'fx fy cx cy' followed by 0, 4, 5, 8, 12 or 14 OpenCV "
            f"distortion coefficients (k1 k2 p1 p2 [k3 ...])"
        )
    try:
        return Calibration(np.asarray(values[:4]), np.asarray(values[4:]) if len(values) > 4 else None)
    except ValueError as err:
        raise DatasetError(f"{source}: {err}") from err


def list_images(folder: str | Path) -> list[Path]:
    """Image files directly in ``folder``, sorted by name (lexicographically, as DPVO does).

    Raises:
        DatasetError: the folder is missing or holds no image (extensions :data:`IMAGE_EXTENSIONS`).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: image folder not found")
    images = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)
    if not images:
        raise DatasetError(f"{folder}: no images (expected files ending in {', '.join(IMAGE_EXTENSIONS)})")
    return images


def read_image(path: str | Path) -> np.ndarray:
    """An image as OpenCV reads it in colour: ``(H, W, 3)`` uint8 BGR (grey images are replicated)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: cannot read image (missing, truncated or not an image file)")
    return image


def iter_video(path: str | Path, stride: int = 1) -> Iterator[tuple[float, np.ndarray]]:
    """Frames of a video file: yields ``(timestamp_seconds, (H, W, 3) uint8 BGR)`` for every ``stride``-th.

    The timestamp is the container's position of the frame (``CAP_PROP_POS_MSEC``); where the
    container gives none it is ``index / fps``.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: video file not found")
    if stride < 1:
        raise ValueError(f"iter_video: stride must be >= 1, got {stride}")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise DatasetError(f"{path}: OpenCV cannot open this video")
    fps = capture.get(cv2.CAP_PROP_FPS) or 0.0
    try:
        index = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if index % stride == 0:
                msec = capture.get(cv2.CAP_PROP_POS_MSEC)
                stamp = msec / 1000.0 if msec and msec > 0 else (index / fps if fps > 0 else float(index))
                yield stamp, frame
            index += 1
    finally:
        capture.release()


def _coefficients(distortion: np.ndarray) -> np.ndarray:
    d = np.zeros(14)
    d[: len(distortion)] = distortion
    return d


def distort_normalized(x: np.ndarray, y: np.ndarray, distortion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's lens model on normalised coordinates: undistorted ``(x, y)`` -> distorted.

    ``[k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4]`` (rational radial, tangential, thin prism; the tilt
    terms of 14 coefficients are not supported and must be 0).
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tx, ty = _coefficients(distortion)
    if tx or ty:
        raise ValueError("distort_normalized: tilted-sensor coefficients (tau_x, tau_y) are not supported")
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2 * r2
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2 * r2
    return xd, yd


def undistort_normalized(xd: np.ndarray, yd: np.ndarray, distortion: np.ndarray, iterations: int = 200,
                         tolerance: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`distort_normalized` by Newton's method (numerical 2x2 Jacobian).

    Raises:
        ValueError: some point did not converge to ``tolerance`` (distortion too strong there).
    """
    xd = np.asarray(xd, dtype=np.float64)
    yd = np.asarray(yd, dtype=np.float64)
    x, y = xd.copy(), yd.copy()
    h = 1e-7
    for _ in range(iterations):
        fx_, fy_ = distort_normalized(x, y, distortion)
        ex, ey = fx_ - xd, fy_ - yd
        if max(np.abs(ex).max(initial=0), np.abs(ey).max(initial=0)) < tolerance:
            break
        ax, ay = distort_normalized(x + h, y, distortion)
        bx, by = distort_normalized(x, y + h, distortion)
        j11, j21, j12, j22 = (ax - fx_) / h, (ay - fy_) / h, (bx - fx_) / h, (by - fy_) / h
        det = j11 * j22 - j12 * j21
        x = x - (j22 * ex - j12 * ey) / det
        y = y - (-j21 * ex + j11 * ey) / det
    fx_, fy_ = distort_normalized(x, y, distortion)
    worst = max(np.abs(fx_ - xd).max(initial=0), np.abs(fy_ - yd).max(initial=0))
    if not np.isfinite(worst) or worst > 1e3 * tolerance:
        raise ValueError(f"undistort_normalized: no convergence (residual {worst:.3g}); distortion too strong")
    return x, y


class ImagePreprocessor:
    """Undistort (same ``K``) then crop, as DPVO's evaluation scripts; callable on one image.

    Args:
        calibration: the raw camera.
        image_size_hw: ``(H, W)`` of the raw images (every image is checked against it).
        crop: pixels removed ``(top, bottom, left, right)`` after undistortion, or None.
        multiple: then crop the right and bottom edges so that H and W are multiples of this
            (1 disables).

    Attributes:
        output_size_hw: ``(H, W)`` of the returned images.
        intrinsics: ``(4,)`` float64 ``[fx, fy, cx, cy]`` of the returned images.
    """

    def __init__(self, calibration: Calibration, image_size_hw: tuple[int, int],
                 crop: tuple[int, int, int, int] | None = None, multiple: int = 16):
        self.calibration = calibration
        self.image_size_hw = (int(image_size_hw[0]), int(image_size_hw[1]))
        top, bottom, left, right = (int(v) for v in (crop if crop is not None else (0, 0, 0, 0)))
        if min(top, bottom, left, right) < 0:
            raise ValueError(f"ImagePreprocessor: crop (top, bottom, left, right) must be >= 0, got {crop}")
        if multiple < 1:
            raise ValueError(f"ImagePreprocessor: multiple must be >= 1, got {multiple}")
        h, w = self.image_size_hw
        h_crop, w_crop = h - top - bottom, w - left - right
        h_out, w_out = h_crop - h_crop % multiple, w_crop - w_crop % multiple
        if h_out <= 0 or w_out <= 0:
            raise ValueError(f"ImagePreprocessor: crop {crop} with multiple {multiple} leaves nothing of a {w}x{h} image")
        self.crop = (top, bottom, left, right)
        self.multiple = int(multiple)
        self._rows = slice(top, top + h_out)
        self._cols = slice(left, left + w_out)
        self.output_size_hw = (h_out, w_out)
        fx, fy, cx, cy = calibration.intrinsics
        self.intrinsics = np.array([fx, fy, cx - left, cy - top], dtype=np.float64)
        self._camera_matrix = calibration.camera_matrix()

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """``cv2.undistort`` with the same ``K`` (a copy when there is no distortion)."""
        if not self.calibration.has_distortion:
            return image.copy()
        return cv2.undistort(image, self._camera_matrix, self.calibration.distortion)

    def crop_array(self, array: np.ndarray) -> np.ndarray:
        """The crop alone (no undistortion) on any ``(H, W, ...)`` array, e.g. a depth map of the
        undistorted image."""
        return array[self._rows, self._cols]

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Raw ``(H, W, 3)`` uint8 BGR -> undistorted, cropped ``(H', W', 3)`` (contiguous)."""
        if image.shape[:2] != self.image_size_hw:
            raise DatasetError(
                f"image is {image.shape[1]}x{image.shape[0]}, expected {self.image_size_hw[1]}x{self.image_size_hw[0]} "
                f"(the size the calibration was set up for)"
            )
        return np.ascontiguousarray(self.undistort(image)[self._rows, self._cols])

    def __repr__(self) -> str:
        return (f"ImagePreprocessor({self.image_size_hw[1]}x{self.image_size_hw[0]} -> "
                f"{self.output_size_hw[1]}x{self.output_size_hw[0]}, crop={self.crop}, multiple={self.multiple}, "
                f"distortion={'yes' if self.calibration.has_distortion else 'no'})")
