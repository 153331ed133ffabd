"""A guard against a wrong frame convention in a benchmark's ground truth.

Each reader has a setting for how the published ground truth is turned into the imaged
camera's poses: ICL-NUIM's ``ground_truth_flip_y`` (the freiburg files' y-up camera), KITTI's
``ground_truth_frame`` (``poses/NN.txt`` are cam0's, the images image_2's), EuRoC's
``ground_truth_frame`` (the state estimate is the IMU's, the images cam0's). TUM's ground
truth is the colour camera's already, and TartanAir's NED -> camera reorder (DPVO's
``[1, 2, 0, 4, 5, 3, 6]``) is a proper rotation of world and body alike: the positions of
either reading are a rotated copy of the other's, so the Sim(3)-aligned ATE is the same and
no guard is needed (tested on random walks). A wrong
value is easy to miss: on lr kt0 a wrong flip costs at least 0.24 m, yet every number still
looks like an ATE. So trial 0 of every sequence is also scored against the ground truth read
with the other value(s); when one of them aligns clearly better (``FACTOR`` times lower ATE,
and by more than ``MIN_GAIN`` metres) the trial fails, naming the setting and the value that
fits. A mirrored path cannot be Sim(3)-aligned, so the wrong flip is always clearly worse;
an estimate that fits neither (random weights) triggers nothing. ``convention_check: false``
in the dataset config turns the guard off.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from autoloop.eval.metrics import EvaluationFailure, ate_from_files

__all__ = ["CONVENTIONS", "FACTOR", "MIN_GAIN", "check_convention"]

#: dataset -> (setting, its values)
CONVENTIONS = {
    "icl-nuim": ("ground_truth_flip_y", (True, False)),
    "kitti": ("ground_truth_frame", ("camera", "cam0")),
    "euroc": ("ground_truth_frame", ("camera", "body")),
}
#: the other convention must align this many times better ...
FACTOR = 2.0
#: ... and by at least this many metres (round-off of a near-perfect run is no evidence)
MIN_GAIN = 1e-3


def check_convention(dataset: str, root: Path, ds_config, name: str, estimate: Path, ate: float, folder: Path,
                     max_diff: float, require_all: bool) -> dict:
    """Score ``estimate`` under the other values of ``dataset``'s convention setting.

    Returns ``{value: ATE}`` of the alternatives ({} when the dataset has no such setting or
    the check is off). Raises ``EvaluationFailure`` when one of them fits clearly better.
    """
    from autoloop.data.benchmarks import get_dataset
    from autoloop.data.trajectory_io import write_tum

    if dataset not in CONVENTIONS or not getattr(ds_config, "convention_check", True):
        return {}
    key, values = CONVENTIONS[dataset]
    current = getattr(ds_config, key)
    scores = {}
    for value in values:
        if value == current:
            continue
        other = dataclasses.replace(ds_config, **{key: value})
        stamps, poses = get_dataset(dataset, root, other).sequence(name).ground_truth()
        path = write_tum(folder / f"groundtruth_{key}_{value}.tum", poses.data.detach().cpu().double().numpy(),
                         stamps)
        scores[value] = alternative = ate_from_files(estimate, path, max_diff=max_diff, require_all=require_all).rmse
        if alternative * FACTOR < ate and ate - alternative > MIN_GAIN:
            flag = str(value).lower() if isinstance(value, bool) else value
            raise EvaluationFailure(
                f"frame convention check: with {key}={value} trial 0 aligns {ate / alternative:.1f}x better "
                f"({alternative:.4f} m against {ate:.4f} m with {key}={current}); the setting is probably wrong "
                f"for these files: rerun with --dataset-set {key}={flag} (or --dataset-set convention_check=false)")
    return scores
