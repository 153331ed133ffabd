"""The curriculum as a training callback: the one object through which a trainer meets ``w_loop``.

A trainer calls it at three fixed points of every optimiser step, in the manner of nerfstudio's
training callbacks, and saves its state with the checkpoint::

    w_loop = curriculum.before_step(step, structure_only)      # the weight of this step's loss
    for clip in clips:                                         # ... forward, total_loss(w_loop) ...
        curriculum.after_losses(terms)                         # the clip's loop loss, if it had pairs
    fields = curriculum.after_optimizer_step(step, reduce, skipped=..., total_loss=...)
    state = curriculum.state_dict()                            # {"controller": ..., "w_loop": ...}

What the controller (DDPG agent or fixed schedule, ``autoloop.curriculum``) sees: after a step
whose clips held loop pairs, the mean loop loss over those clips (summed and counted over all
ranks by the trainer's ``reduce``), progress ``(step + 1) / steps`` and the optimisation steps
done. A step without a loop clip, a skipped step and the structure-only warm-up do not reach
it, so ``w_loop`` stays as it was. Every rank holds an identical controller fed identical
numbers; the trainer's ``agree`` (rank 0's value broadcast) makes the applied weight identical
on every rank even if floating point were to differ.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

from autoloop.curriculum.base import WeightController

__all__ = ["CurriculumCallback", "CURRICULUM_FIELDS"]

#: the fields :meth:`CurriculumCallback.after_optimizer_step` adds to a step's record
CURRICULUM_FIELDS = ("loop", "w_loop", "next_w_loop", "loop_clips", "agent_stepped", "action", "noise", "reward",
                     "critic_loss", "q_value")

Reduce = Callable[[Sequence[float]], Sequence[float]]


def _same(values: Sequence[float]) -> Sequence[float]:
    return values


class CurriculumCallback:
    """Hooks of the ``w_loop`` curriculum for a trainer.

    Args:
        controller: decides the weight (``autoloop.curriculum.build_controller``).
        agree: makes the next weight the same on every process (default: as it is).
    """

    def __init__(self, controller: WeightController, agree: Callable[[float], float] = float) -> None:
        self.controller = controller
        self.agree = agree
        self.weight = float(controller.weight)
        self._applied = self.weight
        self._loop_sum = 0.0
        self._loop_clips = 0

    def before_step(self, step: int, structure_only: bool) -> float:
        """The ``w_loop`` of step ``step``'s loss: 0 during the structure-only warm-up."""
        self._loop_sum, self._loop_clips = 0.0, 0
        self._applied = 0.0 if structure_only else self.weight  # what the loss used, as logged
        return self._applied

    def after_losses(self, terms: Any) -> None:
        """Record one clip's loop loss (``LossTerms``); a clip without loop pairs adds nothing."""
        if terms.num_loop_pairs > 0:
            self._loop_clips += 1
            self._loop_sum += float(terms.loop.detach())

    def after_optimizer_step(self, step: int, reduce: Reduce = _same, *, skipped: bool, structure_only: bool,
                             total_loss: float) -> dict[str, Any]:
        """Feed the controller the step's mean loop loss (when the step counts); the record's fields.

        Args:
            step: the step just taken (0-based).
            reduce: sums ``[loop loss sum, loop clips]`` over the processes.
            skipped: the step's loss or gradient was not finite (no update was made).
            structure_only: the step was part of the warm-up.
            total_loss: the step's mean total loss (for controllers whose reward reads it).

        Returns:
            ``CURRICULUM_FIELDS`` of the step's record.
        """
        loop_sum, loop_clips = reduce([self._loop_sum, self._loop_clips])
        loop_clips = int(loop_clips)
        loop_mean = loop_sum / loop_clips if loop_clips else 0.0
        stepped = not skipped and not structure_only and loop_clips > 0
        diagnostics: Mapping[str, Any] = {}
        if stepped:
            ctrl = self.controller
            extra = {"total_loss": total_loss} if ctrl.needs_total_loss else {}
            ctrl.step(loop_mean, ctrl.progress_after(step), steps_done=step + 1, **extra)
            diagnostics = ctrl.diagnostics
            self.weight = self.agree(ctrl.weight)
        return {"loop": loop_mean, "w_loop": self._applied, "next_w_loop": self.weight, "loop_clips": loop_clips,
                "agent_stepped": int(stepped),
                **{key: diagnostics.get(key) for key in ("action", "noise", "reward", "critic_loss", "q_value")}}

    def state_dict(self) -> dict[str, Any]:
        """The controller's state and the weight in force (checkpoint keys ``controller``, ``w_loop``)."""
        return {"controller": self.controller.state_dict(), "w_loop": self.weight}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.controller.load_state_dict(state["controller"])
        self.weight = float(state["w_loop"])
