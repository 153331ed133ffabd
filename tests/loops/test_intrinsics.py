"""A sequence with its own camera: ``intrinsics.txt`` reaches verification, the ground-truth overlap
and the database, and the pairs are right (checked by an independent overlap computation)."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.config import load_config
from autoloop.data.synthetic import SyntheticConfig
from autoloop.data.synthetic.writer import plan_scene, write_scene
from autoloop.data.tartanair import TartanAirSequence
from autoloop.loops.build import main as build_main
from autoloop.loops.config import LoopConfig
from autoloop.loops.store.database import LoopDatabase

#: a narrower lens than TartanAir's (fx = 80 at 160x120): fx/fx_default = 1.5, like fx 481 vs 320
CAMERA = (120.0, 118.0, 78.5, 61.0)


def independent_overlap(depth_i, depth_j, c2w_i, c2w_j, intrinsics, stride=4, tol=0.05):
    """Share of i's pixels (grid) that land inside j with agreeing depth: scipy rotations, 4x4 matrices."""
    fx, fy, cx, cy = intrinsics
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    h, w = depth_i.shape
    v, u = np.mgrid[stride // 2:h:stride, stride // 2:w:stride]
    z = depth_i[v, u].ravel().astype(np.float64)
    rays = np.linalg.solve(k, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))
    pts_i = rays * z

    def matrix(p):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = Rotation.from_quat(p[3:]).as_matrix(), p[:3]
        return m

    rel = np.linalg.inv(matrix(c2w_j)) @ matrix(c2w_i)
    pts_j = rel[:3, :3] @ pts_i + rel[:3, 3:4]
    pix = k @ pts_j
    with np.errstate(divide="ignore", invalid="ignore"):
        col, row = np.rint(pix[0] / pix[2]), np.rint(pix[1] / pix[2])
    ok = (pts_j[2] > 1e-6) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    seen = depth_j[row[ok].astype(int), col[ok].astype(int)]
    return float(np.sum(np.abs(pts_j[2, ok] - seen) <= tol * seen)) / z.size


@pytest.fixture(scope="module")
def own_camera_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("own_camera")
    cfg = SyntheticConfig(frames=150, width=160, height=120, seed=31, world="room", path="revisit", laps=3)  # revisits from other viewpoints
    scene = dataclasses.replace(plan_scene(cfg, 0), intrinsics=CAMERA)
    write_scene(scene, root / "cam" / "P000")
    (root / "cam" / "P000" / "intrinsics.txt").write_text("# fx fy cx cy at 160x120\n" + " ".join(map(str, CAMERA)))
    return root


def test_intrinsics_file_gives_correct_pairs(own_camera_root, tiny_overrides, tmp_path):
    cfg = load_config(LoopConfig, None, tiny_overrides)
    db_path = build_main(cfg, own_camera_root, tmp_path / "own.db", progress=False, report=False, workers=1)
    seq = TartanAirSequence(own_camera_root / "cam" / "P000")
    assert seq.intrinsics == pytest.approx(CAMERA)  # the reader reads the file too
    with LoopDatabase.open(db_path) as db:
        rec = db.sequences()[0]
        assert rec.has_intrinsics and rec.intrinsics == pytest.approx(CAMERA) and rec.image_size == [160, 120]
        pairs = db.pairs_of("cam/P000")
    assert len(pairs) >= 2
    correct = 0
    for p in pairs:
        di, dj = seq.load_depth(p.i), seq.load_depth(p.j)
        truth = independent_overlap(di, dj, seq.camera_to_world_np[p.i], seq.camera_to_world_np[p.j], CAMERA)
        assert p.gt_overlap == pytest.approx(truth, abs=0.02)  # stored GT overlap used the file's camera
        correct += truth >= cfg.ground_truth.min_overlap
    assert correct / len(pairs) >= 0.9
    assert rec.stats["precision"] == pytest.approx(correct / len(pairs), abs=1e-9)


def test_without_the_file_the_database_assumes_tartanair_and_resume_notices(own_camera_root, tiny_overrides,
                                                                            tmp_path):
    # the same images with the file removed: the defaults (fx = 80) are assumed and the stored GT
    # overlap no longer matches the true camera's; adding the file back makes resume refuse
    root = tmp_path / "data"
    shutil.copytree(own_camera_root, root)
    (root / "cam" / "P000" / "intrinsics.txt").unlink()
    cfg = load_config(LoopConfig, None, tiny_overrides)
    db_path = build_main(cfg, root, tmp_path / "plain.db", progress=False, report=False, workers=1)
    with LoopDatabase.open(db_path) as db:
        rec = db.sequences()[0]
        assert not rec.has_intrinsics and rec.intrinsics == pytest.approx((80.0, 80.0, 80.0, 60.0))
        pairs = db.pairs_of("cam/P000")
    seq = TartanAirSequence(root / "cam" / "P000", intrinsics=CAMERA)
    errors = [abs(p.gt_overlap - independent_overlap(seq.load_depth(p.i), seq.load_depth(p.j),
                                                     seq.camera_to_world_np[p.i], seq.camera_to_world_np[p.j],
                                                     CAMERA)) for p in pairs]
    assert max(errors) > 0.05  # the wrong camera shows: the first test's 0.02 agreement is not automatic
    shutil.copy(own_camera_root / "cam" / "P000" / "intrinsics.txt", root / "cam" / "P000" / "intrinsics.txt")
    from autoloop.loops.store.database import LoopDatabaseError

    with pytest.raises(LoopDatabaseError, match=r"cam/P000'?: intrinsics .* in the database, .* now"):
        build_main(cfg, root, db_path, progress=False, report=False, workers=1)
