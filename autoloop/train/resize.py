"""Resize a training clip before the forward: ``TrainConfig.max_image_width`` shrinks clips for
CPU runs, ``TrainConfig.image_scale`` resizes them as the VO resizes its frames.

Shrinking (``shrink_clip``): images are area-averaged, inverse depths take the nearest sample (no blending across depth
edges, as DPVO's zoom does), and all four intrinsics are multiplied by the factor (DPVO's
convention for its own resizing); then right/bottom are cropped to multiples of 4. Poses,
depth values and loop pairs do not change, so the clip's units and loss targets stay valid.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import torch
import torch.nn.functional as F

from autoloop.geometry.camera import resized_intrinsics
from autoloop.inference.frames import resize_frame

__all__ = ["shrink_clip", "scale_clip"]


def shrink_clip(clip, max_width: Optional[int]):
    """``clip`` with its width at most ``max_width`` (aspect kept); the clip itself when it fits.

    Args:
        clip: an ``autoloop.sampling.Clip`` (images (N, 3, H, W), inverse_depth (N, H, W),
            intrinsics (N, 4)).
        max_width: the largest width (a multiple of 4 is best); None: no change.
    """
    height, width = clip.images.shape[-2:]
    if max_width is None or width <= max_width:
        return clip
    factor = max_width / width
    new_w = max(4, int(round(width * factor)) // 4 * 4)
    new_h = max(4, int(round(height * factor)) // 4 * 4)
    sx, sy = new_w / width, new_h / height
    images = F.interpolate(clip.images, size=(new_h, new_w), mode="area")
    inverse_depth = F.interpolate(clip.inverse_depth[:, None], size=(new_h, new_w), mode="nearest")[:, 0]
    scale = torch.tensor([sx, sy, sx, sy], dtype=clip.intrinsics.dtype, device=clip.intrinsics.device)
    return dataclasses.replace(clip, images=images.contiguous(), inverse_depth=inverse_depth.contiguous(),
                               intrinsics=clip.intrinsics * scale)


def scale_clip(clip, factor: float):
    """``clip`` resized by ``factor`` exactly as ``VOConfig.image_scale`` resizes the VO's frames
    (:func:`~autoloop.inference.frames.resize_frame`: bilinear, whole grey levels; intrinsics with
    pixel centres kept), inverse depths by their nearest sample; the clip itself at 1. Poses,
    depth values and loop pairs do not change.

    Args:
        clip: an ``autoloop.sampling.Clip``.
        factor: the resize factor; the resized size must stay a multiple of 4 (checked by the model).
    """
    if factor == 1.0:
        return clip
    images = resize_frame(clip.images, factor)
    inverse_depth = F.interpolate(clip.inverse_depth[:, None], size=images.shape[-2:], mode="nearest")[:, 0]
    intrinsics = resized_intrinsics(clip.intrinsics, factor).to(clip.intrinsics.dtype)
    return dataclasses.replace(clip, images=images.contiguous(), inverse_depth=inverse_depth.contiguous(),
                               intrinsics=intrinsics)

