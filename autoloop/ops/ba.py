"""Bundle adjustment over the patch graph (DPVO's BA): public op and pure-PyTorch twin.

One Gauss–Newton iteration reprojects the CENTRE pixel of every edge's patch (patch ``kk``
of frame ``ii`` into frame ``jj``), forms the residual ``r = target − proj``, builds the
weighted normal equations over the free poses (indices in ``[t0, t1)``) and the patches'
inverse depths, eliminates the depths with a Schur complement, solves the damped pose system
by Cholesky and updates poses (left retraction ``Exp(dX)·G``) and the inverse depth of all
P×P pixels of each patch (details in :func:`ba_reference`).

``ba`` is the dispatching face (the compiled kernel when it exists for the device and no
input needs a gradient); ``ba_reference`` is dense, differentiable PyTorch and the oracle the
kernels are tested against.
"""

from __future__ import annotations

import logging
from typing import Sequence

import torch

from autoloop.geometry import SE3
from autoloop.geometry.patch_transform import transform_patches
from autoloop.ops._backend import extension_for, log_fallback, needs_range_check, register_op

__all__ = ["ba", "ba_reference", "DEPTH_UPDATES"]

#: How the inverse depths are bounded after each update: ``"clamp"`` (training, to
#: [1e-3, 10]) or ``"reset"`` (inference: values above 20 become 1, then at least 1e-4).
DEPTH_UPDATES = ("clamp", "reset")

#: Margin (1/4-res pixels) of the default bounds box around the image.
BOUNDS_MARGIN = 64.0


def ba(
    poses: torch.Tensor,
    patches: torch.Tensor,
    intrinsics: torch.Tensor,
    targets: torch.Tensor,
    weights: torch.Tensor,
    ii: torch.Tensor,
    jj: torch.Tensor,
    kk: torch.Tensor,
    t0: int,
    t1: int,
    *,
    iterations: int = 2,
    lmbda: float = 1e-4,
    ep: float = 1.0,
    bounds: Sequence[float] | None = None,
    max_residual: float = 128.0,
    depth_update: str = "reset",
    structure_only: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bundle adjustment (see :func:`ba_reference` for arguments and results).

    Runs the extension's kernel (``torch.ops.autoloop.ba``, float64 arithmetic inside) when it
    is built for the device, the dtype is float32/float64 and no input requires a gradient
    (under autograd, e.g. in training, the differentiable :func:`ba_reference` runs).
    """
    floats = (poses, patches, intrinsics, targets, weights)
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in floats)
    if grad:  # by design: the kernel has no backward
        log_fallback("ba", "inputs need a gradient: the differentiable reference runs", logging.INFO)
    elif poses.dtype not in (torch.float32, torch.float64):
        log_fallback("ba", f"dtype {poses.dtype}: the kernel takes float32 or float64")
    elif extension_for(poses, "ba"):
        _check_inputs(poses, patches, intrinsics, targets, weights, ii, jj, kk, t0, t1, iterations, depth_update)
        register_op("ba", fake=_fake_ba)
        box = None if bounds is None else [float(b) for b in bounds]
        return torch.ops.autoloop.ba(
            poses, patches, intrinsics, targets, weights, ii.long(), jj.long(), kk.long(), int(t0), int(t1),
            int(iterations), float(lmbda), float(ep), box, float(max_residual), depth_update, bool(structure_only),
        )
    return ba_reference(
        poses, patches, intrinsics, targets, weights, ii, jj, kk, t0, t1,
        iterations=iterations, lmbda=lmbda, ep=ep, bounds=bounds, max_residual=max_residual,
        depth_update=depth_update, structure_only=structure_only,
    )


def _fake_ba(poses, patches, *args):
    return torch.empty_like(poses, memory_format=torch.contiguous_format), torch.empty_like(
        patches, memory_format=torch.contiguous_format)


def ba_reference(
    poses: torch.Tensor,
    patches: torch.Tensor,
    intrinsics: torch.Tensor,
    targets: torch.Tensor,
    weights: torch.Tensor,
    ii: torch.Tensor,
    jj: torch.Tensor,
    kk: torch.Tensor,
    t0: int,
    t1: int,
    *,
    iterations: int = 2,
    lmbda: float = 1e-4,
    ep: float = 1.0,
    bounds: Sequence[float] | None = None,
    max_residual: float = 128.0,
    depth_update: str = "reset",
    structure_only: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense, differentiable Gauss–Newton bundle adjustment (no batch dimension).

    Per iteration: residual ``r = target − proj(centre)``; an edge is valid when the
    homogeneous depth of its centre in frame ``jj`` is > 0.2, ``‖r‖₂ < max_residual`` (the
    Euclidean norm, as upstream's PyTorch and CUDA BAs) and the
    projected centre lies strictly inside ``bounds``; invalid edges get zero residual and
    weight. With W = diag(weights): pose block B (JᵀWJ over free poses), coupling E (JᵀWJz),
    depth diagonal C (JzᵀWJz), v = JᵀWr, w = JzᵀWr; ``Q = 1/(C + lmbda)``,
    ``S = B − E Q Eᵀ``, ``y = v − E Q w``, ``S_ii += ep + 1e-4·S_ii``, Cholesky solve of
    ``S dX = y`` (dX = 0 when the factorisation fails), ``dZ = Q (w − Eᵀ dX)``. Free poses
    become ``Exp(dX)·G``; the inverse depth of every pixel of each patch seen by an edge moves
    by its dZ and is then bounded per ``depth_update``. ``structure_only`` (or an empty
    window ``t1 <= t0``) keeps all poses and uses ``dZ = Q·w``.

    Args:
        poses: (N, 7) world-to-camera SE3 data ``[t, q_xyzw]``.
        patches: (M, 3, P, P) patch pixels, channels (x, y, inverse depth), 1/4-res pixels.
        intrinsics: (N, 4) ``(fx, fy, cx, cy)`` of each frame (1/4 resolution).
        targets: (E, 2) target position (x, y) of each edge's patch centre in frame ``jj``.
        weights: (E, 2) confidences of the x and y residuals.
        ii: (E,) int64 source frame of the patch; jj: (E,) target frame; kk: (E,) patch.
        t0, t1: free poses are ``t0 <= index < t1``; all others stay fixed (the gauge).
        iterations: Gauss–Newton iterations.
        lmbda: damping of the inverse-depth diagonal.
        ep: additive damping of the pose system's diagonal.
        bounds: ``(xmin, ymin, xmax, ymax)`` box for the projected centre; None gives
            ``(−64, −64, 2·cx + 64, 2·cy + 64)`` with the intrinsics of frame ``jj``.
        max_residual: edges whose residual norm ``‖r‖₂`` is this large or larger are dropped.
        depth_update: one of :data:`DEPTH_UPDATES`.
        structure_only: move only the inverse depths.

    Returns:
        ``(poses (N, 7), patches (M, 3, P, P))`` updated; poses outside ``[t0, t1)`` and
        patches no edge refers to are returned unchanged (bit-identical). Differentiable
        w.r.t. every floating input.
    """
    _check_inputs(poses, patches, intrinsics, targets, weights, ii, jj, kk, t0, t1, iterations, depth_update)
    if ii.shape[0] == 0 or iterations == 0:
        return poses, patches
    ii, jj, kk = ii.long(), jj.long(), kk.long()
    t0, t1 = max(int(t0), 0), min(int(t1), poses.shape[0])
    # dense ids of the patches that take part: the depth unknowns
    patch_ids, patch_of_edge = torch.unique(kk, sorted=True, return_inverse=True)
    for _ in range(iterations):
        poses, patches = _gauss_newton_step(
            poses, patches, intrinsics, targets, weights, ii, jj, patch_ids, patch_of_edge, t0, t1,
            lmbda=lmbda, ep=ep, bounds=bounds, max_residual=max_residual, depth_update=depth_update,
            structure_only=structure_only or t1 <= t0,
        )
    return poses, patches


def _masked_residuals(targets, proj, in_front, weights, intrinsics, jj, bounds, max_residual):
    """Residuals ``(E, 2)`` and weights of the edges BA uses: in front of the camera, residual
    below ``max_residual``, projection inside the bounds; both zero on every other edge."""
    residual = targets - proj
    if bounds is None:
        box = intrinsics.index_select(0, jj)
        cx, cy = box[:, 2], box[:, 3]
        xmin = ymin = -BOUNDS_MARGIN
        xmax, ymax = 2 * cx + BOUNDS_MARGIN, 2 * cy + BOUNDS_MARGIN
    else:
        xmin, ymin, xmax, ymax = (float(b) for b in bounds)
    x, y = proj[:, 0], proj[:, 1]
    valid = (
        in_front
        & (residual.square().sum(-1) < max_residual * max_residual)  # ‖r‖₂ < max, no sqrt
        & (x > xmin) & (y > ymin) & (x < xmax) & (y < ymax)
    )
    # where() rather than a product: a non-finite residual on an invalid edge must not leak
    residual = torch.where(valid[:, None], residual, torch.zeros_like(residual))
    return residual, torch.where(valid[:, None], weights, torch.zeros_like(weights))


def _gauss_newton_step(poses, patches, intrinsics, targets, weights, ii, jj, patch_ids, patch_of_edge,
                       t0, t1, *, lmbda, ep, bounds, max_residual, depth_update, structure_only):
    """One Gauss–Newton update (see :func:`ba_reference`)."""
    dtype = poses.dtype
    kk = patch_ids.index_select(0, patch_of_edge)  # index_select: far cheaper than [] on CPU
    c = patches.shape[-1] // 2
    centres = patches[None, :, :, c:c + 1, c:c + 1]  # only the centre pixel enters BA
    proj, in_front, jac_i, jac_j, jac_z = transform_patches(
        SE3(poses[None]), centres, intrinsics[None], ii, jj, kk, jacobians=True)
    proj, in_front = proj[0, :, 0, 0], in_front[0, :, 0, 0]  # (E, 2), (E,): homogeneous Z > 0.2
    jac_i, jac_j, jac_z = jac_i[0], jac_j[0], jac_z[0, :, :, 0]  # (E, 2, 6), (E, 2, 6), (E, 2)

    residual, weights = _masked_residuals(targets, proj, in_front, weights, intrinsics, jj, bounds, max_residual)

    m = patch_ids.shape[0]
    wjz = weights * jac_z  # (E, 2)
    c_diag = _scatter_sum(m, patch_of_edge, (wjz * jac_z).sum(-1))
    w_vec = _scatter_sum(m, patch_of_edge, (wjz * residual).sum(-1))
    q_inv = 1.0 / (c_diag + lmbda)

    if structure_only:
        delta_z = q_inv * w_vec
        return poses, _update_depths(patches, patch_ids, delta_z, depth_update)

    n = t1 - t0
    free_i, free_j = (ii >= t0) & (ii < t1), (jj >= t0) & (jj < t1)
    local_i, local_j = (ii - t0).clamp(0, n - 1), (jj - t0).clamp(0, n - 1)
    # fixed poses: their Jacobian rows are zeroed, so every term touching them vanishes
    jac_i = jac_i * free_i[:, None, None].to(dtype)
    jac_j = jac_j * free_j[:, None, None].to(dtype)
    wji, wjj = weights[:, :, None] * jac_i, weights[:, :, None] * jac_j  # (E, 2, 6)

    # the four 6x6 blocks [ii, ij; ji, jj] of every edge from one (12 x 12) product, summed
    # into the (n, n) pose-block grid in one pass
    jac_ij = torch.cat([jac_i, jac_j], dim=-1)  # (E, 2, 12)
    pair_blocks = ((weights[:, :, None] * jac_ij).transpose(1, 2) @ jac_ij).view(-1, 2, 6, 2, 6)
    pair_blocks = pair_blocks.permute(0, 1, 3, 2, 4)  # (E, 2, 2, 6, 6): (ii, ij), (ji, jj)
    block_of = torch.stack([local_i * n + local_i, local_i * n + local_j,
                            local_j * n + local_i, local_j * n + local_j], dim=1)  # (E, 4)
    blocks = _scatter_sum(n * n, block_of.reshape(-1), pair_blocks.reshape(-1, 36)).view(n, n, 6, 6)
    b_mat = blocks.permute(0, 2, 1, 3).reshape(6 * n, 6 * n)

    coupling = _scatter_sum(n * m, torch.cat([local_i * m + patch_of_edge, local_j * m + patch_of_edge]),
                            torch.cat([(wji * jac_z[:, :, None]).sum(1), (wjj * jac_z[:, :, None]).sum(1)]))
    e_mat = coupling.view(n, m, 6).permute(0, 2, 1).reshape(6 * n, m)

    v_vec = _scatter_sum(n, torch.cat([local_i, local_j]),
                         torch.cat([(wji * residual[:, :, None]).sum(1), (wjj * residual[:, :, None]).sum(1)]))
    v_vec = v_vec.reshape(6 * n)

    e_q = e_mat * q_inv
    schur = b_mat - e_q @ e_mat.T
    rhs = v_vec - e_q @ w_vec
    diag = schur.diagonal()
    schur = schur + torch.diag_embed(ep + 1e-4 * diag)
    factor, info = torch.linalg.cholesky_ex(schur)
    if int(info) == 0:
        delta_x = torch.cholesky_solve(rhs[:, None], factor)[:, 0]
    else:  # not positive definite: keep the poses, still move the depths
        delta_x = torch.zeros_like(rhs)
    delta_z = q_inv * (w_vec - e_mat.T @ delta_x)

    moved = SE3.exp(delta_x.view(n, 6)) * SE3(poses[t0:t1])
    poses = torch.cat([poses[:t0], moved.data, poses[t1:]], dim=0)
    return poses, _update_depths(patches, patch_ids, delta_z, depth_update)


def _scatter_sum(rows: int, index: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``out[index[e]] += values[e]`` for (E,) or (E, C) values -> (rows,) or (rows, C).

    Done as ONE flat 1-D ``index_add`` (index ``index·C + c``): PyTorch's CPU ``index_add``
    over rows of a multi-dimensional tensor goes through a contended ``scatter_add`` that is
    ~1000x slower when many edges hit few rows (the pose blocks), while the flat form adds the
    same values in the same order (bit-identical results).
    """
    if values.dim() == 1:
        return values.new_zeros(rows).index_add(0, index, values)
    width = values.shape[1]
    flat = (index[:, None] * width + torch.arange(width, device=index.device)).reshape(-1)
    return values.new_zeros(rows * width).index_add(0, flat, values.reshape(-1)).view(rows, width)


def _update_depths(patches: torch.Tensor, patch_ids: torch.Tensor, delta_z: torch.Tensor, rule: str) -> torch.Tensor:
    """Add ``delta_z`` (m,) to every pixel's inverse depth of patches ``patch_ids`` and bound it."""
    seen = patches.index_select(0, patch_ids)
    depth = seen[:, 2] + delta_z[:, None, None]  # (m, P, P)
    if rule == "clamp":
        depth = depth.clamp(1e-3, 10.0)
    else:
        depth = torch.where(depth > 20.0, torch.ones_like(depth), depth).clamp(min=1e-4)
    moved = torch.cat([seen[:, :2], depth[:, None]], dim=1)
    return patches.index_copy(0, patch_ids, moved)


def _check_inputs(poses, patches, intrinsics, targets, weights, ii, jj, kk, t0, t1, iterations, depth_update):
    if poses.dim() != 2 or poses.shape[-1] != 7:
        raise ValueError(f"ba: poses must be (N, 7) SE3 data, got {tuple(poses.shape)}")
    N = poses.shape[0]
    if patches.dim() != 4 or patches.shape[1] != 3 or patches.shape[2] != patches.shape[3]:
        raise ValueError(f"ba: patches must be (M, 3, P, P), got {tuple(patches.shape)}")
    if tuple(intrinsics.shape) != (N, 4):
        raise ValueError(f"ba: intrinsics must be (N, 4) = ({N}, 4), one row per pose, got {tuple(intrinsics.shape)}")
    if ii.dim() != 1 or jj.shape != ii.shape or kk.shape != ii.shape:
        raise ValueError(f"ba: ii, jj, kk must be equal-length (E,) vectors, got {tuple(ii.shape)}, "
                         f"{tuple(jj.shape)}, {tuple(kk.shape)}")
    E = ii.shape[0]
    for name, t in (("targets", targets), ("weights", weights)):
        if tuple(t.shape) != (E, 2):
            raise ValueError(f"ba: {name} must be (E, 2) = ({E}, 2), got {tuple(t.shape)}")
    for name, t in (("patches", patches), ("intrinsics", intrinsics), ("targets", targets), ("weights", weights)):
        if t.dtype != poses.dtype or t.device != poses.device:
            raise TypeError(f"ba: {name} must share dtype and device with poses ({poses.dtype}, {poses.device}), "
                            f"got ({t.dtype}, {t.device})")
    for name, t in (("ii", ii), ("jj", jj), ("kk", kk)):
        if t.dtype not in (torch.int32, torch.int64) or t.device != poses.device:
            raise TypeError(f"ba: {name} must be an int64 (or int32) tensor on {poses.device}, got {t.dtype} on {t.device}")
    if E and needs_range_check(ii):  # on GPUs a host sync: only with AUTOLOOP_DEBUG_CHECKS=1
        for name, t, size in (("ii", ii, N), ("jj", jj, N), ("kk", kk, patches.shape[0])):
            lo, hi = int(t.min()), int(t.max())
            if lo < 0 or hi >= size:
                raise IndexError(f"ba: {name} must lie in [0, {size}), got range [{lo}, {hi}]")
    if not 0 <= int(t0) or int(t1) > N:
        raise ValueError(f"ba: the free-pose window [t0, t1) = [{t0}, {t1}) must lie inside [0, {N}]")
    if iterations < 0:
        raise ValueError(f"ba: iterations must be >= 0, got {iterations}")
    if depth_update not in DEPTH_UPDATES:
        raise ValueError(f"ba: depth_update must be one of {DEPTH_UPDATES}, got {depth_update!r}")
