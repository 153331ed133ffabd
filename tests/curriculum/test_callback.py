"""The curriculum as the trainer's callback: which steps reach the controller, and with what."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import pytest
import torch

from autoloop.curriculum import LinearRamp, LoopWeightController
from autoloop.curriculum.callback import CURRICULUM_FIELDS, CurriculumCallback


def _terms(loop: float, pairs: int):
    return SimpleNamespace(loop=torch.tensor(loop), num_loop_pairs=pairs)


def _step(cb, step, clips, *, skipped=False, structure_only=False, total=1.0):
    weight = cb.before_step(step, structure_only)
    for loop, pairs in clips:
        cb.after_losses(_terms(loop, pairs))
    return weight, cb.after_optimizer_step(step, skipped=skipped, structure_only=structure_only, total_loss=total)


def test_the_controller_sees_the_mean_loop_loss_of_the_loop_clips_only():
    ramp = LinearRamp(w0=0.1, wF=1.0)
    ramp.total_steps = 10
    reference = copy.deepcopy(ramp)
    cb = CurriculumCallback(ramp)
    weight, fields = _step(cb, 3, [(2.0, 4), (9.0, 0), (4.0, 1)])  # the plain clip's loss is not counted
    assert set(fields) == set(CURRICULUM_FIELDS)
    assert weight == pytest.approx(0.1) and fields["w_loop"] == weight
    assert fields["loop"] == pytest.approx(3.0) and fields["loop_clips"] == 2 and fields["agent_stepped"] == 1
    expected = reference.step(3.0, reference.progress_after(3), steps_done=4)
    assert fields["next_w_loop"] == pytest.approx(expected) and cb.weight == pytest.approx(expected)


@pytest.mark.parametrize("case", ["warm-up", "skipped", "no loop clip"])
def test_steps_that_do_not_reach_the_controller_keep_the_weight(case):
    agent = LoopWeightController(w0=0.1, wF=1.0, seed=0)
    agent.total_steps = 10
    before = copy.deepcopy(agent.state_dict())
    cb = CurriculumCallback(agent)
    clips = [(0.5, 0)] if case == "no loop clip" else [(0.5, 3)]
    weight, fields = _step(cb, 0, clips, skipped=case == "skipped", structure_only=case == "warm-up")
    assert weight == (0.0 if case == "warm-up" else pytest.approx(0.1))  # the warm-up trains no loop term
    assert fields["agent_stepped"] == 0 and fields["next_w_loop"] == pytest.approx(0.1)
    assert fields["w_loop"] == weight  # the log shows the weight the loss used
    assert fields["action"] is None
    after = agent.state_dict()
    assert (after["agent_steps"], after["updates"], after["pending"]) == (before["agent_steps"], before["updates"], None)
    assert torch.equal(after["generator"], before["generator"])  # no draw: no exploration noise taken


def test_reduce_and_agree_are_used_and_the_state_round_trips():
    ramp = LinearRamp(w0=0.1, wF=1.0)
    ramp.total_steps = 4
    seen = []
    cb = CurriculumCallback(ramp, agree=lambda w: round(w, 3))
    cb.before_step(1, False)
    cb.after_losses(_terms(1.0, 2))

    def reduce(values):  # a second process with one loop clip of loss 3
        seen.append(list(values))
        return [values[0] + 3.0, values[1] + 1]

    fields = cb.after_optimizer_step(1, reduce, skipped=False, structure_only=False, total_loss=0.0)
    assert seen == [[1.0, 1]] and fields["loop"] == pytest.approx(2.0) and fields["loop_clips"] == 2
    assert cb.weight == round(ramp.weight, 3)
    restored = CurriculumCallback(LinearRamp(w0=0.1, wF=1.0))
    restored.load_state_dict(copy.deepcopy(cb.state_dict()))
    assert restored.weight == cb.weight and restored.state_dict()["controller"] == cb.state_dict()["controller"]
