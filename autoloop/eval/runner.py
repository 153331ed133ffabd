"""``main(config)``: run VO on a benchmark's sequences, score each trial with evo, write the run folder.

Run folder (``config.out``)::

    config.yaml                       the EvalConfig, the VO config and the dataset config used
    results.json / results.csv / results.md
    <sequence>/groundtruth.tum        the reader's ground truth of the imaged camera (TUM)
    <sequence>/trial_00.tum ...       estimated camera_to_world per trial (TUM, evo_ape reads it)
    <sequence>/trial_00.json ...      that trial's ATE statistics, frames and timing
    <sequence>/top_view.png           aligned estimate (median trial) against the ground truth

For every trial ``evo_ape tum <seq>/groundtruth.tum <seq>/trial_KK.tum -as --t_max_diff D``
prints the ATE recorded (the command is in results.json).

Seeding: DPVO seeds ``torch.manual_seed(1234)`` once per run and runs all trials back to back
on one random stream, so its trial k of a sequence depends on every run before it. Here trial
k of every sequence runs with its own generator seeded ``seed + k`` (``VisualOdometry(...,
seed=)``): trial 0 draws exactly what a single upstream run seeded 1234 draws, a trial can be
rerun alone, and a resumed or partial run gives the same numbers as an uninterrupted one.

Failures: an exception or non-finite pose in a trial marks that trial (and its sequence) failed
with the reason; the other trials and sequences still run, and a rerun retries failed trials.
FPS counts only ``track`` + ``finish`` wall time (image reading and preprocessing excluded).
"""

from __future__ import annotations

import hashlib
import json
import time
import traceback
from pathlib import Path
from typing import Optional

import numpy as np

from autoloop.config import load_config, resolve_config_path, to_dict
from autoloop.eval.config import INDEX_PROTOCOL_DATASETS, EvalConfig
from autoloop.eval.conventions import check_convention
from autoloop.eval.metrics import EvaluationFailure, ate_from_files, evo_command
from autoloop.eval.published import paper_column
from autoloop.eval.results import RunResult, SequenceResult, TrialResult, markdown_table, write_results
from autoloop.utils.io import atomic_write_text

__all__ = ["main", "load_dataset", "build_network", "compute_precision", "sequence_folder_name",
           "RANDOM_WEIGHTS_WARNING"]


RANDOM_WEIGHTS_WARNING = (
    "WARNING: no --weights given: the network has RANDOM weights. The trajectories and ATEs of "
    "this run are meaningless (they only show that the chain runs). Pass --weights dpvo.pth "
    "(DPVO's checkpoint) or an AutoLoop fine-tuned checkpoint for real numbers."
)


def _log(msg: str) -> None:
    print(msg, flush=True)


def sequence_folder_name(name: str) -> str:
    """A file-system-safe folder name for a reader's sequence name (``mono/MH000`` -> ``mono__MH000``)."""
    return str(name).strip("/").replace("/", "__").replace("\\", "__") or "sequence"


def load_dataset(config: EvalConfig):
    """The reader for ``config.dataset`` with its protocol config (plus the CLI's overrides)."""
    import dataclasses

    from autoloop.data.benchmarks import get_dataset, load_eval_config

    overrides = list(config.dataset_overrides)
    if config.stride is not None:
        overrides.append(f"stride={config.stride}")
    ds_config = load_eval_config(config.dataset, config.dataset_config, overrides)
    if config.sequences:
        ds_config = dataclasses.replace(ds_config, sequences=list(config.sequences))
    return get_dataset(config.dataset, config.root, ds_config), ds_config


def build_network(config: EvalConfig):
    """The network: the checkpoint's weights, or random ones seeded with ``config.seed``."""
    from autoloop.inference.api import load_network

    return load_network(config.weights, config.seed, config.device)


def _vo_config(config: EvalConfig):
    from autoloop.inference import VOConfig

    return load_config(VOConfig, resolve_config_path(config.vo_config), list(config.vo_overrides))


def _frame_indices(seq, stride: int, max_frames: int | None) -> list[int]:
    indices = list(range(0, len(seq), stride))
    return indices[:max_frames] if max_frames else indices


def _build_oracle(seq, indices: list[int], max_diff: float, image_scale: float):
    """The ground-truth update for the frames ``indices`` (track-call order) of a VO that resizes
    them by ``image_scale``."""
    from autoloop.inference.sequence_oracle import oracle_for_sequence

    return oracle_for_sequence(seq, indices, max_diff, image_scale)


def _run_baseline(config: EvalConfig, vo_cfg, seq, indices, max_diff: float, traj_path: Path):
    """The trajectory of ``config.baseline`` over the frames ``indices`` (no network, no timing)."""
    from autoloop.eval.baselines import constant_velocity
    from autoloop.inference.sequence_oracle import nearest_rows
    from autoloop.inference.trajectory import Trajectory

    frames = seq.frames(1)
    stamps = np.array([frames[i][0] for i in indices], dtype=np.float64)
    gt_stamps, gt_pose = seq.ground_truth()
    names = [frames[i][1].stem for i in indices]
    start = nearest_rows(stamps[: vo_cfg.init_frames], np.asarray(gt_stamps, dtype=np.float64),
                          gt_pose.data.detach().cpu().double().numpy(), max_diff, names)
    rows = constant_velocity(stamps, start, len(indices))
    Trajectory.from_rows(stamps, rows).to_tum(traj_path)
    return len(indices), 0.0


def _run_trial(config: EvalConfig, net, vo_cfg, seq, indices, seed: int, oracle, traj_path: Path,
               vo_time: str = "timestamp"):
    """One VO run over the frames ``indices``. ``vo_time="index"`` feeds the k-th frame to the VO
    at time k (upstream's clock for most benchmarks, see ``EvalDatasetConfig.vo_time``); the
    trajectory is written with the frames' own timestamps either way."""
    import torch

    from autoloop.inference import VisualOdometry
    from autoloop.inference.trajectory import Trajectory

    intrinsics = tuple(float(v) for v in seq.intrinsics)
    vo = VisualOdometry(net, vo_cfg, intrinsics=intrinsics, device=config.device, seed=seed, update=oracle)
    frames = seq.frames(1)
    bar = None
    if config.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(indices), desc=f"{seq.name} seed {seed}", unit="frame", leave=False)
    vo_seconds = 0.0
    try:
        for k, i in enumerate(indices):
            stamp, _ = frames[i]
            image = seq.load_image(i)
            start = time.perf_counter()
            vo.track(float(k) if vo_time == "index" else stamp, image)
            vo_seconds += time.perf_counter() - start
            if bar is not None:
                bar.update(1)
                bar.set_postfix(fps=f"{bar.n / max(vo_seconds, 1e-9):.2f}")
        start = time.perf_counter()
        trajectory = vo.finish()
        if str(config.device).startswith("cuda"):
            torch.cuda.synchronize()
        vo_seconds += time.perf_counter() - start
    finally:
        if bar is not None:
            bar.close()
    if vo_time == "index":
        trajectory = Trajectory(np.array([frames[i][0] for i in indices], dtype=np.float64),
                                trajectory.camera_to_world)
    rows = trajectory.pose_rows()
    if not np.isfinite(rows).all():
        bad = int((~np.isfinite(rows).all(axis=1)).sum())
        raise EvaluationFailure(f"VO returned non-finite poses ({bad} of {len(rows)})")
    trajectory.to_tum(traj_path)
    return len(indices), vo_seconds


def _score(trial: TrialResult, traj_path: Path, gt_path: Path, max_diff: float, require_all: bool,
           ds_config=None):
    result = ate_from_files(traj_path, gt_path, max_diff=max_diff, require_all=require_all)
    trial.ate = result.rmse
    trial.ate_stats = result.summary()
    if getattr(ds_config, "association", None) is not None:  # ICL-NUIM: score both associations
        upstream = _score_dpvo_association(traj_path, gt_path, ds_config, max_diff)
        trial.ate_stats.update(ate_exact_association=result.rmse, ate_dpvo_association=upstream.rmse,
                               dpvo_association_matched=upstream.num_matched)
        if ds_config.association == "dpvo":
            trial.ate = upstream.rmse
    return result


def _score_dpvo_association(traj_path: Path, gt_path: Path, ds_config, max_diff: float):
    """The estimate re-dated as upstream's evaluate_icl_nuim.py dates it, written beside it
    (``trial_KK_dpvo.tum``) and scored (``autoloop.data.benchmarks.icl_nuim.dpvo_association``)."""
    from autoloop.data.benchmarks.icl_nuim import dpvo_association
    from autoloop.data.trajectory_io import read_tum, write_tum

    estimate = read_tum(traj_path)
    stamps = dpvo_association(estimate.timestamps, ds_config.stride, ds_config.frame_rate_hz)
    shifted = write_tum(traj_path.with_name(traj_path.stem + "_dpvo.tum"), estimate.camera_to_world[: len(stamps)],
                        stamps)
    return ate_from_files(shifted, gt_path, max_diff=max_diff)


def _fingerprint(config: EvalConfig, vo_cfg, ds_config, name: str, frames: int) -> str:
    """What a trial's result depends on; a resumed trial must match it (else it runs again)."""
    weights = None
    if config.weights is not None:
        stat = Path(config.weights).stat()
        weights = [str(Path(config.weights).resolve()), stat.st_size, int(stat.st_mtime)]
    # the device and the resolved precision too: a CPU fp32 and a CUDA fp16 trial never share a median
    key = {"weights": weights, "oracle": config.oracle, "baseline": config.baseline, "vo": to_dict(vo_cfg),
           "device": str(config.device), "precision": compute_precision(config, vo_cfg), "dataset": to_dict(ds_config),
           "sequence": name, "frames": frames, "root": str(Path(config.root).resolve())}
    return hashlib.sha1(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def compute_precision(config: EvalConfig, vo_cfg) -> str:
    """The dtype the VO computes in on ``config.device`` (``VOConfig.precision`` resolved), e.g. "float32"."""
    from autoloop.inference.config import resolve_precision

    return str(resolve_precision(vo_cfg.precision, config.device)).replace("torch.", "")


def _prepare_sequence(config: EvalConfig, ds, ds_config, vo_cfg, name: str, seq_result: SequenceResult,
                      out: Path):
    """``(sequence, frame indices, ground-truth file, oracle or None)``; raises what makes it unscorable."""
    from autoloop.data.trajectory_io import write_tum

    seq = ds.sequence(name)
    indices = _frame_indices(seq, ds_config.stride, config.max_frames)
    if len(indices) < 8:
        raise EvaluationFailure(f"only {len(indices)} frames after stride {ds_config.stride} (VO needs >= 8)")
    gt_stamps, gt_pose = seq.ground_truth()
    gt_rows = gt_pose.data.detach().cpu().double().numpy()
    gt_path = write_tum(out / sequence_folder_name(name) / "groundtruth.tum", gt_rows, gt_stamps)
    seq_result.groundtruth = str(gt_path.relative_to(out))
    oracle = (_build_oracle(seq, indices, float(ds_config.association_max_diff), vo_cfg.image_scale)
              if config.oracle else None)
    return seq, indices, gt_path, oracle


def _resumed_trial(record_path: Path, traj_path: Path, fingerprint: str, seed: int, name: str, k: int):
    """The finished trial of an earlier run with this configuration, or None (then it runs again)."""
    try:
        done = TrialResult(**json.loads(record_path.read_text()))
    except (ValueError, TypeError):
        return None
    if done.status == "ok" and done.fingerprint == fingerprint and done.seed == seed:
        _log(f"[{name}] trial {k}: resumed, ATE {done.ate:.4f} m")
        return done
    if done.fingerprint != fingerprint:
        _log(f"[{name}] trial {k}: files from another configuration, running it again")
        traj_path.unlink(missing_ok=True)
    return None


def _run_and_score(config: EvalConfig, ds_config, name: str, k: int, trial: TrialResult, traj_path: Path,
                   prepared, net, vo_cfg, folder: Path) -> None:
    """Run trial ``k`` (or rescore its trajectory) and score it into ``trial``."""
    seq, indices, gt_path, oracle = prepared
    max_diff = float(ds_config.association_max_diff)
    require_all = config.dataset in INDEX_PROTOCOL_DATASETS
    if config.resume and traj_path.is_file():  # trajectory written, record lost: rescore only
        trial.frames = len(indices)
    elif config.baseline is not None:
        trial.frames, trial.vo_seconds = _run_baseline(config, vo_cfg, seq, indices, max_diff, traj_path)
    else:
        trial.frames, trial.vo_seconds = _run_trial(config, net, vo_cfg, seq, indices, trial.seed, oracle,
                                                    traj_path, ds_config.vo_time)
        trial.fps = trial.frames / trial.vo_seconds if trial.vo_seconds > 0 else None
    _score(trial, traj_path, gt_path, max_diff, require_all, ds_config)
    if k == 0:  # the frame-convention guard (autoloop.eval.conventions)
        others = check_convention(config.dataset, Path(config.root), ds_config, name, traj_path,
                                  trial.ate_stats["ate_rmse"], folder, max_diff, require_all)
        if others:
            trial.ate_stats["convention_alternatives"] = {str(v): a for v, a in others.items()}
    _log(f"[{name}] trial {k} (seed {trial.seed}): ATE {trial.ate:.4f} m, {trial.frames} frames"
         + (f", {trial.fps:.2f} frames/s" if trial.fps else ""))


def _evaluate_trial(config: EvalConfig, ds_config, name: str, k: int, prepared, fingerprint: str, net, vo_cfg,
                    out: Path) -> TrialResult:
    """Trial ``k`` of sequence ``name``: resumed, or run and scored; its record written."""
    folder = out / sequence_folder_name(name)
    seed = config.seed + k
    traj_path = folder / f"trial_{k:02d}.tum"
    record_path = folder / f"trial_{k:02d}.json"
    if config.resume and traj_path.is_file() and record_path.is_file():
        done = _resumed_trial(record_path, traj_path, fingerprint, seed, name, k)
        if done is not None:
            return done
    trial = TrialResult(trial=k, seed=seed, trajectory=str(traj_path.relative_to(out)), fingerprint=fingerprint)
    try:
        _run_and_score(config, ds_config, name, k, trial, traj_path, prepared, net, vo_cfg, folder)
    except KeyboardInterrupt:
        raise
    except Exception as err:  # noqa: BLE001 - recorded, the run goes on
        trial.status = "failed"
        trial.reason = f"{type(err).__name__}: {err}"
        if not isinstance(err, EvaluationFailure):
            trial.reason += " @ " + traceback.extract_tb(err.__traceback__)[-1].filename.rsplit("/", 1)[-1]
        traj_path.unlink(missing_ok=True)  # a rerun retries it
        _log(f"[{name}] trial {k} failed: {trial.reason}")
    atomic_write_text(record_path, json.dumps(trial.__dict__, indent=2, default=str) + "\n")
    return trial


def _plot_best_trial(config: EvalConfig, seq_result: SequenceResult, gt_path: Path, max_diff: float,
                     out: Path) -> None:
    """Top view of the trial closest to the median ATE (a plot never fails the evaluation)."""
    median = seq_result.median_ate if seq_result.median_ate is not None else seq_result.ok_trials[0].ate
    best = min(seq_result.ok_trials, key=lambda t: abs(t.ate - median))
    try:
        from autoloop.eval.plots import plot_top_view

        scored = ate_from_files(out / best.trajectory, gt_path, max_diff=max_diff)
        plot = plot_top_view(out / sequence_folder_name(seq_result.name) / "top_view.png", scored.aligned_positions,
                             scored.reference_positions,
                             title=f"{config.dataset} {seq_result.name}: trial {best.trial}, ATE {best.ate:.4f} m (Sim3)")
        seq_result.plot = str(plot.relative_to(out))
    except Exception as err:  # noqa: BLE001
        _log(f"[{seq_result.name}] plot failed: {err}")


def _evaluate_sequence(config: EvalConfig, ds, ds_config, name: str, net, vo_cfg, out: Path,
                       trials: Optional[list[int]] = None) -> SequenceResult:
    """Every trial of sequence ``name`` (or those of ``trials``, a shard's), resumed or run, and scored."""
    seq_result = SequenceResult(name=name, column=paper_column(config.dataset, name))
    max_diff = float(ds_config.association_max_diff)
    try:
        prepared = _prepare_sequence(config, ds, ds_config, vo_cfg, name, seq_result, out)
    except Exception as err:  # noqa: BLE001 - a broken sequence must not stop the others
        seq_result.status, seq_result.reason = "failed", f"{type(err).__name__}: {err}"
        _log(f"[{name}] failed before VO: {seq_result.reason}")
        return seq_result
    gt_path, indices = prepared[2], prepared[1]
    fingerprint = _fingerprint(config, vo_cfg, ds_config, name, len(indices))
    for k in (range(config.trials) if trials is None else trials):
        seq_result.trials.append(_evaluate_trial(config, ds_config, name, k, prepared, fingerprint, net, vo_cfg, out))
    if trials is not None:  # a shard: its trials are gathered with the others' (autoloop.eval.shards)
        return seq_result
    seq_result.evo_command = evo_command(gt_path.relative_to(out), Path(seq_result.trials[0].trajectory), max_diff)
    seq_result.finalize()
    if config.plots and seq_result.ok_trials:
        _plot_best_trial(config, seq_result, gt_path, max_diff, out)
    return seq_result


def main(config: EvalConfig) -> RunResult:
    """Run the evaluation described by ``config``; returns the results (also written to ``config.out``)."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    if config.weights is None and not config.oracle and config.baseline is None:
        _log(RANDOM_WEIGHTS_WARNING)
    ds, ds_config = load_dataset(config)
    vo_cfg = _vo_config(config)
    # sequences named on the command line are all attempted (a missing one is a failed row);
    # the dataset config's list is what exists under the root
    names = list(config.sequences) if config.sequences else ds.sequence_names()
    missing = [] if config.sequences else ds.missing_sequences()
    if missing:
        _log(f"note: {len(missing)} configured sequence(s) not under {config.root}: {', '.join(missing)}")
    import yaml

    atomic_write_text(out / "config.yaml", yaml.safe_dump(
        {"eval": to_dict(config), "vo": to_dict(vo_cfg), "dataset": to_dict(ds_config)}, sort_keys=False))
    # the oracle needs no network features, a baseline no network at all
    net = None if config.oracle or config.baseline else build_network(config)
    run = RunResult(dataset=config.dataset, weights=str(config.weights) if config.weights else None,
                    oracle=config.oracle, baseline=config.baseline, device=str(config.device),
                    precision=compute_precision(config, vo_cfg), trials=config.trials, seed=config.seed, stride=ds_config.stride,
                    config={"eval": to_dict(config), "vo": to_dict(vo_cfg), "dataset": to_dict(ds_config)})
    if config.shard is not None:
        return _run_shard(config, ds, ds_config, names, net, vo_cfg, out, run)
    for name in names:
        run.sequences.append(_evaluate_sequence(config, ds, ds_config, name, net, vo_cfg, out))
        write_results(run, out, tuple(config.table_methods))  # after every sequence: a crash keeps what is done
    paths = write_results(run, out, tuple(config.table_methods))
    _log("")
    _log(markdown_table(run, tuple(config.table_methods)))
    failed = [s.name for s in run.sequences if s.status != "ok"]
    _log(f"results: {paths['markdown']}, {paths['json']}, {paths['csv']}"
         + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    if run.random_weights:
        _log(RANDOM_WEIGHTS_WARNING)
    return run


def _run_shard(config: EvalConfig, ds, ds_config, names, net, vo_cfg, out: Path, run: RunResult) -> RunResult:
    """The units of shard ``config.shard``; a manifest instead of the results files."""
    from autoloop.eval.units import shard_units, write_manifest
    from autoloop.utils.cli import parse_shard

    shard = parse_shard(config.shard)
    units = shard_units(names, config.trials, *shard)
    _log(f"shard {config.shard}: {sum(len(v) for v in units.values())} of {len(names) * config.trials} "
         f"(sequence, trial) units")
    for name in names:
        if name in units:
            run.sequences.append(_evaluate_sequence(config, ds, ds_config, name, net, vo_cfg, out, units[name]))
    manifest = write_manifest(out, shard, run.sequences)
    _log(f"shard {config.shard} done: {manifest}; gather with eval.py ... --merge (or --distributed)")
    return run
