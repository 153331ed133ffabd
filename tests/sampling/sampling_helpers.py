"""Helpers of the sampling tests: hand-written loop databases and poses (numpy/scipy).

The databases are written directly with ``LoopDatabase`` (no retrieval or verification): the
pairs are the ground-truth revisits of the generated paths, with relative poses computed here
from the pose files by numpy/scipy, so the tests control exactly which pairs exist.
"""

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from autoloop.data.tartanair import TartanAirSequence
from autoloop.loops.store.database import LoopDatabase, LoopPair, SequenceRecord

W, H, FRAMES = 64, 48, 60


def matrix(row):
    """4x4 matrix of a ``[t, q_xyzw]`` row."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(row[3:]).as_matrix()
    T[:3, 3] = row[:3]
    return T


def relative_row(seq: TartanAirSequence, i: int, j: int) -> np.ndarray:
    """Metric ``T_ij = C_i^-1 C_j`` as a ``[t, q]`` row, from the reader's camera-to-world poses."""
    rel = np.linalg.inv(matrix(seq.camera_to_world_np[i])) @ matrix(seq.camera_to_world_np[j])
    return np.concatenate([rel[:3, 3], Rotation.from_matrix(rel[:3, :3]).as_quat()])


def write_db(path: Path, root: Path, pairs: dict, overlaps: dict | None = None, frames: dict | None = None,
             bad_frames: dict | None = None, folders: dict | None = None) -> Path:
    """A loop database for the sequences under ``root``.

    Args:
        pairs: sequence name -> list of (i, j).
        overlaps: (name, i, j) -> stored gt_overlap (default 0.9).
        frames: name -> num_frames to record (default: the real count).
        bad_frames: name -> list of bad frame indices.
        folders: name -> sequence folder (default ``root / name``).
    """
    overlaps, frames, bad_frames = overlaps or {}, frames or {}, bad_frames or {}
    db = LoopDatabase.create(path, {"config": "{}", "config_fingerprint": "test", "algorithm_version": "1",
                                    "autoloop_version": "test", "descriptor": "test", "gt_loop_definition": "test"})
    with db:
        for name, ij in pairs.items():
            folder = (folders or {}).get(name, root / name if name != "." else root)
            seq = TartanAirSequence(folder)
            rows = [LoopPair(name, i, j, 0.9, 50, 0.5, 100, None, relative_row(seq, i, j),
                             overlaps.get((name, i, j), 0.9), 0.8) for i, j in ij]
            record = SequenceRecord(name=name, path=str(folder), status="done",
                                    num_frames=frames.get(name, len(seq)), num_pairs=len(rows),
                                    has_poses=True, has_depth=True, intrinsics=list(seq.intrinsics),
                                    image_size=list(seq.image_size))
            bad = [(f, str(seq.image_paths[f]), "unreadable") for f in bad_frames.get(name, [])]
            db.write_sequence(record, rows, bad)
    return path


def sequence_folder(root: Path, name: str) -> Path:
    (folder,) = [p.parent for p in (root / name).rglob("pose_left.txt")]
    return folder
