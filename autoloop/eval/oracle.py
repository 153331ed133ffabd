"""The ground-truth oracle update for a benchmark sequence (``eval.py --oracle``, generated data only).

The oracle replaces the network's update: it moves every patch onto its reprojection from
ground-truth depth and poses. Its truth must not pass through the reader under test, or the run
would reproduce whatever the reader says (an EuRoC reader that forgot the camera extrinsics
would still score zero). So, when the generator wrote them, the truth comes from the depth side
folder itself, keyed by image name and independent of the reader's timestamps, calibration
and ground-truth parsing:

* ``<depth_folder>/<image stem>.npy``: z-depth (m) of the undistorted image (the reader crops it);
* ``<depth_folder>/oracle_camera_to_world.txt``: ``<image stem> tx ty tz qx qy qz qw`` per image,
  the renderer's camera pose (camera axes, any world frame);
* ``<depth_folder>/oracle_intrinsics.txt``: ``fx fy cx cy`` of the undistorted image before the crop.

(In the TartanAir layout, whose depth is ``depth_left/``, both files sit in the sequence folder.)
:func:`write_oracle_truth` writes them. Without them, a sequence that ``make_synthetic.py`` wrote
carries ``synthetic.yaml`` (the generator's config and sequence index): planning that scene again
gives the same renderer truth (:func:`renderer_truth_from_metadata`).

Then a near-zero ATE needs the reader's frame timestamps, ground-truth timestamps, ground-truth
frame and calibration to agree with the renderer. Without those two files the oracle falls back to
the reader's ground truth (associated to the frames by timestamp) and intrinsics, and says so:
that still tests VO + metric, but not the reader.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from autoloop.data.trajectory_io import DatasetError

__all__ = ["OracleTruth", "oracle_truth", "oracle_for_sequence", "true_camera_oracle_class", "read_stem_poses", "write_oracle_truth",
           "truth_folder", "POSES_FILE", "INTRINSICS_FILE"]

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
    from autoloop.utils.io import atomic_write_text

    rows = np.asarray(camera_to_world, dtype=np.float64).reshape(-1, 7)
    if len(image_stems) != len(rows):
        raise ValueError(f"write_oracle_truth: {len(image_stems)} image names for {len(rows)} poses")
    poses = atomic_write_text(Path(folder) / POSES_FILE, "# image_stem tx ty tz qx qy qz qw (renderer camera_to_world)\n"
                              + "".join(f"{stem} " + " ".join(f"{v:.17g}" for v in row) + "\n"
                                        for stem, row in zip(image_stems, rows)))
    intr = atomic_write_text(Path(folder) / INTRINSICS_FILE, " ".join(f"{float(v):.17g}" for v in intrinsics) + "\n")
    return poses, intr


class OracleTruth:
    """Depths ``(N, H, W)``, camera_to_world rows ``(N, 7)`` and intrinsics ``(4,)`` of the tracked frames."""

    def __init__(self, depths: np.ndarray, camera_to_world: np.ndarray, intrinsics: np.ndarray, source: str):
        self.depths = depths
        self.camera_to_world = camera_to_world
        self.intrinsics = intrinsics
        self.source = source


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


META_FILE = "synthetic.yaml"


def _leading_number(stem: str):
    match = re.match(r"[0-9]+(\.[0-9]+)?", stem)
    return (0, float(match.group(0)), stem) if match else (1, 0.0, stem)


def renderer_truth_from_metadata(sequence_folder: Path, depth_folder: str):
    """``({image stem: (7,) pose}, [fx, fy, cx, cy])`` re-planned from the generator's ``synthetic.yaml``.

    The generator records its config and sequence index; planning the scene again (no rendering)
    gives the exact rendered camera poses and intrinsics. Frames are matched to image names by the
    numeric order of the depth files (``<image stem>.npy``; TartanAir layout ``depth_left/<stem>_depth.npy``),
    the order they were rendered in. None when the folder has no such metadata.
    """
    meta_path = Path(sequence_folder) / META_FILE
    if not meta_path.is_file():
        return None
    import yaml

    from autoloop.config import from_dict
    from autoloop.data.synthetic.config import SyntheticConfig
    from autoloop.data.synthetic.writer import plan_scene

    try:
        meta = yaml.safe_load(meta_path.read_text())
        cfg = from_dict(SyntheticConfig, meta["config"], source=str(meta_path))
        index = int(meta["index"])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{meta_path}: not a generator metadata file ({err})") from err
    side = Path(sequence_folder) / depth_folder
    if side.is_dir():
        stems = [p.stem for p in side.glob("*.npy")]
    else:
        stems = [p.stem[: -len("_depth")] for p in (Path(sequence_folder) / "depth_left").glob("*_depth.npy")]
    stems.sort(key=_leading_number)
    scene = plan_scene(cfg, index)
    if len(stems) != len(scene.camera_to_world):
        raise DatasetError(f"{sequence_folder}: {len(stems)} depth maps but the generator rendered "
                           f"{len(scene.camera_to_world)} frames ({meta_path})")
    return dict(zip(stems, np.asarray(scene.camera_to_world, dtype=np.float64))), [float(v) for v in scene.intrinsics]


def _nearest_rows(frame_stamps: np.ndarray, gt_stamps: np.ndarray, gt_rows: np.ndarray, max_diff: float,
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
        values = [float(v) for v in intr_file.read_text().split() if not v.startswith("#")]
        if len(values) != 4:
            raise DatasetError(f"{intr_file}: expected 'fx fy cx cy', got {len(values)} numbers")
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
    rows = _nearest_rows(frame_stamps, np.asarray(gt_stamps, dtype=np.float64), gt_rows, max_diff, names)
    return OracleTruth(depths, rows, np.asarray(seq.intrinsics, dtype=np.float64), source="reader ground truth")


def true_camera_oracle_class():
    """``OracleUpdate`` whose geometry is the *true* camera's, whatever the VO believes.

    The inference oracle reprojects with the intrinsics the VO runs with, so a wrong calibration
    would stay invisible (the oracle would agree with it). Here every patch pixel is back-projected
    and reprojected with the renderer's intrinsics (``/ 4`` at the 1/4 feature resolution, DPVO's
    convention): the targets are where the pixel truly moves in the images, and a VO running with
    a wrong calibration cannot explain them.
    """
    from autoloop.inference import OracleUpdate

    class TrueCameraOracle(OracleUpdate):
        def true_targets(self, inputs):
            quarter = (self.intrinsics / 4.0).to(device=inputs.intrinsics.device, dtype=inputs.intrinsics.dtype)
            return super().true_targets(inputs._replace(intrinsics=quarter))

    return TrueCameraOracle


def oracle_for_sequence(seq, indices: list[int], max_diff: float):
    """The oracle update (true camera, see :func:`true_camera_oracle_class`) for the frames ``indices`` of ``seq``."""
    import torch

    from autoloop.geometry import SE3

    truth = oracle_truth(seq, indices, max_diff)
    print(f"[{seq.name}] oracle truth: {truth.source}", flush=True)
    oracle_cls = true_camera_oracle_class()
    return oracle_cls(depths=torch.from_numpy(truth.depths),
                      camera_to_world=SE3(torch.from_numpy(truth.camera_to_world).float()),
                      intrinsics=torch.as_tensor(truth.intrinsics, dtype=torch.float32))
