"""``main(cfg)``: a whole fine-tuning run (fresh or resumed), single process or under torchrun.

Run folder ``cfg.out``::

    config.yaml          the resolved config (self-contained: curriculum expanded)
    metrics.jsonl        one JSON record per step (autoloop.train.metrics.RECORD_KEYS)
    tensorboard/         TensorBoard scalars
    checkpoints/step_NNNNNNN.pt   the newest ``checkpoint.keep`` checkpoints
    model.pth            the newest weights alone: a plain DPVO state dict
    validation.jsonl     one record per validation (with a validator; autoloop.train.validation_log)
    validation/step_NNNNNNN/   each validation's weights and its eval.py run folder
    best.pth, best.json  the weights (plain state dict) and record of the best validation
    data_summary.json    what each data filter kept

Starting into a folder that already holds checkpoints without ``resume`` is refused (so a
run is never overwritten by accident); ``resume`` with no checkpoint starts from step 0.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Optional

from autoloop.config import save_config, to_dict
from autoloop.train.checkpoints import ResumeError, config_differences, list_checkpoints, load_latest, save_checkpoint
from autoloop.train.config import RESUME_FREE_KEYS, TrainConfig
from autoloop.train.distributed import World, broadcast_floats, setup, teardown
from autoloop.train.metrics import MetricsLog
from autoloop.train.trainer import Trainer, check_starting_weights
from autoloop.train.validation_log import Validate, ValidationLog
from autoloop.train.validation_log import describe as describe_validation
from autoloop.utils.io import atomic_write_text

__all__ = ["main", "build_training_set", "ResumeError"]


def build_training_set(cfg: TrainConfig, world: World):
    """The clip source of ``cfg`` (raises the sampler's ``DataError`` on bad data)."""
    from autoloop.sampling import DataError, TrainingSet

    if not cfg.data_roots:
        raise DataError("no dataset root given (--data-root DIR or data_roots in the config)")
    loops_db = Path(cfg.loops_db) if cfg.loops_db is not None else None
    return TrainingSet.build([Path(r) for r in cfg.data_roots], loops_db, cfg.sampling,
                             rank=world.rank, world_size=world.world_size)


def _resume(trainer: Trainer, cfg: TrainConfig, run_dir: Path, fingerprint: str, log):
    """Load the newest checkpoint into ``trainer``; returns its path and the best validation so far."""
    found = load_latest(run_dir)
    if found is None:
        return None, None
    path, payload = found
    training = payload["training"]
    problems = config_differences(payload.get("config") or {}, to_dict(cfg), RESUME_FREE_KEYS,
                                  defaults=to_dict(TrainConfig()))
    if training.get("data_fingerprint") != fingerprint:
        problems.append(f"data: the loop database or the sequences changed since {path.name} "
                        f"(fingerprint {str(training.get('data_fingerprint'))[:12]}…, now {fingerprint[:12]}…)")
    if int(training.get("clips_per_step", trainer.clips_per_step)) != trainer.clips_per_step:
        problems.append(f"clips per step (accumulation x processes): checkpoint {training['clips_per_step']}, "
                        f"now {trainer.clips_per_step}")
    if problems:
        text = f"resuming {path} with a different setup:\n  " + "\n  ".join(problems)
        if not cfg.force_resume:
            raise ResumeError(text + "\nrerun with the checkpoint's settings, or pass --force to resume anyway")
        log(text + "\n(--force: resuming anyway)")
    trainer.load_training_state(payload["state_dict"], training, reschedule=bool(problems))
    return path, training.get("validation_best")


def main(cfg: TrainConfig, resume: bool = False, training_set: Any = None,
         time_limit_minutes: Optional[float] = None, validator: Optional[Validate] = None) -> dict:
    """Run (or resume) the fine-tuning ``cfg`` describes; returns a summary dict.

    Args:
        cfg: the config (``load_train_config``).
        resume: continue from the newest checkpoint in ``cfg.out``.
        training_set: a ready clip source (default: built from ``cfg``'s data and database).
        time_limit_minutes: stop after the first step that ends past this much wall time
            (counted from the first step), with a checkpoint; ``summary["finished"]`` is then
            False and ``resume=True`` continues exactly where it stopped.
        validator: ``validator(step, state_dict) -> record``, called every
            ``cfg.validation.every`` steps and after the last (``autoloop.eval.Validator``
            runs the evaluation of ``eval.py``; ``scripts/finetune.py`` builds it from the
            config). None: no validation, whatever the config says.

    Raises:
        autoloop.sampling.DataError: unusable data (before any step).
        ResumeError: ``cfg.out`` holds a run and ``resume`` is False, or the checkpoint's
            config/data differ (without ``force_resume``).
    """
    check_starting_weights(cfg)  # before the (slow) data checks
    world = setup(cfg.model.device)
    try:
        summary = _run(cfg, world, resume, training_set, time_limit_minutes, validator)
    except BaseException:
        teardown(world, barrier=False)  # other ranks may be gone: no final barrier
        raise
    teardown(world)
    return summary


def _out_of_time(world: World, started: float, limit_minutes: Optional[float]) -> bool:
    """Rank 0's clock decides for every rank, so that all stop after the same step."""
    if limit_minutes is None:
        return False
    over = float(time.monotonic() - started > 60.0 * limit_minutes)
    return bool(broadcast_floats(world, [over])[0])


def _run(cfg: TrainConfig, world: World, resume: bool, training_set: Any,
         time_limit_minutes: Optional[float] = None, validator: Optional[Validate] = None) -> dict:
    run_dir = Path(cfg.out)
    say = (lambda text: print(text, flush=True)) if world.is_main else (lambda text: None)
    if not resume and list_checkpoints(run_dir):  # before the (slow) data checks
        raise ResumeError(f"{run_dir} already holds a run (checkpoints/); pass --resume to continue it "
                          "or choose another --out")
    if training_set is None:
        training_set = build_training_set(cfg, world)
    fingerprint = training_set.fingerprint()
    resolved = dataclasses.replace(cfg, curriculum_file=None)
    trainer = Trainer(resolved, world, training_set)
    best = None
    if resume:
        path, best = _resume(trainer, resolved, run_dir, fingerprint, say)
        say(f"resumed from {path} at step {trainer.step}" if path else f"--resume: no checkpoint in {run_dir}, starting at step 0")

    if world.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(resolved, run_dir / "config.yaml")
        atomic_write_text(run_dir / "data_summary.json", json.dumps(dict(training_set.summary), indent=2, default=str))
        say(f"data: {json.dumps(dict(training_set.summary), default=str)}")
        say(f"run: {run_dir} | {cfg.steps} steps x {trainer.clips_per_step} clips "
            f"({world.world_size} process(es) on {world.device}) | start "
            + (f"random weights (--from-scratch), {trainer.structure_only_steps} structure-only steps"
               if cfg.from_scratch else f"{cfg.weights}"))
    log = MetricsLog(run_dir, trainer.step, cfg.steps, enabled=world.is_main,
                     tensorboard=cfg.logging.tensorboard, progress=cfg.logging.progress)
    if cfg.validation.every and validator is None and world.is_main:
        say("note: validation.every is set but no validator was given, so the run does not validate "
            "(pass validator=autoloop.eval.Validator(cfg.validation, cfg.out, cfg.data_roots))")
    validations = ValidationLog(run_dir, cfg.validation.every, cfg.steps, validator if world.is_main else None,
                                trainer.step, best, log.writer)
    config_dict = to_dict(resolved)
    last_record: dict = {}
    started, stopped_early = time.monotonic(), False
    try:
        while trainer.step < cfg.steps:
            record = trainer.train_step(trainer.draw_clips())
            if validations.due(trainer.step):  # before the record is written: its val_* keys
                validation = validations.run(trainer.step, trainer.weights())
                record.update(val_ate_mean=validation.get("ate_mean"),
                              val_ate_relative_mean=validation.get("ate_relative_mean"))
                log.message(describe_validation(validation))
            log.write(record)
            last_record = record
            if record["skipped"]:
                log.message(f"step {record['step']}: non-finite loss or gradient, step skipped "
                            f"({trainer.skipped_total} so far)")
            stopped_early = trainer.step < cfg.steps and _out_of_time(world, started, time_limit_minutes)
            if world.is_main and (trainer.step % cfg.checkpoint.every == 0 or trainer.step == cfg.steps
                                  or stopped_early):
                state = dict(trainer.training_state(fingerprint), validation_best=validations.best)
                save_checkpoint(run_dir, trainer.step, trainer.module, config_dict, state, cfg.checkpoint.keep)
            if stopped_early:
                say(f"time limit of {time_limit_minutes:g} min reached after step {trainer.step} of {cfg.steps}: "
                    f"checkpoint written; rerun with --resume to continue")
                break
    finally:
        log.close()
    summary = {"run_dir": str(run_dir), "steps": trainer.step, "finished": trainer.step >= cfg.steps,
               "best_validation": validations.best,
               "skipped_steps": trainer.skipped_total,
               "model": str(run_dir / "model.pth"), "w_loop": trainer.w_loop,
               "parameters_sha256": parameters_digest(trainer.weights()), "last": last_record}
    say(f"done: {json.dumps({k: v for k, v in summary.items() if k not in ('last', 'parameters_sha256')})}")
    if world.distributed:  # every rank reports, so that their agreement can be checked
        print(f"rank {world.rank}/{world.world_size}: parameters sha256 {summary['parameters_sha256']}, "
              f"w_loop {trainer.w_loop!r}", flush=True)
    return summary


def parameters_digest(state_dict) -> str:
    """sha256 of the weights' bytes in key order (equal digests: bit-identical weights)."""
    import hashlib

    digest = hashlib.sha256()
    for key, value in state_dict.items():
        digest.update(key.encode())
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()
