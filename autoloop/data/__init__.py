"""Data: the TartanAir reader, trajectory files and the synthetic loop-scene generator.

Names are imported lazily (nothing heavy happens at ``import autoloop.data``)::

    from autoloop.data import TartanAirSequence, find_sequences, read_trajectory
    from autoloop.data.synthetic import SyntheticConfig, generate
"""

from __future__ import annotations

from autoloop.utils.lazy import lazy_exports

_LAZY = {
    "DatasetError": "autoloop.data.trajectory_io",
    "TrajectoryFormatError": "autoloop.data.trajectory_io",
    "Trajectory": "autoloop.data.trajectory_io",
    "read_trajectory": "autoloop.data.trajectory_io",
    "read_tum": "autoloop.data.trajectory_io",
    "read_kitti": "autoloop.data.trajectory_io",
    "read_tartanair": "autoloop.data.trajectory_io",
    "ned_to_camera_frame": "autoloop.data.trajectory_io",
    "camera_frame_to_ned": "autoloop.data.trajectory_io",
    "DEPTH_SCALE": "autoloop.data.tartanair",
    "DEFAULT_INTRINSICS": "autoloop.data.tartanair",
    "TartanAirSequence": "autoloop.data.tartanair",
    "find_sequences": "autoloop.data.tartanair",
    "scaled_intrinsics": "autoloop.data.tartanair",
    "sequence_intrinsics": "autoloop.data.tartanair",
    "INTRINSICS_FILE": "autoloop.data.tartanair",
    "SyntheticConfig": "autoloop.data.synthetic",
    "generate_synthetic": ("autoloop.data.synthetic", "generate"),
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _LAZY)
