"""Plan, render and write synthetic sequences, atomically and resumably.

In the default TartanAir layout each sequence ``<out>/<world>_<path>_<index:03d>/`` holds::

    image_left/000000_left.png        RGB scene, written by OpenCV (BGR channel order in memory)
    depth_left/000000_left_depth.npy  float32 z-depth in metres
    pose_left.txt                     camera-to-world, NED rows ``tx ty tz qx qy qz qw``
    oracle_camera_to_world.txt, oracle_intrinsics.txt   the renderer's truth by image name
    autoloop_calibration.txt          only when not 640x480: the scaled camera ``fx fy cx cy``
    synthetic.yaml                    the config and index that produced it

``layout: kitti | euroc | tum | icl-nuim`` writes a benchmark's own layout instead
(:mod:`autoloop.data.synthetic.layouts`).

The poses written are the exact poses rendered, converted once by
:func:`autoloop.data.trajectory_io.camera_frame_to_ned`, so :class:`TartanAirSequence` gives them
back. A sequence is rendered into a hidden temporary folder and renamed when complete, so a
folder is either complete or absent; a rerun with the same config skips finished sequences.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from pathlib import Path

import numpy as np
import yaml

from autoloop.config import to_dict
from autoloop.data.synthetic.config import WORLD_MIN_BLOCK, SyntheticConfig
from autoloop.data.synthetic.layouts import (
    NATIVE_CAMERAS,
    default_sequence_name,
    layout_calibration,
    write_layout,
    write_renderer_truth,
)
from autoloop.data.synthetic.output import render_frames, write_png
from autoloop.data.synthetic.paths import fit_trajectory, generate_path
from autoloop.data.synthetic.render import Renderer
from autoloop.data.synthetic.truth import depth_stems
from autoloop.data.synthetic.textures import TextureAtlas, build_atlas, faces_worth_tiling
from autoloop.data.synthetic.world import FaceTable, World, build_world
from autoloop.data.tartanair import scaled_intrinsics
from autoloop.data.trajectory_io import DatasetError, format_tartanair_rows, read_trajectory

__all__ = ["Scene", "plan_scene", "sequence_name", "generate_sequence", "generate", "main",
           "renderer_truth_from_metadata", "META_FILE"]

GENERATOR_VERSION = 1
META_FILE = "synthetic.yaml"
# fields that do not change a sequence's bytes (left out of the stored config)
_NOT_STORED = ("num_sequences", "overwrite")


@dataclasses.dataclass
class Scene:
    """Everything needed to render one sequence.

    Attributes:
        index: sequence index.
        name: folder name.
        world_kind, path_kind: resolved world and path types.
        camera_to_world: ``(N, 7)`` float64 poses (camera axes, world y down) that are rendered.
        world, faces, atlas: geometry, face table and textures.
        intrinsics: ``(fx, fy, cx, cy)``.
        size: ``(width, height)``.
    """

    index: int
    name: str
    world_kind: str
    path_kind: str
    camera_to_world: np.ndarray
    world: World
    faces: FaceTable
    atlas: TextureAtlas
    intrinsics: tuple
    size: tuple

    def renderer(self) -> Renderer:
        return Renderer(self.world, self.faces, self.atlas, self.size[0], self.size[1], self.intrinsics)


def sequence_name(cfg: SyntheticConfig, index: int) -> str:
    """Folder name of sequence ``index``: ``cfg.sequence_name``, else ``<world>_<path>_<index:03d>``
    (TartanAir layout) or the benchmark's ``index``-th sequence name (other layouts)."""
    if cfg.sequence_name is not None:
        return cfg.sequence_name
    if cfg.layout != "tartanair":
        return default_sequence_name(cfg.layout, index)
    return f"{cfg.world_for(index)}_{cfg.path_for(index)}_{index:03d}"


def _sequence_folder(out_dir: Path, cfg: SyntheticConfig, name: str) -> Path:
    """Where a sequence lives: ``<out>/<name>``, for KITTI ``<out>/sequences/<name>``."""
    return out_dir / "sequences" / name if cfg.layout == "kitti" else out_dir / name


def _trajectory_poses(cfg: SyntheticConfig) -> np.ndarray:
    """The poses of ``cfg.trajectory_file`` (strided, at most ``cfg.frames``), placed in the world."""
    if cfg.trajectory_format == "euroc":
        from autoloop.geometry.pose_rows import matrices_to_pose_rows, pose_rows_to_matrices
        from autoloop.data.benchmarks.euroc import read_groundtruth_csv
        from autoloop.data.synthetic.layouts import EUROC_T_BS

        _, body = read_groundtruth_csv(Path(cfg.trajectory_file))
        camera_to_world = matrices_to_pose_rows(pose_rows_to_matrices(body) @ EUROC_T_BS)
    else:
        camera_to_world = read_trajectory(cfg.trajectory_file, cfg.trajectory_format).camera_to_world
    poses = camera_to_world[:: cfg.trajectory_stride]
    if cfg.frames > 0:
        poses = poses[: cfg.frames]
    return fit_trajectory(poses, cfg.trajectory_format, cfg.trajectory_up, cfg.trajectory_extent,
                          cfg.camera_height, fit=cfg.fit_trajectory)


def plan_scene(cfg: SyntheticConfig, index: int) -> Scene:
    """Build the camera path, the world around it and its textures for sequence ``index``.

    Deterministic: the path, world, shading and each face's texture use generators seeded with
    ``(cfg.seed, index, stage[, face])``.
    """
    world_kind, path_kind = cfg.world_for(index), cfg.path_for(index)
    clearance = cfg.clearance_for(world_kind)
    if cfg.trajectory_file is not None:
        poses = _trajectory_poses(cfg)
    else:
        poses = generate_path(path_kind, cfg.frames, cfg.speed_for(world_kind), cfg.laps, cfg.camera_height,
                              clearance, cfg.wobble, np.random.default_rng([cfg.seed, index, 0]),
                              WORLD_MIN_BLOCK[world_kind])
    world = build_world(world_kind, poses, clearance, np.random.default_rng([cfg.seed, index, 1]))
    if cfg.layout == "tartanair":
        intrinsics = scaled_intrinsics(cfg.width, cfg.height)
    else:
        intrinsics = tuple(float(v) for v in layout_calibration(cfg.layout, cfg.width, cfg.height).intrinsics)
    focal = float(np.sqrt(intrinsics[0] * intrinsics[1]))
    max_density = cfg.texture_density * cfg.width / 640.0
    untiled = world.faces(np.random.default_rng([cfg.seed, index, 2]), tile_size=math.inf)
    tile = faces_worth_tiling(untiled, poses[:, :3], focal, max_density)
    faces = world.faces(np.random.default_rng([cfg.seed, index, 2]), tile=tile)
    atlas = build_atlas(faces, poses[:, :3], focal, max_density, cfg.max_texels, (cfg.seed, index, 3))
    return Scene(index=index, name=sequence_name(cfg, index), world_kind=world_kind, path_kind=path_kind,
                 camera_to_world=poses, world=world, faces=faces, atlas=atlas, intrinsics=intrinsics,
                 size=(cfg.width, cfg.height))


def _meta(cfg: SyntheticConfig, index: int, frames: int) -> dict:
    stored = {k: v for k, v in to_dict(cfg).items() if k not in _NOT_STORED}
    return {"generator_version": GENERATOR_VERSION, "index": index, "frames": frames, "config": stored}


def _existing_matches(folder: Path, cfg: SyntheticConfig, index: int) -> bool:
    try:
        meta = yaml.safe_load((folder / META_FILE).read_text())
    except (OSError, yaml.YAMLError):
        return False
    want = _meta(cfg, index, 0)
    return isinstance(meta, dict) and all(meta.get(k) == want[k] for k in ("generator_version", "index", "config"))


def write_scene(scene: Scene, folder: Path, png_compression: int = 1, progress: bool = False) -> None:
    """Render every frame of ``scene`` into ``folder`` (not atomic; see :func:`generate_sequence`)."""
    (folder / "image_left").mkdir(parents=True)
    (folder / "depth_left").mkdir()

    def frame(i: int, image: np.ndarray, depth: np.ndarray) -> None:
        write_png(folder / "image_left" / f"{i:06d}_left.png", image, png_compression)
        np.save(folder / "depth_left" / f"{i:06d}_left_depth.npy", depth)

    render_frames(scene, scene.intrinsics, frame, progress)
    (folder / "pose_left.txt").write_text(format_tartanair_rows(scene.camera_to_world))


def generate_sequence(out_dir: str | Path, cfg: SyntheticConfig, index: int, progress: bool = False) -> Path:
    """Write sequence ``index`` under ``out_dir`` (skipped when already there with the same config).

    Args:
        out_dir: output folder (created).
        cfg: generator options.
        index: sequence index (seeds and, for 'mixed', world and path types).
        progress: show a per-frame progress bar.

    Returns:
        The sequence folder.

    Raises:
        DatasetError: the folder exists with another config and ``cfg.overwrite`` is False.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = sequence_name(cfg, index)
    final = _sequence_folder(out_dir, cfg, name)
    parent = final.parent
    parent.mkdir(parents=True, exist_ok=True)
    leaf = final.name
    if final.exists():
        if _existing_matches(final, cfg, index):
            return final
        if not cfg.overwrite:
            raise DatasetError(
                f"{final}: exists but was not made with this config (see its {META_FILE}); "
                f"choose another output folder or pass --overwrite"
            )
    for stale in parent.glob(f".{leaf}.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = parent / f".{leaf}.tmp-{os.getpid()}"
    try:
        scene = plan_scene(cfg, index)
        if cfg.layout == "tartanair":
            write_scene(scene, tmp, cfg.png_compression, progress)
            write_renderer_truth(tmp, [f"{i:06d}_left" for i in range(len(scene.camera_to_world))],
                                 scene.camera_to_world, scene.intrinsics)
            if (cfg.width, cfg.height) != NATIVE_CAMERAS["tartanair"][0]:
                # the evaluation reader's config holds the 640x480 camera: say what was rendered
                (tmp / "autoloop_calibration.txt").write_text(
                    "# AutoLoop synthetic data: TartanAir's camera scaled to the rendered size\n"
                    + layout_calibration("tartanair", cfg.width, cfg.height).to_text())
        else:
            tmp.mkdir()
            write_layout(scene, cfg.layout, tmp, cfg.width, cfg.height, cfg.png_compression, progress,
                         kitti_poses_file=out_dir / "poses" / f"{name}.txt", name=leaf)
        # plain writes are enough inside the temporary folder: the rename below is the atomic step
        (tmp / META_FILE).write_text(yaml.safe_dump(_meta(cfg, index, len(scene.camera_to_world)), sort_keys=False))
        if final.exists():
            old = parent / f".{leaf}.old-{os.getpid()}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def generate(out_dir: str | Path, cfg: SyntheticConfig, progress: bool = False) -> list[Path]:
    """Write ``cfg.num_sequences`` sequences under ``out_dir``; returns their folders in index order."""
    indices = range(cfg.num_sequences)
    if progress and cfg.num_sequences > 1:
        from tqdm import tqdm

        indices = tqdm(indices, desc="sequences", unit="seq")
    return [generate_sequence(out_dir, cfg, i, progress=progress) for i in indices]


def main(cfg: SyntheticConfig, out_dir: str | Path, progress: bool = True) -> list[Path]:
    """Entry point of ``scripts/make_synthetic.py``: generate and print the sequence folders."""
    paths = generate(out_dir, cfg, progress=progress)
    for path in paths:
        print(path)
    return paths


def renderer_truth_from_metadata(sequence_folder: Path, depth_folder: str):
    """``({image stem: (7,) pose}, [fx, fy, cx, cy])`` re-planned from the generator's ``synthetic.yaml``.

    The generator records its config and sequence index; planning the scene again (no rendering)
    gives the exact rendered camera poses and intrinsics. Frames are matched to image names by the
    numeric order of the depth files (``<image stem>.npy``; TartanAir layout ``depth_left/<stem>_depth.npy``),
    the order they were rendered in. None when the folder has no such metadata.
    """
    meta_path = Path(sequence_folder) / META_FILE
    if not meta_path.is_file():
        return None
    from autoloop.config import from_dict

    try:
        meta = yaml.safe_load(meta_path.read_text())
        cfg = from_dict(SyntheticConfig, meta["config"], source=str(meta_path))
        index = int(meta["index"])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{meta_path}: not a generator metadata file ({err})") from err
    stems = depth_stems(sequence_folder, depth_folder)
    scene = plan_scene(cfg, index)
    if len(stems) != len(scene.camera_to_world):
        raise DatasetError(f"{sequence_folder}: {len(stems)} depth maps but the generator rendered "
                           f"{len(scene.camera_to_world)} frames ({meta_path})")
    return dict(zip(stems, np.asarray(scene.camera_to_world, dtype=np.float64))), [float(v) for v in scene.intrinsics]
