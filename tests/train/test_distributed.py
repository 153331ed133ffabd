"""``torchrun --nproc_per_node 2 scripts/finetune.py`` on CPU (gloo): ranks agree, and the step
is the single-process step on the same two clips (the gradient is the mean of both clips')."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

import pytest
import torch

from tests.train._helpers import REPO, finetune_command, run_env

SETS = ["checkpoint.every=1", "checkpoint.keep=2", "model.structure_only_steps=0"]


@pytest.fixture(scope="module")
def ddp_run(train_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp") / "run"
    command = finetune_command(train_data, out, steps=2, sets=SETS)
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *command[1:]]
    result = subprocess.run(command, cwd=REPO, env=run_env(), capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, f"{result.stdout}\n{result.stderr}"
    return out, result.stdout + result.stderr


def _reference_mean_gradient(cfg, training_set, clip_indices):
    """The clipped mean gradient of the run's initial weights over the given clips, by hand."""
    from autoloop.losses.total import total_loss
    from autoloop.train.resize import shrink_clip
    from autoloop.train.trainer import build_model, derived_seed

    model = build_model(cfg, torch.device("cpu"))
    names = [name for name, _ in model.named_parameters()]
    grads = None
    for k in clip_indices:
        clip = shrink_clip(training_set.sample(torch.Generator().manual_seed(derived_seed(cfg.seed, "sample", k))),
                           cfg.max_image_width)
        outputs = model(**clip.batch(), iterations=cfg.model.iterations, patches_per_image=cfg.model.patches_per_image,
                        generator=torch.Generator().manual_seed(derived_seed(cfg.seed, "forward", k)))
        loss = total_loss(outputs, clip.loop_targets(), loop_weight=cfg.curriculum.w0).total
        g = torch.autograd.grad(loss, list(model.parameters()))
        grads = list(g) if grads is None else [a + b for a, b in zip(grads, g)]
    grads = [g / len(clip_indices) for g in grads]
    norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
    factor = min(1.0, cfg.optimizer.grad_clip / (float(norm) + 1e-6))
    return {name: g * factor for name, g in zip(names, grads)}, float(norm)


def _first_gradient(optimizer_state, names, beta1=0.9):
    """The gradient of AdamW's first step, from its first moment ``(1 - beta1) g``."""
    state = optimizer_state["state"]
    return {name: state[index]["exp_avg"] / (1.0 - beta1) for index, name in enumerate(names)}


def test_two_gloo_ranks_agree_and_equal_the_single_process_step(ddp_run, tiny_cfg, one_thread):
    import json

    from autoloop.sampling import TrainingSet
    from autoloop.train.distributed import World
    from autoloop.train.trainer import Trainer

    out, log = ddp_run
    found = re.findall(r"rank (\d)/2: parameters sha256 (\w+), w_loop (\S+)", log)
    assert sorted(r for r, _, _ in found) == ["0", "1"], log
    (_, digest0, w0), (_, digest1, w1) = sorted(found)
    assert digest0 == digest1 and w0 == w1  # bit-identical weights and the same w_loop on both ranks
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["clips"] for r in records] == [2, 2] and repr(records[-1]["next_w_loop"]) == w1
    assert records[1]["w_loop"] == records[0]["next_w_loop"]

    cfg = dataclasses.replace(tiny_cfg, steps=2, model=dataclasses.replace(tiny_cfg.model, structure_only_steps=0))
    training_set = TrainingSet.build(cfg.data_roots, cfg.loops_db, cfg.sampling)
    # rank r draws clip k = r in step 0: the update must use the mean gradient of clips 0 and 1
    expected, norm = _reference_mean_gradient(cfg, training_set, [0, 1])
    assert records[0]["grad_norm"] == pytest.approx(norm, rel=1e-4)
    checkpoint = torch.load(out / "checkpoints" / "step_0000001.pt", map_location="cpu", weights_only=True)
    names = list(expected)
    ddp_gradient = _first_gradient(checkpoint["training"]["optimizer"], names)
    for name in names:
        torch.testing.assert_close(ddp_gradient[name], expected[name], rtol=1e-3, atol=1e-6, msg=name)
    one_clip, _ = _reference_mean_gradient(cfg, training_set, [0])  # not the mean: clearly different
    assert max(float((one_clip[n] - expected[n]).abs().max()) for n in names) > 1e-3

    # one process with accumulation 2 draws the same two clips and takes the same step
    single = Trainer(dataclasses.replace(cfg, accumulation=2), World(), training_set)
    record = single.train_step(single.draw_clips())
    assert record["loss"] == pytest.approx(records[0]["loss"], rel=1e-5)
    assert record["lr"] == records[0]["lr"]
    assert record["next_w_loop"] == pytest.approx(records[0]["next_w_loop"], rel=1e-6)
    single_gradient = _first_gradient(single.optimizer.state_dict(), names)
    for name in names:
        torch.testing.assert_close(single_gradient[name], ddp_gradient[name], rtol=1e-3, atol=1e-6, msg=name)


def test_effective_batch_eight_is_processes_times_accumulation(train_data, tiny_cfg, tmp_path, one_thread):
    """The paper's batch of 8 formed two ways: 2 gloo ranks x accumulation 4 take the step that
    one process with accumulation 8 takes on the same eight clips (clip k of a step is the
    same wherever it is drawn)."""
    import json

    from autoloop.sampling import TrainingSet
    from autoloop.train.distributed import World
    from autoloop.train.trainer import Trainer

    out = tmp_path / "run"
    command = finetune_command(train_data, out, steps=1, sets=[*SETS, "accumulation=4"])
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *command[1:]]
    result = subprocess.run(command, cwd=REPO, env=run_env(), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{result.stdout}\n{result.stderr}"
    record = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])
    assert record["clips"] == 8

    cfg = dataclasses.replace(tiny_cfg, steps=1, accumulation=8,
                              model=dataclasses.replace(tiny_cfg.model, structure_only_steps=0))
    single = Trainer(cfg, World(), TrainingSet.build(cfg.data_roots, cfg.loops_db, cfg.sampling))
    mine = single.train_step(single.draw_clips())
    assert mine["clips"] == 8
    assert mine["loss"] == pytest.approx(record["loss"], rel=1e-5)
    assert mine["grad_norm"] == pytest.approx(record["grad_norm"], rel=1e-4)
    assert mine["loop_clips"] == record["loop_clips"]
    names = [name for name, _ in single.module.named_parameters()]
    checkpoint = torch.load(out / "checkpoints" / "step_0000001.pt", map_location="cpu", weights_only=True)
    ddp_gradient = _first_gradient(checkpoint["training"]["optimizer"], names)
    single_gradient = _first_gradient(single.optimizer.state_dict(), names)
    for name in names:
        torch.testing.assert_close(single_gradient[name], ddp_gradient[name], rtol=1e-3, atol=1e-6, msg=name)
