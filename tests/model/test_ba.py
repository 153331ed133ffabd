"""Bundle adjustment (``autoloop.ops.ba``) on synthetic problems with a known answer.

The reference geometry here is independent of the code under test: 4×4 matrices built from
quaternions with SciPy (NumPy for targets) or by hand (torch, for autograd Jacobians), and
perturbations through ``torch.linalg.matrix_exp`` of the se(3) hat matrix.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from autoloop.geometry import SE3
from autoloop.ops.ba import ba, ba_reference
from autoloop.testing import assert_pose_close

FX, FY, CX, CY = 40.0, 40.0, 16.0, 12.0


# ------------------------------------------------------------------ independent geometry
def pose_matrices(data: np.ndarray) -> np.ndarray:
    """(N, 7) [t, q_xyzw] -> (N, 4, 4) with SciPy."""
    mats = np.tile(np.eye(4), (len(data), 1, 1))
    mats[:, :3, :3] = Rotation.from_quat(data[:, 3:]).as_matrix()
    mats[:, :3, 3] = data[:, :3]
    return mats


def project_numpy(poses: np.ndarray, centres: np.ndarray, inv_depth: np.ndarray, ii, jj, kk) -> np.ndarray:
    """Pixel (x, y) of patch ``kk``'s centre (frame ``ii``) seen in frame ``jj`` -> (E, 2)."""
    mats = pose_matrices(poses)
    out = []
    for i, j, k in zip(ii, jj, kk):
        ray = np.array([(centres[k, 0] - CX) / FX, (centres[k, 1] - CY) / FY, 1.0])
        world = np.linalg.inv(mats[i]) @ np.append(ray / inv_depth[k], 1.0)
        cam = mats[j] @ world
        out.append([FX * cam[0] / cam[2] + CX, FY * cam[1] / cam[2] + CY])
    return np.array(out)


def quat_to_matrix_torch(q: torch.Tensor) -> torch.Tensor:
    x, y, z, w = q.unbind(-1)
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def se3_hat(xi: torch.Tensor) -> torch.Tensor:
    """(..., 6) [tau, phi] -> (..., 4, 4) element of se(3)."""
    tau, phi = xi[..., :3], xi[..., 3:]
    zero = torch.zeros_like(phi[..., 0])
    skew = torch.stack([
        torch.stack([zero, -phi[..., 2], phi[..., 1]], -1),
        torch.stack([phi[..., 2], zero, -phi[..., 0]], -1),
        torch.stack([-phi[..., 1], phi[..., 0], zero], -1),
    ], -2)
    top = torch.cat([skew, tau[..., None]], -1)
    return torch.cat([top, torch.zeros_like(top[..., :1, :])], -2)


def project_torch(mats, centres, inv_depth, ii, jj, kk):
    """Differentiable twin of :func:`project_numpy`; ``mats`` (N, 4, 4)."""
    ray = torch.stack([(centres[kk, 0] - CX) / FX, (centres[kk, 1] - CY) / FY,
                       torch.ones_like(centres[kk, 0])], -1)
    point_i = torch.cat([ray / inv_depth[kk, None], torch.ones_like(ray[:, :1])], -1)
    cam = (mats[jj] @ torch.linalg.inv(mats[ii]) @ point_i[..., None])[..., 0]
    return torch.stack([FX * cam[:, 0] / cam[:, 2] + CX, FY * cam[:, 1] / cam[:, 2] + CY], -1)


# ------------------------------------------------------------------ synthetic problems
def make_problem(frames=5, per_frame=12, seed=0, dtype=torch.float64):
    """True poses and inverse depths; every patch seen in every frame (self-edges included)."""
    rng = np.random.default_rng(seed)
    rotvec = rng.normal(scale=0.05, size=(frames, 3))
    trans = rng.normal(scale=0.15, size=(frames, 3))
    rotvec[0], trans[0] = 0, 0
    poses = np.concatenate([trans, Rotation.from_rotvec(rotvec).as_quat()], axis=1)
    M = frames * per_frame
    centres = np.stack([rng.uniform(4, 2 * CX - 4, M), rng.uniform(4, 2 * CY - 4, M)], axis=1)
    inv_depth = rng.uniform(0.3, 1.0, M)
    index = np.repeat(np.arange(frames), per_frame)
    kk = np.repeat(np.arange(M), frames)
    jj = np.tile(np.arange(frames), M)
    ii = index[kk]
    targets = project_numpy(poses, centres, inv_depth, ii, jj, kk)
    offsets = np.arange(-1, 2)
    patches = np.zeros((M, 3, 3, 3))
    patches[:, 0] = centres[:, 0, None, None] + offsets[None, None, :]
    patches[:, 1] = centres[:, 1, None, None] + offsets[None, :, None]
    patches[:, 2] = inv_depth[:, None, None]
    t = lambda a, dt=dtype: torch.as_tensor(a, dtype=dt)  # noqa: E731
    return dict(
        poses=t(poses), patches=t(patches), intrinsics=t(np.tile([FX, FY, CX, CY], (frames, 1))),
        targets=t(targets), weights=torch.ones(len(ii), 2, dtype=dtype),
        ii=t(ii, torch.int64), jj=t(jj, torch.int64), kk=t(kk, torch.int64),
        centres=centres, inv_depth=inv_depth, rng=rng,
    )


def perturb(problem, fixed: int, pose_noise=0.02, depth_noise=0.15):
    """Noisy start: poses >= ``fixed`` and every inverse depth perturbed."""
    rng = problem["rng"]
    dtype = problem["poses"].dtype
    noise = torch.as_tensor(rng.normal(scale=pose_noise, size=(len(problem["poses"]), 6)), dtype=dtype)
    noise[:fixed] = 0
    poses = (SE3.exp(noise) * SE3(problem["poses"])).data
    poses[:fixed] = problem["poses"][:fixed]
    patches = problem["patches"].clone()
    scale = torch.as_tensor(1 + rng.uniform(-depth_noise, depth_noise, len(patches)), dtype=dtype)
    patches[:, 2] *= scale[:, None, None]
    return poses, patches


def run(problem, poses, patches, t0, t1, **kw):
    p = problem
    return ba_reference(poses, patches, p["intrinsics"], p["targets"], p["weights"], p["ii"], p["jj"], p["kk"],
                        t0, t1, **kw)


# ------------------------------------------------------------------ convergence and gauge
def test_converges_to_truth_with_gauge_fixed():
    # poses 0 and 1 at the truth fix rotation, translation and the monocular scale
    problem = make_problem()
    poses, patches = perturb(problem, fixed=2)
    poses, patches = run(problem, poses, patches, 2, 5, iterations=8, ep=1e-3)
    assert_pose_close(SE3(poses), SE3(problem["poses"]), atol=1e-8)
    torch.testing.assert_close(patches[:, 2], problem["patches"][:, 2], atol=1e-8, rtol=0)
    torch.testing.assert_close(patches[:, :2], problem["patches"][:, :2], atol=0, rtol=0)


def test_converges_up_to_scale_with_one_fixed_pose():
    # only pose 0 fixed: the solution is the truth up to one global scale s
    # (translations × s, inverse depths ÷ s), and the targets are met exactly
    problem = make_problem(seed=1)
    poses, patches = perturb(problem, fixed=1, pose_noise=0.01, depth_noise=0.1)
    poses, patches = run(problem, poses, patches, 1, 5, iterations=12, ep=1e-3)
    true_t, est_t = problem["poses"][1:, :3], poses[1:, :3]
    s = float((true_t * est_t).sum() / (est_t * est_t).sum())
    assert 0.5 < s < 2.0
    scaled = torch.cat([poses[:, :3] * s, poses[:, 3:]], dim=1)
    assert_pose_close(SE3(scaled), SE3(problem["poses"]), atol=1e-6)
    torch.testing.assert_close(patches[:, 2] / s, problem["patches"][:, 2], atol=1e-6, rtol=0)
    reproj = project_numpy(poses.numpy(), problem["centres"], patches[:, 2, 1, 1].numpy(),
                           problem["ii"].numpy(), problem["jj"].numpy(), problem["kk"].numpy())
    np.testing.assert_allclose(reproj, problem["targets"].numpy(), atol=1e-6)


def test_poses_outside_window_stay_bit_identical():
    problem = make_problem(frames=6, seed=2)
    poses, patches = perturb(problem, fixed=2)
    poses[4:] = problem["poses"][4:]  # the fixed poses outside the window are right
    out, _ = run(problem, poses, patches, 2, 4, iterations=3)
    assert torch.equal(out[:2], poses[:2]) and torch.equal(out[4:], poses[4:])
    assert not torch.equal(out[2:4], poses[2:4])
    # and the free poses improved
    before = (SE3(poses[2:4]).inv() * SE3(problem["poses"][2:4])).log().norm(dim=-1)
    after = (SE3(out[2:4]).inv() * SE3(problem["poses"][2:4])).log().norm(dim=-1)
    assert bool((after < before).all())


@pytest.mark.parametrize("mode", ["flag", "empty_window"])
def test_structure_only_moves_only_depths(mode):
    problem = make_problem(seed=3)
    _, patches = perturb(problem, fixed=5, depth_noise=0.3)
    poses = problem["poses"].clone()
    t0, t1, flag = (1, 5, True) if mode == "flag" else (3, 3, False)
    out_poses, out_patches = run(problem, poses, patches, t0, t1, iterations=8, structure_only=flag)
    assert torch.equal(out_poses, poses)
    torch.testing.assert_close(out_patches[:, 2], problem["patches"][:, 2], atol=1e-8, rtol=0)


def test_unseen_patches_untouched():
    problem = make_problem(seed=4)
    poses, patches = perturb(problem, fixed=1)
    _, out = run(_subset(problem, problem["kk"] < 40), poses, patches, 1, 5, iterations=2)  # 40.. unseen
    assert torch.equal(out[40:], patches[40:])
    assert not torch.equal(out[:40], patches[:40])


# ------------------------------------------------------------------ one step vs a dense solve
def dense_step(problem, poses, patches, t0, t1, ep, lmbda):
    """One damped Gauss–Newton step from the full Jacobian (autograd of independent geometry)."""
    p = problem
    mats0 = torch.as_tensor(pose_matrices(poses.numpy()), dtype=poses.dtype)
    centres = patches[:, :2, 1, 1]
    depth0 = patches[:, 2, 1, 1]
    n = t1 - t0
    sqrt_w = p["weights"].sqrt().reshape(-1)

    def weighted_projection(xi, dz):
        perturbed = torch.linalg.matrix_exp(se3_hat(xi)) @ mats0[t0:t1]
        mats = torch.cat([mats0[:t0], perturbed, mats0[t1:]])
        return sqrt_w * project_torch(mats, centres, depth0 + dz, p["ii"], p["jj"], p["kk"]).reshape(-1)

    xi0 = torch.zeros(n, 6, dtype=poses.dtype)
    dz0 = torch.zeros(len(depth0), dtype=poses.dtype)
    jac_x, jac_z = torch.autograd.functional.jacobian(weighted_projection, (xi0, dz0))
    J = torch.cat([jac_x.reshape(len(sqrt_w), -1), jac_z], dim=1)
    r = sqrt_w * (p["targets"].reshape(-1) - weighted_projection(xi0, dz0) / sqrt_w)
    H, g = J.T @ J, J.T @ r
    k = 6 * n
    B, E, C = H[:k, :k], H[:k, k:], H[k:, k:]
    assert torch.allclose(C, torch.diag(C.diagonal()))  # each residual sees one depth
    schur_diag = (B - E @ torch.linalg.inv(C + lmbda * torch.eye(len(C), dtype=C.dtype)) @ E.T).diagonal()
    H_damped = H.clone()
    H_damped[:k, :k] += torch.diag(ep + 1e-4 * schur_diag)
    H_damped[k:, k:] += lmbda * torch.eye(len(C), dtype=C.dtype)
    step = torch.linalg.solve(H_damped, g)
    return step[:k].reshape(n, 6), step[k:]


@pytest.mark.parametrize("ep", [1e-3, 1.0, 10.0])
def test_one_step_matches_dense_least_squares(ep):
    problem = make_problem(frames=4, per_frame=5, seed=5)
    rng = problem["rng"]
    problem["weights"] = torch.as_tensor(rng.uniform(0.1, 1.0, problem["weights"].shape))
    problem["targets"] = problem["targets"] + torch.as_tensor(rng.normal(scale=0.5, size=problem["targets"].shape))
    poses, patches = perturb(problem, fixed=1)
    dx, dz = dense_step(problem, poses, patches, 1, 4, ep, 1e-4)
    out_poses, out_patches = run(problem, poses, patches, 1, 4, iterations=1, ep=ep, lmbda=1e-4,
                                 depth_update="clamp")
    expected = (SE3.exp(dx) * SE3(poses[1:4])).data
    assert_pose_close(SE3(out_poses[1:4]), SE3(expected), atol=1e-9)
    torch.testing.assert_close(out_patches[:, 2, 1, 1] - patches[:, 2, 1, 1], dz, atol=1e-9, rtol=0)


# ------------------------------------------------------------------ validity rules, depth bounds
def _subset(problem, keep):
    edge_keys = ("targets", "weights", "ii", "jj", "kk")
    return {k: (v[keep] if k in edge_keys else v) for k, v in problem.items()}


def test_large_residual_edges_are_ignored():
    problem = make_problem(frames=4, per_frame=6, seed=6)
    poses, patches = perturb(problem, fixed=1)
    base = run(problem, poses, patches, 1, 4, iterations=1)
    # two extra edges (patch 0 of frame 0 seen in frame 1) whose targets are more than
    # max_residual away in one component only
    extra = dict(problem)
    far = torch.tensor([[0], [0]])[:, 0]
    extra["ii"] = torch.cat([problem["ii"], far])
    extra["jj"] = torch.cat([problem["jj"], far + 1])
    extra["kk"] = torch.cat([problem["kk"], far])
    proj = torch.as_tensor(project_numpy(poses.numpy(), problem["centres"], patches[:, 2, 1, 1].numpy(), [0], [1], [0]))
    bad = torch.cat([proj + torch.tensor([[130.0, 0.0]]), proj + torch.tensor([[0.0, -130.0]])])
    extra["targets"] = torch.cat([problem["targets"], bad])
    extra["weights"] = torch.cat([problem["weights"], torch.ones(2, 2, dtype=torch.float64)])
    got = run(extra, poses, patches, 1, 4, iterations=1, max_residual=128.0)
    torch.testing.assert_close(got[0], base[0], atol=1e-12, rtol=0)
    torch.testing.assert_close(got[1], base[1], atol=1e-12, rtol=0)
    # with a larger cut-off the same edges do count
    loose = run(extra, poses, patches, 1, 4, iterations=1, max_residual=200.0)
    assert not torch.allclose(loose[0], base[0])
    # the cut-off is on the Euclidean norm ‖r‖₂ (upstream's rule), not per component:
    # (100, 100) has both components below 128 but norm 141.4, so it is dropped at 128 ...
    extra["targets"][-2:] = proj + torch.tensor([[100.0, 100.0], [-100.0, 100.0]])
    diagonal = run(extra, poses, patches, 1, 4, iterations=1, max_residual=128.0)
    torch.testing.assert_close(diagonal[0], base[0], atol=1e-12, rtol=0)
    torch.testing.assert_close(diagonal[1], base[1], atol=1e-12, rtol=0)
    # ... and kept at 142 (just above its norm)
    above = run(extra, poses, patches, 1, 4, iterations=1, max_residual=142.0)
    uncut = run(extra, poses, patches, 1, 4, iterations=1, max_residual=1e9)
    torch.testing.assert_close(above[0], uncut[0], atol=1e-12, rtol=0)
    assert not torch.allclose(above[0], base[0])
    # (90, 80): norm 120.4 < 128, kept
    extra["targets"][-2:] = proj + torch.tensor([[90.0, 80.0], [-90.0, -80.0]])
    kept = run(extra, poses, patches, 1, 4, iterations=1, max_residual=128.0)
    uncut = run(extra, poses, patches, 1, 4, iterations=1, max_residual=1e9)
    torch.testing.assert_close(kept[0], uncut[0], atol=1e-12, rtol=0)
    assert not torch.allclose(kept[0], base[0])


def test_out_of_bounds_projection_is_ignored():
    problem = make_problem(frames=3, per_frame=6, seed=7)
    poses, patches = perturb(problem, fixed=1)
    box = (-1e3, -1e3, CX, 1e3)  # excludes every projected centre right of x = CX
    proj = project_numpy(poses.numpy(), problem["centres"], patches[:, 2, 1, 1].numpy(),
                         problem["ii"].numpy(), problem["jj"].numpy(), problem["kk"].numpy())
    inside = torch.as_tensor(proj[:, 0] < CX)
    assert 0 < int(inside.sum()) < len(inside)
    boxed = run(problem, poses, patches, 1, 3, iterations=1, bounds=box)
    reduced = run(_subset(problem, inside), poses, patches, 1, 3, iterations=1, bounds=(-1e3, -1e3, 1e3, 1e3))
    torch.testing.assert_close(boxed[0], reduced[0], atol=1e-10, rtol=0)
    torch.testing.assert_close(boxed[1], reduced[1], atol=1e-10, rtol=0)


def test_points_behind_the_camera_are_ignored():
    problem = make_problem(frames=3, per_frame=6, seed=10)
    poses, patches = perturb(problem, fixed=1)
    # frame 2 turned half a turn about y: everything lies behind it
    flipped = poses.clone()
    flipped[2] = (SE3.exp(torch.tensor([0, 0, 0, 0, np.pi, 0], dtype=torch.float64)) * SE3(poses[2])).data
    wide = dict(bounds=(-1e6, -1e6, 1e6, 1e6), max_residual=1e9)
    got = run(problem, flipped, patches, 1, 2, iterations=1, **wide)
    ref = run(_subset(problem, problem["jj"] != 2), flipped, patches, 1, 2, iterations=1, **wide)
    # edges from frame 2's patches into frames 0/1 are also behind -> removed in both
    torch.testing.assert_close(got[0], ref[0], atol=1e-10, rtol=0)


def single_depth_problem(target_x: float, d0: float):
    """Frame 0 at identity, frame 1 shifted along x; one patch; only its depth is free."""
    poses = torch.tensor([[0.0, 0, 0, 0, 0, 0, 1], [-0.5, 0, 0, 0, 0, 0, 1]], dtype=torch.float64)
    patch = torch.zeros(1, 3, 3, 3, dtype=torch.float64)
    patch[0, 0] = CX + torch.arange(-1, 2.0)[None, :]
    patch[0, 1] = CY + torch.arange(-1, 2.0)[:, None]
    patch[0, 2] = d0
    intr = torch.tensor([[FX, FY, CX, CY]] * 2, dtype=torch.float64)
    idx = lambda v: torch.tensor([v])  # noqa: E731
    targets = torch.tensor([[target_x, CY]], dtype=torch.float64)
    return poses, patch, intr, targets, torch.ones(1, 2, dtype=torch.float64), idx(0), idx(1), idx(0)


@pytest.mark.parametrize("rule,target_x,d0,expected", [
    # x = CX − 0.5·FX·d in frame 1 (a pure x shift): one Gauss–Newton step is exact in d
    ("clamp", CX - 0.5 * FX * 12.0, 1.0, 10.0),      # d = 12 -> clamped to 10
    ("clamp", CX - 0.5 * FX * 0.5, 1.0, 0.5),        # within the bounds: the exact answer
    ("reset", CX - 0.5 * FX * 25.0, 1.0, 1.0),       # d = 25 > 20 -> reset to 1
    ("reset", CX - 0.5 * FX * 12.0, 1.0, 12.0),      # not clamped at 10 in inference mode
])
def test_depth_update_rules(rule, target_x, d0, expected):
    args = single_depth_problem(target_x, d0)
    _, patches = ba_reference(*args, 0, 0, iterations=1, lmbda=1e-12, depth_update=rule,
                              bounds=(-1e4, -1e4, 1e4, 1e4), max_residual=1e4)
    torch.testing.assert_close(patches[0, 2], torch.full((3, 3), expected, dtype=torch.float64), atol=1e-6, rtol=0)


# ------------------------------------------------------------------ gradients
def test_gradcheck_one_step():
    problem = make_problem(frames=3, per_frame=2, seed=8)
    poses, patches = perturb(problem, fixed=1, pose_noise=0.01, depth_noise=0.05)
    p = problem
    targets = (p["targets"] + 0.3).requires_grad_()
    weights = torch.as_tensor(p["rng"].uniform(0.2, 1.0, p["weights"].shape)).requires_grad_()

    def step(t, w):
        g, q = ba_reference(poses, patches, p["intrinsics"], t, w, p["ii"], p["jj"], p["kk"], 1, 3,
                            iterations=1, ep=10.0, depth_update="clamp", max_residual=250.0)
        return g, q[:, 2]

    assert torch.autograd.gradcheck(step, (targets, weights), eps=1e-6, atol=1e-6)


def test_training_config_gradients_reach_targets_and_weights():
    problem = make_problem(frames=5, per_frame=8, seed=9, dtype=torch.float32)
    poses, patches = perturb(problem, fixed=1)
    p = problem
    targets = (p["targets"] + torch.randn_like(p["targets"])).requires_grad_()
    weights = torch.rand_like(p["weights"]).requires_grad_()
    g, q = poses, patches
    for _ in range(2):  # as the training forward calls it
        g, q = ba(g, q, p["intrinsics"], targets, weights, p["ii"], p["jj"], p["kk"], 1, 5, iterations=1, ep=10.0,
                  bounds=(-64, -64, 2 * CX + 64, 2 * CY + 64), max_residual=250.0, depth_update="clamp")
    mats = torch.as_tensor(pose_matrices(g.detach().double().numpy()), dtype=torch.float32)
    loss = project_torch(mats, p["patches"][:, :2, 1, 1], q[:, 2, 1, 1],
                         p["ii"], p["jj"], p["kk"]).sum() + g.sum()
    loss.backward()
    for name, t in (("targets", targets), ("weights", weights)):
        assert t.grad is not None and bool(torch.isfinite(t.grad).all()), name
        assert float(t.grad.abs().sum()) > 0, name


# ------------------------------------------------------------------ bad input
def test_bad_inputs_are_reported():
    p = make_problem(frames=3, per_frame=2)
    args = [p["poses"], p["patches"], p["intrinsics"], p["targets"], p["weights"], p["ii"], p["jj"], p["kk"]]
    with pytest.raises(ValueError, match=r"poses must be \(N, 7\)"):
        ba_reference(p["poses"][:, :6], *args[1:], 1, 3)
    with pytest.raises(ValueError, match=r"targets must be \(E, 2\)"):
        ba_reference(*args[:3], p["targets"][:-1], *args[4:], 1, 3)
    with pytest.raises(IndexError, match="jj must lie in"):
        ba_reference(*args[:6], p["jj"] + 5, p["kk"], 1, 3)
    with pytest.raises(ValueError, match="free-pose window"):
        ba_reference(*args, 1, 9)
    with pytest.raises(ValueError, match="depth_update"):
        ba_reference(*args, 1, 3, depth_update="wrap")
    with pytest.raises(TypeError, match="share dtype"):
        ba_reference(args[0], args[1].float(), *args[2:], 1, 3)
