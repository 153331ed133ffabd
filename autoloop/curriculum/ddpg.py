"""DDPG (Lillicrap et al., 2016): deterministic actor, Q critic, target networks, soft updates.

Tiny by design: both networks are three linear layers of width <= 64 with ReLU between
them; the actor ends in a scaled sigmoid so its action is always in [0, 1]. The networks live on
the CPU in float32 and are initialised from an explicit ``torch.Generator`` (the global
RNG is never touched), so an agent is a deterministic function of its seed.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Mapping

import torch
from torch import nn

__all__ = ["Actor", "Critic", "DDPG", "explore", "squash", "unsquash"]

#: bound of the uniform init of the last layer (DDPG paper): outputs start near zero
_FINAL_INIT = 3e-3


def _mlp(in_dim: int, width: int, out_dim: int, generator: torch.Generator) -> nn.Sequential:
    """Linear-ReLU-Linear-ReLU-Linear, initialised from ``generator``."""
    # built on the meta device so that construction draws nothing from the global RNG
    net = nn.Sequential(
        nn.Linear(in_dim, width, device="meta"),
        nn.ReLU(),
        nn.Linear(width, width, device="meta"),
        nn.ReLU(),
        nn.Linear(width, out_dim, device="meta"),
    ).to_empty(device="cpu")
    linears = [m for m in net if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for k, layer in enumerate(linears):
            # PyTorch's default bound 1/sqrt(fan_in) for hidden layers, small for the last one
            bound = _FINAL_INIT if k == len(linears) - 1 else 1.0 / math.sqrt(layer.in_features)
            layer.weight.uniform_(-bound, bound, generator=generator)
            layer.bias.uniform_(-bound, bound, generator=generator)
    return net


#: margin of the scaled sigmoid: the actor reaches exactly 0 and 1 at logits +-log((1 + m) / m)
ACTION_MARGIN = 0.05
#: logit at which the scaled sigmoid reaches 1 (and -LOGIT_BOUND: 0); about 3.04
LOGIT_BOUND = math.log((1.0 + ACTION_MARGIN) / ACTION_MARGIN)


def unsquash(action: float) -> float:
    """The logit at which ``squash`` gives ``action`` in [0, 1] (the ends: +-LOGIT_BOUND)."""
    if not 0.0 <= action <= 1.0:
        raise ValueError(f"action must be in [0, 1], got {action!r}")
    p = (action + ACTION_MARGIN) / (1.0 + 2.0 * ACTION_MARGIN)
    return math.log(p / (1.0 - p))


def explore(logits: torch.Tensor, noise: float) -> torch.Tensor:
    """The exploring action ``clip(squash(z) + noise, 0, 1)``: Gaussian noise in action units.

    (Noise on the logit instead keeps the mean at a policy on a bound, but it shrinks the
    spread there to almost nothing, and the agent then never learned to leave w0 on a toy
    whose optimum lay just above it.)
    """
    return (squash(logits) + noise).clamp(0.0, 1.0)


def squash(logits: torch.Tensor) -> torch.Tensor:
    """Scaled sigmoid ``clamp((1 + 2m) sigmoid(z) - m, 0, 1)`` with ``m = ACTION_MARGIN``.

    A plain sigmoid only approaches 0 and 1 where its slope vanishes: an actor whose best
    action is at (or near) a bound saturates there, and Adam, whose step is normalised by the
    gradients it saw before, then needs thousands of steps to bring it back. The scaled one
    reaches the bounds at ``|z| = LOGIT_BOUND`` where the slope is still ~0.05 (a fifth of
    the slope at 0), and ``DDPG.update`` pulls logits beyond that back.
    """
    return ((1.0 + 2.0 * ACTION_MARGIN) * torch.sigmoid(logits) - ACTION_MARGIN).clamp(0.0, 1.0)


class Actor(nn.Module):
    """Deterministic policy mu(s): (B, state_dim) -> (B, action_dim) in [0, 1] (scaled sigmoid).

    The last layer's bias starts at ``unsquash(initial_action)`` and its weights near zero
    (``_FINAL_INIT``), so the untrained policy gives about ``initial_action`` for every state.
    """

    def __init__(self, state_dim: int, action_dim: int, width: int, generator: torch.Generator,
                 initial_action: float = 0.5) -> None:
        super().__init__()
        self.body = _mlp(state_dim, width, action_dim, generator)
        with torch.no_grad():
            self.body[-1].bias.add_(unsquash(initial_action))

    def logits(self, state: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid output (B, action_dim)."""
        return self.body(state)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return squash(self.body(state))


class Critic(nn.Module):
    """Action value Q(s, a): (B, state_dim), (B, action_dim) -> (B, 1)."""

    def __init__(self, state_dim: int, action_dim: int, width: int, generator: torch.Generator) -> None:
        super().__init__()
        self.body = _mlp(state_dim + action_dim, width, 1, generator)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        # actions enter centred, in [-1, 1], like the (normalised) state features
        return self.body(torch.cat([state, 2.0 * action - 1.0], dim=-1))


class DDPG:
    """Actor, critic, their target copies and Adam optimisers.

    Args:
        state_dim, action_dim: sizes of the state and action vectors.
        width: hidden width of both networks (<= 64).
        actor_lr, critic_lr: Adam learning rates.
        gamma: discount factor of the critic's TD target.
        tau: soft-update rate of the target networks (theta' <- tau theta + (1 - tau) theta').
        generator: source of the initial weights.
        initial_action: the untrained actor's action for every state (``Actor``).

    The actor's loss is ``-mean Q(s, mu(s))`` plus ``mean(relu(|z| - LOGIT_BOUND)^2)`` on its
    logits z: beyond the bound the action is clamped and Q gives no gradient, so this pulls
    the logit back to where it does (see ``squash``).
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        width: int,
        actor_lr: float,
        critic_lr: float,
        gamma: float,
        tau: float,
        generator: torch.Generator,
        initial_action: float = 0.5,
    ) -> None:
        if not 1 <= width <= 64:
            raise ValueError(f"DDPG width must be in [1, 64], got {width}")
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"DDPG gamma must be in [0, 1), got {gamma}")
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"DDPG tau must be in (0, 1], got {tau}")
        self.gamma = float(gamma)
        self.tau = float(tau)
        self.actor = Actor(state_dim, action_dim, width, generator, initial_action)
        self.critic = Critic(state_dim, action_dim, width, generator)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # fused Adam: the networks are tiny, so per-parameter Python overhead is the cost
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=actor_lr, fused=True)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=critic_lr, fused=True)
        self._pairs = [
            (list(self.actor_target.parameters()), list(self.actor.parameters())),
            (list(self.critic_target.parameters()), list(self.critic.parameters())),
        ]

    @torch.no_grad()
    def act_and_value(self, state: torch.Tensor, noise: float) -> tuple[float, float, float]:
        """For one state (state_dim,): the actor's logit z (``mu(s) = squash(z)``), the
        exploring action ``explore(z, noise)`` and its value ``Q(s, action)``."""
        s = state.unsqueeze(0)
        z = self.actor.logits(s)
        action = explore(z, noise)
        return float(z.item()), float(action.item()), float(self.critic(s, action).item())

    def update(self, batch: Mapping[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step of critic then actor on a replay batch, then soft target updates.

        Args:
            batch: ``states`` (B, S), ``actions`` (B, A), ``rewards`` (B, 1), ``next_states`` (B, S).

        Returns:
            ``critic_loss`` (mean squared TD error), ``actor_loss`` (-mean Q(s, mu(s))),
            ``q_value`` (mean Q(s, a) of the batch before the step).
        """
        s, a, r, s_next = batch["states"], batch["actions"], batch["rewards"], batch["next_states"]
        with torch.no_grad():
            target = r + self.gamma * self.critic_target(s_next, self.actor_target(s_next))
        q = self.critic(s, a)
        critic_loss = torch.mean((q - target) ** 2)
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optim.step()

        self.critic.requires_grad_(False)  # the actor step needs dQ/da only, not critic weight grads
        z = self.actor.logits(s)
        overshoot = torch.relu(z.abs() - LOGIT_BOUND)
        actor_loss = -self.critic(s, squash(z)).mean() + torch.mean(overshoot**2)
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optim.step()
        self.critic.requires_grad_(True)

        self._soft_update()
        return {
            "critic_loss": float(critic_loss.item()),
            "actor_loss": float(actor_loss.item()),
            "q_value": float(q.mean().item()),
        }

    @torch.no_grad()
    def _soft_update(self) -> None:
        for target, source in self._pairs:
            torch._foreach_lerp_(target, source, self.tau)  # t <- t + tau (s - t)

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
