"""``CurriculumConfig`` (the YAML section that picks and tunes the loop-weight controller) and
``build_controller``.

Example ``configs/curriculum.yaml``::

    kind: ddpg        # ddpg | constant | linear | cosine
    w0: 0.1
    wF: 1.0

    cfg = load_config(CurriculumConfig, "configs/curriculum.yaml", ["kind=cosine"])
    ctrl = build_controller(cfg, total_steps=3360, seed=0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

from autoloop.curriculum.base import WeightController
from autoloop.curriculum.controller import LoopWeightController
from autoloop.curriculum.schedules import ConstantWeight, CosineRamp, LinearRamp

__all__ = ["CurriculumConfig", "build_controller"]


@dataclass(frozen=True)
class CurriculumConfig:
    """How ``w_loop`` is set during fine-tuning. DDPG fields are ignored by the schedules."""

    #: controller: "ddpg" (the paper's agent), or a fixed schedule "constant" (w0 throughout),
    #: "linear" (w0 -> wF) or "cosine" (w0 -> wF along half a cosine)
    kind: Literal["ddpg", "constant", "linear", "cosine"] = "ddpg"
    #: weight at action 0 / at the start of a ramp; the weight before the first step (0.1-0.2)
    w0: float = 0.1
    #: weight at action 1 / at the end of a ramp
    wF: float = 1.0
    #: EMA coefficient alpha: L_ema = alpha * L_ema + (1 - alpha) * |L_loop|
    ema_alpha: float = 0.5
    #: reward: "loop_ema" (paper: -L_ema), "total_ema" (-EMA of the total loss; step() then
    #: needs total_loss) or "ema_improvement" (drop of L_ema in the step)
    reward: Literal["loop_ema", "total_ema", "ema_improvement"] = "loop_ema"
    #: divide state EMA and reward by the running mean of |L| (policy-invariant, unit-free)
    normalize: bool = True
    #: discount factor of the critic's TD target
    gamma: float = 0.9
    #: soft-update rate of the target networks
    tau: float = 0.01
    #: Adam learning rate of the actor
    actor_lr: float = 1e-3
    #: Adam learning rate of the critic
    critic_lr: float = 1e-2
    #: hidden width of the three-layer actor and critic MLPs (at most 64)
    width: int = 64
    #: replay buffer capacity (paper: 5000)
    buffer_size: int = 5000
    #: transitions per gradient step (paper: 64)
    batch_size: int = 64
    #: optimisation steps of the run between training rounds (paper: 30)
    train_every: int = 30
    #: gradient steps per training round (not given by the paper)
    gradient_steps: int = 10
    #: no training before the buffer holds this many transitions
    learning_starts: int = 64
    #: exploration noise process: "gaussian" (independent draws) or "ou" (Ornstein-Uhlenbeck)
    noise: Literal["gaussian", "ou"] = "gaussian"
    #: noise standard deviation at the first step (action units, actions in [0, 1]); 0.2 keeps
    #: the start near w0 (the untrained policy gives action 0), see autoloop.curriculum.controller
    noise_std_start: float = 0.2
    #: noise standard deviation after the exploration stage
    noise_std_end: float = 0.1
    #: length of the exploration stage (linear decay of the noise), in optimisation steps of
    #: the run (paper: ~200)
    exploration_steps: int = 200
    #: mean reversion per step of the OU noise
    ou_theta: float = 0.15
    #: intra-op threads of the agent's tiny networks (null: leave torch's setting alone)
    num_threads: Optional[int] = 1

    def __post_init__(self) -> None:
        for name in ("w0", "wF", "noise_std_start", "noise_std_end"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not 0.0 <= self.ema_alpha < 1.0:
            raise ValueError(f"ema_alpha must be in [0, 1), got {self.ema_alpha!r}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma!r}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        if not 1 <= self.width <= 64:
            raise ValueError(f"width must be in [1, 64], got {self.width!r}")
        for name in ("buffer_size", "batch_size", "train_every", "gradient_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("learning_starts", "exploration_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("actor_lr", "critic_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.ou_theta <= 1.0:
            raise ValueError(f"ou_theta must be in (0, 1], got {self.ou_theta!r}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1 or null, got {self.num_threads!r}")


def build_controller(cfg: CurriculumConfig, total_steps: int, seed: int = 0) -> WeightController:
    """The controller ``cfg.kind`` describes.

    Args:
        cfg: the curriculum section.
        total_steps: training steps of the run; the trainer passes ``progress = (step + 1) /
            total_steps`` (``ctrl.progress_after(step)``).
        seed: seed of the DDPG agent (the schedules are deterministic).

    Returns:
        A ``WeightController`` (``LoopWeightController`` for "ddpg").
    """
    if int(total_steps) < 1:
        raise ValueError(f"build_controller: total_steps must be >= 1, got {total_steps!r}")
    if cfg.kind == "constant":
        ctrl: WeightController = ConstantWeight(cfg.w0, cfg.wF)
    elif cfg.kind == "linear":
        ctrl = LinearRamp(cfg.w0, cfg.wF)
    elif cfg.kind == "cosine":
        ctrl = CosineRamp(cfg.w0, cfg.wF)
    elif cfg.kind == "ddpg":
        ctrl = LoopWeightController(
            w0=cfg.w0,
            wF=cfg.wF,
            seed=seed,
            ema_alpha=cfg.ema_alpha,
            reward=cfg.reward,
            normalize=cfg.normalize,
            gamma=cfg.gamma,
            tau=cfg.tau,
            actor_lr=cfg.actor_lr,
            critic_lr=cfg.critic_lr,
            width=cfg.width,
            buffer_size=cfg.buffer_size,
            batch_size=cfg.batch_size,
            train_every=cfg.train_every,
            gradient_steps=cfg.gradient_steps,
            learning_starts=cfg.learning_starts,
            noise=cfg.noise,
            noise_std_start=cfg.noise_std_start,
            noise_std_end=cfg.noise_std_end,
            exploration_steps=cfg.exploration_steps,
            ou_theta=cfg.ou_theta,
            num_threads=cfg.num_threads,
        )
    else:  # unreachable through load_config (Literal), kept for direct construction
        raise ValueError(f"curriculum kind: expected ddpg, constant, linear or cosine, got {cfg.kind!r}")
    ctrl.total_steps = int(total_steps)
    return ctrl
