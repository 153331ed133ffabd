"""The interface every loop-weight controller offers to the trainer, and its input checks.

The trainer calls a controller once per training step::

    w_loop = ctrl.weight                      # the weight to use for this step's loss
    ...                                       # forward, backward, optimiser step
    w_loop = ctrl.step(loop_loss, progress)   # feed back what happened; weight for the next step
    log(ctrl.diagnostics)

``progress`` is the fraction of training done *after* the step just finished, i.e.
``(step + 1) / total_steps``: that is also the progress at the start of the next step, so a
schedule's next weight is its closed form at exactly that point.

The trainer also passes ``steps_done=step + 1``, the optimisation steps done so far. Steps
without a loop clip never reach a controller, so its own count of calls (``steps``) can fall
behind the run; clocks that the paper states in training steps (the agent's training every
30 steps, its ~200 steps of exploration) read ``clock``, which is ``steps_done`` when given
and the count of finite calls otherwise (a caller that feeds every step, as the toys do).

A loss that is NaN or infinite never reaches a controller's state: the step is counted as
skipped, ``diagnostics["skipped"]`` is 1 and the weight stays as it was.
"""

from __future__ import annotations

import abc
import math
import numbers
from typing import Any, Mapping

import torch

__all__ = ["WeightController", "as_float", "check_progress", "check_weight_range"]


def as_float(value: Any, name: str) -> float:
    """A Python float from a number or a one-element tensor (any device; detached).

    Raises:
        TypeError: ``value`` is neither a real number nor a one-element tensor.
    """
    if isinstance(value, torch.Tensor):
        if value.numel() != 1:
            raise TypeError(f"{name}: expected a scalar or a one-element tensor, got shape {tuple(value.shape)}")
        return float(value.detach().reshape(()).item())
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}: expected a real number or a one-element tensor, got {type(value).__name__}")
    return float(value)


def check_progress(progress: Any) -> float:
    """``progress`` as a float, checked to be finite and in [0, 1]."""
    p = as_float(progress, "progress")
    if not math.isfinite(p) or p < 0.0 or p > 1.0:
        raise ValueError(f"progress: expected a finite fraction of training in [0, 1], got {p!r}")
    return p


def check_weight_range(w0: Any, wF: Any) -> tuple[float, float]:
    """``(w0, wF)`` as floats, checked to be finite and non-negative."""
    out = []
    for name, value in (("w0", w0), ("wF", wF)):
        v = as_float(value, name)
        if not math.isfinite(v) or v < 0.0:
            raise ValueError(f"{name}: expected a finite, non-negative loss weight, got {v!r}")
        out.append(v)
    return out[0], out[1]


class WeightController(abc.ABC):
    """Base class of the controllers that set ``w_loop`` (DDPG agent and fixed schedules).

    Subclasses implement ``_update(loop_loss, progress, total_loss) -> float`` (the next
    weight, called only with finite losses) and extend ``state_dict``/``load_state_dict``.

    Attributes:
        w0, wF: the weight range; ``w_loop = w0 + (wF - w0) * a`` for an action ``a`` in [0, 1].
        steps: calls of ``step`` so far (skipped ones included).
        skipped: calls whose loss was not finite.
    """

    #: whether ``step`` needs ``total_loss`` (only the DDPG agent with the total-loss reward)
    needs_total_loss: bool = False
    #: training steps of the run, when known (set by ``build_controller``)
    total_steps: int | None = None

    def __init__(self, w0: float, wF: float) -> None:
        self.w0, self.wF = check_weight_range(w0, wF)
        self.steps = 0
        self.skipped = 0
        self.clock = 0
        self._weight = self.w0
        self._diagnostics: dict[str, float] = {"weight": self.w0, "skipped": 0.0}

    @property
    def weight(self) -> float:
        """The ``w_loop`` to use for the current training step."""
        return self._weight

    @property
    def diagnostics(self) -> dict[str, float]:
        """Scalars describing the last ``step`` (for TensorBoard); a fresh copy."""
        return dict(self._diagnostics)

    def progress_after(self, step: int) -> float:
        """``(step + 1) / total_steps`` (clipped to 1): the progress to pass after 0-based ``step``."""
        if not self.total_steps:
            raise ValueError("progress_after: total_steps is not set (build the controller with build_controller)")
        return min(1.0, (int(step) + 1) / self.total_steps)

    def weight_of_action(self, action: float) -> float:
        """``w0 + (wF - w0) * action`` for an action in [0, 1]."""
        return self.w0 + (self.wF - self.w0) * action

    def step(self, loop_loss: Any, progress: Any, total_loss: Any = None, *, steps_done: int | None = None) -> float:
        """Record the step just finished and return the weight for the next one.

        Args:
            loop_loss: this step's loop-closure loss L_loop (float or one-element tensor).
            progress: fraction of training done after this step, in [0, 1].
            total_loss: this step's total loss; required only when ``needs_total_loss``.
            steps_done: optimisation steps of the run done so far, this one included (the
                trainer's ``step + 1``); None: count the finite calls of ``step`` instead.

        Returns:
            The next ``w_loop`` (also available as ``self.weight``).
        """
        loss = as_float(loop_loss, "loop_loss")
        p = check_progress(progress)
        total = None
        if total_loss is not None:
            total = as_float(total_loss, "total_loss")
        elif self.needs_total_loss:
            raise ValueError(f"{type(self).__name__}: this reward needs total_loss passed to step()")
        if steps_done is not None and int(steps_done) < self.clock:
            raise ValueError(f"steps_done: {steps_done} is behind the previous call's {self.clock}")
        self.steps += 1
        if not math.isfinite(loss) or (total is not None and not math.isfinite(total)):
            # keep the bad value out of every piece of state: EMA, buffer, networks
            self.skipped += 1
            self._diagnostics = {"weight": self._weight, "skipped": 1.0, "progress": p}
            return self._weight
        self.clock = int(steps_done) if steps_done is not None else self.steps - self.skipped
        self._weight = float(self._update(loss, p, total))
        return self._weight

    @abc.abstractmethod
    def _update(self, loop_loss: float, progress: float, total_loss: float | None) -> float:
        """Consume one finite step; set ``self._diagnostics``; return the next weight."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly (plain tensors and Python scalars)."""
        return {
            "kind": type(self).__name__,
            "w0": self.w0,
            "wF": self.wF,
            "steps": self.steps,
            "skipped": self.skipped,
            "clock": self.clock,
            "weight": self._weight,
            "diagnostics": dict(self._diagnostics),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore ``state_dict()``; the controller's kind and weight range must match."""
        kind = state.get("kind")
        if kind != type(self).__name__:
            raise ValueError(f"load_state_dict: state is for a {kind!r} controller, this one is {type(self).__name__!r}")
        if (float(state["w0"]), float(state["wF"])) != (self.w0, self.wF):
            raise ValueError(
                f"load_state_dict: state has w0={state['w0']}, wF={state['wF']}; "
                f"this controller has w0={self.w0}, wF={self.wF}"
            )
        self.steps = int(state["steps"])
        self.skipped = int(state["skipped"])
        self.clock = int(state.get("clock", self.steps))
        self._weight = float(state["weight"])
        self._diagnostics = dict(state["diagnostics"])
