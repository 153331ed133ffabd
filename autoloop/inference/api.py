"""One-call VO for notebooks: ``run(frames, net_or_weights, config, intrinsics)``."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import torch

from autoloop.inference.config import VOConfig
from autoloop.inference.trajectory import Trajectory
from autoloop.inference.vo import VisualOdometry

__all__ = ["run", "load_network"]


def load_network(weights: str | Path | None, seed: int = 1234, device: str | torch.device = "cpu"):
    """The VO network in eval mode: ``weights`` (dpvo.pth or AutoLoop's, strict) or, when None,
    random weights drawn from ``seed`` without touching the global torch random state."""
    if weights is not None:
        from autoloop.model.checkpoint import load_model

        return load_model(weights).to(device).eval()
    from autoloop.model.dpvo_net import DPVONet

    state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    net = DPVONet()
    torch.random.set_rng_state(state)
    return net.to(device).eval()


def run(frames: Iterable, net_or_weights, config: VOConfig | None = None, intrinsics=None, *,
        device: str | torch.device = "cpu", seed: int = 1234, update=None, progress: bool = False) -> Trajectory:
    """Track ``(timestamp, image)`` pairs and return the trajectory.

    Args:
        frames: iterable of ``(timestamp, uint8 BGR image (H, W, 3) or (3, H, W))``.
        net_or_weights: a ``DPVONet``, a checkpoint path, or None (with an ``update`` that
            needs no features, e.g. an ``OracleUpdate``).
        config: :class:`VOConfig` (defaults when None).
        intrinsics: full-resolution ``(fx, fy, cx, cy)``.
        device, seed, update: as :class:`VisualOdometry`.
        progress: show a tqdm bar with frames/s.
    """
    if isinstance(net_or_weights, (str, Path)):
        from autoloop.model.checkpoint import load_model

        net = load_model(net_or_weights, map_location=torch.device(device))
    else:
        net = net_or_weights
    vo = VisualOdometry(net, config, intrinsics, device=device, seed=seed, update=update)
    iterator = frames
    if progress:
        from tqdm import tqdm

        iterator = tqdm(frames, desc="VO", unit="frame")
    for timestamp, image in iterator:
        vo.track(timestamp, image)
    return vo.finish()
