"""DPVO's patchifier: encode frames, pick patch centres, cut out patch features.

Centroids are integers in 1/4-resolution pixels, x in {1, …, w−2} and y in {1, …, h−2}, so
every 3×3 window lies inside the feature map and the extraction (``autoloop.ops.patchify``)
amounts to plain integer indexing.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from autoloop.model.encoder import BasicEncoder4
from autoloop.ops.patchify import patchify

__all__ = ["Patchifier", "PatchifierOutput", "image_gradient_score", "CENTROID_STRATEGIES"]

#: Centre-selection strategies (upstream's ``CENTROID_SEL_STRAT`` values).
CENTROID_STRATEGIES = ("RANDOM", "GRADIENT_BIAS")

#: The encoders' output stride: feature pixel c covers image pixels 4c .. 4c+3.
FEATURE_STRIDE = 4


class PatchifierOutput(NamedTuple):
    """What :meth:`Patchifier.forward` returns (K = N·M patches, frame-major).

    Attributes:
        fmap: (B, N, 128, h, w) matching features of every frame, ÷ 4.
        gmap: (B, K, 128, P, P) matching features around each patch centre.
        imap: (B, K, D, 1, 1) context feature at each patch centre.
        patches: (B, K, 3, P, P) patch pixels with channels (x, y, inverse depth), x and y in
            1/4-resolution pixels.
        index: (K,) int64 frame of each patch (patch k belongs to frame k // M).
        colors: (B, K, 3) normalised BGR image value at each centre, or None.
        centroids: (B, N, M, 2) int64 patch centres (x, y), 1/4-resolution pixels.
    """

    fmap: torch.Tensor
    gmap: torch.Tensor
    imap: torch.Tensor
    patches: torch.Tensor
    index: torch.Tensor
    colors: torch.Tensor | None
    centroids: torch.Tensor


def image_gradient_score(images: torch.Tensor) -> torch.Tensor:
    """Upstream's gradient-magnitude map used to bias centre selection.

    De-normalises to 0..255, sums the three channels, takes forward differences on the
    [:-1, :-1] region, the magnitude ``sqrt(dx² + dy²)`` and a 4×4 average pool.

    Args:
        images: (B, N, 3, H, W) normalised images.

    Returns:
        (B, N, (H−1) // 4, (W−1) // 4) scores on the 1/4-resolution grid.
    """
    gray = ((images + 0.5) * (255.0 / 2)).sum(dim=2)
    dx = gray[..., :-1, 1:] - gray[..., :-1, :-1]
    dy = gray[..., 1:, :-1] - gray[..., :-1, :-1]
    magnitude = torch.sqrt(dx**2 + dy**2)
    return F.avg_pool2d(magnitude, FEATURE_STRIDE, FEATURE_STRIDE)


def gather_windows(maps: torch.Tensor, centroids: torch.Tensor, radius: int) -> torch.Tensor:
    """Square windows of a per-frame map around patch centres (via ``autoloop.ops.patchify``).

    Args:
        maps: (B, N, C, H, W).
        centroids: (B, N, M, 2) centres (x, y) in map pixels; integers in DPVO, where the
            result is plain indexing (sub-pixel centres are sampled bilinearly, taps outside
            the map read 0).
        radius: r; windows are (2r+1)².

    Returns:
        (B, N·M, C, 2r+1, 2r+1), rows = y, columns = x.
    """
    B, N, C, H, W = maps.shape
    M = centroids.shape[2]
    windows = patchify(maps.reshape(B * N, C, H, W), centroids.reshape(B * N, M, 2).to(maps.dtype), radius)
    return windows.reshape(B, N * M, C, 2 * radius + 1, 2 * radius + 1)


def pixel_grid(disps: torch.Tensor) -> torch.Tensor:
    """(B, N, h, w) inverse depths -> (B, N, 3, h, w) grid with channels (x, y, inverse depth)."""
    B, N, h, w = disps.shape
    y, x = torch.meshgrid(
        torch.arange(h, device=disps.device, dtype=disps.dtype),
        torch.arange(w, device=disps.device, dtype=disps.dtype),
        indexing="ij",
    )
    return torch.stack([x.expand(B, N, h, w), y.expand(B, N, h, w), disps], dim=2)


class Patchifier(nn.Module):
    """Encoders plus patch extraction (module name ``patchify`` in DPVO's state dict).

    Args:
        patch_size: P, side of the square patches (3).
        dim: context feature size D (384).
        match_dim: matching feature size (128).
    """

    def __init__(self, patch_size: int = 3, dim: int = 384, match_dim: int = 128):
        super().__init__()
        self.patch_size = patch_size
        self.fnet = BasicEncoder4(output_dim=match_dim, norm="instance")
        self.inet = BasicEncoder4(output_dim=dim, norm="none")

    def encode(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3, H, W) normalised images -> ``(fmap, imap)``, both divided by 4.

        Returns:
            fmap (B, N, 128, h, w) and imap (B, N, D, h, w), h, w = H/4, W/4.
        """
        return self.fnet(images, scale=0.25), self.inet(images, scale=0.25)

    def select_centroids(
        self,
        images: torch.Tensor,
        feature_hw: tuple[int, int],
        patches_per_image: int,
        strategy: str = "RANDOM",
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Draw integer patch centres.

        ``RANDOM``: ``patches_per_image`` uniform centres per frame. ``GRADIENT_BIAS``: three
        times as many uniform candidates, keep those with the highest
        :func:`image_gradient_score` (in ascending score order, as upstream; ties by draw
        order). x is drawn before y, as upstream.

        Args:
            images: (B, N, 3, H, W) normalised images (read only for ``GRADIENT_BIAS``).
            feature_hw: (h, w) of the feature maps.
            patches_per_image: M.
            strategy: one of :data:`CENTROID_STRATEGIES`.
            generator: random generator on the images' device (global one when omitted).

        Returns:
            (B, N, M, 2) int64 centres (x, y), x in [1, w−2], y in [1, h−2].
        """
        if strategy not in CENTROID_STRATEGIES:
            raise ValueError(f"centroid strategy must be one of {CENTROID_STRATEGIES}, got {strategy!r}")
        h, w = feature_hw
        if h < 3 or w < 3:
            raise ValueError(f"feature map {h}x{w} is too small for 3x3 patches (images must be at least 12x12)")
        B, N = images.shape[:2]
        device = images.device
        draws = patches_per_image if strategy == "RANDOM" else 3 * patches_per_image
        x = torch.randint(1, w - 1, (B, N, draws), device=device, generator=generator)
        y = torch.randint(1, h - 1, (B, N, draws), device=device, generator=generator)
        if strategy == "GRADIENT_BIAS":
            score_map = image_gradient_score(images)
            gh, gw = score_map.shape[-2:]
            flat = y.clamp(max=gh - 1) * gw + x.clamp(max=gw - 1)
            score = score_map.reshape(B, N, -1).gather(2, flat)
            best = torch.argsort(score, dim=2, stable=True)[..., -patches_per_image:]
            x, y = x.gather(2, best), y.gather(2, best)
        return torch.stack([x, y], dim=-1)

    def extract(
        self,
        fmap: torch.Tensor,
        imap: torch.Tensor,
        centroids: torch.Tensor,
        disps: torch.Tensor | None = None,
        images: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Cut out patch features at given centres.

        Args:
            fmap: (B, N, 128, h, w) matching features.
            imap: (B, N, D, h, w) context features.
            centroids: (B, N, M, 2) centres (x, y), any numeric dtype (integers in DPVO).
            disps: (B, N, h, w) inverse depth per pixel for the patch grid; ones if omitted.
            images: (B, N, 3, H, W) normalised images; when given, colours are sampled at the
                full-resolution pixel ``4·(c + 0.5)``.

        Returns:
            ``(gmap (B, K, 128, P, P), imap (B, K, D, 1, 1), patches (B, K, 3, P, P),
            colors (B, K, 3) or None)``, K = N·M, frame-major.
        """
        if centroids.dim() != 4 or centroids.shape[:2] != fmap.shape[:2] or centroids.shape[-1] != 2:
            raise ValueError(f"centroids must be (B, N, M, 2) matching fmap {tuple(fmap.shape[:2])}, got {tuple(centroids.shape)}")
        B, N, _, h, w = fmap.shape
        r = self.patch_size // 2
        if disps is None:
            disps = fmap.new_ones((B, N, h, w))
        elif tuple(disps.shape) != (B, N, h, w):
            raise ValueError(f"disps must be (B, N, h, w) = {(B, N, h, w)}, got {tuple(disps.shape)}")
        gmap = gather_windows(fmap, centroids, r)
        imap_patches = gather_windows(imap, centroids, 0)
        patches = gather_windows(pixel_grid(disps.to(fmap.dtype)), centroids, r)
        colors = None
        if images is not None:
            full_res = FEATURE_STRIDE * (centroids.to(images.dtype) + 0.5)
            colors = gather_windows(images, full_res, 0).view(B, -1, 3)
        return gmap, imap_patches, patches, colors

    def forward(
        self,
        images: torch.Tensor,
        patches_per_image: int = 80,
        disps: torch.Tensor | None = None,
        strategy: str = "RANDOM",
        return_colors: bool = False,
        generator: torch.Generator | None = None,
    ) -> PatchifierOutput:
        """Encode frames and extract ``patches_per_image`` patches from each.

        Args:
            images: (B, N, 3, H, W) normalised images (see ``normalize_images``), H and W
                multiples of 4.
            patches_per_image: M.
            disps: (B, N, H/4, W/4) inverse depths for the patch grid; ones if omitted.
            strategy: ``"RANDOM"`` or ``"GRADIENT_BIAS"``.
            return_colors: also sample the image colour at each centre.
            generator: random generator for centre selection (on the images' device).

        Returns:
            :class:`PatchifierOutput`.
        """
        fmap, imap = self.encode(images)
        h, w = fmap.shape[-2:]
        centroids = self.select_centroids(images, (h, w), patches_per_image, strategy, generator)
        gmap, imap_patches, patches, colors = self.extract(
            fmap, imap, centroids, disps, images if return_colors else None
        )
        N = images.shape[1]
        index = torch.arange(N, device=images.device).repeat_interleave(patches_per_image)
        return PatchifierOutput(fmap, gmap, imap_patches, patches, index, colors, centroids)
