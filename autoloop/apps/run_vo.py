"""``scripts/run_vo.py``: visual odometry on any image folder or video -> TUM trajectory + PNG.

    python scripts/run_vo.py --images frames/ --calib "458.654 457.296 367.215 248.375 -0.2834 0.0740 0.0002 0.00002" \\
        --weights dpvo.pth --out traj.txt --plot traj.png
    python scripts/run_vo.py --images video.mp4 --calib calib.txt --weights dpvo.pth --stride 2
    python scripts/run_vo.py --images data/synthetic/room_loop_000 --oracle --out traj.txt   # ground-truth oracle
    python scripts/run_vo.py --images data/heldout/room_loop_000 --calib "80 80 80 60" \\
        --weights weights/dpvo_synthetic.pth --config configs/vo/synthetic.yaml   # the built-in model

--calib: "fx fy cx cy [k1 k2 p1 p2 [k3]]" or a file holding those numbers (distortion -> undistorted).
Timestamps come from the file names when they are numbers (16+ digit integers: nanoseconds), else
the frame index; evo_ape reads the output directly: evo_ape tum groundtruth.txt traj.txt -as
The built-in model, weights/dpvo_synthetic.pth (VO config configs/vo/synthetic.yaml), was trained
here on generated 160x120 scenes only: use it to try the tool on such scenes; on real images
use DPVO's dpvo.pth.
Exit status: 0 done, 2 bad input, 130 interrupted.

Input: a folder of images (a TartanAir-layout sequence folder is read through its
``image_left/``), or a video file (``autoloop.data.frame_source``). With distortion values
every frame is undistorted (``cv2.undistort``, same K), then cropped right/bottom to a multiple
of 16 as DPVO's image stream does. Output: a TUM trajectory (``timestamp tx ty tz qx qy qz qw``,
camera-to-world) and optionally a top-view PNG. ``--oracle`` (``--images`` naming a
TartanAir-layout sequence folder with ``depth_left/`` and ``pose_left.txt``) replaces the
network's update by the ground-truth oracle and also prints the ATE against ``pose_left.txt``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from autoloop.data.frame_source import FrameSource, open_frames
from autoloop.data.trajectory_io import DatasetError
from autoloop.utils.cli import make_parser, run_cli

__all__ = ["RunVOConfig", "main", "build_parser", "cli", "MIN_FRAMES"]

#: VO initialises on 8 frames: fewer usable frames is an input error.
MIN_FRAMES = 8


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


def _check_frame(name: str, raw: np.ndarray, first_hw: tuple[int, int], stamp: float, last_stamp) -> None:
    if raw.shape[:2] != first_hw:
        raise DatasetError(f"{name}: image is {raw.shape[1]}x{raw.shape[0]}, the first frame is "
                           f"{first_hw[1]}x{first_hw[0]} (all frames must have one size)")
    if last_stamp is not None and not stamp > last_stamp:
        raise DatasetError(f"{name}: timestamp {stamp!r} does not increase after {last_stamp!r}")


def _track_all(vo, frames, first, first_hw, prep, total: Optional[int], progress: bool) -> tuple[int, float]:
    """Feed every frame (``first`` already read from ``frames``) to ``vo``; returns (count, VO seconds)."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="frame", desc="VO")
    count, last_stamp, vo_seconds = 0, None, 0.0
    stamp, raw, name = first
    try:
        while True:
            _check_frame(name, raw, first_hw, stamp, last_stamp)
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
                return count, vo_seconds
    finally:
        if bar is not None:
            bar.close()


def _report(cfg: RunVOConfig, trajectory, count: int, oracle_seq, oracle_rows) -> None:
    """The oracle's ATE (with --oracle) and the top-view plot."""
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
        first = next(frames)
    except StopIteration:
        raise DatasetError(f"{source.description}: no frames") from None
    first_hw = (int(first[1].shape[0]), int(first[1].shape[1]))
    calib = _calibration(cfg, first_hw)
    prep = ImagePreprocessor(calib, first_hw, crop=None, multiple=cfg.multiple)
    oracle, oracle_seq, oracle_rows = _oracle(cfg, source, prep) if cfg.oracle else (None, None, None)
    print(f"{source.description}: {first_hw[1]}x{first_hw[0]} -> {prep.output_size_hw[1]}x{prep.output_size_hw[0]}"
          f"{', undistorted' if calib.has_distortion else ''}; intrinsics {np.round(prep.intrinsics, 3).tolist()}; "
          f"timestamps from {source.timestamps_from}", flush=True)
    vo = VisualOdometry(net, vo_cfg, intrinsics=tuple(float(v) for v in prep.intrinsics), device=cfg.device,
                        seed=cfg.seed, update=oracle)
    count, vo_seconds = _track_all(vo, frames, first, first_hw, prep, source.count, cfg.progress)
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
    _report(cfg, trajectory, count, oracle_seq, oracle_rows)

    return trajectory


def build_parser():
    p = make_parser(__doc__)
    p.add_argument("--images", type=Path, required=True, help="image folder or video file")
    p.add_argument("--calib", default=None, help='"fx fy cx cy [k1 k2 p1 p2 [k3]]" or a file with those numbers')
    p.add_argument("--weights", type=Path, default=None, help="checkpoint (dpvo.pth; weights/dpvo_synthetic.pth: the built-in "
                   "model, generated scenes only; omitted: random weights)")
    p.add_argument("--config", type=Path, default=Path("configs/vo/default.yaml"), help="VO config YAML")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="VO config override (repeatable)")
    p.add_argument("--stride", type=int, default=1, help="use every S-th frame")
    p.add_argument("--out", type=Path, default=Path("traj.txt"), help="TUM trajectory (default traj.txt)")
    p.add_argument("--plot", type=Path, default=None, help="top-view PNG")
    p.add_argument("--oracle", action="store_true",
                   help="ground-truth oracle update; --images must be a TartanAir-layout sequence folder")
    p.add_argument("--max-frames", type=int, default=None, help="only the first N frames")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--seed", type=int, default=1234, help="seed of the VO's random draws (default 1234)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def cli(argv=None) -> int:
    """``scripts/run_vo.py``; returns the exit status."""
    args = build_parser().parse_args(argv)

    def body() -> None:
        main(RunVOConfig(images=args.images, calib=args.calib, weights=args.weights, config=args.config,
                         overrides=list(args.overrides), stride=args.stride, out=args.out, plot=args.plot,
                         oracle=args.oracle, device=args.device, seed=args.seed, max_frames=args.max_frames,
                         progress=not args.no_progress))

    return run_cli(body)
