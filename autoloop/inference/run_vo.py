"""``main(config)`` behind ``scripts/run_vo.py``: VO on any image folder or video -> TUM trajectory + PNG.

Input:

* a folder of images (every file ending in a known image extension; a TartanAir-layout sequence
  folder is read through its ``image_left/``), or a video file;
* a calibration ``"fx fy cx cy [k1 k2 p1 p2 [k3]]"`` (numbers, or a file holding them): with
  distortion values every frame is undistorted (``cv2.undistort``, same K), then every frame is
  cropped right/bottom to a multiple of 16 as DPVO's image stream does.

Order and timestamps: when every file name (without extension) is a number, frames are ordered by
that number and it is the timestamp (seconds; integers of 16 digits or more are nanoseconds, as
EuRoC names its files, and are divided by 1e9); otherwise frames are sorted by name (as DPVO) and
the timestamp is the frame index. A video gives the container's frame times.

Output: a TUM trajectory (``timestamp tx ty tz qx qy qz qw``, camera-to-world) that ``evo_ape``
reads directly, and optionally a top-view PNG. ``--oracle`` (with ``--images`` naming a
TartanAir-layout sequence folder with ``depth_left/`` and ``pose_left.txt``) replaces the network's
update by the ground-truth oracle and also prints the ATE against ``pose_left.txt``.
"""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from autoloop.data.trajectory_io import DatasetError

__all__ = ["RunVOConfig", "FrameSource", "open_frames", "timestamps_from_names", "main", "MIN_FRAMES"]

#: VO initialises on 8 frames: fewer usable frames is an input error.
MIN_FRAMES = 8

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")

_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


@dataclass(frozen=True)
class RunVOConfig:
    """One ``run_vo.py`` run."""

    #: image folder or video file (with --oracle: a TartanAir-layout sequence folder)
    images: Path
    #: "fx fy cx cy [k1 k2 p1 p2 [k3]]" or a file with those numbers; None only with --oracle
    #: (the sequence's intrinsics.txt or TartanAir's defaults)
    calib: Optional[str] = None
    #: checkpoint (dpvo.pth or AutoLoop's); None = random weights (trajectory meaningless)
    weights: Optional[Path] = None
    #: VO config YAML; None = VOConfig defaults
    config: Optional[Path] = Path("configs/vo/default.yaml")
    #: KEY=VALUE overrides of the VO config
    overrides: list[str] = field(default_factory=list)
    #: use every stride-th frame
    stride: int = 1
    #: TUM trajectory written here
    out: Path = Path("traj.txt")
    #: top-view PNG written here (None = none)
    plot: Optional[Path] = None
    #: ground-truth oracle update (TartanAir-layout folder with depth_left/ and pose_left.txt)
    oracle: bool = False
    #: torch device
    device: str = "cpu"
    #: seed of the VO's random draws (DPVO: 1234)
    seed: int = 1234
    #: crop right/bottom to a multiple of this (DPVO's image stream: 16)
    multiple: int = 16
    #: only the first N frames (after the stride); None = all
    max_frames: Optional[int] = None
    #: tqdm progress bar
    progress: bool = True

    def __post_init__(self):
        if self.stride < 1:
            raise ValueError(f"--stride must be >= 1, got {self.stride}")
        if self.max_frames is not None and self.max_frames < MIN_FRAMES:
            raise ValueError(f"--max-frames must be >= {MIN_FRAMES}, got {self.max_frames}")


def timestamps_from_names(paths: list[Path]) -> tuple[list[Path], np.ndarray, str]:
    """Order frames and give their timestamps (see the module docstring).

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


def _calibration(cfg: RunVOConfig, first_image_hw: tuple[int, int]):
    from autoloop.data.image_stream import parse_calibration

    if cfg.calib is None:
        if not cfg.oracle:
            raise DatasetError("--calib is required: 'fx fy cx cy [k1 k2 p1 p2 [k3]]' or a file holding them")
        from autoloop.data.image_stream import Calibration
        from autoloop.data.tartanair import sequence_intrinsics

        return Calibration(np.asarray(sequence_intrinsics(cfg.images, first_image_hw), dtype=np.float64))
    text = cfg.calib.strip()
    source = Path(text)
    calib = parse_calibration(source if source.is_file() else text)
    h, w = first_image_hw
    fx, fy, cx, cy = calib.intrinsics
    if not (0 < cx < w and 0 < cy < h):
        raise DatasetError(f"--calib {cfg.calib!r}: principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} images "
                           f"(wrong calibration for these images?)")
    return calib


def _oracle(cfg: RunVOConfig, source: FrameSource, preprocessor):
    """The oracle update for a TartanAir-layout folder (its depth_left/ and pose_left.txt)."""
    import torch

    from autoloop.data.tartanair import TartanAirSequence
    from autoloop.geometry import SE3
    if source.frame_paths is None:
        raise DatasetError("--oracle needs --images to name a TartanAir-layout sequence folder, not a video")
    seq = TartanAirSequence(cfg.images)
    if seq.depth_paths is None:
        raise DatasetError(f"{cfg.images}: --oracle needs depth_left/*.npy beside image_left/ and pose_left.txt")
    index = {p.name: i for i, p in enumerate(seq.image_paths)}
    rows = [index[p.name] for p in source.frame_paths]
    depths = np.stack([preprocessor.crop_array(seq.load_depth(i)) for i in rows]).astype(np.float32)
    poses = SE3(torch.from_numpy(seq.camera_to_world_np[rows].copy()).float())
    # the oracle moves patches as the pixels truly move: with the sequence's own camera (the
    # generator's oracle_intrinsics.txt, else intrinsics.txt / TartanAir's default), so a wrong
    # --calib shows up as a bad ATE instead of being agreed with
    from autoloop.data.synthetic.truth import INTRINSICS_FILE
    from autoloop.inference.sequence_oracle import TrueCameraOracle

    truth_file = Path(cfg.images) / INTRINSICS_FILE
    if truth_file.is_file():
        true_k = [float(v) for v in truth_file.read_text().split()][:4]
    else:
        true_k = list(seq.intrinsics)
    oracle = TrueCameraOracle(depths=torch.from_numpy(depths), camera_to_world=poses,
                                        intrinsics=torch.as_tensor(true_k, dtype=torch.float32))
    return oracle, seq, rows


def _network(cfg: RunVOConfig):
    from autoloop.inference.api import load_network

    return load_network(cfg.weights, cfg.seed, cfg.device)


def main(cfg: RunVOConfig):
    """Track every frame of ``cfg.images``, write the trajectory (and plot); returns the ``Trajectory``."""
    import torch

    from autoloop.config import load_config, resolve_config_path
    from autoloop.data.image_stream import ImagePreprocessor
    from autoloop.inference import VisualOdometry, VOConfig

    source = open_frames(cfg.images, cfg.stride, cfg.max_frames)
    if source.count is not None and source.count < MIN_FRAMES:
        raise DatasetError(f"{source.description}: only {source.count} usable frame(s) with stride {cfg.stride}; "
                           f"VO needs at least {MIN_FRAMES}")
    if cfg.weights is None and not cfg.oracle:
        print("WARNING: no --weights: the network has RANDOM weights, the trajectory is meaningless "
              "(pass --weights dpvo.pth)", flush=True)
    vo_cfg = load_config(VOConfig, resolve_config_path(cfg.config), list(cfg.overrides))
    net = None if cfg.oracle else _network(cfg)  # the oracle needs no network features
    frames = iter(source)
    try:
        stamp, raw, name = next(frames)
    except StopIteration:
        raise DatasetError(f"{source.description}: no frames") from None
    first_hw = (int(raw.shape[0]), int(raw.shape[1]))
    calib = _calibration(cfg, first_hw)
    prep = ImagePreprocessor(calib, first_hw, crop=None, multiple=cfg.multiple)
    oracle, oracle_seq, oracle_rows = _oracle(cfg, source, prep) if cfg.oracle else (None, None, None)
    print(f"{source.description}: {first_hw[1]}x{first_hw[0]} -> {prep.output_size_hw[1]}x{prep.output_size_hw[0]}"
          f"{', undistorted' if calib.has_distortion else ''}; intrinsics {np.round(prep.intrinsics, 3).tolist()}; "
          f"timestamps from {source.timestamps_from}", flush=True)
    vo = VisualOdometry(net, vo_cfg, intrinsics=tuple(float(v) for v in prep.intrinsics), device=cfg.device,
                        seed=cfg.seed, update=oracle)
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=source.count, unit="frame", desc="VO")
    count, last_stamp, vo_seconds = 0, None, 0.0
    try:
        while True:
            if raw.shape[:2] != first_hw:
                raise DatasetError(f"{name}: image is {raw.shape[1]}x{raw.shape[0]}, the first frame is "
                                   f"{first_hw[1]}x{first_hw[0]} (all frames must have one size)")
            if last_stamp is not None and not stamp > last_stamp:
                raise DatasetError(f"{name}: timestamp {stamp!r} does not increase after {last_stamp!r}")
            image = prep(raw)
            start = time.perf_counter()
            vo.track(stamp, image)
            vo_seconds += time.perf_counter() - start
            count, last_stamp = count + 1, stamp
            if bar is not None:
                bar.update(1)
                bar.set_postfix(fps=f"{count / max(vo_seconds, 1e-9):.2f}")
            try:
                stamp, raw, name = next(frames)
            except StopIteration:
                break
    finally:
        if bar is not None:
            bar.close()
    if count < MIN_FRAMES:
        raise DatasetError(f"{source.description}: only {count} usable frame(s); VO needs at least {MIN_FRAMES}")
    start = time.perf_counter()
    trajectory = vo.finish()
    if str(cfg.device).startswith("cuda"):
        torch.cuda.synchronize()
    vo_seconds += time.perf_counter() - start
    if not np.isfinite(trajectory.pose_rows()).all():
        raise RuntimeError("VO returned non-finite poses (nothing written)")
    out = trajectory.to_tum(cfg.out)
    print(f"{count} frames in {vo_seconds:.1f} s of VO ({count / vo_seconds:.2f} frames/s); trajectory -> {out}")
    positions, reference = trajectory.positions(), None
    if oracle_seq is not None:
        from autoloop.eval.metrics import ate, to_evo_trajectory

        gt_rows = oracle_seq.camera_to_world_np[oracle_rows]
        scored = ate(trajectory.to_evo(), to_evo_trajectory(trajectory.timestamps, gt_rows))
        positions, reference = scored.aligned_positions, scored.reference_positions
        print(f"oracle ATE against pose_left.txt (Sim(3) aligned): {scored.rmse:.6f} m over {scored.num_matched} poses")
    if cfg.plot is not None:
        from autoloop.eval.plots import plot_top_view

        plot_top_view(cfg.plot, positions, reference, title=f"{Path(cfg.images).name}: {count} frames")
        print(f"top view -> {cfg.plot}")
    return trajectory
