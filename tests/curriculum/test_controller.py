"""DDPG controller mechanics: determinism, exact resume, non-finite losses, schedules of
training and noise, rewards and EMA in closed form, buffer and network structure."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from autoloop.curriculum import LoopWeightController
from autoloop.curriculum.ddpg import DDPG, LOGIT_BOUND, squash
from autoloop.curriculum.noise import GaussianNoise, OUNoise
from autoloop.curriculum.replay import ReplayBuffer

# small and quick settings where a test does not need the paper's sizes
QUICK = dict(train_every=10, gradient_steps=2, learning_starts=16, batch_size=16)


def _losses(n, seed=0):
    rng = np.random.default_rng(seed)
    return (0.5 + 0.2 * rng.standard_normal(n)).tolist()


def _drive(ctrl, losses, start=0, total=None, with_total=False):
    total = total or len(losses)
    trace = []
    for k, loss in enumerate(losses):
        trace.append(ctrl.weight)
        if with_total:
            ctrl.step(loss, (start + k + 1) / total, total_loss=2.0 * loss + ctrl.weight)
        else:
            ctrl.step(loss, (start + k + 1) / total)
    return trace


def test_starts_at_w0_and_stays_in_range():
    ctrl = LoopWeightController(w0=0.15, wF=0.9, seed=0, **QUICK)
    assert ctrl.weight == 0.15
    trace = _drive(ctrl, _losses(150))
    assert trace[0] == 0.15
    assert all(0.15 <= w <= 0.9 for w in trace)
    # it explores: the untrained policy sits at w0 (action 0), so about half the draws lift
    # the weight above it, each to a value of its own
    assert len({w for w in trace[1:] if w > 0.15}) > 50


@pytest.mark.parametrize("seed", range(5))
def test_untrained_policy_gives_w0_and_the_start_stays_conservative(seed):
    """The paper's start: w_loop low (0.1-0.2) at first. The untrained actor maps every state
    to action 0 (w0), and over the first 30 steps, at the default exploration noise, the mean
    weight stays within 0.1 of w0 (an actor starting at a = 0.5 had given w ~ 0.55)."""
    ctrl = LoopWeightController(w0=0.1, wF=1.0, seed=seed)
    states = torch.rand(200, 2, generator=torch.Generator().manual_seed(seed)) * torch.tensor([2.0, 6.0]) - 1.0
    with torch.no_grad():
        policy = ctrl.agent.actor(states)
    assert float(policy.max()) <= 0.01  # w = w0 + 0.9 a <= w0 + 0.009 over the state space
    trace = _drive(ctrl, _losses(30, seed=seed), total=3360)
    assert abs(np.mean(trace) - 0.1) < 0.1, trace


def test_same_seed_same_trace_different_seed_different_trace():
    losses = _losses(200)
    a = _drive(LoopWeightController(seed=3, **QUICK), losses)
    b = _drive(LoopWeightController(seed=3, **QUICK), losses)
    c = _drive(LoopWeightController(seed=4, **QUICK), losses)
    assert a == b
    assert a != c


def test_does_not_touch_the_global_rng():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    _drive(LoopWeightController(seed=0, **QUICK), _losses(60))
    assert torch.equal(torch.rand(3), expected)


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"noise": "ou", "reward": "total_ema"},
        {"reward": "ema_improvement", "normalize": False},
    ],
)
def test_resume_from_state_dict_continues_bit_for_bit(tmp_path, options):
    """Saved mid-run through torch.save / torch.load(weights_only=True), into a controller
    built with another seed; a skipped (NaN) step before the save changes nothing."""
    losses = _losses(300, seed=1)
    with_total = options.get("reward") == "total_ema"
    kwargs = dict(QUICK, **options)
    full = LoopWeightController(w0=0.1, wF=1.0, seed=7, **kwargs)
    expected = _drive(full, losses, with_total=with_total)

    first = LoopWeightController(w0=0.1, wF=1.0, seed=7, **kwargs)
    head = _drive(first, losses[:155], total=300, with_total=with_total)
    first.step(float("nan"), 0.52, total_loss=1.0 if with_total else None)
    torch.save(first.state_dict(), tmp_path / "ctrl.pt")
    state = torch.load(tmp_path / "ctrl.pt", weights_only=True)
    resumed = LoopWeightController(w0=0.1, wF=1.0, seed=999, **kwargs)  # the seed comes from the state
    resumed.load_state_dict(state)
    tail = _drive(resumed, losses[155:], start=155, total=300, with_total=with_total)
    assert head == expected[:155]
    assert tail == expected[155:]  # exact float equality, step by step
    assert resumed.diagnostics == full.diagnostics
    assert resumed.updates == full.updates > 0


def test_skipped_steps_leave_every_piece_of_state_unchanged():
    ctrl = LoopWeightController(seed=0, **QUICK)
    _drive(ctrl, _losses(45))
    before = copy.deepcopy(ctrl.state_dict())
    weight = ctrl.weight
    for bad in (float("nan"), float("inf"), torch.tensor(-float("inf"))):
        assert ctrl.step(bad, 0.5) == weight
        assert ctrl.diagnostics["skipped"] == 1.0
    after = ctrl.state_dict()
    assert ctrl.skipped == 3 and after["steps"] == before["steps"] + 3
    for key in ("agent", "buffer", "loop_tracker", "noise", "agent_steps", "updates", "pending"):
        _assert_same(after[key], before[key])
    assert torch.equal(after["generator"], before["generator"])
    assert ctrl.step(0.5, 0.6) != weight  # a finite loss moves on


def test_non_finite_total_loss_is_skipped_too():
    ctrl = LoopWeightController(seed=0, reward="total_ema", **QUICK)
    ctrl.step(0.4, 0.1, total_loss=1.0)
    w = ctrl.weight
    assert ctrl.step(0.4, 0.2, total_loss=float("nan")) == w and ctrl.skipped == 1
    with pytest.raises(ValueError, match="total_loss"):
        ctrl.step(0.4, 0.3)


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    else:
        assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


def test_trains_every_train_every_steps_once_learning_starts():
    ctrl = LoopWeightController(seed=0, train_every=30, gradient_steps=3, learning_starts=64, batch_size=8)
    trained_at = []
    for k, loss in enumerate(_losses(185)):
        ctrl.step(loss, (k + 1) / 185)
        if ctrl.diagnostics["trained"]:
            trained_at.append(k + 1)
    # transitions = steps - 1; the first round with >= 64 transitions is step 90
    assert trained_at == [90, 120, 150, 180]
    assert ctrl.updates == 4 * 3


def test_noise_schedule_is_linear_then_flat():
    ctrl = LoopWeightController(seed=0, noise_std_start=0.3, noise_std_end=0.1, exploration_steps=200, **QUICK)
    stds = []
    for k, loss in enumerate(_losses(260)):
        ctrl.step(loss, (k + 1) / 260)
        stds.append(ctrl.diagnostics["noise_std"])
    expected = [0.3 + (0.1 - 0.3) * min(t / 200, 1.0) for t in range(260)]
    assert stds == pytest.approx(expected, abs=1e-12)
    noise = GaussianNoise(0.5, 0.0, 10)
    assert [noise.std(t) for t in (0, 5, 10, 50)] == pytest.approx([0.5, 0.25, 0.0, 0.0])


def test_ou_noise_follows_its_recursion():
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    ou = OUNoise(0.2, 0.2, 0, theta=0.3)
    x, xs = 0.0, []
    for t in range(50):
        z = torch.randn((), generator=g2, dtype=torch.float64).item()
        x = x - 0.3 * x + 0.2 * z
        xs.append(x)
    assert [ou.sample(t, g1) for t in range(50)] == pytest.approx(xs, abs=1e-15)
    with pytest.raises(ValueError, match="theta"):
        OUNoise(theta=0.0)


def test_ema_and_rewards_in_closed_form():
    losses = [0.8, -0.4, 0.6, 0.2, 1.0, 0.3]  # |L| enters the EMA
    alpha = 0.7
    ema, emas = None, []
    for x in losses:
        ema = abs(x) if ema is None else alpha * ema + (1 - alpha) * abs(x)
        emas.append(ema)
    for reward, expected in (
        ("loop_ema", [-e for e in emas[1:]]),
        ("ema_improvement", [b - a for b, a in zip(emas[:-1], emas[1:])]),
    ):
        ctrl = LoopWeightController(seed=0, ema_alpha=alpha, reward=reward, **QUICK)
        got = []
        for k, x in enumerate(losses):
            ctrl.step(x, (k + 1) / 10)
            assert ctrl.diagnostics["loop_ema"] == pytest.approx(emas[k], abs=1e-15)
            got.append(ctrl.diagnostics["reward"])
        assert got[1:] == pytest.approx(expected, abs=1e-15)
        # stored transitions: (s_k, a_k, r_k, s_(k+1)) with raw states [p, L_ema]
        buf = ctrl.buffer
        assert len(buf) == len(losses) - 1
        np.testing.assert_allclose(buf.rewards[: len(buf), 0], expected, atol=1e-6)
        np.testing.assert_allclose(buf.states[1 : len(buf), 1], emas[1:-1], atol=1e-6)
        np.testing.assert_allclose(buf.next_states[: len(buf), 0], [(k + 2) / 10 for k in range(len(buf))], atol=1e-6)


def test_actions_map_to_weights():
    ctrl = LoopWeightController(w0=0.2, wF=0.8, seed=1, **QUICK)
    for k, loss in enumerate(_losses(40)):
        w = ctrl.step(loss, (k + 1) / 40)
        d = ctrl.diagnostics
        assert w == pytest.approx(0.2 + 0.6 * d["action"], abs=1e-12)
        assert d["policy_action"] == float(squash(torch.tensor(d["policy_logit"])))
        assert d["action"] == pytest.approx(min(1.0, max(0.0, d["policy_action"] + d["noise"])), abs=1e-7)
        assert 0.0 <= d["policy_action"] <= 1.0


def test_network_structure_and_soft_update():
    g = torch.Generator().manual_seed(0)
    agent = DDPG(2, 1, 64, 1e-3, 1e-3, gamma=0.9, tau=0.25, generator=g)
    for net in (agent.actor, agent.critic):
        linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
        assert len(linears) == 3 and max(m.out_features for m in linears) <= 64
    s = torch.rand(100, 2, generator=g) * 4 - 2
    a = agent.actor(s)
    assert a.min() >= 0 and a.max() <= 1
    target_before = [p.clone() for p in agent.critic_target.parameters()]
    batch = {"states": s[:8], "actions": torch.rand(8, 1), "rewards": torch.rand(8, 1), "next_states": s[8:16]}
    agent.update(batch)
    for t_new, t_old, p in zip(agent.critic_target.parameters(), target_before, agent.critic.parameters()):
        torch.testing.assert_close(t_new, 0.75 * t_old + 0.25 * p)
    with pytest.raises(ValueError, match="width"):
        DDPG(2, 1, 128, 1e-3, 1e-3, 0.9, 0.01, g)


def test_actor_squash_reaches_the_bounds_with_a_live_slope():
    z = torch.linspace(-6, 6, 1201, dtype=torch.float64, requires_grad=True)
    a = squash(z)
    assert a.min() == 0.0 and a.max() == 1.0 and bool((a[1:] >= a[:-1]).all())
    assert squash(torch.tensor([-LOGIT_BOUND, 0.0, LOGIT_BOUND], dtype=torch.float64)).tolist() == pytest.approx([0, 0.5, 1])
    (slope,) = torch.autograd.grad(a.sum(), z)
    inside = z.abs() < LOGIT_BOUND - 1e-6
    assert slope[inside].min() > 0.045  # never saturates before reaching a bound
    assert slope[z.abs() > LOGIT_BOUND + 1e-6].abs().max() == 0.0


def test_replay_buffer_is_a_ring():
    buf = ReplayBuffer(5, 2, 1)
    for k in range(7):
        buf.add([k, 0.0], [0.1 * k], -k, [k + 1, 0.0])
    assert len(buf) == 5
    assert sorted(buf.states[:, 0].tolist()) == [2, 3, 4, 5, 6]
    g = torch.Generator().manual_seed(0)
    batch = buf.sample(64, g)
    assert batch["states"].shape == (64, 2) and set(batch["states"][:, 0].tolist()) <= {2, 3, 4, 5, 6}
    torch.testing.assert_close(batch["next_states"][:, 0], batch["states"][:, 0] + 1)
    other = ReplayBuffer(5, 2, 1)
    other.load_state_dict(buf.state_dict())
    np.testing.assert_array_equal(other.states, buf.states)
    assert other.position == buf.position == 2
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(6, 2, 1).load_state_dict(buf.state_dict())


def test_constructor_rejects_bad_settings():
    with pytest.raises(ValueError, match="reward"):
        LoopWeightController(reward="accuracy")
    with pytest.raises(ValueError, match="noise"):
        LoopWeightController(noise="pink")
    with pytest.raises(ValueError, match="train_every"):
        LoopWeightController(train_every=0)
    with pytest.raises(ValueError, match="gamma"):
        LoopWeightController(gamma=1.0)
    with pytest.raises(ValueError, match="reward"):
        LoopWeightController(reward="ema_improvement").load_state_dict(LoopWeightController().state_dict())


def test_agent_clocks_count_optimisation_steps_not_calls():
    """The paper's cadence (train every 30 steps, ~200 steps of exploration) is in training
    steps. With steps that hold no loop clip (never reaching the agent, here every third), a
    round is taken at the first call on or after each multiple of 30, and the noise follows
    the run's step, exactly as for an agent fed every step."""
    losses = _losses(300, seed=2)
    every = LoopWeightController(seed=4, **dict(QUICK, learning_starts=0))
    some = LoopWeightController(seed=4, **dict(QUICK, learning_starts=0))
    trained_at = []
    for k, loss in enumerate(losses):
        every.step(loss, (k + 1) / 300, steps_done=k + 1)
        if k % 3 == 0:  # a plain-clip step: the trainer does not call the agent
            continue
        rounds_before = some.rounds_done
        some.step(loss, (k + 1) / 300, steps_done=k + 1)
        d = some.diagnostics
        assert d["noise_std"] == pytest.approx(some.noise.std(k), abs=1e-15)  # the run's step k
        assert some.rounds_done == (k + 1) // QUICK["train_every"]
        if some.rounds_done > rounds_before:
            trained_at.append(k + 1)
    train_every = QUICK["train_every"]
    assert every.rounds_done == some.rounds_done == 300 // train_every
    # each due round is taken at the first call on or after its step (steps 3j + 1 are skipped)
    expected = sorted({next(s for s in range(m, 301) if (s - 1) % 3 != 0)
                       for m in range(train_every, 301, train_every)})
    assert trained_at == expected
    assert some.agent_steps == 200 and some.clock == 300
    with pytest.raises(ValueError, match="steps_done"):
        some.step(1.0, 1.0, steps_done=10)
