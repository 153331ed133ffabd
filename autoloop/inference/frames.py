"""Frames resized before the VO (``VOConfig.image_scale``); their intrinsics are
:func:`autoloop.geometry.camera.resized_intrinsics`."""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["resize_frame"]


def resize_frame(image: torch.Tensor, scale: float) -> torch.Tensor:
    """``(..., 3, H, W)`` frames (values 0..255, any dtype) resized by ``scale``: bilinear with pixel
    centres kept, antialiased when shrinking, rounded to whole grey levels as an 8-bit image would
    be, in the input's dtype; the input itself at ``scale`` 1.

    The trainer resizes its clips with the same function, so a network trained on resized clips
    sees exactly what the VO feeds it.
    """
    if scale == 1.0:
        return image
    height, width = image.shape[-2:]
    size = (int(round(height * scale)), int(round(width * scale)))
    batch = image.reshape(-1, *image.shape[-3:]).float()
    resized = F.interpolate(batch, size=size, mode="bilinear", align_corners=False, antialias=scale < 1.0)
    resized = resized.round_().clamp_(0, 255).to(image.dtype)
    return resized.reshape(*image.shape[:-2], *size)
