"""ba: the compiled kernel against ba_reference (the dense, differentiable twin) and the truth.

ba_reference itself is checked against independent geometry and dense least squares in
tests/model/test_ba.py. Here the kernel must reproduce it on every device: inference and
training settings, the gauge (poses outside [t0, t1) bit-identical), structure-only and
empty windows, rejected edges (large residuals, behind the camera, out of bounds), a failing
Cholesky, float32 and float64; and it must converge to the true geometry on its own.
"""

from __future__ import annotations

import pytest
import torch

from autoloop.bench.kernels import ba_problem, inference_graph
from autoloop.geometry import SE3
from autoloop.ops._backend import load_extension
from autoloop.ops.ba import ba, ba_reference

needs_ext = pytest.mark.skipif(load_extension() is None, reason="autoloop._C is not built")

INFERENCE = dict(iterations=2, ep=1.0, lmbda=1e-4, bounds=None, max_residual=128.0, depth_update="reset")
TRAINING = dict(iterations=1, ep=10.0, lmbda=1e-4, bounds=(-64.0, -64.0, 224.0, 184.0), max_residual=250.0,
                depth_update="clamp")
KEYS = ("poses", "patches", "intrinsics", "targets", "weights", "ii", "jj", "kk")


def _problem(device, dtype, frames=6, per_frame=10, seed=0, **kw):
    return ba_problem(inference_graph(frames, per_frame), per_frame, seed=seed, dtype=dtype, device=device, **kw)


def _both(problem, t0, t1, **kw):
    args = [problem[k] for k in KEYS]
    return ba(*args, t0, t1, **kw), ba_reference(*args, t0, t1, **kw)


def _assert_same(got, want, dtype):
    tol = dict(rtol=1e-9, atol=1e-9) if dtype == torch.float64 else dict(rtol=2e-3, atol=2e-3)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape and g.device == w.device
        torch.testing.assert_close(g, w, **tol)


@needs_ext
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("config", ["inference", "training"])
def test_kernel_matches_reference(device, dtype, config):
    kw = INFERENCE if config == "inference" else TRAINING
    problem = _problem(device, dtype, seed=1)
    before = {k: problem[k].clone() for k in KEYS}
    got, want = _both(problem, 1, 6, **kw)
    _assert_same(got, want, dtype)
    assert all(torch.equal(problem[k], before[k]) for k in KEYS)  # inputs are not updated in place
    assert not torch.equal(got[0][1:], problem["poses"][1:])  # it did move the free poses


@needs_ext
def test_kernel_matches_reference_at_inference_size(device):
    """13-frame window, 96 patches per frame, 14 976 edges, inference settings."""
    problem = ba_problem(inference_graph(13, 96), 96, seed=2, dtype=torch.float64, device=device)
    got, want = _both(problem, 1, 13, **INFERENCE)
    _assert_same(got, want, torch.float64)


@needs_ext
@pytest.mark.parametrize("t0,t1", [(2, 4), (0, 6), (3, 6)])
def test_gauge_window(device, t0, t1):
    """Poses outside [t0, t1) come back bit-identical; inside they match the reference."""
    problem = _problem(device, torch.float64, seed=3)
    got, want = _both(problem, t0, t1, **INFERENCE)
    _assert_same(got, want, torch.float64)
    outside = torch.ones(6, dtype=torch.bool)
    outside[t0:t1] = False
    assert torch.equal(got[0][outside.to(device)], problem["poses"][outside.to(device)])


@needs_ext
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("how", ["flag", "empty window"])
def test_structure_only(device, dtype, how):
    problem = _problem(device, dtype, seed=4)
    t0, t1, flag = (1, 6, True) if how == "flag" else (4, 4, False)
    got, want = _both(problem, t0, t1, structure_only=flag, **INFERENCE)
    _assert_same(got, want, dtype)
    assert torch.equal(got[0], problem["poses"])
    assert not torch.equal(got[1], problem["patches"])
    torch.testing.assert_close(got[1][:, :2], problem["patches"][:, :2], rtol=0, atol=0)  # x, y never move


@needs_ext
def test_rejected_edges(device):
    """Large residuals, points behind the camera and out-of-bounds projections are ignored alike."""
    problem = _problem(device, torch.float64, seed=5)
    problem["targets"][::7] += 300.0                 # beyond max_residual
    problem["patches"][3, 2] = -0.5                  # negative inverse depth: behind every camera
    got, want = _both(problem, 1, 6, **TRAINING)
    _assert_same(got, want, torch.float64)
    tight = dict(TRAINING, bounds=(30.0, 20.0, 120.0, 100.0))  # many projections outside
    got, want = _both(problem, 1, 6, **tight)
    _assert_same(got, want, torch.float64)


@needs_ext
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_residual_gate_is_the_euclidean_norm(device, dtype):
    """Both builds drop an edge when ‖r‖₂ >= max_residual (upstream's rule), not ‖r‖∞.

    Every fifth target moves by (100, 100) or (-95, 90): both components stay below the
    cut-off 128 while the norm (141, 131) exceeds it, so a kernel gating per component would
    keep edges the reference (tests/model/test_ba.py checks its rule) drops.
    """
    problem = _problem(device, dtype, seed=8)
    picked = torch.arange(0, problem["targets"].shape[0], 5, device=device)
    offsets = torch.tensor([[100.0, 100.0], [-95.0, 90.0]], dtype=dtype, device=device)
    problem["targets"][picked] += offsets[torch.arange(picked.shape[0], device=device) % 2]
    wide = dict(INFERENCE, bounds=(-1e4, -1e4, 1e4, 1e4))
    got, want = _both(problem, 1, 6, **wide)
    _assert_same(got, want, dtype)
    loose, _ = _both(problem, 1, 6, **dict(wide, max_residual=1e4))  # the gate did cut
    assert not torch.allclose(loose[0], got[0])


@needs_ext
def test_failed_cholesky_keeps_poses(device):
    """Negative weights make the damped system indefinite: dX = 0, depths still move."""
    problem = _problem(device, torch.float64, seed=6)
    problem["weights"] = -10.0 * problem["weights"]
    got, want = _both(problem, 1, 6, **dict(INFERENCE, iterations=1))
    _assert_same(got, want, torch.float64)
    assert torch.equal(got[0], problem["poses"])
    assert not torch.equal(got[1], problem["patches"])


@needs_ext
def test_unreferenced_patches_untouched(device):
    problem = _problem(device, torch.float64, seed=7)
    keep = problem["kk"] >= 10  # patches 0..9 lose all their edges
    for key in ("targets", "weights", "ii", "jj", "kk"):
        problem[key] = problem[key][keep]
    got, want = _both(problem, 1, 6, **INFERENCE)
    _assert_same(got, want, torch.float64)
    assert torch.equal(got[1][:10], problem["patches"][:10])


@needs_ext
def test_converges_to_truth(device):
    """Noise-free targets, two fixed poses (gauge and scale): poses and depths reach the truth."""
    problem = _problem(device, torch.float64, frames=6, per_frame=16, seed=8, pixel_noise=0.0, outliers=0.0)
    problem["poses"][:2] = problem["true_poses"][:2]
    args = [problem[k] for k in KEYS]
    poses, patches = ba(*args, 2, 6, **dict(INFERENCE, iterations=12, ep=1e-3))
    error = (SE3(poses) * SE3(problem["true_poses"]).inv()).log().abs().max()
    start = (SE3(problem["poses"]) * SE3(problem["true_poses"]).inv()).log().abs().max()
    assert error < 1e-6 < start
    torch.testing.assert_close(patches, problem["true_patches"], rtol=1e-6, atol=1e-6)


@needs_ext
def test_gradients_fall_back_to_reference(device):
    """Under autograd the differentiable reference runs, so gradients reach targets and weights."""
    problem = _problem(device, torch.float64, seed=9)
    problem["targets"].requires_grad_(True)
    problem["weights"].requires_grad_(True)
    poses, patches = ba(*[problem[k] for k in KEYS], 1, 6, **TRAINING)
    (poses.sum() + patches.sum()).backward()
    assert problem["targets"].grad.abs().sum() > 0 and problem["weights"].grad.abs().sum() > 0


@needs_ext
def test_opcheck(device):
    problem = _problem(device, torch.float32, frames=4, per_frame=6, seed=10)
    args = [problem[k] for k in KEYS]
    ba(*args, 1, 4)  # registers the fake implementation
    for bounds, rule in ((None, "reset"), ([-64.0, -64.0, 224.0, 184.0], "clamp")):
        torch.library.opcheck(torch.ops.autoloop.ba.default,
                              (*args, 1, 4, 2, 1e-4, 1.0, bounds, 128.0, rule, False))


@needs_ext
def test_kernel_rejects_bad_inputs():
    problem = _problem("cpu", torch.float32, frames=4, per_frame=6)
    args = [problem[k] for k in KEYS]
    op = torch.ops.autoloop.ba
    rest = (2, 1e-4, 1.0, None, 128.0, "reset", False)
    with pytest.raises(RuntimeError, match=r"targets must have shape \(E, 2\)"):
        op(*args[:3], args[3][:-1], *args[4:], 1, 4, *rest)
    with pytest.raises(RuntimeError, match="must have the dtype and device of poses"):
        op(args[0], args[1].double(), *args[2:], 1, 4, *rest)
    with pytest.raises(RuntimeError, match=r"free-pose window \[t0, t1\)"):
        op(*args, 1, 9, *rest)
    with pytest.raises(RuntimeError, match="depth_update must be 'clamp' or 'reset'"):
        op(*args, 1, 4, 2, 1e-4, 1.0, None, 128.0, "snap", False)
    bad = args[7].clone()
    bad[0] = 999
    with pytest.raises(RuntimeError, match="kk must index the 24 patches"):
        op(*args[:7], bad, 1, 4, *rest)
