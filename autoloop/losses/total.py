"""The weighted training objective ``s_f L_flow + s_p L_pose + w_loop L_loop`` and its parts."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from autoloop.losses.flow import flow_loss
from autoloop.losses.loop import DEFAULT_DELTA, clip_loop_loss
from autoloop.losses.pose import FIRST_POSE_ITERATION, pose_loss
from autoloop.model.outputs import IterationOutput
from autoloop.sampling.loop_targets import LoopTargets

__all__ = ["FLOW_WEIGHT", "LOOP_ITERATIONS", "POSE_WEIGHT", "LoopTargets", "LossTerms", "total_loss"]

#: where the loop loss is evaluated: the final iteration, or every iteration the pose loss uses
LOOP_ITERATIONS = ("final", "all")

#: DPVO's weight of the flow loss
FLOW_WEIGHT = 0.1
#: DPVO's weight of the pose loss
POSE_WEIGHT = 10.0


@dataclass(frozen=True)
class LossTerms:
    """Every term of the objective, for the backward pass and for logging.

    Attributes:
        flow, pose, loop: () unweighted losses (flow and pose summed over iterations).
        total: () ``flow_weight * flow + pose_weight * pose + loop_weight * loop``.
        flow_weight, pose_weight, loop_weight: the weights used.
        num_loop_pairs: N, the number of loop pairs in the clip.
    """

    flow: torch.Tensor
    pose: torch.Tensor
    loop: torch.Tensor
    total: torch.Tensor
    flow_weight: float
    pose_weight: float
    loop_weight: float
    num_loop_pairs: int

    def as_floats(self) -> dict[str, float]:
        """Plain numbers for a logger (synchronises with the device once per term)."""
        return {
            "loss/flow": float(self.flow.detach()),
            "loss/pose": float(self.pose.detach()),
            "loss/loop": float(self.loop.detach()),
            "loss/total": float(self.total.detach()),
            "weight/flow": self.flow_weight,
            "weight/pose": self.pose_weight,
            "weight/loop": self.loop_weight,
            "loop_pairs": float(self.num_loop_pairs),
        }


def total_loss(
    outputs: Sequence[IterationOutput],
    loop: LoopTargets | None = None,
    loop_weight: float = 0.0,
    flow_weight: float = FLOW_WEIGHT,
    pose_weight: float = POSE_WEIGHT,
    delta: float = DEFAULT_DELTA,
    loop_iterations: str = "final",
) -> LossTerms:
    """``s_f L_flow + s_p L_pose + w_loop L_loop`` for one clip.

    The loop term is evaluated on the last iteration's poses (``loop_iterations="final"``, the
    default: the only one in which every frame of the clip, hence every loop pair, exists),
    or, with ``"all"``, weighted as DPVO weights its pose loss: summed over the iterations
    ``i >= 2`` (``pose.FIRST_POSE_ITERATION``), each the mean over the pairs whose two frames
    that iteration already holds.

    Args:
        outputs: the clip's per-iteration records, in order.
        loop: the clip's loop pairs; None or N = 0 gives ``loop = 0``.
        loop_weight: ``w_loop`` (from the curriculum controller).
        flow_weight, pose_weight: DPVO's 0.1 and 10 by default.
        delta: Huber threshold of the loop loss.
        loop_iterations: ``"final"`` (the paper's reading) or ``"all"`` (see above).

    Returns:
        ``LossTerms``.
    """
    if len(outputs) == 0:
        raise ValueError("total loss: no iteration outputs given")
    if loop_iterations not in LOOP_ITERATIONS:
        raise ValueError(f"total loss: loop_iterations must be one of {LOOP_ITERATIONS}, got {loop_iterations!r}")
    flow = flow_loss(outputs)
    pose = pose_loss(outputs)
    last = outputs[-1]
    if loop is None or loop.pairs.shape[0] == 0:
        loop_term = last.poses.data.sum() * 0.0
        num_pairs = 0
    elif loop_iterations == "final":
        loop_term = clip_loop_loss(last.poses, last.poses_gt, loop.pairs, loop.gt_rel, loop.clip_scale, delta)
        num_pairs = int(loop.pairs.shape[0])
    else:
        loop_term = _loop_over_iterations(outputs, loop, delta)
        num_pairs = int(loop.pairs.shape[0])
    total = flow_weight * flow + pose_weight * pose + loop_weight * loop_term
    return LossTerms(
        flow=flow,
        pose=pose,
        loop=loop_term,
        total=total,
        flow_weight=float(flow_weight),
        pose_weight=float(pose_weight),
        loop_weight=float(loop_weight),
        num_loop_pairs=num_pairs,
    )


def _loop_over_iterations(outputs: Sequence[IterationOutput], loop: LoopTargets, delta: float) -> torch.Tensor:
    """Sum over iterations >= FIRST_POSE_ITERATION of the loop loss of the pairs present there."""
    terms = []
    for out in outputs:
        if out.iteration < FIRST_POSE_ITERATION or out.structure_only:
            continue
        n = out.poses.shape[-1]
        present = (loop.pairs < n).all(dim=1)
        if bool(present.any()):
            terms.append(clip_loop_loss(out.poses, out.poses_gt, loop.pairs[present], loop.gt_rel[present],
                                        loop.clip_scale, delta))
    return torch.stack(terms).sum() if terms else outputs[-1].poses.data.sum() * 0.0
