"""Where the pixels of a patch of frame i land in frame j, with the Jacobians BA needs.

Conventions (DPVO ``projective_ops``; see ``dpvo_facts.md`` section c1):

* poses are ``world_to_camera`` SE3; edge e maps patch ``kk[e]`` from its source frame ``ii[e]``
  into the target frame ``jj[e]`` through ``Gij = G[jj] * G[ii]^-1`` (camera i -> camera j);
* patch pixel ``(x, y, d)`` back-projects with the SOURCE frame's intrinsics to the homogeneous
  point ``X0 = [(x - cx)/fx, (y - cy)/fy, 1, d]``; ``X1 = Gij X0 = [R p0 + d t, d]``; it is
  projected with the TARGET frame's intrinsics, Z clamped to >= 0.1 (upstream's PyTorch path;
  its CUDA path does not clamp, it masks instead);
* ``valid`` is ``Z > 0.2`` on the homogeneous Z (= depth in j times inverse depth in i), per
  patch pixel, as upstream's PyTorch ``transform(..., valid=True)``.

Jacobians are those of the projected patch CENTRE pixel ``(P//2, P//2)``, evaluated with
``X1 = [X, Y, Z, W]`` and ``q = 1/Z``. Here q := 0 wherever Z <= 0.2, i.e. on exactly the
edges that are invalid. Upstream differs by path: its CUDA BA masks Z <= 0.2 (the rule kept
here), while its PyTorch ``projective_ops`` zeroes q only where ``|Z| <= 0.2`` and keeps
q = 1/Z for points behind the camera (Z < -0.2). Both BAs give invalid edges zero weight, so
the choice changes only Jacobian rows that never reach a solve. Setting q := 0 does NOT zero
the rows: an invalid edge keeps ``Jj = [[0,0,0,0,fx,0], [0,0,0,-fy,0,0]]`` and gets ``Jz = 0``,
so BA must mask invalid edges through its weights. Tangent order ``[tau (3), phi (3)]`` and LEFT perturbations, as ``SE3.retr``:

* ``Jj (B, E, 2, 6)``: derivative of the centre pixel w.r.t. ``delta`` for ``G[jj] <- exp(delta) G[jj]``
  (equivalently ``Gij <- exp(delta) Gij``)::

      row x: fx [W q, 0, -X W q^2, -X Y q^2, 1 + X^2 q^2, -Y q]
      row y: fy [0, W q, -Y W q^2, -(1 + Y^2 q^2), X Y q^2, X q]

* ``Ji (B, E, 2, 6)``: for ``G[ii] <- exp(delta) G[ii]``. Since then
  ``Gij <- Gij exp(-delta) = exp(-Adj(Gij) delta) Gij``, ``Ji = -Jj Adj(Gij)``.
* ``Jz (B, E, 2, 1)``: w.r.t. the inverse depth ``d`` of the patch (the value at its centre
  pixel; DPVO patches share one depth): ``dX1/dd = [t_ij, 1]``, so
  ``Jz = [fx (t_x q - X t_z q^2), fy (t_y q - Y t_z q^2)]``.

A self-edge (i = j) has ``Gij = I`` for every pose, so ``Ji = -Jj`` and ``Jz = 0`` there.
"""

from __future__ import annotations

import torch

from autoloop.geometry.camera import backproject, project
from autoloop.geometry.se3 import SE3

__all__ = ["transform_patches", "MIN_DEPTH", "VALID_DEPTH"]

#: projection clamps the homogeneous Z to at least this value (DPVO's PyTorch path)
MIN_DEPTH = 0.1
#: a transformed point counts as valid (and gets non-zero Jacobians) when its homogeneous Z exceeds this
VALID_DEPTH = 0.2


def _check_inputs(world_to_camera, patches, intrinsics, ii, jj, kk) -> None:
    if not isinstance(world_to_camera, SE3) or len(world_to_camera.shape) != 2:
        raise ValueError("world_to_camera must be an SE3 of batch shape (B, N), got "
                         f"{type(world_to_camera).__name__} {tuple(getattr(world_to_camera, 'shape', ()))}")
    b, n = world_to_camera.shape
    if patches.dim() != 5 or patches.shape[0] != b or patches.shape[2] != 3 or patches.shape[3] != patches.shape[4]:
        raise ValueError(f"patches must have shape (B={b}, M, 3, P, P), got {tuple(patches.shape)}")
    if intrinsics.shape != (b, n, 4):
        raise ValueError(f"intrinsics must have shape (B={b}, N={n}, 4), got {tuple(intrinsics.shape)}")
    for name, index in (("ii", ii), ("jj", jj), ("kk", kk)):
        if index.dim() != 1 or index.dtype not in (torch.int64, torch.int32):
            raise ValueError(f"{name} must be a 1-D integer tensor (E,), got {index.dtype} {tuple(index.shape)}")
    if not (ii.shape == jj.shape == kk.shape):
        raise ValueError(f"ii, jj, kk must have the same length, got {len(ii)}, {len(jj)}, {len(kk)}")


def transform_patches(world_to_camera: SE3, patches: torch.Tensor, intrinsics: torch.Tensor,
                      ii: torch.Tensor, jj: torch.Tensor, kk: torch.Tensor, jacobians: bool = False):
    """Reproject patches along the edges of a patch graph.

    Args:
        world_to_camera: SE3 of batch shape ``(B, N)``.
        patches: ``(B, M, 3, P, P)`` patches with channels ``(x, y, inverse_depth)``; x, y in
            pixels of the frame the intrinsics describe.
        intrinsics: ``(B, N, 4)`` ``(fx, fy, cx, cy)`` per frame.
        ii: ``(E,)`` source frame of each edge (its intrinsics back-project the patch).
        jj: ``(E,)`` target frame of each edge.
        kk: ``(E,)`` patch index into M.
        jacobians: also return ``Ji, Jj, Jz`` (see the module docstring for their definition).

    Returns:
        ``coords (B, E, P, P, 2)`` pixels in frame jj and ``valid (B, E, P, P)`` bool; with
        ``jacobians=True`` also ``Ji (B, E, 2, 6)``, ``Jj (B, E, 2, 6)``, ``Jz (B, E, 2, 1)``.
    """
    _check_inputs(world_to_camera, patches, intrinsics, ii, jj, kk)
    ii, jj, kk = ii.long(), jj.long(), kk.long()
    gij = world_to_camera[:, jj] * world_to_camera[:, ii].inv()  # (B, E)
    patch = patches[:, kk]  # (B, E, 3, P, P)
    xy = patch[:, :, :2].permute(0, 1, 3, 4, 2)  # (B, E, P, P, 2)
    points0 = backproject(xy, patch[:, :, 2], intrinsics[:, ii, None, None, :])
    points1 = gij[:, :, None, None].act(points0)  # (B, E, P, P, 4)
    coords = project(points1, intrinsics[:, jj, None, None, :], min_depth=MIN_DEPTH)
    valid = points1[..., 2] > VALID_DEPTH
    if not jacobians:
        return coords, valid

    c = patches.shape[-1] // 2
    x, y, z, w = points1[:, :, c, c].unbind(-1)  # (B, E)
    q = torch.where(z > VALID_DEPTH, 1.0 / z.clamp_min(VALID_DEPTH), torch.zeros_like(z))
    o = torch.zeros_like(q)
    fx, fy = intrinsics[:, jj, 0], intrinsics[:, jj, 1]
    row_x = fx[..., None] * torch.stack([w * q, o, -x * w * q * q, -x * y * q * q, 1 + x * x * q * q, -y * q], -1)
    row_y = fy[..., None] * torch.stack([o, w * q, -y * w * q * q, -(1 + y * y * q * q), x * y * q * q, x * q], -1)
    jac_j = torch.stack([row_x, row_y], dim=-2)  # (B, E, 2, 6)
    jac_i = -(jac_j @ gij.adjoint())
    t = gij.translation()
    jac_z = torch.stack([fx * (t[..., 0] * q - x * t[..., 2] * q * q),
                         fy * (t[..., 1] * q - y * t[..., 2] * q * q)], dim=-1)[..., None]
    return coords, valid, jac_i, jac_j, jac_z
