"""The loop-closure loss on the loop pairs of a training clip.

Core (``loop_loss``): for N pairs with predicted relative poses ``T_ab`` and ground-truth
relative poses ``G_ab``::

    L_loop = (1 / N) sum_k h_delta(|| Log_SE3(T_ab^-1 * G_ab) ||)

with the 6-vector norm of the SE3 log ``[V^-1 t, phi]`` and the Huber function
``h(x) = x^2 / 2`` for ``|x| <= delta``, ``delta (|x| - delta / 2)`` otherwise. N = 0 gives
exactly 0 with a zero gradient.

Relative-pose convention (the loop database's, ``autoloop.loops.truth.groundtruth``): with
camera-to-world poses ``C``, ``T_ab = C_a^-1 C_b``, the pose of camera b in camera a's
frame (a point in b's coordinates maps to a's by ``T_ab``). The network's world-to-camera
poses ``P = C^-1`` give ``T_ab = P_a P_b^-1``.

Units (``clip_loop_loss``): the database stores ``G_ab`` in its sequences' metric units; the
data loader rescales each clip (DPVO: translations times ``0.7 * q98(inverse depth)`` after
the dataset's own depth scale), and ``loop_targets_in_clip_units`` multiplies ``G_ab``'s
translation by ``clip_scale``, the same factor the loader applied to the clip's ground-truth
translations. That function is the only place the scale is applied: a sampled clip
(``autoloop.sampling.Clip``) keeps ``G_ab`` metric with its ``metric_to_clip``, and
``Clip.loop_targets()`` hands both to the loss, so the clip's ground-truth poses give a loop
loss of 0 (tested). The monocular prediction has an arbitrary scale, so its camera-to-world
translations are multiplied by the pose loss's fitted scale
(``autoloop.losses.pose.alignment_scale``: detached, <= 10) between the clip's predicted and
ground-truth camera centres, exactly as the pose loss does.

Default ``delta = 1.0``: translations are in clip-normalised units (the loader makes the
near scene depth about one unit) and rotations in radians, so a residual of 1 is a
rotation error of 57 degrees or a translation error as large as the near depth. Below it
the loss is quadratic (gradients vanish smoothly as a pair closes, no kink at zero);
above it the gradient is capped at ``delta``, so a gross error -- most likely a wrong loop
or a prediction not yet in the basin -- cannot dominate the flow and pose terms.
"""

from __future__ import annotations

import torch

from autoloop.geometry import SE3
from autoloop.losses.pose import alignment_scale
from autoloop.sampling.loop_targets import loop_targets_in_clip_units

__all__ = ["DEFAULT_DELTA", "huber", "loop_residuals", "loop_loss", "relative_poses", "loop_targets_in_clip_units",
           "clip_loop_loss"]

#: default Huber threshold on the SE3 log norm (see the module docstring)
DEFAULT_DELTA = 1.0


def huber(x: torch.Tensor, delta: float = DEFAULT_DELTA) -> torch.Tensor:
    """Elementwise Huber function ``x^2/2`` (``|x| <= delta``), ``delta (|x| - delta/2)`` (beyond)."""
    if not delta > 0:
        raise ValueError(f"huber: delta must be > 0, got {delta}")
    ax = x.abs()
    return torch.where(ax <= delta, 0.5 * x**2, delta * (ax - 0.5 * delta))


def _huber_of_norm(v: torch.Tensor, delta: float) -> torch.Tensor:
    """``huber(||v||)`` over the last axis, written so that its gradient is finite at v = 0.

    The quadratic branch is ``|v|^2 / 2`` (no square root); the linear branch takes the root
    of a value clamped to ``>= delta^2``, so neither branch differentiates ``sqrt`` at 0.
    """
    if not delta > 0:
        raise ValueError(f"loop loss: delta must be > 0, got {delta}")
    sq = (v**2).sum(dim=-1)
    linear = delta * (torch.sqrt(sq.clamp(min=delta**2)) - 0.5 * delta)
    return torch.where(sq <= delta**2, 0.5 * sq, linear)


def loop_residuals(pred_rel: SE3, gt_rel: SE3) -> torch.Tensor:
    """``Log_SE3(T_ab^-1 * G_ab)``: (N, 6) for SE3 batches of shape (N,)."""
    if not isinstance(pred_rel, SE3) or not isinstance(gt_rel, SE3):
        raise TypeError("loop loss: pred_rel and gt_rel must be SE3 batches")
    if pred_rel.shape != gt_rel.shape or len(pred_rel.shape) != 1:
        raise ValueError(f"loop loss: pred_rel and gt_rel must both be SE3 (N,), got {tuple(pred_rel.shape)} "
                         f"and {tuple(gt_rel.shape)}")
    return (pred_rel.inv() * gt_rel).log()


def loop_loss(pred_rel: SE3, gt_rel: SE3, delta: float = DEFAULT_DELTA) -> torch.Tensor:
    """Mean Huber of the SE3 log norm between predicted and true relative poses.

    Args:
        pred_rel: SE3 (N,) predicted ``T_ab`` (pose of b in a's frame).
        gt_rel: SE3 (N,) ground-truth ``G_ab``, in the same units as ``pred_rel``.
        delta: Huber threshold (> 0).

    Returns:
        () tensor; exactly 0 with zero gradient when N = 0.
    """
    per_pair = _huber_of_norm(loop_residuals(pred_rel, gt_rel), delta)
    # sum / max(N, 1): an empty sum is an exact 0 still connected to the graph (zero grad)
    return per_pair.sum() / max(int(per_pair.numel()), 1)


def relative_poses(world_to_camera: SE3, loop_pairs: torch.Tensor) -> SE3:
    """``T_ab = P_a P_b^-1`` for world-to-camera poses P (n,) and pairs (N, 2) -> SE3 (N,)."""
    a, b = loop_pairs[:, 0], loop_pairs[:, 1]
    return world_to_camera[a] * world_to_camera[b].inv()


def _check_pairs(loop_pairs: torch.Tensor, n: int) -> torch.Tensor:
    if not isinstance(loop_pairs, torch.Tensor) or loop_pairs.dtype not in (torch.int32, torch.int64):
        raise TypeError("clip loop loss: loop_pairs must be an integer tensor of shape (N, 2)")
    if loop_pairs.dim() != 2 or loop_pairs.shape[1] != 2:
        raise ValueError(f"clip loop loss: loop_pairs must be (N, 2), got {tuple(loop_pairs.shape)}")
    if loop_pairs.numel() and (int(loop_pairs.min()) < 0 or int(loop_pairs.max()) >= n):
        raise ValueError(f"clip loop loss: loop pair frame indices must be in [0, {n}), got "
                         f"[{int(loop_pairs.min())}, {int(loop_pairs.max())}]")
    return loop_pairs.long()


def clip_loop_loss(
    poses: SE3,
    poses_gt: SE3,
    loop_pairs: torch.Tensor,
    loop_gt_rel: SE3,
    clip_scale: float | torch.Tensor,
    delta: float = DEFAULT_DELTA,
) -> torch.Tensor:
    """The loop loss of one clip, with the pose loss's scale alignment.

    Args:
        poses: SE3 (n,) or (1, n) predicted world-to-camera poses of the clip's frames.
        poses_gt: SE3 of the same shape, ground-truth world-to-camera poses (clip units), used
            only to fit the prediction's scale.
        loop_pairs: (N, 2) integer clip-local frame indices (a, b).
        loop_gt_rel: SE3 (N,) ground-truth ``G_ab = C_a^-1 C_b`` (camera-to-world C), in the
            loop database's metric units.
        clip_scale: factor the loader multiplied the clip's translations by (database units
            -> clip units).
        delta: Huber threshold.

    Returns:
        () tensor; 0 with zero gradient when N = 0.
    """
    if len(poses.shape) == 2 and poses.shape[0] == 1:
        poses, poses_gt = poses[0], poses_gt[0]
    if len(poses.shape) != 1 or poses.shape != poses_gt.shape:
        raise ValueError(f"clip loop loss: poses and poses_gt must both be SE3 (n,) or (1, n), got "
                         f"{tuple(poses.shape)} and {tuple(poses_gt.shape)}")
    pairs = _check_pairs(loop_pairs, poses.shape[0])
    if len(loop_gt_rel.shape) != 1 or loop_gt_rel.shape[0] != pairs.shape[0]:
        raise ValueError(f"clip loop loss: loop_gt_rel must be SE3 (N,) with N = {pairs.shape[0]} pairs, "
                         f"got {tuple(loop_gt_rel.shape)}")
    pred_c2w = poses.inv()
    scale = alignment_scale(poses_gt.inv().translation(), pred_c2w.translation())
    aligned = pred_c2w.scale(scale).inv()  # back to world-to-camera, translations rescaled
    pred_rel = relative_poses(aligned, pairs)
    gt_rel = loop_targets_in_clip_units(loop_gt_rel.to(poses.data), clip_scale)
    return loop_loss(pred_rel, gt_rel, delta)
