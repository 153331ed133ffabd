"""The ground-truth oracle update for a benchmark sequence (``eval.py --oracle``, generated data only).

The oracle replaces the network's update: it moves every patch onto its reprojection from
ground-truth depth and poses. Its truth is the renderer's, read from the files the generator
wrote beside the sequence (``autoloop.data.synthetic.truth``), never through the reader under
test. A near-zero ATE then needs the reader's frame timestamps, ground-truth timestamps,
ground-truth frame and calibration to agree with the renderer. Without those files (nor the
generator's ``synthetic.yaml`` to re-plan them from) the oracle falls back to the reader's
ground truth (associated to the frames by timestamp) and intrinsics, and says so: that still
tests VO + metric, but not the reader.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from autoloop.data.synthetic.truth import INTRINSICS_FILE, POSES_FILE, read_stem_poses, read_truth_intrinsics, truth_folder
from autoloop.data.synthetic.writer import META_FILE, renderer_truth_from_metadata
from autoloop.data.trajectory_io import DatasetError
from autoloop.geometry import SE3
from autoloop.geometry.camera import resized_intrinsics
from autoloop.inference.oracle import OracleUpdate

__all__ = ["OracleTruth", "TrueCameraOracle", "nearest_rows", "oracle_truth", "oracle_for_sequence"]


class OracleTruth:
    """Depths ``(N, H, W)``, camera_to_world rows ``(N, 7)`` and intrinsics ``(4,)`` of the tracked frames."""

    def __init__(self, depths: np.ndarray, camera_to_world: np.ndarray, intrinsics: np.ndarray, source: str):
        self.depths = depths
        self.camera_to_world = camera_to_world
        self.intrinsics = intrinsics
        self.source = source


def nearest_rows(frame_stamps: np.ndarray, gt_stamps: np.ndarray, gt_rows: np.ndarray, max_diff: float,
                  frame_names: list[str]) -> np.ndarray:
    order = np.argsort(gt_stamps)
    gt_stamps, gt_rows = gt_stamps[order], gt_rows[order]
    pos = np.clip(np.searchsorted(gt_stamps, frame_stamps), 1, len(gt_stamps) - 1)
    left, right = gt_stamps[pos - 1], gt_stamps[pos]
    nearest = np.where(np.abs(frame_stamps - left) <= np.abs(right - frame_stamps), pos - 1, pos)
    diff = np.abs(gt_stamps[nearest] - frame_stamps)
    if np.any(diff > max_diff):
        i = int(np.flatnonzero(diff > max_diff)[0])
        raise DatasetError(f"oracle: frame {frame_names[i]} (t = {frame_stamps[i]!r}) has no ground-truth pose "
                           f"within {max_diff} s (nearest {diff[i]:.4g} s away)")
    return gt_rows[nearest]


def oracle_truth(seq, indices: list[int], max_diff: float) -> OracleTruth:
    """The oracle's truth for the frames ``indices`` (stride-1 indices, track-call order) of ``seq``."""
    if not getattr(seq, "has_depth", False):
        raise DatasetError(f"{seq.path}: --oracle needs the depth side folder {seq.config.depth_folder}/ that only "
                           f"generated sequences carry (scripts/make_synthetic.py --layout ...)")
    depths = np.stack([seq.depth(i) for i in indices]).astype(np.float32)
    frames = seq.frames(1)
    names = [frames[i][1].stem for i in indices]
    folder = truth_folder(seq.path, seq.config.depth_folder)
    poses_file, intr_file = folder / POSES_FILE, folder / INTRINSICS_FILE
    top, left = seq.preprocessor.crop[0], seq.preprocessor.crop[2]
    truth = None
    if poses_file.is_file() and intr_file.is_file():
        poses = read_stem_poses(poses_file)
        values = read_truth_intrinsics(intr_file)
        truth = (poses, values, f"renderer truth in {folder}")
    else:
        rebuilt = renderer_truth_from_metadata(Path(seq.path), seq.config.depth_folder)
        if rebuilt is not None:
            truth = rebuilt + (f"renderer truth re-planned from {Path(seq.path) / META_FILE}",)
    if truth is not None:
        poses, values, source = truth
        missing = [n for n in names if n not in poses]
        if missing:
            raise DatasetError(f"{source}: no pose for image {missing[0]} ({len(missing)} missing)")
        rows = np.stack([poses[n] for n in names])
        intrinsics = np.array([values[0], values[1], values[2] - left, values[3] - top], dtype=np.float64)
        return OracleTruth(depths, rows, intrinsics, source=source)
    print(f"note: {folder} has no {POSES_FILE} / {INTRINSICS_FILE} and {seq.path} no {META_FILE}: the oracle "
          f"uses the reader's own ground truth and intrinsics (tests VO and metric, not the reader)", flush=True)
    gt_stamps, gt_pose = seq.ground_truth()
    gt_rows = gt_pose.data.detach().cpu().double().numpy()
    frame_stamps = np.array([frames[i][0] for i in indices], dtype=np.float64)
    rows = nearest_rows(frame_stamps, np.asarray(gt_stamps, dtype=np.float64), gt_rows, max_diff, names)
    return OracleTruth(depths, rows, np.asarray(seq.intrinsics, dtype=np.float64), source="reader ground truth")


class TrueCameraOracle(OracleUpdate):
    """``OracleUpdate`` whose geometry is the *true* camera's, whatever the VO believes.

    The inference oracle reprojects with the intrinsics the VO runs with, so a wrong calibration
    would stay invisible (the oracle would agree with it). Here every patch pixel is back-projected
    and reprojected with the renderer's intrinsics (``/ 4`` at the 1/4 feature resolution, DPVO's
    convention): the targets are where the pixel truly moves in the images, and a VO running with
    a wrong calibration cannot explain them. ``image_scale``: the VO's ``VOConfig.image_scale``,
    the resize between the renderer's frames and the VO's pixels.
    """

    def __init__(self, *args, image_scale: float = 1.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.image_scale = float(image_scale)

    def true_targets(self, inputs):
        camera = resized_intrinsics(self.intrinsics, self.image_scale)
        quarter = (camera / 4.0).to(device=inputs.intrinsics.device, dtype=inputs.intrinsics.dtype)
        return super().true_targets(inputs._replace(intrinsics=quarter))


def oracle_for_sequence(seq, indices: list[int], max_diff: float, image_scale: float = 1.0):
    """The oracle update (:class:`TrueCameraOracle`) for the frames ``indices`` of ``seq``, tracked
    by a VO that resizes them by ``image_scale``."""
    truth = oracle_truth(seq, indices, max_diff)
    print(f"[{seq.name}] oracle truth: {truth.source}", flush=True)
    return TrueCameraOracle(depths=torch.from_numpy(truth.depths),
                            camera_to_world=SE3(torch.from_numpy(truth.camera_to_world).float()),
                            intrinsics=torch.as_tensor(truth.intrinsics, dtype=torch.float32),
                            image_scale=image_scale)
