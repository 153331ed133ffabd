"""Synthetic loop scenes: a seeded ray caster writing TartanAir-layout sequences, or sequences in
the on-disk layout of KITTI, EuRoC, TUM RGB-D or ICL-NUIM (``SyntheticConfig(layout=...)``).

    >>> from autoloop.data.synthetic import SyntheticConfig, generate
    >>> folders = generate("out", SyntheticConfig(frames=60, width=128, height=96))  # doctest: +SKIP

Modules: ``config`` (options), ``paths`` (camera paths, fitted trajectories), ``world`` (boxes,
cylinders and the enclosure), ``textures`` (procedural mipmapped atlas), ``render`` (the ray
caster, pinhole or with lens distortion), ``writer`` (atomic, resumable output), ``layouts`` (the
benchmark layouts), ``bench`` (frames per second).
"""

from autoloop.data.synthetic.config import PATHS, REVISITING_PATHS, WORLDS, SyntheticConfig
from autoloop.data.synthetic.writer import Scene, generate, generate_sequence, main, plan_scene, sequence_name

__all__ = [
    "SyntheticConfig",
    "WORLDS",
    "PATHS",
    "REVISITING_PATHS",
    "Scene",
    "plan_scene",
    "sequence_name",
    "generate",
    "generate_sequence",
    "main",
]
