"""``VOConfig``: the settings of the streaming visual odometry (DPVO's inference config).

Field names are DPVO's YAML keys in lower case (``PATCHES_PER_FRAME`` -> ``patches_per_frame``);
the defaults are upstream ``dpvo/config.py``'s, ``configs/vo/default.yaml`` and
``configs/vo/fast.yaml`` set upstream's two YAMLs. Values upstream hard-codes in its
inference loop (8 initial frames, 12 rounds, the 2 px motion probe, BA damping) are fields
too, with upstream's values as defaults, so that nothing is a magic number in the code.

    cfg = load_config(VOConfig, "configs/vo/default.yaml", ["patches_per_frame=64"])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from autoloop.model.precision import PRECISIONS, autocast_dtype

__all__ = ["VOConfig", "resolve_precision", "PRECISIONS"]


@dataclass(frozen=True)
class VOConfig:
    """DPVO inference settings; all window sizes count keyframes (graph frames)."""

    #: BUFFER_SIZE: capacity of the pose/patch buffers in keyframes (raises when exceeded)
    buffer_size: int = 4096
    #: PATCHES_PER_FRAME: patches drawn per frame (M)
    patches_per_frame: int = 80
    #: REMOVAL_WINDOW: after each frame, edges whose patch comes from a keyframe older than
    #: n - removal_window are dropped
    removal_window: int = 20
    #: OPTIMIZATION_WINDOW: BA frees the poses [max(1, n - optimization_window), n)
    optimization_window: int = 12
    #: PATCH_LIFETIME: a new frame is seen by the patches of the previous lifetime - 1
    #: keyframes, and its own patches see the last lifetime keyframes (itself included)
    patch_lifetime: int = 12
    #: KEYFRAME_INDEX: the removal candidate is keyframe k = n - keyframe_index
    keyframe_index: int = 4
    #: KEYFRAME_THRESH: remove k when the mean flow between k-1 and k+1 (both directions,
    #: 1/4-resolution pixels) is below this
    keyframe_thresh: float = 12.5
    #: weight beta of the full-motion flow in the keyframe flow (1 - beta: translation only)
    keyframe_flow_beta: float = 0.5
    #: MOTION_MODEL: "DAMPED_LINEAR" (extrapolate the last relative motion) or
    #: "CONSTANT_POSE" (start from the previous keyframe's pose)
    motion_model: Literal["DAMPED_LINEAR", "CONSTANT_POSE"] = "DAMPED_LINEAR"
    #: MOTION_DAMPING: fraction of the last relative motion extrapolated (times the ratio of
    #: the last two timestamp gaps)
    motion_damping: float = 0.5
    #: CENTROID_SEL_STRAT: "RANDOM" or "GRADIENT_BIAS" patch centres
    centroid_sel_strat: Literal["RANDOM", "GRADIENT_BIAS"] = "RANDOM"
    #: arithmetic of encoders, context features and update operator: "auto" (fp16 on CUDA as
    #: DPVO's MIXED_PRECISION; on a CPU bf16 where it has native bf16 products (AMX or
    #: avx512_bf16, confirmed by a short timed product), else fp32), "fp32", "bf16", "fp16".
    #: BA and poses are always float32; on CPUs the matching features and the correlation
    #: too (the kernel's precision). Measured at 480x640 on a 2-core AMX CPU: 2.8 frames/s in
    #: bf16, 1.8-2.0 in fp32
    precision: Literal["auto", "fp32", "bf16", "fp16"] = "auto"
    #: keyframes collected before the graph is first optimised (upstream: 8)
    init_frames: int = 8
    #: update rounds run once init_frames keyframes exist (upstream: 12)
    init_iterations: int = 12
    #: update rounds run by finish() (upstream: 12)
    final_iterations: int = 12
    #: update rounds after each new keyframe once initialised (upstream: 1); each round lets
    #: the network correct its flow again from the poses and depths the last BA left
    iterations_per_frame: int = 1
    #: before initialisation a frame is skipped when the median flow correction of a probe
    #: update is below this (1/4-resolution pixels; upstream: 2.0)
    motion_probe_thresh: float = 2.0
    #: frames of features kept in the ring buffers (upstream: 36); must exceed patch_lifetime
    #: plus keyframe_index
    feature_memory: int = 36
    #: Gauss-Newton iterations per BA call (upstream: 2)
    ba_iterations: int = 2
    #: damping of the inverse-depth diagonal in BA (upstream: 1e-4)
    ba_lmbda: float = 1e-4
    #: additive damping of the pose system's diagonal in BA (upstream CUDA BA: 1.0)
    ba_ep: float = 1.0
    #: BA drops edges whose residual norm is this large or larger (upstream: 128)
    ba_max_residual: float = 128.0
    #: frames are resized by this factor (bilinear) before everything else, the intrinsics
    #: with them (pixel centres kept: c' = s (c + 1/2) - 1/2), so every pixel threshold above
    #: is in pixels of the resized frames; the trajectory is metric either way. A network whose
    #: 1/4-resolution grid is coarse for small frames tracks them better upsampled (README:
    #: the generated 160x120 scenes run at 2); the resized size must be a multiple of 4
    image_scale: float = 1.0

    def __post_init__(self):
        positive = ("buffer_size", "patches_per_frame", "removal_window", "optimization_window",
                    "patch_lifetime", "keyframe_index", "init_frames", "feature_memory",
                    "iterations_per_frame")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"VOConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("init_iterations", "final_iterations", "ba_iterations"):
            if getattr(self, name) < 0:
                raise ValueError(f"VOConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.keyframe_index < 2:
            raise ValueError(f"VOConfig.keyframe_index must be >= 2 (frames k-1 and k+1 are compared), "
                             f"got {self.keyframe_index}")
        if self.init_frames <= self.keyframe_index:
            raise ValueError(f"VOConfig.init_frames ({self.init_frames}) must exceed keyframe_index "
                             f"({self.keyframe_index})")
        if self.feature_memory <= self.patch_lifetime + self.keyframe_index:
            raise ValueError(f"VOConfig.feature_memory ({self.feature_memory}) must exceed patch_lifetime + "
                             f"keyframe_index ({self.patch_lifetime + self.keyframe_index}): older features "
                             "would be overwritten while edges still read them")
        if self.feature_memory < self.removal_window + 1:
            raise ValueError(f"VOConfig.feature_memory ({self.feature_memory}) must be at least "
                             f"removal_window + 1 ({self.removal_window + 1})")
        if self.removal_window < self.init_frames:
            # upstream then still holds edges older than the window at the first update after
            # initialisation and runs its global BA (a DPV-SLAM feature); plain VO has none
            raise ValueError(f"VOConfig.removal_window ({self.removal_window}) must be at least init_frames "
                             f"({self.init_frames})")
        if self.buffer_size <= self.init_frames:
            raise ValueError(f"VOConfig.buffer_size ({self.buffer_size}) must exceed init_frames")
        if not self.image_scale > 0.0:
            raise ValueError(f"VOConfig.image_scale must be > 0, got {self.image_scale}")
        if not 0.0 <= self.keyframe_flow_beta <= 1.0:
            raise ValueError(f"VOConfig.keyframe_flow_beta must be in [0, 1], got {self.keyframe_flow_beta}")


def resolve_precision(precision: str, device: torch.device | str) -> torch.dtype:
    """The compute dtype for ``precision`` on ``device`` (see ``VOConfig.precision``): the
    network's own rule (:func:`autoloop.model.precision.autocast_dtype`), float32 without autocast."""
    return autocast_dtype(precision, device) or torch.float32
