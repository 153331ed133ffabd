"""DPVO's matching (``fnet``) and context (``inet``) encoders, and the input normalisation.

Both are ``BasicEncoder4``: a stride-2 7×7 convolution, two residual stages (the second at
stride 2) and a 1×1 output convolution, so an H×W image gives an H/4 × W/4 feature map.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from autoloop.model.blocks import ResidualBlock, make_norm

__all__ = ["BasicEncoder4", "normalize_images"]


def normalize_images(images_bgr: torch.Tensor) -> torch.Tensor:
    """Map raw BGR intensities 0..255 to DPVO's network input range [-0.5, 1.5].

    This is the one place the normalisation ``2 · (x / 255) − 0.5`` lives; the encoders
    expect its output (upstream applies it outside the encoders too).

    Args:
        images_bgr: (..., 3, H, W) BGR images, uint8 or float with values in 0..255.

    Returns:
        Tensor of the same shape; float32 for integer input, else the input's dtype.
    """
    if not torch.is_floating_point(images_bgr):
        images_bgr = images_bgr.float()
    return 2.0 * (images_bgr / 255.0) - 0.5


class BasicEncoder4(nn.Module):
    """Feature encoder with output stride 4.

    Args:
        output_dim: channels of the output map (128 for ``fnet``, 384 for ``inet``).
        norm: ``"instance"`` (``fnet``) or ``"none"`` (``inet``).
        base_dim: channels of the first stage (32; the second stage has twice as many).
    """

    def __init__(self, output_dim: int = 128, norm: str = "instance", base_dim: int = 32):
        super().__init__()
        self.conv1 = nn.Conv2d(3, base_dim, kernel_size=7, stride=2, padding=3)
        self.norm1 = make_norm(norm, base_dim)
        self.relu1 = nn.ReLU(inplace=True)
        self.layer1 = nn.Sequential(
            ResidualBlock(base_dim, base_dim, norm, stride=1), ResidualBlock(base_dim, base_dim, norm, stride=1)
        )
        self.layer2 = nn.Sequential(
            ResidualBlock(base_dim, 2 * base_dim, norm, stride=2),
            ResidualBlock(2 * base_dim, 2 * base_dim, norm, stride=1),
        )
        self.conv2 = nn.Conv2d(2 * base_dim, output_dim, kernel_size=1)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Upstream's initialisation: Kaiming-normal conv weights (fan_out, ReLU), default biases."""
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
        """Encode a batch of normalised image sequences.

        Args:
            images: (B, N, 3, H, W) normalised images (see :func:`normalize_images`).
            scale: factor on the output, folded into the last (1×1) convolution's weight and
                bias instead of a pass over the map; for a power of two (the patchifier's
                1/4) the result is bit-identical to scaling the output.

        Returns:
            (B, N, output_dim, ceil(H/4), ceil(W/4)) features (exactly H/4 × W/4 when H and W
            are multiples of 4), with channels-last strides when no gradient is recorded.
            Not yet divided by 4: the patchifier does that.
        """
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be (B, N, 3, H, W), got {tuple(images.shape)}")
        B, N = images.shape[:2]
        x = images.reshape(B * N, *images.shape[2:])
        if not torch.is_grad_enabled():
            # inference runs channels-last: oneDNN's convolutions are faster on it (the context
            # encoder 2x on CPU), the norm has a channels-last kernel, and the VO's feature
            # buffers store channels-last maps without a transpose. Training keeps the
            # contiguous layout: the norm's kernel is forward-only, and forward + backward
            # measured the same either way on a tiny clip (10 frames of 96x128).
            # clone, not contiguous(): a permuted HWC image already "is" channels-last with a
            # batch stride oneDNN does not take as such (its output would come back NCHW)
            x = x.clone(memory_format=torch.channels_last)
        x = self.relu1(self.norm1(self.conv1(x)))
        x = self.layer2(self.layer1(x))
        if scale == 1.0:
            x = self.conv2(x)
        else:
            x = F.conv2d(x, self.conv2.weight * scale, self.conv2.bias * scale)
        return x.view(B, N, *x.shape[1:])
