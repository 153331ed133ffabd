"""Streaming visual odometry: DPVO's inference system on AutoLoop's network and kernels.

    from autoloop.config import load_config
    from autoloop.inference import VisualOdometry, VOConfig
    cfg = load_config(VOConfig, "configs/vo/default.yaml")
    vo = VisualOdometry(net, cfg, intrinsics=(fx, fy, cx, cy), device="cpu", seed=1234)
    for t, image in frames:
        vo.track(t, image)                 # uint8 BGR, (H, W, 3) or (3, H, W)
    trajectory = vo.finish()               # Trajectory: timestamps, camera_to_world SE3
    trajectory.to_tum("traj.txt")

Submodules are imported on first attribute access.
"""

from __future__ import annotations

from autoloop.utils.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "VisualOdometry": "autoloop.inference.vo",
    "UpdateInputs": "autoloop.inference.vo",
    "NetworkUpdate": "autoloop.inference.vo",
    "VOConfig": "autoloop.inference.config",
    "resolve_precision": "autoloop.inference.config",
    "Trajectory": "autoloop.inference.trajectory",
    "OracleUpdate": "autoloop.inference.oracle",
    "run": "autoloop.inference.api",
    "flow_magnitude": "autoloop.inference.projection",
    "reproject": "autoloop.inference.projection",
})
