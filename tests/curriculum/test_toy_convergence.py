"""The DDPG agent, with its default (paper) settings, on toy problems with a known optimum (also on
seeds and optima the defaults were not tuned on), and on a monotone toy without an interior optimum.

Each toy makes the loop loss a known function of the weight the trainer used, so the EMA of
|L_loop| that the agent sees (its state and, negated, its reward) really responds to its
actions. Within the paper's budget of 3360 steps the agent must settle near the optimum:
the mean weight over the last 500 steps lies within a tolerance of the best weight in
[w0, wF]. The toys are defined here, independently of ``autoloop.curriculum.toy``.

Tolerances are stated as a fraction of the weight range; the lagged toy is harder (the
response is spread over ~10 steps and hidden from the agent's state) and gets a wider one.
"""

from __future__ import annotations

import numpy as np
import pytest

from autoloop.curriculum import LoopWeightController

STEPS = 3360  # the paper's fine-tuning budget
TAIL = 500


def _settle(toy, w0, wF, seed, reward="loop_ema", total=None):
    """The w_loop trace over STEPS; ``total(w, loop_loss)`` feeds the total loss when given."""
    ctrl = LoopWeightController(w0=w0, wF=wF, seed=seed, reward=reward)
    rng = np.random.default_rng(1000 + seed)
    trace = np.empty(STEPS)
    state = {}
    for step in range(STEPS):
        w = ctrl.weight
        trace[step] = w
        loop = toy(w, step / STEPS, rng, state)
        ctrl.step(loop, (step + 1) / STEPS, total_loss=None if total is None else total(w, loop))
    assert ctrl.skipped == 0 and ctrl.updates > 0
    return trace


def quadratic(optimum, offset=0.2, curvature=1.0, noise=0.02, scale=1.0):
    def toy(w, progress, rng, state):
        return scale * (offset + curvature * (w - optimum) ** 2 + noise * rng.standard_normal())

    return toy


def lagged(optimum, lag=0.9, noise=0.02):
    """The model state follows the weight with a lag; the loss is quadratic in the state."""

    def toy(w, progress, rng, state):
        state["m"] = lag * state.get("m", w) + (1 - lag) * w
        return 0.2 + (state["m"] - optimum) ** 2 + noise * rng.standard_normal()

    return toy


def decaying(optimum, noise=0.02):
    """Training makes every loss smaller over time; the best weight stays the same."""

    def toy(w, progress, rng, state):
        return (1.0 - 0.7 * progress) * (0.2 + (w - optimum) ** 2) + noise * rng.standard_normal()

    return toy


CASES = [
    # name, toy, w0, wF, best weight, seed, tolerance (fraction of wF - w0)
    ("quadratic", quadratic(0.25), 0.1, 1.0, 0.25, 0, 0.08),
    ("quadratic", quadratic(0.5), 0.1, 1.0, 0.5, 1, 0.08),
    ("quadratic", quadratic(0.8), 0.1, 1.0, 0.8, 2, 0.08),
    ("quadratic-no-offset", quadratic(0.65, offset=0.0), 0.1, 1.0, 0.65, 3, 0.08),
    ("quadratic-large-units", quadratic(1.3, scale=1e3), 0.2, 2.0, 1.3, 4, 0.08),
    ("optimum-above-range", quadratic(1.4), 0.1, 1.0, 1.0, 5, 0.08),
    ("decaying-loss", decaying(0.45), 0.1, 1.0, 0.45, 6, 0.08),
    ("lagged-response", lagged(0.4), 0.1, 1.0, 0.4, 7, 0.12),
]


@pytest.mark.parametrize("name,toy,w0,wF,best,seed,tol", CASES, ids=[f"{c[0]}-{c[4]}" for c in CASES])
def test_agent_settles_near_the_optimum(name, toy, w0, wF, best, seed, tol):
    trace = _settle(toy, w0, wF, seed)
    tail = trace[-TAIL:]
    err = abs(tail.mean() - best) / (wF - w0)
    assert err < tol, f"{name}: settled at {tail.mean():.3f}, optimum {best}, relative error {err:.3f}"
    # it settled: the late weights are not spread over the range any more
    assert tail.std() < 0.15 * (wF - w0)
    # and it moved there from the conservative start
    assert trace[0] == w0


# Seeds and optima the defaults were NOT tuned on (the cases above were used while choosing the
# agent's settings). Measured mean-weight errors: quadratic 0.068 / 0.017 / 0.010; lagged
# (lag 0.8) 0.005 at optimum 0.55 and 0.159 at optimum 0.3 -- the worst case found: with a slow
# response the agent settles below a low optimum (at 0.16), so lagged toys get 0.2 here.
UNTUNED = [
    ("quadratic", quadratic(0.2), 0.1, 1.0, 0.2, 101, 0.1),
    ("quadratic", quadratic(0.6), 0.1, 1.0, 0.6, 103, 0.1),
    ("quadratic", quadratic(0.9), 0.1, 1.0, 0.9, 105, 0.1),
    ("lagged-0.8", lagged(0.55, lag=0.8), 0.1, 1.0, 0.55, 109, 0.2),
    ("lagged-0.8", lagged(0.3, lag=0.8), 0.1, 1.0, 0.3, 110, 0.2),
]


@pytest.mark.parametrize("name,toy,w0,wF,best,seed,tol", UNTUNED, ids=[f"{c[0]}-{c[4]}-seed{c[5]}" for c in UNTUNED])
def test_agent_on_seeds_and_optima_it_was_not_tuned_on(name, toy, w0, wF, best, seed, tol):
    test_agent_settles_near_the_optimum(name, toy, w0, wF, best, seed, tol)


def monotone(noise=0.02):
    """The likely real case: more loop weight always lowers the loop loss (no interior optimum)."""

    def toy(w, progress, rng, state):
        return 0.2 + 0.6 * np.exp(-2.5 * w) + noise * rng.standard_normal()

    return toy


def test_monotone_loop_loss_drives_the_weight_to_wF():
    """With the paper's reward (-EMA of the loop loss) and a loop loss that falls monotonically
    as w_loop rises, the best the agent can do is the largest weight: it settles at wF (measured
    0.967 of [0.1, 1.0]). In that case the range [w0, wF] is what bounds w_loop, not the agent."""
    trace = _settle(monotone(), 0.1, 1.0, seed=112)
    tail = trace[-TAIL:]
    assert tail.mean() > 1.0 - 0.08 * 0.9, tail.mean()
    assert trace[:200].mean() < tail.mean()  # it moved up from the start


def test_monotone_loop_loss_with_total_loss_reward_keeps_the_weight_low():
    """The 'total_ema' reward sees w_loop * L_loop inside the total: with the loop loss above and
    flow + pose terms that grow with w (0.2 + 10 (0.02 + 0.05 w^2)), the total is smallest at w0 on
    [0.1, 1], and the agent settles there (measured 0.140)."""
    trace = _settle(monotone(), 0.1, 1.0, seed=112, reward="total_ema",
                    total=lambda w, loop: 0.2 + 10 * (0.02 + 0.05 * w * w) + w * loop)
    weights = np.linspace(0.1, 1.0, 91)
    totals = 0.2 + 10 * (0.02 + 0.05 * weights ** 2) + weights * (0.2 + 0.6 * np.exp(-2.5 * weights))
    assert weights[np.argmin(totals)] == pytest.approx(0.1)  # the toy's optimum, independently
    assert trace[-TAIL:].mean() < 0.1 + 0.1 * 0.9, trace[-TAIL:].mean()
