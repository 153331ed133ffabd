"""Frames resized before the VO (``VOConfig.image_scale``) and their intrinsics."""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["scaled_intrinsics", "resize_frame"]


def scaled_intrinsics(intrinsics, scale: float) -> list[float]:
    """``(fx, fy, cx, cy)`` of a frame resized by ``scale``: pixel centres stay where they are
    (the convention of ``F.interpolate(..., align_corners=False)``), so ``c' = s (c + 1/2) - 1/2``."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    s = float(scale)
    return [s * fx, s * fy, s * (cx + 0.5) - 0.5, s * (cy + 0.5) - 0.5]


def resize_frame(image: torch.Tensor, scale: float) -> torch.Tensor:
    """(3, H, W) uint8 frame resized by ``scale`` (bilinear, rounded back to uint8); itself at 1."""
    if scale == 1.0:
        return image
    height, width = image.shape[-2:]
    size = (int(round(height * scale)), int(round(width * scale)))
    resized = F.interpolate(image[None].float(), size=size, mode="bilinear", align_corners=False,
                            antialias=scale < 1.0)
    return resized[0].round_().clamp_(0, 255).to(image.dtype)

