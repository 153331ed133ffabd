"""Absolute trajectory error (ATE) with evo, exactly as ``evo_ape tum REF EST -as`` computes it.

The protocol of DPVO's evaluation scripts (fact sheet §g1-g2): associate the estimate with the
ground truth by timestamps (evo's ``associate_trajectories``, nearest time within ``max_diff``),
align the estimate to the ground truth by a Sim(3) Umeyama fit of the positions (evo's
``align=True, correct_scale=True``), and report the RMSE of the translation errors in metres.

evo is used as a library (it is GPL-3.0: a dependency, never copied). :func:`ate_from_files`
reads the TUM files the evaluation wrote with evo's own reader, so the number reported is the
number ``evo_ape tum REF EST -as --t_max_diff MAX_DIFF`` prints for those files.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np

from autoloop.errors import AutoLoopError

__all__ = ["AteResult", "EvaluationFailure", "to_evo_trajectory", "ate", "ate_from_files", "evo_command",
           "trajectory_extent", "segment_scales", "SCALE_SEGMENTS"]

#: consecutive parts of a trajectory whose scales :func:`segment_scales` compares
SCALE_SEGMENTS = 4


def trajectory_extent(positions: np.ndarray) -> float:
    """RMS distance of (N, 3) positions from their centroid (m): the size an ATE is relative to."""
    positions = np.asarray(positions, dtype=np.float64)
    return float(np.sqrt(np.mean(np.sum((positions - positions.mean(axis=0)) ** 2, axis=1))))


def segment_scales(aligned: np.ndarray, reference: np.ndarray, segments: int = SCALE_SEGMENTS) -> list[float]:
    """Scale of the estimate in each of ``segments`` consecutive parts of the trajectory.

    Monocular VO has no scale, so it drifts: a trajectory whose scale grows or shrinks along the
    way cannot be aligned by one Sim(3), and that, not the local shape, then makes its ATE. Per
    part, the scale is the RMS spread of the aligned estimate about its centroid over the RMS
    spread of the ground truth (rotation-free; for an exact scaled copy it is that scale). All
    are 1 for a drift-free estimate; ``max / min`` is the drift.

    Args:
        aligned: (M, 3) estimate positions after the Sim(3) alignment.
        reference: (M, 3) associated ground-truth positions.
        segments: number of parts (each gets ``M // segments`` poses, the last the remainder).

    Returns:
        ``segments`` scales; NaN for a part whose ground truth does not move.
    """
    aligned, reference = np.asarray(aligned, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    bounds = np.linspace(0, len(aligned), segments + 1).astype(int)
    out = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        spread = trajectory_extent(reference[lo:hi]) if hi - lo >= 2 else 0.0
        out.append(trajectory_extent(aligned[lo:hi]) / spread if spread > 1e-12 else float("nan"))
    return out


class EvaluationFailure(AutoLoopError, RuntimeError):
    """The trajectory cannot be scored (non-finite poses, no timestamps in common, too few poses)."""


@dataclasses.dataclass(frozen=True)
class AteResult:
    """ATE of one estimated trajectory against the ground truth.

    Attributes:
        rmse: root mean square of the translation errors after alignment (metres, GT units).
        mean, median, max: the other statistics of the same errors.
        scale: the Sim(3) scale applied to the estimate (1.0 without scale correction).
        num_matched: poses associated with a ground-truth pose (and scored).
        num_estimated: poses of the estimate before association.
        timestamps: ``(M,)`` timestamps of the associated estimate poses.
        aligned_positions: ``(M, 3)`` aligned estimate positions.
        reference_positions: ``(M, 3)`` associated ground-truth positions.
    """

    rmse: float
    mean: float
    median: float
    max: float
    scale: float
    num_matched: int
    num_estimated: int
    timestamps: np.ndarray = dataclasses.field(repr=False)
    aligned_positions: np.ndarray = dataclasses.field(repr=False)
    reference_positions: np.ndarray = dataclasses.field(repr=False)

    def summary(self) -> dict:
        """The scalar fields (JSON-able), with the ground truth's extent, the ATE relative to it and
        the scale drift (:func:`segment_scales`; ``scale_drift`` = their max / min, None if undefined)."""
        extent = trajectory_extent(self.reference_positions)
        scales = segment_scales(self.aligned_positions, self.reference_positions)
        finite = [s for s in scales if np.isfinite(s)]
        drift = max(finite) / min(finite) if finite and min(finite) > 0 else None
        return {"ate_rmse": self.rmse, "ate_mean": self.mean, "ate_median": self.median, "ate_max": self.max,
                "scale": self.scale, "num_matched": self.num_matched, "num_estimated": self.num_estimated,
                "extent": extent, "ate_relative": self.rmse / extent if extent > 0 else None,
                "segment_scales": [None if not np.isfinite(s) else s for s in scales], "scale_drift": drift}


def to_evo_trajectory(timestamps, camera_to_world):
    """An evo ``PoseTrajectory3D`` from timestamps ``(N,)`` and poses ``(N, 7)`` ``[t, qx qy qz qw]``.

    ``camera_to_world`` may also be an ``SE3`` (its ``.data``). evo stores quaternions scalar
    first (w x y z); the project's layout is scalar last, converted here and only here.
    """
    from evo.core.trajectory import PoseTrajectory3D

    data = getattr(camera_to_world, "data", camera_to_world)
    if hasattr(data, "detach"):
        data = data.detach().cpu().double().numpy()
    data = np.asarray(data, dtype=np.float64).reshape(-1, 7)
    stamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if stamps.shape[0] != data.shape[0]:
        raise ValueError(f"{stamps.shape[0]} timestamps for {data.shape[0]} poses")
    quat_wxyz = data[:, [6, 3, 4, 5]]
    return PoseTrajectory3D(positions_xyz=data[:, :3].copy(), orientations_quat_wxyz=quat_wxyz.copy(),
                            timestamps=stamps.copy())


def _check_finite(traj, what: str) -> None:
    if not (np.isfinite(traj.positions_xyz).all() and np.isfinite(traj.orientations_quat_wxyz).all()):
        bad = int((~np.isfinite(traj.positions_xyz).all(axis=1)).sum())
        raise EvaluationFailure(f"{what} has non-finite poses ({bad} of {traj.num_poses} positions)")


def ate(estimate, reference, max_diff: float = 0.01, align: bool = True, correct_scale: bool = True,
        require_all: bool = False) -> AteResult:
    """ATE (RMSE of translations) of ``estimate`` against ``reference`` (both evo ``PoseTrajectory3D``).

    Args:
        estimate, reference: trajectories with timestamps on the same clock (seconds or frame ids).
        max_diff: association tolerance (evo ``--t_max_diff``; evo's default 0.01).
        align, correct_scale: evo's alignment switches; both True is ``-as`` (Sim(3) Umeyama).
        require_all: every estimate pose must find a ground-truth pose (the by-index protocols
            of KITTI and TartanAir, where a miss means the timestamps disagree).

    Raises:
        EvaluationFailure: non-finite poses, no association, fewer than 3 matched poses, or (with
            ``require_all``) unmatched estimate poses.
    """
    from evo.core import metrics, sync

    _check_finite(estimate, "the estimated trajectory")
    _check_finite(reference, "the ground-truth trajectory")
    try:
        # the same call, argument order and defaults as evo_ape's command line
        ref, est = sync.associate_trajectories(reference, estimate, max_diff=max_diff)
    except sync.SyncException as err:
        raise EvaluationFailure(f"no timestamps in common: {err}") from err
    if require_all and est.num_poses != estimate.num_poses:
        raise EvaluationFailure(f"only {est.num_poses} of {estimate.num_poses} estimated poses have a ground-truth "
                                f"pose within {max_diff} (timestamps of estimate and ground truth disagree)")
    if est.num_poses < 3:
        raise EvaluationFailure(f"only {est.num_poses} poses associated (need >= 3 for the alignment)")
    spread = float(np.ptp(est.positions_xyz, axis=0).max())
    if (align or correct_scale) and spread < 1e-9:
        raise EvaluationFailure(f"the estimated trajectory does not move (all {est.num_poses} associated positions "
                                f"within {spread:.1e}): VO produced no motion, nothing to align (e.g. it never "
                                f"initialised: DPVO skips frames whose probe flow is < 2 px, as random weights give)")
    est = copy.deepcopy(est)
    scale = 1.0
    if align or correct_scale:
        try:
            _, _, scale = est.align(ref, correct_scale=correct_scale, correct_only_scale=correct_scale and not align)
        except Exception as err:  # noqa: BLE001 - evo raises its own GeometryException on degenerate input
            raise EvaluationFailure(f"alignment failed: {err}") from err
    metric = metrics.APE(metrics.PoseRelation.translation_part)
    metric.process_data((ref, est))
    stats = metric.get_all_statistics()
    if not np.isfinite(stats["rmse"]):
        raise EvaluationFailure("ATE is not finite")
    return AteResult(rmse=float(stats["rmse"]), mean=float(stats["mean"]), median=float(stats["median"]),
                     max=float(stats["max"]), scale=float(scale), num_matched=int(est.num_poses),
                     num_estimated=int(estimate.num_poses), timestamps=np.asarray(est.timestamps).copy(),
                     aligned_positions=np.asarray(est.positions_xyz).copy(),
                     reference_positions=np.asarray(ref.positions_xyz).copy())


def ate_from_files(estimate_tum: str | Path, reference_tum: str | Path, max_diff: float = 0.01,
                   require_all: bool = False) -> AteResult:
    """ATE of two TUM files, read with evo's reader (what ``evo_ape tum REF EST -as`` scores)."""
    from evo.tools import file_interface

    try:
        est = file_interface.read_tum_trajectory_file(str(estimate_tum))
        ref = file_interface.read_tum_trajectory_file(str(reference_tum))
    except file_interface.FileInterfaceException as err:
        raise EvaluationFailure(f"cannot read a TUM trajectory: {err}") from err
    return ate(est, ref, max_diff=max_diff, require_all=require_all)


def evo_command(reference_tum: str | Path, estimate_tum: str | Path, max_diff: float = 0.01) -> str:
    """The ``evo_ape`` command line that prints the same ATE."""
    return f"evo_ape tum {reference_tum} {estimate_tum} -as --t_max_diff {max_diff:g}"
