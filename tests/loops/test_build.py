"""End to end on small generated scenes: quality against an independent ground truth.

The ground truth here is re-derived in the test (numpy + scipy, full depth maps, the reader's
poses), independently of ``autoloop.loops.truth.groundtruth``.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.config import load_config
from autoloop.data.synthetic import SyntheticConfig, generate
from autoloop.data.tartanair import TartanAirSequence
from autoloop.loops.build import main as build_main
from autoloop.loops.config import LoopConfig
from autoloop.loops.store.database import LoopDatabase

REPO = Path(__file__).resolve().parents[2]
W, H, FRAMES = 256, 192, 160


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    for world, path, seed in [("room", "loop", 11), ("street", "back_and_forth", 12), ("room", "straight", 13)]:
        generate(root / f"{world}_{path}", SyntheticConfig(frames=FRAMES, width=W, height=H, seed=seed, world=world,
                                                           path=path, laps=2))
    return root


def _matrix(pose):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(pose[3:]).as_matrix()
    m[:3, 3] = pose[:3]
    return m


class _Truth:
    """Independent overlap of frame i in frame j, straight from the files."""

    def __init__(self, folder):
        seq = TartanAirSequence(folder)
        self.T = [_matrix(p) for p in seq.camera_to_world_np]
        self.K = seq.intrinsics
        self.depth = [np.load(p) for p in seq.depth_paths]

    def overlap(self, i, j, stride=2, tol=0.05):
        fx, fy, cx, cy = self.K
        d = self.depth[i][stride // 2::stride, stride // 2::stride]
        v, u = np.mgrid[stride // 2:H:stride, stride // 2:W:stride]
        X = np.stack([(u - cx) / fx * d, (v - cy) / fy * d, d, np.ones_like(d)], -1).reshape(-1, 4)
        Xj = (np.linalg.inv(self.T[j]) @ self.T[i] @ X.T).T
        z = Xj[:, 2]
        ok = z > 0
        uj = np.rint(fx * Xj[:, 0] / np.where(ok, z, 1) + cx).astype(int)
        vj = np.rint(fy * Xj[:, 1] / np.where(ok, z, 1) + cy).astype(int)
        ok &= (uj >= 0) & (uj < W) & (vj >= 0) & (vj < H)
        dj = self.depth[j][vj[ok], uj[ok]]
        return float((np.abs(z[ok] - dj) <= tol * dj).sum()) / len(X)


def test_revisits_found_with_high_precision_and_recall(scenes, tmp_path):
    cfg = load_config(LoopConfig, REPO / "configs" / "loops.yaml")
    out = build_main(cfg, scenes, tmp_path / "loops.db", progress=False, report=False)
    gap, radius = cfg.retrieval.min_frame_gap, cfg.retrieval.nms_radius
    with LoopDatabase.open(out) as db:
        names = [r.name for r in db.sequences() if r.status == "done"]
        assert len(names) == 3
        true = total = loops = recalled = 0
        for name in names:
            pairs = db.pairs_of(name)
            if "straight" in name:
                assert len(pairs) <= 1  # no revisit: (almost) nothing
                continue
            assert all(p.i < p.j and p.j - p.i >= gap and p.num_inliers >= 30 for p in pairs)
            truth = _Truth(scenes / name)
            ok = [truth.overlap(p.i, p.j) >= 0.5 for p in pairs]
            true += sum(ok)
            total += len(pairs)
            true_j = np.array([p.j for p, good in zip(pairs, ok) if good])
            for j in range(gap, FRAMES, 4):  # query frames with a ground-truth loop in their window
                if max(truth.overlap(i, j, stride=8) for i in range(0, j - gap + 1)) < 0.5:
                    continue
                loops += 1
                recalled += bool(true_j.size and np.abs(true_j - j).min() <= radius)
    assert total >= 6 and loops >= 10
    assert true / total >= 0.95, (true, total)
    assert recalled / loops >= 0.8, (recalled, loops)
