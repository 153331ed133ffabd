"""Validation inside a run (through the evaluation of eval.py) and the per-term gradient
diagnostics: what a researcher reads in a run folder to tell whether the loop loss matters."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from autoloop.train.distributed import World
from autoloop.train.trainer import Trainer


def _with(cfg, **sections):
    changes = {}
    for name, values in sections.items():
        changes[name] = dataclasses.replace(getattr(cfg, name), **values) if isinstance(values, dict) else values
    return dataclasses.replace(cfg, **changes)


def test_diagnostics_split_the_gradient_into_its_three_terms(tiny_cfg, one_thread):
    """On a diagnostic step: each weighted term's part of the gradient, finite norms; the three
    add up to the step's gradient; the total's norm is the one the optimiser clipped; every
    other step leaves the keys null."""
    from autoloop.curriculum import CurriculumConfig
    from autoloop.sampling import TrainingSet

    cfg = _with(tiny_cfg, steps=3, model={"structure_only_steps": 0}, diagnostics={"every": 2},
                curriculum=CurriculumConfig(kind="constant", w0=0.5, wF=0.5))
    ts = TrainingSet.build(cfg.data_roots, cfg.loops_db, cfg.sampling)
    trainer = Trainer(cfg, World(), ts)
    records = []
    for _ in range(cfg.steps):
        clips = trainer.draw_clips()
        records.append(trainer.train_step(clips))
    first, second = records[0], records[1]
    assert first["loop_clips"] == 1
    for key in ("grad_flow", "grad_pose", "grad_loop", "grad_total"):
        assert first[key] is not None and math.isfinite(first[key]) and first[key] > 0, key
    assert first["grad_total"] == pytest.approx(first["grad_norm"], rel=1e-5)
    # exact but for float32 round-off (2e-5 here, up to 2e-4 seen on other clips): the parts pass DPVO's in-network clip
    # with the factors the step's backward applied; clipped alone they missed by 7 %
    assert first["grad_sum_residual"] < 5e-4
    for key in ("grad_cos_flow_total", "grad_cos_pose_total", "grad_cos_loop_total"):
        assert -1.0 <= first[key] <= 1.0
    assert first["loop_grad_share"] == pytest.approx(first["grad_loop"] / first["grad_total"])
    assert all(second[key] is None for key in ("grad_flow", "grad_loop", "grad_sum_residual"))
    assert records[2]["grad_loop"] is not None


def test_diagnostics_change_no_number_of_the_step(tiny_cfg, one_thread):
    """The extra backwards leave the step's own gradient (and so the weights) bit-identical."""
    from autoloop.sampling import TrainingSet

    cfg = _with(tiny_cfg, steps=2, model={"structure_only_steps": 0})
    ts = TrainingSet.build(cfg.data_roots, cfg.loops_db, cfg.sampling)
    plain, diagnosed = Trainer(cfg, World(), ts), Trainer(_with(cfg, diagnostics={"every": 1}), World(), ts)
    a, b = plain.train_step(plain.draw_clips()), diagnosed.train_step(diagnosed.draw_clips())
    assert a["loss"] == b["loss"] and a["grad_norm"] == b["grad_norm"]
    for x, y in zip(plain.module.parameters(), diagnosed.module.parameters()):
        assert torch.equal(x, y)


@pytest.fixture(scope="module")
def heldout_scene(tmp_path_factory):
    """One generated 160x120 scene that training never sees (another seed, world and path)."""
    from autoloop.data.synthetic import SyntheticConfig, generate

    root = tmp_path_factory.mktemp("heldout")
    generate(root / "street_loop_h", SyntheticConfig(frames=24, width=160, height=120, seed=777, world="street",
                                                     path="loop"))
    return root


def test_validation_in_the_run_logs_a_finite_ate_and_keeps_best_pth(tiny_cfg, heldout_scene, tmp_path, one_thread):
    """A tiny run validating every 2 steps on a held-out generated scene through eval.main:
    validation.jsonl has a finite ATE per validation (steps 2 and 3, the last), each
    validation's eval folder holds results.json, best.pth is a plain state dict that loads
    strictly, and the global random stream of the run is untouched (same metrics as a run
    without validation)."""
    from autoloop.eval.validation import Validator
    from autoloop.model.checkpoint import load_state_dict_checked
    from autoloop.model.network import AutoLoopNet
    from autoloop.train import main

    validation = {"every": 2, "root": heldout_scene, "sequences": ["street_loop_h"], "trials": 1,
                  "vo_config": "configs/vo/synthetic.yaml", "vo_overrides": ["motion_probe_thresh=0.0", "patches_per_frame=16"]}
    cfg = _with(tiny_cfg, steps=3, out=tmp_path / "run", validation=validation,
                logging={"progress": False, "tensorboard": True})
    summary = main(cfg, validator=Validator(cfg.validation, cfg.out, cfg.data_roots, "cpu"))
    records = [json.loads(line) for line in (cfg.out / "validation.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [2, 3]
    for r in records:
        assert r["ate_mean"] is not None and math.isfinite(r["ate_mean"]) and r["failed"] == 0
        assert r["ate_relative_mean"] > 0 and r["seconds"] > 0
        assert (cfg.out / "validation" / f"step_{r['step']:07d}" / "results.json").is_file()
    steps = [json.loads(line) for line in (cfg.out / "metrics.jsonl").read_text().splitlines()]
    assert [r["val_ate_mean"] for r in steps] == [None, records[0]["ate_mean"], records[1]["ate_mean"]]
    best = min(records, key=lambda r: r["score"])
    assert summary["best_validation"]["step"] == best["step"]
    # resuming the finished run (as pretrain.py does with a stage already done) keeps the
    # validation of its last step: it was made before the step-3 checkpoint was written
    main(cfg, resume=True, validator=Validator(cfg.validation, cfg.out, cfg.data_roots, "cpu"))
    kept = [json.loads(line) for line in (cfg.out / "validation.jsonl").read_text().splitlines()]
    assert kept == records
    state = torch.load(cfg.out / "best.pth", map_location="cpu", weights_only=True)
    load_state_dict_checked(AutoLoopNet(), state, strict=True, source="best.pth")
    saved = torch.load(cfg.out / "validation" / f"step_{best['step']:07d}" / "model.pth", weights_only=True)
    assert all(torch.equal(state[k], saved[k]) for k in state)

    plain = _with(cfg, out=tmp_path / "plain", validation={"every": 0})
    main(plain)
    steps = [json.loads(line) for line in (cfg.out / "metrics.jsonl").read_text().splitlines()]
    again = [json.loads(line) for line in (plain.out / "metrics.jsonl").read_text().splitlines()]
    strip = lambda r: {k: v for k, v in r.items() if k not in ("step_time", "val_ate_mean",  # noqa: E731
                                                                 "val_ate_relative_mean")}
    assert [strip(r) for r in steps] == [strip(r) for r in again]


def test_a_resume_drops_only_the_validations_after_its_checkpoint(tmp_path):
    """Resumed at step 4, a run keeps the validations of steps 2 and 4 (the latter ran before
    checkpoint 4 was written) and drops the one of step 6, made after it by the stopped run."""
    from autoloop.train.validation_log import ValidationLog

    lines = [json.dumps({"step": step, "ate_mean": 0.1 * step}) for step in (2, 4, 6)]
    (tmp_path / "validation.jsonl").write_text("\n".join(lines) + "\n")
    log = ValidationLog(tmp_path, every=2, total_steps=8, validator=lambda step, weights: {},
                        start_step=4)
    assert (tmp_path / "validation.jsonl").read_text().splitlines() == lines[:2]
    assert not log.due(5) and log.due(6)


def test_plot_training_draws_the_validation(tmp_path):
    """plot_training.py adds the validation ATE panel when the run has validation.jsonl."""
    from autoloop.apps.plot_training import plot_run

    run = tmp_path / "run"
    run.mkdir()
    rng = np.random.default_rng(0)
    lines = [json.dumps({"step": s, "loss": 5 - s / 10, "flow": 2.0, "pose": 0.2, "loop": 0.01, "w_loop": 0.1,
                         "lr": 1e-4, "skipped": 0, "loop_clips": 1, "structure_only": 0}) for s in range(30)]
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    vals = [json.dumps({"step": s, "ate_mean": float(rng.uniform(0.1, 1)), "ate_relative_mean": 0.1,
                        "ate": {"a": 0.2}, "best": None}) for s in (10, 20, 30)]
    (run / "validation.jsonl").write_text("\n".join(vals) + "\n")
    path = plot_run(run)
    assert path.is_file() and path.stat().st_size > 10_000


def test_plot_training_joins_stages_one_after_the_other(tmp_path):
    """Several runs (pretrain.py's stages) are one time axis: each continues the steps of the one
    before, its validations with it; a run's own best step is not carried onto the joined axis."""
    from autoloop.apps.plot_training import cli, join_runs

    def write_run(name, steps, validated):
        run = tmp_path / name
        run.mkdir()
        (run / "metrics.jsonl").write_text("".join(json.dumps(
            {"step": s, "loss": 3.0, "flow": 2.0, "pose": 0.1, "loop": 0.0, "w_loop": 0.0, "lr": 1e-4,
             "skipped": 0, "loop_clips": 0}) + "\n" for s in range(steps)))
        (run / "validation.jsonl").write_text("".join(json.dumps(
            {"step": s, "ate_mean": 0.5, "ate": {"a": 0.5}, "best": {"step": s}}) + "\n" for s in validated))
        return run

    runs = [write_run("stage1", 10, [5, 10]), write_run("stage2", 4, [4])]
    records, validations, starts = join_runs(runs)
    assert [r["step"] for r in records] == list(range(14))
    assert [v["step"] for v in validations] == [5, 10, 14] and all(v["best"] is None for v in validations)
    assert starts == [(0, "stage1"), (10, "stage2")]
    assert join_runs(runs[:1])[1][0]["best"] == {"step": 5}  # one run: its best stays
    assert cli([str(r) for r in runs]) == 0
    assert (tmp_path / "training.png").stat().st_size > 10_000


def test_training_curves_use_a_moving_median_that_ignores_one_spike():
    """One spiking step leaves the bold curve at the baseline (a mean would jump by spike / window)."""
    from autoloop.apps.plot_training import moving_median

    values = np.full(30, 2.0)
    values[10] = 1000.0
    values[20] = np.nan  # a step without the term is left out of its windows
    smoothed = moving_median(values, 5)
    assert np.allclose(smoothed, 2.0)
    ramp = np.arange(6, dtype=float)
    assert np.allclose(moving_median(ramp, 3), [0.0, 0.5, 1.0, 2.0, 3.0, 4.0])  # trailing windows
    assert np.array_equal(moving_median(ramp, 1), ramp)


def test_training_figure_has_a_loop_panel_only_for_runs_with_loop_clips():
    from autoloop.apps.plot_training import panels_of

    plain = [{"step": s, "loss": 1.0, "loop_clips": 0} for s in range(5)]
    looped = plain[:4] + [{"step": 4, "loss": 1.0, "loop_clips": 2}]
    assert panels_of(plain, []) == ["losses", "schedule"]
    assert panels_of(looped, []) == ["losses", "loop", "schedule"]
    assert panels_of(plain, [{"step": 4}]) == ["losses", "schedule", "validation"]


def test_schedule_panel_drops_w_loop_when_it_is_zero_at_every_step():
    from autoloop.apps.plot_training import schedule_series

    pretraining = [{"step": s, "w_loop": 0.0, "lr": 1e-4} for s in range(5)]
    unrecorded = [{"step": s, "w_loop": None, "lr": 1e-4} for s in range(5)]
    finetuning = pretraining[:4] + [{"step": 4, "w_loop": 0.3, "lr": 1e-4}]
    assert schedule_series(pretraining) == ["lr"]
    assert schedule_series(unrecorded) == ["lr"]
    assert schedule_series(finetuning) == ["w_loop", "lr"]
