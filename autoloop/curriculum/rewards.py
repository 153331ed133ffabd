"""The agent's reward signals and the moving average they are built from.

``LossTracker`` keeps the paper's EMA ``L_ema_i = alpha * L_ema_(i-1) + (1 - alpha) * |L_i|``
(started at the first value seen, so there is no start-up transient from zero) and, for
normalisation, a reference scale: the mean of ``|L|`` over the first ``reference_steps``
*non-zero* values (the agent's ``learning_starts``), frozen from then on so that the critic's
targets do not drift as the loss falls.

Zeros do not count towards the scale: a loop loss of exactly 0 is what a clip without loop
pairs gives, i.e. no measurement of the loss's size. Counting them (as an earlier version
did) let a run that starts with plain clips freeze the scale at ``(few values) / 64`` -- a
tiny number that blows the normalised state and rewards up by orders of magnitude for the
rest of the run. The trainer never passes such steps (``autoloop.train.trainer``: steps
without loop pairs do not call the agent); the tracker is robust to them anyway.

Rewards, as stored in a transition (s_i, a_i, r_i, s_(i+1)); they are read from the loss
measured *after* action a_i was applied, so that they can depend on the action:

* ``"loop_ema"`` (paper, default): ``r = -L_ema(loop)``. Drives the weight that keeps the
  loop-closure error low.
* ``"total_ema"``: ``r = -L_ema(total)``, the EMA of the full weighted training loss. For
  when the weight that is best for the whole objective is wanted rather than the one best
  for loop consistency alone (the total contains ``w_loop * L_loop``, so it also penalises
  needlessly large weights).
* ``"ema_improvement"``: ``r = L_ema(loop)_before - L_ema(loop)_after``, the drop of the
  loop EMA in this step. Removes the slowly varying level of the loss from the reward, so
  late training (where the level is low whatever the agent does) and early training weigh
  alike; for runs whose loss level drifts much more than the agent can influence.

Normalisation (``normalize=True``, applied when a batch is drawn, so that every transition
in the buffer is always on the same scale): rewards are divided by the running mean of the
relevant ``|L|`` (the reference scale above), and the level rewards are shifted by +1 (``-L_ema / mean|L| + 1``). A
positive scale and a constant shift leave the best policy of a continuing task unchanged,
but keep the critic's targets of order one and near zero whatever the loss units.
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ["LossTracker", "REWARDS"]

#: reward names accepted by ``LoopWeightController(reward=...)``
REWARDS = ("loop_ema", "total_ema", "ema_improvement")


class LossTracker:
    """EMA of ``|x|`` (the agent's state and reward) plus a reference scale of ``|x|``.

    Args:
        alpha: weight of the previous average, in [0, 1).
        reference_steps: number of non-zero values whose mean ``|x|`` becomes the frozen
            scale (zeros are skipped).

    Attributes:
        ema: the current average (None before the first update).
        abs_sum, count: sum of ``|x|`` and number of (non-zero) values that went into the scale.
    """

    def __init__(self, alpha: float, reference_steps: int = 64) -> None:
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"ema_alpha must be in [0, 1), got {alpha}")
        self.alpha = float(alpha)
        self.reference_steps = max(int(reference_steps), 1)
        self.ema: float | None = None
        self.abs_sum = 0.0
        self.count = 0

    def update(self, x: float) -> float:
        """Fold in ``|x|`` and return the new EMA."""
        x = abs(float(x))
        self.ema = x if self.ema is None else self.alpha * self.ema + (1.0 - self.alpha) * x
        if x > 0.0 and self.count < self.reference_steps:  # zeros carry no scale information
            self.abs_sum += x
            self.count += 1
        return self.ema

    @property
    def scale(self) -> float:
        """Mean ``|x|`` of the non-zero reference values (1.0 before the first non-zero value)."""
        return self.abs_sum / self.count if self.count else 1.0

    def state_dict(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "ema": self.ema, "abs_sum": self.abs_sum, "count": self.count}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.ema = None if state["ema"] is None else float(state["ema"])
        self.abs_sum = float(state["abs_sum"])
        self.count = int(state["count"])
