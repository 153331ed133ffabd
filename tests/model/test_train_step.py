"""A CPU training step end to end: with and without the extension, and the train-step bench.

The step itself is ``train_step_helper.training_step``: run here (with the extension) and in a
subprocess with ``AUTOLOOP_DISABLE_EXT=1`` (the switch is read once per process). Both use the
same seeds and weights. In float64 the kernels and their references compute the same function,
so every output and the gradient of EVERY parameter (biases included) must agree to ~1e-9; in
float32 rounding, amplified by the recurrent BA over the iterations, allows more.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from autoloop.testing import load_module
import torch

REPO = Path(__file__).resolve().parents[2]
HELPER = Path(__file__).with_name("train_step_helper.py")
DTYPES = ("float64", "float32")


def _helper():
    return load_module(HELPER, "train_step_helper")


@pytest.fixture(scope="module")
def both_paths(tmp_path_factory):
    """The step's results with the extension (this process) and without (a subprocess)."""
    from autoloop.ops._backend import backend_info

    if not backend_info()["extension_loaded"]:
        pytest.skip("autoloop._C is not built: nothing to compare the reference ops with")
    from autoloop.data.synthetic import SyntheticConfig, generate

    tmp = tmp_path_factory.mktemp("train_step")
    # one rendered clip read by both processes
    sequence = generate(tmp / "data", SyntheticConfig(frames=6, width=96, height=64, seed=5))[0]
    helper = _helper()
    for dtype in DTYPES:
        helper.training_step(sequence, tmp / f"here_{dtype}.pt", getattr(torch, dtype))
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               AUTOLOOP_DISABLE_EXT="1")
    done = subprocess.run([sys.executable, str(HELPER), str(sequence), str(tmp / "ref"), ",".join(DTYPES)],
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    load = lambda name: torch.load(tmp / name, weights_only=True)  # noqa: E731
    return {dtype: (load(f"here_{dtype}.pt"), load(f"ref_{dtype}.pt")) for dtype in DTYPES}


@pytest.mark.parametrize("dtype,tol,grad_rel,grad_abs", [
    # float64, measured here: loss 7e-15, coords 9e-14, poses 9e-15; gradients 2e-13 relative,
    # and 9e-18 of the whole gradient's norm on the 12 biases whose true gradient is 0
    ("float64", 1e-11, 1e-10, 1e-14),
    # float32: rounding amplified by the recurrent BA; measured coords 2e-5, poses 1.4e-6,
    # gradients 6.4e-5 relative, 3.5e-9 of the gradient norm on the zero-gradient biases
    ("float32", 1e-4, 1e-3, 1e-6),
])
def test_step_with_and_without_extension_agree(both_paths, dtype, tol, grad_rel, grad_abs):
    with_ext, without = both_paths[dtype]
    assert with_ext["extension_loaded"] and not without["extension_loaded"]
    assert torch.isfinite(with_ext["loss"])
    torch.testing.assert_close(with_ext["loss"], without["loss"], rtol=0, atol=tol)
    assert len(with_ext["coords"]) == len(without["coords"]) == 6
    for a, b in zip(with_ext["edges"], without["edges"]):
        assert torch.equal(a, b)  # the same random graph (same generator draws)
    for a, b in zip(with_ext["coords"], without["coords"]):
        torch.testing.assert_close(a, b, rtol=0, atol=tol)
    for a, b in zip(with_ext["poses"], without["poses"]):
        torch.testing.assert_close(a, b, rtol=0, atol=tol)
    grads, refs = with_ext["grads"], without["grads"]
    assert set(grads) == set(refs) and len(grads) == 94
    # every parameter, biases included. Some biases have an exactly-zero true gradient (a bias
    # before an instance norm): there both sides must be ~0 on the scale of the whole gradient
    scale = float(torch.sqrt(sum(r.double().pow(2).sum() for r in refs.values())))
    assert scale > 0
    for key, grad in grads.items():
        ref = refs[key]
        assert grad is not None and ref is not None, key
        err = float((grad - ref).double().norm())
        assert err <= grad_rel * float(ref.double().norm()) + grad_abs * scale, (key, err, float(ref.norm()))


# ------------------------------------------------------------------ the train-step bench
def _conv_flops(cin, cout, k, h_out, w_out):
    return 2 * cin * cout * k * k * h_out * w_out


def encoder_forward_flops(frames, H, W):
    """FLOPs of DPVO's two BasicEncoder4 (fact sheet §a1), from the layer table."""
    h2, w2, h4, w4 = H // 2, W // 2, H // 4, W // 4
    body = (_conv_flops(3, 32, 7, h2, w2)                       # conv1
            + 4 * _conv_flops(32, 32, 3, h2, w2)                 # layer1: two blocks, two convs each
            + _conv_flops(32, 64, 3, h4, w4) + _conv_flops(64, 64, 3, h4, w4)  # layer2.0
            + _conv_flops(32, 64, 1, h4, w4)                     # layer2.0 shortcut
            + 2 * _conv_flops(64, 64, 3, h4, w4))                # layer2.1
    fnet = body + _conv_flops(64, 128, 1, h4, w4)
    inet = body + _conv_flops(64, 384, 1, h4, w4)
    return frames * (fnet + inet), frames * 2 * _conv_flops(3, 32, 7, h2, w2)


def test_encoder_flops_match_the_layer_table():
    from autoloop.bench.train_step import encoder_flops

    forward, backward = encoder_flops(3, 32, 48)
    expected, first_convs = encoder_forward_flops(3, 32, 48)
    assert forward == expected
    # backward: input and weight gradients of every conv, except no input gradient for conv1
    assert backward == 2 * expected - first_convs


def test_growth_schedule_is_dpvos():
    from autoloop.bench.train_step import growth_schedule

    assert growth_schedule(15, 18) == [8] * 8 + list(range(9, 16)) + [15] * 3
    assert growth_schedule(10, 12) == [8] * 8 + [9, 10, 10, 10]


def test_mm_rate_shrinks_its_size_to_the_time_budget():
    from autoloop.bench.step_profile import mm_rate

    assert mm_rate(torch.float32, size=512, repeats=1)["size"] == 512
    # a budget no 512² product meets: the size halves down to the 256² floor
    shrunk = mm_rate(torch.float32, size=512, repeats=1, budget_s=1e-9)
    assert shrunk["size"] == 256 and shrunk["gflops_per_cpu_second"] > 0


def test_higher_rate_takes_the_better_measurement_of_the_asked_dtype():
    from autoloop.bench.step_profile import higher_rate

    before = [{"dtype": "float32", "gflops_per_cpu_second": 30.0}, {"dtype": "bfloat16", "gflops_per_cpu_second": 90.0}]
    after = [{"dtype": "float32", "gflops_per_cpu_second": 34.0}, {"dtype": "bfloat16", "gflops_per_cpu_second": 80.0}]
    assert higher_rate(before, after) == 34e9
    assert higher_rate(before, after, torch.bfloat16) == 90e9


def test_bench_runs_at_a_tiny_configuration():
    from autoloop.bench import train_step

    parser = argparse.ArgumentParser()
    train_step.add_arguments(parser)
    args = parser.parse_args(["--frames", "4", "--height", "32", "--width", "48", "--patches", "4",
                              "--iterations", "3", "--warmup", "0", "--skip-full", "--skip-mid"])
    result = train_step.run(args)
    small = result["small"]
    # the stage breakdown covers the step: every stage ran, and the stages add up to the step
    breakdown = small["breakdown"]
    for clock in ("stages_wall_s", "stages_cpu_s"):
        stages = breakdown[clock]
        assert all(stages[k] > 0 for k in ("encoders", "correlation", "update", "ba", "losses", "backward")), stages
        total = breakdown["step_wall_s" if clock == "stages_wall_s" else "step_cpu_s"]
        assert abs(sum(stages.values()) - total) <= 1e-6 * max(total, 1.0)
    share = small["products_vs_rest"]
    assert share["products_and_convolutions_cpu_s"] > 0 and share["rest_cpu_s"] > 0
    assert share["rest_over_products"] == share["rest_cpu_s"] / share["products_and_convolutions_cpu_s"]
    # fp32 run: only the fp32 rate is measured (an emulated bf16 product at 2048² takes minutes)
    assert [r["dtype"] for r in result["mm_rate_before"]] == ["float32"]
    assert result["mm_rate_before"][0]["gflops_wall"] > 0
    best_rate = max(r[0]["gflops_per_cpu_second"] for r in (result["mm_rate_before"], result["mm_rate_after"]))
    counted = small["flops_clip"]["forward"] + small["flops_clip"]["backward"]
    assert share["flop_floor_cpu_s"] == pytest.approx(counted / (best_rate * 1e9))
    assert small["wall_time_s"] > 0 and small["peak_rss_mb"] >= small["peak_rss_before_first_step_mb"] > 0
    clip = small["flops_clip"]
    assert clip["encoder_forward"] == encoder_forward_flops(4, 32, 48)[0]
    # the clip's forward holds the encoders plus 3 update/BA iterations; backward costs more
    assert clip["forward"] > clip["encoder_forward"] and clip["backward"] > clip["forward"]
    per = small["flops_per_iteration"]
    assert per["forward"] == pytest.approx(clip["forward"] / 3)
    assert per["total"] == pytest.approx((clip["forward"] + clip["backward"]) / 3)
    assert "full" not in result
