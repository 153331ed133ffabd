"""``SyntheticConfig``: every option of the synthetic loop-scene generator.

Load with ``autoloop.config.load_config(SyntheticConfig, "configs/synthetic.yaml", overrides)``.
Every field changes the written bytes, so the resolved config is stored with each sequence
(``synthetic.yaml``) and an existing sequence made with another config is never silently reused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

__all__ = ["SyntheticConfig", "WORLDS", "PATHS", "REVISITING_PATHS"]

#: World types (``mixed`` alternates room and street by sequence index).
WORLDS = ("room", "street")
#: Camera path types (``mixed`` cycles through them by sequence index).
PATHS = ("loop", "figure8", "back_and_forth", "revisit", "straight")
#: The path types that come back to places already seen.
REVISITING_PATHS = ("loop", "figure8", "back_and_forth", "revisit")

#: Per-world defaults used when ``speed`` / ``clearance`` are left at None.
WORLD_DEFAULT_SPEED = {"room": 0.1, "street": 0.25}
WORLD_DEFAULT_CLEARANCE = {"room": 1.0, "street": 2.5}
#: Smallest width (m) of the block a closed path goes around, per world.
WORLD_MIN_BLOCK = {"room": 1.0, "street": 6.0}


@dataclass(frozen=True)
class SyntheticConfig:
    """Options of :func:`autoloop.data.synthetic.generate` (all lengths in metres)."""

    #: number of sequences written, folders ``<world>_<path>_<index:03d>`` under the output folder.
    num_sequences: int = 1
    #: frames per sequence. With ``trajectory_file``: at most this many poses are used
    #: (after ``trajectory_stride``); 0 means all of them.
    frames: int = 300
    #: image width in pixels (intrinsics fx = cx = 320 * width / 640).
    width: int = 640
    #: image height in pixels (intrinsics fy = 320 * height / 480, cy = 240 * height / 480).
    height: int = 480
    #: master seed; sequence ``i`` uses the seed pair (seed, i), so the same seed gives the same bytes.
    seed: int = 0
    #: world type: 'room' (a closed hall with pillars, crates and shelves), 'street' (building
    #: blocks along streets under a sky box) or 'mixed' (room for even indices, street for odd).
    world: Literal["room", "street", "mixed"] = "room"
    #: camera path: 'loop' (laps around a block), 'figure8', 'back_and_forth' (there and back
    #: along the same corridor), 'revisit' (laps where later laps look sideways), 'straight'
    #: (no revisit) or 'mixed' (cycles through these by index). Ignored with ``trajectory_file``.
    path: Literal["loop", "figure8", "back_and_forth", "revisit", "straight", "mixed"] = "loop"
    #: camera speed in metres per frame; None = world default (room 0.1, street 0.25).
    speed: Optional[float] = None
    #: number of times a closed path is travelled (round trips for 'back_and_forth'; at least 2 for
    #: 'revisit'); the path is sized so that ``frames * speed`` covers this many laps (but never
    #: smaller than the world allows).
    laps: int = 2
    #: camera height above the floor for generated paths.
    camera_height: float = 1.5
    #: minimum horizontal distance from every camera position to walls and obstacles;
    #: None = world default (room 1.0, street 2.5). Keeps depths away from zero.
    clearance: Optional[float] = None
    #: scale of the smooth head motion added to generated paths (yaw/pitch/roll of a few degrees,
    #: small sway and bob); 0 gives planar motion with the camera looking along the path.
    wobble: float = 1.0
    #: follow the camera-to-world poses of this file instead of a generated path.
    trajectory_file: Optional[Path] = None
    #: format of ``trajectory_file``: 'tum', 'kitti', 'tartanair' or 'euroc' (an ASL
    #: ``state_groundtruth_estimate0/data.csv``: body poses, moved to cam0 by EuRoC's T_BS).
    trajectory_format: Literal["tum", "kitti", "tartanair", "euroc"] = "tartanair"
    #: keep every k-th pose of ``trajectory_file``.
    trajectory_stride: int = 1
    #: rotate the trajectory upright, scale its horizontal extent to ``trajectory_extent`` and
    #: centre it (the world is then built around it); False uses the poses unchanged.
    fit_trajectory: bool = True
    #: horizontal extent (largest side of the bounding box) of a fitted trajectory.
    trajectory_extent: float = 16.0
    #: the trajectory file's up direction: 'format' (TUM and EuRoC: +z, KITTI and TartanAir: -y after the
    #: NED conversion), 'camera' (opposite of the mean camera y axis) or an axis '+x' ... '-z'.
    trajectory_up: Literal["format", "camera", "+x", "-x", "+y", "-y", "+z", "-z"] = "format"
    #: finest texture resolution in texels per metre at 640 pixels width (scaled with the focal
    #: length); surfaces the camera never comes close to get proportionally coarser textures.
    texture_density: float = 80.0
    #: cap on the number of finest-level texels of one world (memory: 4 bytes per texel with mipmaps).
    max_texels: int = 32_000_000
    #: PNG compression level 0-9 (1: fast, about 25 % smaller than 0).
    png_compression: int = 1
    #: on-disk layout: 'tartanair' (image_left/, depth_left/, pose_left.txt) or a benchmark's own
    #: layout, 'kitti', 'euroc', 'tum', 'icl-nuim' (see autoloop/data/synthetic/layouts.py), read by
    #: autoloop.data.benchmarks; intrinsics are then the benchmark's, scaled to width x height.
    layout: Literal["tartanair", "kitti", "euroc", "tum", "icl-nuim"] = "tartanair"
    #: folder name of the sequence (only with num_sequences 1); None = the default: tartanair
    #: '<world>_<path>_<index:03d>', otherwise the benchmark's index-th sequence name (KITTI '00',
    #: EuRoC 'MH_01_easy', TUM 'rgbd_dataset_freiburg1_xyz', ICL-NUIM 'living_room_traj0_frei_png').
    sequence_name: Optional[str] = None
    #: replace existing sequences whose stored config differs (otherwise that is an error);
    #: sequences with the same config are always skipped, so an interrupted run resumes.
    overwrite: bool = False

    def __post_init__(self):
        checks = [
            (self.num_sequences >= 1, f"num_sequences must be >= 1, got {self.num_sequences}"),
            (self.frames >= 0, f"frames must be >= 0, got {self.frames}"),
            (self.frames > 0 or self.trajectory_file is not None,
             "frames must be > 0 without a trajectory_file (0 means 'all poses of the file')"),
            (16 <= self.width <= 4096 and 16 <= self.height <= 4096,
             f"width and height must be in [16, 4096], got {self.width}x{self.height}"),
            (self.speed is None or 0 < self.speed <= 5, f"speed must be in (0, 5] m per frame, got {self.speed}"),
            (self.laps >= 1, f"laps must be >= 1, got {self.laps}"),
            (0.3 <= self.camera_height <= 20, f"camera_height must be in [0.3, 20], got {self.camera_height}"),
            (self.clearance is None or 0.3 <= self.clearance <= 20,
             f"clearance must be in [0.3, 20] m, got {self.clearance}"),
            (0 <= self.wobble <= 5, f"wobble must be in [0, 5], got {self.wobble}"),
            (self.trajectory_stride >= 1, f"trajectory_stride must be >= 1, got {self.trajectory_stride}"),
            (self.trajectory_extent > 0, f"trajectory_extent must be > 0, got {self.trajectory_extent}"),
            (1 <= self.texture_density <= 1000, f"texture_density must be in [1, 1000], got {self.texture_density}"),
            (self.max_texels >= 1 << 16, f"max_texels must be >= 65536, got {self.max_texels}"),
            (0 <= self.png_compression <= 9, f"png_compression must be in 0..9, got {self.png_compression}"),
            (self.sequence_name is None or self.num_sequences == 1,
             f"sequence_name names one sequence; it needs num_sequences 1, got {self.num_sequences}"),
            (self.sequence_name is None or (self.sequence_name.strip("/") != "" and ".." not in self.sequence_name),
             f"sequence_name must be a relative folder name, got {self.sequence_name!r}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def world_for(self, index: int) -> str:
        """World type of sequence ``index`` (resolves 'mixed')."""
        return WORLDS[index % len(WORLDS)] if self.world == "mixed" else self.world

    def path_for(self, index: int) -> str:
        """Path type of sequence ``index`` (resolves 'mixed'; 'trajectory' with a trajectory file)."""
        if self.trajectory_file is not None:
            return "trajectory"
        return PATHS[index % len(PATHS)] if self.path == "mixed" else self.path

    def speed_for(self, world: str) -> float:
        return self.speed if self.speed is not None else WORLD_DEFAULT_SPEED[world]

    def clearance_for(self, world: str) -> float:
        return self.clearance if self.clearance is not None else WORLD_DEFAULT_CLEARANCE[world]
