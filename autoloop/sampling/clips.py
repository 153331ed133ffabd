"""Training clips: frames of one sequence, in the units DPVO trains in, with their loop pairs.

Units (as DPVO's TartanAir loader): depths and translations are divided by
:data:`~autoloop.data.tartanair.DEPTH_SCALE` (5), non-finite depths become 1, the clip is
augmented (:mod:`autoloop.sampling.augment`), and then normalised by
``s = 0.7 · quantile(inverse depth, 0.98)``: inverse depths ÷ s, translations × s.
:attr:`Clip.metric_to_clip` (= s / DEPTH_SCALE) takes a metric translation into those units.

Loop poses: a clip keeps the database's metric ``G_ab`` (:attr:`Clip.loop_relative_metric`)
and its ``metric_to_clip``; the single conversion into clip units is
:func:`autoloop.sampling.loop_targets.loop_targets_in_clip_units`, applied by the loss
(:meth:`Clip.loop_targets` hands both to it) — so the scale is applied exactly once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import torch

from autoloop.data.tartanair import DEPTH_SCALE, DatasetError, TartanAirSequence
from autoloop.geometry import SE3
from autoloop.sampling.loop_targets import LoopTargets, loop_targets_in_clip_units
from autoloop.sampling.config import AugmentConfig, DataError

__all__ = ["Clip", "load_clip", "crop_to_multiple", "legacy_loop_clip_frames", "sample_loop_clip"]


@dataclass
class Clip:
    """One training clip (batch size 1 is added by :meth:`batch`).

    Attributes:
        images: (N, 3, H, W) float BGR images, values 0..255.
        world_to_camera: SE3 (N,) ground-truth poses in clip units.
        inverse_depth: (N, H, W) ground-truth inverse depth in clip units.
        intrinsics: (N, 4) ``(fx, fy, cx, cy)`` at the clip's resolution (after augmentation).
        frame_ids: the sequence's frame index of each clip frame.
        metric_to_clip: clip translation = metric translation × this factor.
        loop_pairs: (L, 2) clip-local indices (a, b) of the loop pairs in the clip (L = 0 for
            a plain clip).
        loop_relative_metric: SE3 (L,) ground-truth pose of b relative to a
            (``C_a⁻¹·C_b`` of the camera-to-world poses) in the database's metres.
        sequence: the sequence's name (as in the loop database).
        is_loop_clip: True when the clip was sampled around a loop pair.
        augmentation: what the augmentation applied (see ``augment_clip``).
    """

    images: torch.Tensor
    world_to_camera: SE3
    inverse_depth: torch.Tensor
    intrinsics: torch.Tensor
    frame_ids: list
    metric_to_clip: float
    loop_pairs: torch.Tensor
    loop_relative_metric: SE3
    sequence: str = ""
    is_loop_clip: bool = False
    augmentation: dict = field(default_factory=dict)

    def batch(self) -> dict:
        """The network's training-forward inputs with a batch axis of 1:
        ``images (1, N, 3, H, W)``, ``poses`` SE3 (1, N), ``disps (1, N, H, W)``, ``intrinsics (1, N, 4)``."""
        return {
            "images": self.images[None],
            "poses": SE3(self.world_to_camera.data[None]),
            "disps": self.inverse_depth[None],
            "intrinsics": self.intrinsics[None],
        }

    @property
    def loop_relative_gt(self) -> SE3:
        """SE3 (L,) ``G_ab`` in clip units (for inspection; the loss converts by itself)."""
        return loop_targets_in_clip_units(self.loop_relative_metric, self.metric_to_clip)

    def loop_targets(self) -> LoopTargets:
        """The clip's :class:`LoopTargets` for the loss (metric ``G_ab`` + its clip scale)."""
        return LoopTargets(self.loop_pairs, self.loop_relative_metric, float(self.metric_to_clip))

    @property
    def num_loop_pairs(self) -> int:
        return int(self.loop_pairs.shape[0])


def _read_frames(sequence: TartanAirSequence, frame_ids: Sequence[int]):
    if sequence.depth_paths is None:
        raise DataError(f"{sequence.path}: a training clip needs depth_left/*.npy (metric float32 z-depth)")
    try:
        images = np.stack([sequence.load_image(i) for i in frame_ids])  # (N, H, W, 3) BGR
        depth = np.stack([sequence.load_depth(i) for i in frame_ids]).astype(np.float64)
    except DataError:
        raise
    except DatasetError as err:
        raise DataError(f"{sequence.path}: bad frame in a training clip (frames {list(frame_ids)}): {err}") from err
    poses = sequence.camera_to_world_np[list(frame_ids)].astype(np.float64)
    if not np.isfinite(poses).all():
        bad = [int(f) for f, row in zip(frame_ids, poses) if not np.isfinite(row).all()]
        raise DataError(f"{sequence.path}: non-finite pose for frame(s) {bad} in pose_left.txt")
    return images, depth, poses


def load_clip(sequence: TartanAirSequence, frame_ids: Sequence[int],
              loop_pairs: Sequence[tuple[int, int, np.ndarray]] = (), dtype=torch.float32,
              augment: Optional[AugmentConfig] = None, generator: Optional[torch.Generator] = None,
              name: str = "", is_loop_clip: Optional[bool] = None,
              local_pairs: Sequence[tuple[int, int, np.ndarray]] = ()) -> Clip:
    """Read frames of ``sequence``, augment them and bring them into DPVO's training units.

    Args:
        sequence: a sequence with poses and depth.
        frame_ids: the frames of the clip, in clip order (may repeat).
        loop_pairs: ``(frame_a, frame_b, gt_relative_pose)`` of loop pairs; those with both
            frames in the clip (first occurrences) become the clip's loop pairs. The pose is
            the metric ``T_ab`` (7,).
        dtype: floating dtype of the tensors.
        augment: augmentation options (None or disabled: none).
        generator: source of the augmentation's draws (required with augmentation).
        name: the sequence's name.
        is_loop_clip: recorded on the clip (default: whether it has loop pairs).
        local_pairs: ``(position_a, position_b, gt_relative_pose)`` given by clip position
            (first in the clip's list; ``loop_pairs`` adds any other pair not already there).

    Raises:
        DataError: no depth, an unreadable image or depth map, a non-finite pose.
    """
    images, depth, camera_to_world = _read_frames(sequence, frame_ids)
    depth /= DEPTH_SCALE
    depth[~np.isfinite(depth)] = 1.0
    inverse_depth = torch.as_tensor(1.0 / np.maximum(depth, 1e-6), dtype=dtype)
    image_t = torch.as_tensor(images, dtype=dtype).permute(0, 3, 1, 2).contiguous()
    intrinsics = torch.tensor(sequence.intrinsics, dtype=dtype).expand(len(frame_ids), 4).clone()
    record: dict = {}
    if augment is not None and augment.enabled:
        if generator is None:
            raise ValueError("load_clip: augmentation needs a torch.Generator")
        from autoloop.sampling.augment import augment_clip

        image_t, inverse_depth, intrinsics, record = augment_clip(image_t, inverse_depth, intrinsics, augment,
                                                                  generator)
    scale = 0.7 * float(np.quantile(inverse_depth.double().numpy(), 0.98))

    camera_to_world[:, :3] *= scale / DEPTH_SCALE
    world_to_camera = SE3(torch.as_tensor(camera_to_world, dtype=dtype), normalize=True).inv()

    index: dict[int, int] = {}
    for k, frame in enumerate(frame_ids):
        index.setdefault(int(frame), k)
    local, relative, seen = [], [], set()
    for ka, kb, pose in local_pairs:
        if not (0 <= ka < len(frame_ids) and 0 <= kb < len(frame_ids)) or frame_ids[ka] == frame_ids[kb]:
            raise ValueError(f"load_clip: local pair ({ka}, {kb}) does not name two frames of the clip")
        local.append((int(ka), int(kb)))
        relative.append(np.asarray(pose, dtype=np.float64))
        seen.add((int(frame_ids[ka]), int(frame_ids[kb])))
    for frame_a, frame_b, pose in loop_pairs:
        if (frame_a in index and frame_b in index and frame_a != frame_b
                and (int(frame_a), int(frame_b)) not in seen):
            local.append((index[frame_a], index[frame_b]))
            relative.append(np.asarray(pose, dtype=np.float64))
            seen.add((int(frame_a), int(frame_b)))
    loop_relative = torch.as_tensor(np.array(relative).reshape(-1, 7), dtype=dtype)
    pairs = torch.tensor(local, dtype=torch.long).reshape(-1, 2)
    return crop_to_multiple(Clip(
        images=image_t,
        world_to_camera=world_to_camera,
        inverse_depth=inverse_depth / scale,
        intrinsics=intrinsics,
        frame_ids=[int(f) for f in frame_ids],
        metric_to_clip=scale / DEPTH_SCALE,
        loop_pairs=pairs,
        loop_relative_metric=SE3(loop_relative, normalize=True),
        sequence=name,
        is_loop_clip=bool(len(local)) if is_loop_clip is None else bool(is_loop_clip),
        augmentation=record,
    ))


def crop_to_multiple(clip: Clip, multiple: int = 4) -> Clip:
    """Crop right/bottom so H and W are multiples of ``multiple`` (the encoders need 4);
    cx, cy are unchanged by such a crop."""
    H, W = clip.images.shape[-2:]
    h, w = H - H % multiple, W - W % multiple
    if (h, w) == (H, W):
        return clip
    clip.images = clip.images[..., :h, :w].contiguous()
    clip.inverse_depth = clip.inverse_depth[..., :h, :w].contiguous()
    return clip


def legacy_loop_clip_frames(i: int, j: int, num_frames: int, sequence_length: int, stride: int = 1) -> list[int]:
    """The demo's old loop-clip frames: runs of consecutive frames from i and from j.

    Superseded by :func:`autoloop.sampling.walk.loop_clip_frames` (DPVO's walk), kept for
    :func:`sample_loop_clip`."""
    if not 0 <= i < j < sequence_length:
        raise ValueError(f"loop pair ({i}, {j}) is not inside a sequence of {sequence_length} frames")
    first = num_frames // 2
    run_i = [min(i + k * stride, j - 1) for k in range(first)]
    run_j = [min(j + k * stride, sequence_length - 1) for k in range(num_frames - first)]
    return run_i + run_j


def sample_loop_clip(sequence: TartanAirSequence, pairs: Sequence, num_frames: int,
                     generator: Optional[np.random.Generator] = None) -> Clip:
    """A loop clip around one random pair of ``pairs`` (database ``LoopPair`` rows), consecutive
    frames, no augmentation: the demo's simple sampler (the trainer uses ``TrainingSet``)."""
    rng = generator if generator is not None else np.random.default_rng(0)
    usable = [p for p in pairs if p.gt_relative_pose is not None]
    if not usable:
        raise DataError(f"{sequence.path}: no loop pair with a ground-truth pose")
    pair = usable[int(rng.integers(len(usable)))]
    frames = legacy_loop_clip_frames(pair.i, pair.j, num_frames, len(sequence))
    in_clip = [(p.i, p.j, p.gt_relative_pose) for p in usable]
    return load_clip(sequence, frames, in_clip, is_loop_clip=True)
