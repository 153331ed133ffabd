"""Where a training step's time goes: per-stage breakdown and the matrix-product share.

Used by ``bench.py train-step``. One step = the full training forward over a clip
(``AutoLoopNet``), DPVO's flow loss, and the backward. Two measurements of the same step:

* **stages** (no profiler): wall and process CPU time of the encoders (``patchify.fnet`` and
  ``inet``), the correlation lookups, the update operator, the two BA calls per iteration,
  the losses and the backward; ``other_forward`` is the rest of the forward (reprojection,
  graph growth, patch extraction, loss-edge records). Timed with forward hooks / thin
  wrappers installed on this one network instance for the step and removed after.
* **matrix products vs the rest** (``torch.profiler``, one more step): self CPU time of the
  matrix-product and convolution kernels (``aten::mm``, ``addmm``, ``bmm``, ``baddbmm``,
  ``mkldnn_convolution``, ``convolution_backward``, ...) against everything else. The
  target (issue 8 §7) is ``rest <= 0.5 × products``. The profiler adds a few µs per op to
  "the rest", so the ratio it gives is an upper bound.

Both use process CPU time next to wall time: on a loaded machine wall time mostly measures
the other jobs. The matrix-product rate (fp32 ``torch.mm`` on 2048² matrices, and bf16) is
measured in the same run by the caller.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Callable

import torch

__all__ = ["StageClock", "module_timers", "network_timers", "step_breakdown", "matmul_share", "PRODUCT_OPS", "mm_rate", "mm_rates", "higher_rate"]

#: Leaf ATen ops counted as matrix products / convolutions (self time, no double counting).
PRODUCT_OPS = frozenset({
    "aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addbmm", "aten::addmv", "aten::mv",
    "aten::dot", "aten::mkldnn_convolution", "aten::convolution_backward", "aten::_slow_conv2d_forward",
    "aten::_slow_conv2d_backward", "aten::mkldnn_linear", "aten::_mkldnn_convolution_backward",
    "aten::thnn_conv2d", "aten::_convolution_mode",
})

STAGES = ("encoders", "correlation", "update", "ba", "losses", "backward")


class StageClock:
    """Accumulates wall and process CPU seconds per named stage (re-entrant per stage).

    ``enabled = False`` makes every start/stop a no-op (untimed warm-up work).
    """

    def __init__(self, stages=STAGES):
        self.wall = dict.fromkeys(stages, 0.0)
        self.cpu = dict.fromkeys(stages, 0.0)
        self._open: dict = {}
        self.enabled = True

    def start(self, name: str) -> None:
        if self.enabled:
            self._open[name] = (time.perf_counter(), time.process_time())

    def stop(self, name: str) -> None:
        if name in self._open:
            wall, cpu = self._open.pop(name)
            self.wall[name] += time.perf_counter() - wall
            self.cpu[name] += time.process_time() - cpu

    @contextmanager
    def stage(self, name: str):
        self.start(name)
        try:
            yield
        finally:
            self.stop(name)

    def timed(self, name: str, fn: Callable) -> Callable:
        """``fn`` wrapped so every call counts towards ``name``."""
        def wrapper(*args, **kwargs):
            with self.stage(name):
                return fn(*args, **kwargs)
        return wrapper


@contextmanager
def module_timers(clock: StageClock, modules):
    """Count every forward of each ``(module, stage name)`` towards that stage, for the duration."""
    handles = []
    for module, name in modules:
        handles.append(module.register_forward_pre_hook(lambda m, a, name=name: clock.start(name)))
        handles.append(module.register_forward_hook(lambda m, a, out, name=name: clock.stop(name)))
    try:
        yield
    finally:
        for handle in handles:
            handle.remove()


def network_timers(net):
    """The ``(module, stage)`` pairs of a DPVO network: both encoders and the update operator."""
    return ((net.patchify.fnet, "encoders"), (net.patchify.inet, "encoders"), (net.update, "update"))


@contextmanager
def _instrumented(net, clock: StageClock):
    """Install the stage timers on ``net`` (this instance only) for the duration."""
    original_ba = net.ba_step
    original_init = net.init_state  # bound method; the instance attribute below shadows it

    def init_state(*args, **kwargs):
        state = original_init(*args, **kwargs)
        state.corr_fn = _TimedCall(state.corr_fn, clock.timed("correlation", state.corr_fn))
        return state

    net.ba_step = _TimedCall(original_ba, clock.timed("ba", original_ba))
    net.init_state = init_state
    try:
        with module_timers(clock, network_timers(net)):
            yield
    finally:
        net.ba_step = original_ba
        del net.init_state


class _TimedCall:
    """Callable proxy: calls go through the timer, attributes to the wrapped object."""

    def __init__(self, target, call):
        self._target, self._call = target, call

    def __call__(self, *args, **kwargs):
        return self._call(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._target, name)


def _one_step(net, clip: dict, options: dict, seed: int, loss_fn: Callable, clock: StageClock | None = None):
    generator = torch.Generator(device=clip["images"].device).manual_seed(seed)
    net.zero_grad(set_to_none=True)
    outputs = net(**clip, generator=generator, **options)
    if clock is None:
        loss = loss_fn(outputs)
        loss.backward()
        return loss
    with clock.stage("losses"):
        loss = loss_fn(outputs)
    with clock.stage("backward"):
        loss.backward()
    return loss


def step_breakdown(net, clip: dict, options: dict, seed: int, loss_fn: Callable, warmup: int = 1) -> dict:
    """Time one step by stage (after ``warmup`` untimed steps); seconds, wall and CPU."""
    for _ in range(warmup):
        _one_step(net, clip, options, seed, loss_fn)
    clock = StageClock()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    with _instrumented(net, clock):
        loss = _one_step(net, clip, options, seed, loss_fn, clock)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    forward_wall = wall - clock.wall["losses"] - clock.wall["backward"]
    forward_cpu = cpu - clock.cpu["losses"] - clock.cpu["backward"]
    inner = ("encoders", "correlation", "update", "ba")
    return {
        "loss": float(loss.detach()),
        "step_wall_s": wall,
        "step_cpu_s": cpu,
        "stages_wall_s": {**clock.wall, "other_forward": forward_wall - sum(clock.wall[k] for k in inner)},
        "stages_cpu_s": {**clock.cpu, "other_forward": forward_cpu - sum(clock.cpu[k] for k in inner)},
        "note": "cpu = process CPU seconds (all threads); the update stage covers the operator's forward only, "
                "the backward of every stage is in 'backward'",
    }


def matmul_share(net, clip: dict, options: dict, seed: int, loss_fn: Callable) -> dict:
    """One profiled step: self CPU time in matrix products / convolutions vs the rest."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        _one_step(net, clip, options, seed, loss_fn)
    products = rest = 0.0
    top_rest = []
    for event in prof.key_averages():
        seconds = event.self_cpu_time_total / 1e6
        if event.key in PRODUCT_OPS:
            products += seconds
        else:
            rest += seconds
            top_rest.append((seconds, event.key, event.count))
    top_rest.sort(reverse=True)
    return {
        "products_and_convolutions_cpu_s": products,
        "rest_cpu_s": rest,
        "rest_over_products": rest / products if products else float("inf"),
        "target_rest_over_products": 0.5,
        "meets_target": bool(products and rest <= 0.5 * products),
        "largest_rest_ops": [{"op": key, "cpu_s": round(s, 4), "calls": n} for s, key, n in top_rest[:12]],
        "how": "torch.profiler self CPU time, one step; the profiler's own per-op cost lands in 'rest'",
    }


def mm_rate(dtype=torch.float32, size: int = 2048, repeats: int = 5, budget_s: float = 1.0) -> dict:
    """FLOP/s of ``torch.mm`` on size² matrices in ``dtype``: median over repeats, wall and CPU.

    A dtype the CPU only emulates (bf16 without AMX runs at ~1 GFLOP/s) would take minutes at
    2048², so the size halves (to 256 at least) until one product is estimated under
    ``budget_s``; the size used is reported.
    """
    g = torch.Generator().manual_seed(0)
    probe = torch.randn(256, 256, generator=g).to(dtype)
    torch.mm(probe, probe)
    probe_s = float("inf")
    for _ in range(3):  # the best of three, so one hiccup of a busy machine does not shrink it
        start = time.perf_counter()
        torch.mm(probe, probe)
        probe_s = min(probe_s, time.perf_counter() - start)
    while size > 256 and probe_s * (size / 256) ** 3 > budget_s:
        size //= 2
    a = torch.randn(size, size, generator=g).to(dtype)
    b = torch.randn(size, size, generator=g).to(dtype)
    torch.mm(a, b)
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        torch.mm(a, b)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    walls.sort(), cpus.sort()
    flops = 2.0 * size**3
    return {"dtype": str(dtype).replace("torch.", ""), "size": size,
            "gflops_wall": flops / walls[len(walls) // 2] / 1e9,
            "gflops_per_cpu_second": flops / cpus[len(cpus) // 2] / 1e9}


def mm_rates(compute_dtype: torch.dtype | None = None) -> list[dict]:
    """:func:`mm_rate` in float32, then in ``compute_dtype`` when a run computes in another one."""
    dtypes = [torch.float32] + ([compute_dtype] if compute_dtype not in (None, torch.float32) else [])
    return [mm_rate(d) for d in dtypes]


def higher_rate(before: list[dict], after: list[dict], dtype: torch.dtype = torch.float32) -> float:
    """FLOP per CPU second of ``dtype``: the higher of two :func:`mm_rates` measurements.

    The first products of a process run measurably slower, so the rate before a run alone
    would flatter whatever is compared with it.
    """
    name = str(dtype).replace("torch.", "")
    return 1e9 * max(r["gflops_per_cpu_second"] for r in before + after if r["dtype"] == name)
