"""The DDPG agent that sets the loop-closure loss weight ``w_loop`` at every training step.

Paper formulation (AutoLoop):

* state ``s_i = [p_i, L_ema_i]``: training progress and the EMA of ``|L_loop|``;
* action ``a_i = clip(mu(s_i) + noise_i, 0, 1)`` and ``w_loop = w0 + (wF - w0) * a_i``;
* reward ``r_i = -L_ema`` (other rewards: ``autoloop.curriculum.rewards``);
* transitions go to a replay buffer of 5000; every 30 steps the agent trains on batches
  of 64; the exploration noise decays over the first ~200 steps.

Both clocks count optimisation steps of the run (``steps_done`` from the trainer, see
``autoloop.curriculum.base``), not calls: a step without a loop clip does not reach the
agent (no measurement, no transition, the weight unchanged), and a training round whose
step fell on such a step is taken at the next call.

The start is conservative, as the paper has it ("w_loop starts low, 0.1-0.2, and rises as
training stabilises"): the untrained actor gives action 0, ``w_loop = w0``, for every state,
and the exploration noise starts at std 0.2 (action units). Clipped at the bound, it lifts
the mean action to ~0.2 * 0.4, so the first 30 steps average about w0 + 0.07 (w0 = 0.1,
wF = 1). An untrained actor at a = 0.5 had started the agent at w ~ 0.55, spread over
0.27-0.91 by the earlier std 0.3.

Timing, as seen by the trainer (see ``autoloop.curriculum.base``): step ``i`` trains the
network with the weight from ``a_(i-1)``; ``step(L_i, p)`` then forms ``s_i`` from ``L_i``,
stores ``(s_(i-1), a_(i-1), r, s_i)`` with the reward read from ``s_i`` -- the first
measurement taken after ``a_(i-1)`` was applied, so the reward can respond to the action --
and picks ``a_i``. The first call stores nothing (there is no earlier action); before it,
``weight`` is the conservative ``w0``.

Choices the paper leaves open (each an argument; the defaults were picked on toy problems
whose loss is a known function of the weight, see ``tests/curriculum/test_toy_convergence.py``):

* ``gradient_steps=10``: the paper says "trains every 30 steps on batches of 64" but not
  how many gradient steps a round takes; one step per round (112 in a 3360-step run) is
  far too few for the critic to learn anything.
* ``noise_std_start=0.2``: with the policy starting at a = 0, std 0.3 put the first steps'
  mean weight at w0 + 0.1; 0.2 keeps the start conservative, and the agent still settled
  at the optimum of every toy.
* ``noise_std_end``: after the ~200-step exploration stage the noise keeps a floor. DDPG
  learns dQ/da only from the spread of actions around its current one; with a floor much
  below 0.1 (action units) the critic's local slope became too noisy on the toys and the
  agent wandered or stuck at a bound.
* ``critic_lr=1e-2`` (above the usual 1e-3): the critic must re-fit the action dependence
  as the policy moves; with 1e-3 it lagged by over a thousand steps on the toys and its
  early, nearly linear fit drove the actor onto a bound.
* ``ema_alpha=0.5``: the EMA both feeds the state and forms the reward; the larger alpha,
  the smaller the part of the reward an action changes directly, and the more the critic
  has to separate it from the state's EMA (alpha 0.9 did clearly worse on the toys).
* ``normalize``: state EMA and reward are divided by the mean ``|L|`` of the first
  ``learning_starts`` steps (a positive constant; the best policy is unchanged) and the
  level rewards shifted by +1, so the defaults work whatever the loss units.
* The actor's output is a scaled sigmoid that reaches 0 and 1 at finite logits
  (``autoloop.curriculum.ddpg.squash``), so it cannot saturate short of a bound; the
  critic sees the state features and the action centred in [-1, 1].

Everything random comes from one ``torch.Generator`` seeded with ``seed``; ``state_dict``
holds networks, optimisers, buffer, noise, EMA, counters and the generator state, so that a
controller restored from it continues bit for bit like one that never stopped.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator, Mapping

import torch

from autoloop.curriculum.base import WeightController
from autoloop.curriculum.ddpg import DDPG, squash
from autoloop.curriculum.noise import build_noise
from autoloop.curriculum.replay import ReplayBuffer
from autoloop.curriculum.rewards import REWARDS, LossTracker

__all__ = ["LoopWeightController"]

_STATE_DIM = 2  # [progress, normalised EMA of |L_loop|]
_ACTION_DIM = 1


@contextlib.contextmanager
def _torch_threads(n: int | None) -> Iterator[None]:
    """Run the tiny networks on ``n`` intra-op threads, restoring the caller's setting."""
    if n is None or n == torch.get_num_threads():
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


class LoopWeightController(WeightController):
    """DDPG curriculum agent: ``ctrl.weight``, ``w = ctrl.step(loop_loss, progress)``.

    Args:
        w0: weight at action 0, and the weight before the first step (conservative, 0.1-0.2).
        wF: weight at action 1.
        seed: seed of every random choice (initial weights, noise, replay sampling).
        ema_alpha: EMA coefficient alpha of ``L_ema = alpha L_ema + (1 - alpha) |L|``.
        reward: ``"loop_ema"`` (paper), ``"total_ema"`` or ``"ema_improvement"``.
        normalize: divide state EMA and reward by the mean |L| of the first
            ``learning_starts`` steps (see ``autoloop.curriculum.rewards``).
        gamma: discount of the critic's TD target.
        tau: soft-update rate of the target networks.
        actor_lr, critic_lr: Adam learning rates.
        width: hidden width of actor and critic (<= 64).
        buffer_size: replay capacity.
        batch_size: transitions per gradient step.
        train_every: optimisation steps (``clock``) between training rounds.
        gradient_steps: gradient steps per training round.
        learning_starts: no training before the buffer holds this many transitions.
        noise: ``"gaussian"`` or ``"ou"``.
        noise_std_start, noise_std_end: noise scale at the start and after the exploration stage.
        exploration_steps: length of the linear noise decay, in optimisation steps (``clock``).
        ou_theta: mean reversion of the OU noise.
        num_threads: intra-op threads used by the agent's networks (None: leave as is).
    """

    def __init__(
        self,
        w0: float = 0.1,
        wF: float = 1.0,
        seed: int = 0,
        *,
        ema_alpha: float = 0.5,
        reward: str = "loop_ema",
        normalize: bool = True,
        gamma: float = 0.9,
        tau: float = 0.01,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-2,
        width: int = 64,
        buffer_size: int = 5000,
        batch_size: int = 64,
        train_every: int = 30,
        gradient_steps: int = 10,
        learning_starts: int = 64,
        noise: str = "gaussian",
        noise_std_start: float = 0.2,
        noise_std_end: float = 0.1,
        exploration_steps: int = 200,
        ou_theta: float = 0.15,
        num_threads: int | None = 1,
    ) -> None:
        super().__init__(w0, wF)
        if reward not in REWARDS:
            raise ValueError(f"reward: expected one of {list(REWARDS)}, got {reward!r}")
        for name, value in (("train_every", train_every), ("batch_size", batch_size), ("gradient_steps", gradient_steps)):
            if int(value) < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        if learning_starts < 0:
            raise ValueError(f"learning_starts: expected an integer >= 0, got {learning_starts!r}")
        self.reward_kind = reward
        self.needs_total_loss = reward == "total_ema"
        self.normalize = bool(normalize)
        self.train_every = int(train_every)
        self.gradient_steps = int(gradient_steps)
        self.batch_size = int(batch_size)
        self.learning_starts = int(learning_starts)
        self.num_threads = num_threads
        self.seed = int(seed)

        self.generator = torch.Generator(device="cpu").manual_seed(self.seed)
        with _torch_threads(num_threads):
            self.agent = DDPG(_STATE_DIM, _ACTION_DIM, width, actor_lr, critic_lr, gamma, tau, self.generator,
                              initial_action=0.0)
        self.buffer = ReplayBuffer(buffer_size, _STATE_DIM, _ACTION_DIM)
        self.noise = build_noise(noise, noise_std_start, noise_std_end, exploration_steps, ou_theta)
        self.loop_tracker = LossTracker(ema_alpha, reference_steps=learning_starts)
        self.total_tracker = LossTracker(ema_alpha, reference_steps=learning_starts)
        self.agent_steps = 0  # finite steps consumed
        self.rounds_done = 0  # training rounds due so far (clock // train_every), taken or not
        self.updates = 0  # gradient steps taken
        self._pending: tuple[list[float], float] | None = None  # (s_i, a_i) awaiting its reward
        self._last_train: dict[str, float] = {"critic_loss": float("nan"), "actor_loss": float("nan"), "q_value": float("nan")}
        self._diagnostics = {"weight": self.w0, "skipped": 0.0, "action": 0.0}

    # ---------------------------------------------------------------- one step
    def _feature_pair(self, p, ema):
        """Network input from a raw state [p, L_ema] (floats or tensors): [2p - 1, L_ema / mean|L| - 1]."""
        if not self.normalize:
            return p, ema
        return 2.0 * p - 1.0, ema / self.loop_tracker.scale - 1.0

    def _features(self, states: torch.Tensor) -> torch.Tensor:
        """``_feature_pair`` on a batch of raw states (B, 2)."""
        return torch.cat(self._feature_pair(states[:, :1], states[:, 1:]), dim=1)

    def _normalized_batch(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        rewards = batch["rewards"]
        if self.normalize:
            tracker = self.total_tracker if self.reward_kind == "total_ema" else self.loop_tracker
            rewards = rewards / tracker.scale
            if self.reward_kind != "ema_improvement":
                rewards = rewards + 1.0  # level rewards: -L_ema / mean|L| + 1, near zero
        return {
            "states": self._features(batch["states"]),
            "actions": batch["actions"],
            "rewards": rewards,
            "next_states": self._features(batch["next_states"]),
        }

    def _raw_reward(self, loop_before: float | None) -> float:
        if self.reward_kind == "loop_ema":
            return -self.loop_tracker.ema
        if self.reward_kind == "total_ema":
            return -self.total_tracker.ema
        before = self.loop_tracker.ema if loop_before is None else loop_before
        return before - self.loop_tracker.ema

    def _update(self, loop_loss: float, progress: float, total_loss: float | None) -> float:
        loop_before = self.loop_tracker.ema
        self.loop_tracker.update(loop_loss)
        if total_loss is not None:
            self.total_tracker.update(total_loss)
        state = [progress, self.loop_tracker.ema]  # raw s_i = [p_i, L_ema_i]
        reward = self._raw_reward(loop_before)
        if self._pending is not None:
            prev_state, prev_action = self._pending
            self.buffer.add(prev_state, [prev_action], reward, state)
        self.agent_steps += 1

        trained = 0.0
        with _torch_threads(self.num_threads):
            rounds = self.clock // self.train_every  # in optimisation steps (see the module doc)
            due, self.rounds_done = rounds > self.rounds_done, max(rounds, self.rounds_done)
            if due and len(self.buffer) >= max(self.learning_starts, 1):
                for _ in range(self.gradient_steps):
                    batch = self._normalized_batch(self.buffer.sample(self.batch_size, self.generator))
                    self._last_train = self.agent.update(batch)
                    self.updates += 1
                trained = 1.0
            features = self._feature_pair(*state)
            t = self.clock - 1  # index of the step whose action is being chosen
            noise = self.noise.sample(t, self.generator)
            logit, action, q_value = self.agent.act_and_value(torch.tensor(features, dtype=torch.float32), noise)
            mu = float(squash(torch.tensor(logit, dtype=torch.float32)))
        self._pending = (state, action)
        weight = self.weight_of_action(action)
        self._diagnostics = {
            "weight": weight,
            "skipped": 0.0,
            "progress": progress,
            "loop_loss": loop_loss,
            "loop_ema": float(self.loop_tracker.ema),
            "reward": reward,
            "action": action,
            "policy_action": mu,
            "policy_logit": logit,
            "policy_weight": self.weight_of_action(mu),
            "noise": noise,
            "noise_std": self.noise.std(t),
            "q_value": q_value,
            "critic_loss": self._last_train["critic_loss"],
            "actor_loss": self._last_train["actor_loss"],
            "trained": trained,
            "updates": float(self.updates),
            "buffer_size": float(len(self.buffer)),
        }
        return weight

    # ---------------------------------------------------------------- checkpointing
    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state.update(
            {
                "seed": self.seed,
                "reward_kind": self.reward_kind,
                "agent": self.agent.state_dict(),
                "buffer": self.buffer.state_dict(),
                "noise": self.noise.state_dict(),
                "loop_tracker": self.loop_tracker.state_dict(),
                "total_tracker": self.total_tracker.state_dict(),
                "generator": self.generator.get_state(),
                "agent_steps": self.agent_steps,
                "rounds_done": self.rounds_done,
                "updates": self.updates,
                "pending": None if self._pending is None else {"state": list(self._pending[0]), "action": self._pending[1]},
                "last_train": dict(self._last_train),
            }
        )
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        if state["reward_kind"] != self.reward_kind:
            raise ValueError(
                f"load_state_dict: state uses reward {state['reward_kind']!r}, this controller {self.reward_kind!r}"
            )
        self.seed = int(state["seed"])
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.noise.load_state_dict(state["noise"])
        self.loop_tracker.load_state_dict(state["loop_tracker"])
        self.total_tracker.load_state_dict(state["total_tracker"])
        self.generator.set_state(state["generator"])
        self.agent_steps = int(state["agent_steps"])
        self.rounds_done = int(state["rounds_done"])
        self.updates = int(state["updates"])
        pending = state["pending"]
        self._pending = None if pending is None else ([float(v) for v in pending["state"]], float(pending["action"]))
        self._last_train = {k: float(v) for k, v in state["last_train"].items()}
