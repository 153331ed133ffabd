"""DPVO's training augmentation (``RGBDAugmentor``, ``dpvo_facts.md`` §f), seeded, in torch/kornia.

1. With probability ``color_prob`` (0.5), one colour transform shared by all frames of the
   clip (DPVO tiles the frames side by side and transforms the mosaic): the four jitters of
   torchvision's ``ColorJitter`` in a random order — brightness ``x·b``; contrast
   ``c·x + (1−c)·mean gray``, the mean over the whole clip; saturation ``s·x + (1−s)·gray``;
   hue shifted by ``h`` turns in HSV — then grayscale (p 0.1) and invert (p 0.1). It runs in
   RGB on 0..1 with values clamped to [0, 1] and rounded to 8 bits after each step (DPVO goes
   through PIL images), and gives BGR 0..255 back.
2. With probability ``zoom_prob`` (0.8), a zoom ``s = 2^U(0, max_zoom_log2)``: images bicubic
   (then clamped to 0..255, which DPVO omits), inverse depths nearest, all four intrinsics × s
   (DPVO's approximation); then always a centre crop back to the input size, ``cx −= x0``,
   ``cy −= y0``.

Every draw comes from the caller's ``torch.Generator`` in a fixed order, so a clip is a pure
function of the generator's state.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from kornia.color import hsv_to_rgb, rgb_to_hsv

from autoloop.sampling.config import AugmentConfig

__all__ = ["augment_clip", "adjust_brightness", "adjust_contrast", "adjust_saturation", "adjust_hue", "grayscale"]


def _uniform(low: float, high: float, generator: torch.Generator) -> float:
    return float(low + (high - low) * torch.rand((), generator=generator, dtype=torch.float64))


def _quantise(x: torch.Tensor) -> torch.Tensor:
    return (x.clamp(0.0, 1.0) * 255.0).round() / 255.0


def grayscale(rgb: torch.Tensor) -> torch.Tensor:
    """ITU-R 601-2 luma (PIL's ``L``) of (..., 3, H, W) RGB, shape (..., 1, H, W)."""
    r, g, b = rgb.unbind(-3)
    return (0.299 * r + 0.587 * g + 0.114 * b).unsqueeze(-3)


def adjust_brightness(rgb: torch.Tensor, factor: float) -> torch.Tensor:
    return rgb * factor


def adjust_contrast(rgb: torch.Tensor, factor: float) -> torch.Tensor:
    """Blend with the mean gray level of the whole clip (one mosaic in DPVO)."""
    return factor * rgb + (1.0 - factor) * grayscale(rgb).mean()


def adjust_saturation(rgb: torch.Tensor, factor: float) -> torch.Tensor:
    return factor * rgb + (1.0 - factor) * grayscale(rgb)


def adjust_hue(rgb: torch.Tensor, shift: float) -> torch.Tensor:
    """Rotate the hue by ``shift`` turns (fraction of the colour wheel)."""
    hsv = rgb_to_hsv(rgb)
    hue = torch.remainder(hsv[..., 0:1, :, :] + shift * 2.0 * math.pi, 2.0 * math.pi)
    return hsv_to_rgb(torch.cat([hue, hsv[..., 1:, :, :]], dim=-3))


def _color(images_bgr: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator, record: dict) -> torch.Tensor:
    rgb = _quantise(images_bgr.flip(-3) / 255.0)
    order = torch.randperm(4, generator=generator).tolist()
    b = _uniform(1 - cfg.brightness, 1 + cfg.brightness, generator)
    c = _uniform(1 - cfg.contrast, 1 + cfg.contrast, generator)
    s = _uniform(1 - cfg.saturation, 1 + cfg.saturation, generator)
    h = _uniform(-cfg.hue, cfg.hue, generator)
    ops = [lambda x: adjust_brightness(x, b), lambda x: adjust_contrast(x, c),
           lambda x: adjust_saturation(x, s), lambda x: adjust_hue(x, h)]
    for k in order:
        rgb = _quantise(ops[k](rgb))
    gray = bool(torch.rand((), generator=generator) < cfg.grayscale_prob)
    if gray:
        rgb = _quantise(grayscale(rgb).expand_as(rgb))
    invert = bool(torch.rand((), generator=generator) < cfg.invert_prob)
    if invert:
        rgb = 1.0 - rgb
    record.update(color_order=order, brightness=b, contrast=c, saturation=s, hue=h, grayscale=gray, invert=invert)
    return rgb.flip(-3) * 255.0


def _zoom(images, inverse_depth, intrinsics, scale):
    n, _, height, width = images.shape
    h1, w1 = int(scale * height), int(scale * width)
    images = F.interpolate(images, (h1, w1), mode="bicubic", align_corners=False).clamp_(0.0, 255.0)
    inverse_depth = F.interpolate(inverse_depth[:, None], (h1, w1), mode="nearest")[:, 0]
    y0, x0 = (h1 - height) // 2, (w1 - width) // 2
    intrinsics = intrinsics * scale
    intrinsics[:, 2] -= x0
    intrinsics[:, 3] -= y0
    return (images[:, :, y0:y0 + height, x0:x0 + width].contiguous(),
            inverse_depth[:, y0:y0 + height, x0:x0 + width].contiguous(), intrinsics)


def augment_clip(images: torch.Tensor, inverse_depth: torch.Tensor, intrinsics: torch.Tensor, cfg: AugmentConfig,
                 generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """Apply DPVO's augmentation to one clip.

    Args:
        images: (N, 3, H, W) float BGR 0..255.
        inverse_depth: (N, H, W).
        intrinsics: (N, 4) ``fx, fy, cx, cy``.
        cfg: the options.
        generator: source of every random draw.

    Returns:
        ``(images, inverse_depth, intrinsics, record)``, same shapes; ``record`` says what was
        applied (for logging and tests).
    """
    record: dict = {"color": False, "zoom": 1.0}
    if not cfg.enabled:
        return images, inverse_depth, intrinsics, record
    intrinsics = intrinsics.clone()
    if bool(torch.rand((), generator=generator) < cfg.color_prob):
        record["color"] = True
        images = _color(images, cfg, generator, record)
    if bool(torch.rand((), generator=generator) < cfg.zoom_prob):
        scale = 2.0 ** _uniform(0.0, cfg.max_zoom_log2, generator)
        record["zoom"] = scale
        images, inverse_depth, intrinsics = _zoom(images, inverse_depth, intrinsics, scale)
    return images, inverse_depth, intrinsics, record
