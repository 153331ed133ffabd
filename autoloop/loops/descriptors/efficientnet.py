"""EfficientNet-B0 (Tan & Le 2019) written so that a torchvision state dict loads strictly.

Only the module tree and parameter names follow torchvision's layout (that is the format
users have ImageNet weights in: ``efficientnet_b0_rwightman-*.pth``); no torchvision import.

Key layout::

    features.0.{0: Conv2d 3->32 s2, 1: BatchNorm2d}          stem (SiLU)
    features.1 .. features.7                                  MBConv stages
        features.S.B.block.{...}                              one MBConv block:
            [expand 1x1 conv+BN+SiLU]  (absent when expand ratio is 1)
            depthwise kxk conv+BN+SiLU
            squeeze-excitation: fc1 (1x1 conv), fc2 (1x1 conv)
            project 1x1 conv+BN
    features.8.{0: Conv2d 320->1280, 1: BatchNorm2d}         head conv (SiLU)
    classifier.1: Linear 1280->1000                           (classifier.0 is Dropout)

Shapes: input ``(B, 3, H, W)`` normalised RGB; ``features`` output ``(B, 1280, H/32, W/32)``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["EfficientNetB0", "B0_STAGES", "stage_channels"]

#: (expand ratio, kernel, stride, in channels, out channels, blocks) of stages 1..7 (B0).
B0_STAGES = (
    (1, 3, 1, 32, 16, 1),
    (6, 3, 2, 16, 24, 2),
    (6, 5, 2, 24, 40, 2),
    (6, 3, 2, 40, 80, 3),
    (6, 5, 1, 80, 112, 3),
    (6, 5, 2, 112, 192, 4),
    (6, 3, 1, 192, 320, 1),
)


def stage_channels(num_stages: int) -> int:
    """Output channels after running ``features[:num_stages]`` (1..9)."""
    channels = [32] + [s[4] for s in B0_STAGES] + [1280]
    return channels[num_stages - 1]


class ConvBNAct(nn.Sequential):
    """Conv (no bias) -> BatchNorm -> optional SiLU, 'same' padding; children 0, 1, 2."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, groups: int = 1, act: bool = True):
        layers = [
            nn.Conv2d(cin, cout, kernel, stride, padding=(kernel - 1) // 2, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
        ]
        if act:
            layers.append(nn.SiLU(inplace=True))
        super().__init__(*layers)


class SqueezeExcitation(nn.Module):
    """Channel gating: ``x * sigmoid(fc2(silu(fc1(mean_hw(x)))))``."""

    def __init__(self, channels: int, squeeze: int):
        super().__init__()
        self.fc1 = nn.Conv2d(channels, squeeze, 1)
        self.fc2 = nn.Conv2d(squeeze, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.mean(dim=(2, 3), keepdim=True)
        s = torch.sigmoid(self.fc2(nn.functional.silu(self.fc1(s))))
        return x * s


class MBConv(nn.Module):
    """Inverted residual block with squeeze-excitation; residual when shapes allow."""

    def __init__(self, expand: int, kernel: int, stride: int, cin: int, cout: int):
        super().__init__()
        hidden = cin * expand
        layers: list[nn.Module] = []
        if hidden != cin:
            layers.append(ConvBNAct(cin, hidden, 1))
        layers.append(ConvBNAct(hidden, hidden, kernel, stride, groups=hidden))
        # squeeze width comes from the block *input* channels, as in the reference model
        layers.append(SqueezeExcitation(hidden, max(1, cin // 4)))
        layers.append(ConvBNAct(hidden, cout, 1, act=False))
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.block(x)
        # stochastic depth is identity at inference, so it is left out
        return out + x if self.residual else out


class EfficientNetB0(nn.Module):
    """EfficientNet-B0 classifier (5,288,548 parameters, as torchvision's).

    Args:
        num_classes: classifier outputs (1000 for ImageNet weights).
    """

    def __init__(self, num_classes: int = 1000):
        super().__init__()
        layers: list[nn.Module] = [ConvBNAct(3, 32, 3, stride=2)]
        for expand, kernel, stride, cin, cout, blocks in B0_STAGES:
            stage = [MBConv(expand, kernel, stride if b == 0 else 1, cin if b == 0 else cout, cout) for b in range(blocks)]
            layers.append(nn.Sequential(*stage))
        layers.append(ConvBNAct(320, 1280, 1))
        self.features = nn.Sequential(*layers)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.classifier = nn.Sequential(nn.Dropout(p=0.2, inplace=True), nn.Linear(1280, num_classes))

    def forward_features(self, x: torch.Tensor, num_stages: int = 9) -> torch.Tensor:
        """``(B, C, h, w)`` feature map after ``features[:num_stages]``."""
        for layer in self.features[:num_stages]:
            x = layer(x)
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, num_classes)`` logits."""
        x = self.avgpool(self.features(x)).flatten(1)
        return self.classifier(x)
