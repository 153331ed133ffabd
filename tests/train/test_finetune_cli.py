"""End to end: ``scripts/finetune.py`` on generated scenes, its outputs, the saved model, the plot."""

from __future__ import annotations

import json
import math
import pytest
import torch
from torch import nn

from tests.train._helpers import run_finetune

REQUIRED = ("step", "loss", "flow", "pose", "loop", "w_loop", "lr")


@pytest.fixture(scope="module")
def smoke_run(train_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke") / "run"
    result = run_finetune(train_data, out, steps=3, sets=["checkpoint.every=1", "checkpoint.keep=2"])
    return out, result


def test_smoke_run_writes_every_output(smoke_run):
    out, result = smoke_run
    assert "autoloop backend:" in result.stderr  # the backend line at start (stderr, as every script)
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records] == [0, 1, 2]
    for r in records:
        for key in REQUIRED:
            assert isinstance(r[key], (int, float)) and math.isfinite(r[key]), (key, r)
    # random weights: step 0 is DPVO's structure-only warm-up (tiny config: 1 step), no pose loss
    assert records[0]["structure_only"] == 1 and records[0]["pose"] == 0.0 and records[0]["agent_stepped"] == 0
    assert records[1]["structure_only"] == 0 and records[1]["pose"] > 0 and records[1]["loop_clips"] == 1
    assert records[1]["loop"] > 0 and records[1]["agent_stepped"] == 1
    # the weight applied in a step is the one the agent chose after the step before
    assert records[2]["w_loop"] == records[1]["next_w_loop"]
    assert records[1]["w_loop"] == pytest.approx(0.1)  # w0 before the agent's first action
    # checkpoints: every step, the newest 2 kept; config and bare model exported
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_0000002.pt", "step_0000003.pt"]
    assert (out / "model.pth").is_file() and (out / "config.yaml").is_file()
    assert not list((out / "checkpoints").glob(".*tmp"))


def test_tensorboard_has_the_scalars(smoke_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out, _ = smoke_run
    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for tag in ("loss/total", "loss/flow", "loss/pose", "loss/loop", "curriculum/w_loop", "curriculum/action",
                "curriculum/noise", "curriculum/reward", "curriculum/q_value", "optim/lr", "optim/grad_norm",
                "optim/skipped_steps", "data/loop_pairs_per_clip", "time/step_s"):
        assert tag in tags, tag
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    logged = {e.step: e.value for e in events.Scalars("loss/total")}
    assert logged == pytest.approx({r["step"]: r["loss"] for r in records}, rel=1e-6)


def _module_from_layout(layout: dict) -> nn.Module:
    """A bare module tree with exactly the parameter names and shapes of upstream's state dict."""
    root = nn.Module()
    for key, spec in layout.items():
        *path, leaf = key.split(".")
        node = root
        for part in path:
            if not hasattr(node, part):
                node.add_module(part, nn.Module())
            node = getattr(node, part)
        node.register_parameter(leaf, nn.Parameter(torch.empty(spec["shape"], dtype=getattr(torch, spec["dtype"]))))
    return root


def test_saved_model_loads_strictly_in_dpvo_layout(smoke_run, fixtures_dir):
    """model.pth is what upstream's loader reads (torch.load + strict load_state_dict into the
    94-key tree of dpvo_state_dict.json); the checkpoint loads through autoloop.load_model."""
    import autoloop
    from autoloop.model.network import AutoLoopNet

    out, _ = smoke_run
    layout = json.loads((fixtures_dir / "reference" / "dpvo_state_dict.json").read_text())["state_dict"]
    assert len(layout) == 94
    state = torch.load(out / "model.pth", map_location="cpu", weights_only=True)
    assert list(state) == list(layout) or set(state) == set(layout)
    upstream_like = _module_from_layout(layout)
    upstream_like.load_state_dict(state, strict=True)  # raises on any missing/unexpected/mis-shaped key
    for key, spec in layout.items():
        assert list(state[key].shape) == spec["shape"] and str(state[key].dtype) == f"torch.{spec['dtype']}"

    checkpoint = out / "checkpoints" / "step_0000003.pt"
    payload = torch.load(checkpoint, map_location="cpu", weights_only=True)  # training state included
    assert payload["training"]["step"] == 3 and set(payload["training"]) >= {
        "optimizer", "scheduler", "controller", "rng", "sampler", "data_fingerprint"}
    net = autoloop.load_model(checkpoint, model=AutoLoopNet())
    for key, value in net.state_dict().items():
        assert torch.equal(value, state[key]), key  # model.pth is the newest checkpoint's weights


def test_plot_training_writes_png(smoke_run, tmp_path):
    from autoloop.apps.plot_training import cli as plot_main  # scripts/plot_training.py is this cli

    out, _ = smoke_run
    png = tmp_path / "curves.png"
    assert plot_main([str(out), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert plot_main([str(tmp_path / "nothing")]) == 2  # no metrics.jsonl: a clear error, no traceback


def test_start_from_weights_loads_them_and_skips_the_warm_up(smoke_run, tiny_cfg):
    import dataclasses

    from autoloop.train.distributed import World
    from autoloop.train.trainer import Trainer

    out, _ = smoke_run
    state = torch.load(out / "model.pth", map_location="cpu", weights_only=True)
    trainer = Trainer(dataclasses.replace(tiny_cfg, weights=out / "model.pth"), World())
    assert trainer.structure_only_steps == 0
    for key, value in trainer.module.state_dict().items():
        assert torch.equal(value, state[key]), key
    assert Trainer(tiny_cfg, World()).structure_only_steps == tiny_cfg.model.structure_only_steps == 1


def test_existing_run_is_not_overwritten(smoke_run, train_data):
    out, _ = smoke_run
    result = run_finetune(train_data, out, steps=3, check=False)
    assert result.returncode == 2 and "--resume" in result.stderr


def test_no_starting_weights_is_refused_with_one_line(train_data, tmp_path):
    """Neither --weights nor --from-scratch (nor weights: in the config): exit 2, one line
    naming both options, nothing written; --weights and --from-scratch together are a usage error."""
    out = tmp_path / "run"
    result = run_finetune(train_data, out, sets=["weights=null"], check=False)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("autoloop backend:")]
    assert lines == ["finetune: error: no starting weights: pass --weights FILE (dpvo.pth or an AutoLoop "
                     "checkpoint) or --from-scratch (config: weights: scratch)"]
    assert not out.exists()
    both = run_finetune(train_data, out, "--weights", str(tmp_path / "w.pth"), "--from-scratch", check=False)
    assert both.returncode == 2 and "not allowed with argument" in both.stderr


def test_time_limit_stops_with_a_checkpoint_and_resume_continues(train_data, tmp_path):
    """--time-limit 0 stops after the first step with a checkpoint; --resume finishes the run,
    and its metrics equal an uninterrupted run's."""
    stopped, whole = tmp_path / "stopped", tmp_path / "whole"
    first = run_finetune(train_data, stopped, "--time-limit", "0", steps=3)
    assert "time limit of 0 min reached after step 1 of 3" in first.stdout
    assert (stopped / "checkpoints" / "step_0000001.pt").is_file()
    run_finetune(train_data, stopped, "--resume", steps=3)
    run_finetune(train_data, whole, steps=3)
    strip = lambda line: {k: v for k, v in json.loads(line).items() if k != "step_time"}  # noqa: E731
    a = [strip(line) for line in (stopped / "metrics.jsonl").read_text().splitlines()]
    b = [strip(line) for line in (whole / "metrics.jsonl").read_text().splitlines()]
    assert len(a) == 3 and a == b


def test_plain_clip_run_needs_no_loop_database(train_data, tmp_path):
    """DPVO's own training (pretraining): without --loops every sequence gives plain clips;
    a run that asks for loop clips without a database is refused in one line."""
    no_db = {"root": train_data["root"], "db": None}
    refused = run_finetune(no_db, tmp_path / "refused", steps=1, check=False)
    assert refused.returncode == 2 and "loop clips need a loop database" in refused.stderr
    out = tmp_path / "plain"
    run_finetune(no_db, out, steps=2, sets=["sampling.loop_clip_share=0"])
    summary = json.loads((out / "data_summary.json").read_text())
    assert summary["sequences_used"] == 2 and summary["pairs_kept"] == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all(r["loop_clips"] == 0 and math.isfinite(r["loss"]) for r in rows)
