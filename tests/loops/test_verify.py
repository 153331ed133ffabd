"""Geometric verification on image pairs with a known relative pose (two planes, exact warps)."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autoloop.loops.config import FeatureConfig, VerificationConfig
from autoloop.loops.features import SiftExtractor, root_sift
from autoloop.loops.pipeline.verify import match_descriptors, verify_pair

K = np.array([[320.0, 0, 320], [0, 320.0, 240], [0, 0, 1]])
INTRINSICS = (320.0, 320.0, 320.0, 240.0)


def _texture(seed, h=480, w=640):
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s in (3, 6, 12, 24, 48):
        n = rng.random((h // s + 2, w // s + 2)).astype(np.float32)
        img += cv2.resize(n, (w + 2 * s, h + 2 * s), interpolation=cv2.INTER_CUBIC)[s:s + h, s:s + w]
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _two_plane_pair(R_ij, t_ij, seed=0):
    """Image i sees a plane at z=4 (left half) and z=7 (right half); image j is the exact warp.

    Returns (image_i, image_j). Camera j's pose in camera i's frame is (R_ij, t_ij).
    """
    img_i = _texture(seed)
    h, w = img_i.shape
    n = np.array([0.0, 0.0, 1.0])
    img_j = np.zeros_like(img_i)
    for depth, cols in ((4.0, slice(0, w // 2)), (7.0, slice(w // 2, w))):
        # x_j ~ K R^T (I - t n^T / d) K^-1 x_i   for points with n.X = d in camera i
        H = K @ R_ij.T @ (np.eye(3) - np.outer(t_ij, n) / depth) @ np.linalg.inv(K)
        mask = np.zeros_like(img_i)
        mask[:, cols] = 255
        warped = cv2.warpPerspective(img_i, H, (w, h), flags=cv2.INTER_LINEAR)
        wmask = cv2.warpPerspective(mask, H, (w, h), flags=cv2.INTER_NEAREST)
        img_j[wmask > 0] = warped[wmask > 0]
    return img_i, img_j


def _angle_deg(a, b):
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


@pytest.fixture(scope="module")
def pair():
    R_ij = Rotation.from_euler("y", 4.0, degrees=True).as_matrix()
    t_ij = np.array([0.6, 0.05, 0.15])
    img_i, img_j = _two_plane_pair(R_ij, t_ij)
    ext = SiftExtractor(FeatureConfig(max_keypoints=1000))
    return ext.extract(img_i), ext.extract(img_j), R_ij, t_ij


def test_essential_recovers_known_pose(pair):
    fi, fj, R_ij, t_ij = pair
    res = verify_pair(fi, fj, INTRINSICS, VerificationConfig(min_overlap_estimate=0.5))
    assert res.verified and res.model == "essential"
    assert res.num_inliers >= 100 and 0.5 < res.inlier_ratio <= 1.0
    pose = res.relative_pose
    assert pose.shape == (7,) and abs(np.linalg.norm(pose[:3]) - 1) < 1e-9
    R_est = Rotation.from_quat(pose[3:]).as_matrix()
    rot_err = np.degrees(Rotation.from_matrix(R_est @ R_ij.T).magnitude())
    assert rot_err < 0.5
    assert _angle_deg(pose[:3], t_ij) < 3.0


def test_fundamental_without_intrinsics(pair):
    fi, fj, *_ = pair
    res = verify_pair(fi, fj, None, VerificationConfig(min_overlap_estimate=0.5))
    assert res.verified and res.model == "fundamental" and res.relative_pose is None


def test_unrelated_images_are_rejected():
    ext = SiftExtractor(FeatureConfig())
    fa, fb = ext.extract(_texture(1)), ext.extract(_texture(2))
    res = verify_pair(fa, fb, INTRINSICS, VerificationConfig())
    assert not res.verified and res.num_inliers < 30


def test_min_inliers_is_the_threshold(pair):
    fi, fj, *_ = pair
    res = verify_pair(fi, fj, INTRINSICS, VerificationConfig(min_overlap_estimate=0.5))
    assert res.verified
    strict = verify_pair(fi, fj, INTRINSICS, VerificationConfig(min_inliers=res.num_inliers + 1, min_overlap_estimate=0.5))
    assert not strict.verified


def test_match_descriptors_against_loops():
    rng = np.random.default_rng(0)
    a = root_sift(rng.integers(0, 60, (40, 128)))
    b = np.concatenate([a[:25] + 0.01 * rng.random((25, 128)), root_sift(rng.integers(0, 60, (30, 128)))])
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    got = match_descriptors(a.astype(np.float32), b.astype(np.float32), ratio=0.8)
    dist = np.linalg.norm(a[:, None] - b[None], axis=2)
    ref = []
    for r in range(len(a)):
        order = np.argsort(dist[r])
        c = order[0]
        col = np.argsort(dist[:, c])
        if col[0] == r and dist[r, c] < 0.8 * dist[r, order[1]] and dist[r, c] < 0.8 * dist[col[1], c]:
            ref.append((r, c))
    assert [tuple(m) for m in got] == ref
    assert len(ref) >= 20  # the 25 planted duplicates are (nearly all) found


def test_overlap_estimate_of_a_known_shift():
    from autoloop.loops.pipeline.verify import estimate_overlap

    rng = np.random.default_rng(3)
    pts_i = rng.uniform([0, 0], [640, 480], (200, 2))
    pts_j = pts_i - [160.0, 0.0]  # j sees i shifted left by a quarter of the width
    assert estimate_overlap(pts_i, pts_j, (640, 480)) == pytest.approx(0.75)
    # j twice as far (i's content shrunk around the centre): all of i is inside j
    assert estimate_overlap(pts_i, (pts_i - [320, 240]) * 0.5 + [320, 240], (640, 480)) == pytest.approx(1.0)
    assert estimate_overlap(pts_i[:3], pts_j[:3], (640, 480)) == 0.0


def _true_overlap(R_ij, t_ij):
    """Share of i's pixels (two planes, z=4 left half, z=7 right half) that project inside j."""
    v, u = np.mgrid[0:480:4, 0:640:4]
    z = np.where(u < 320, 4.0, 7.0)
    X_i = np.stack([(u - 320) / 320 * z, (v - 240) / 320 * z, z], -1).reshape(-1, 3)
    X_j = (X_i - t_ij) @ R_ij  # R_ij^T (X_i - t_ij), row-vector form
    uj = 320 * X_j[:, 0] / X_j[:, 2] + 320
    vj = 320 * X_j[:, 1] / X_j[:, 2] + 240
    return float(((uj >= 0) & (uj < 640) & (vj >= 0) & (vj < 480) & (X_j[:, 2] > 0)).mean())


def test_verified_pair_reports_overlap_estimate(pair):
    fi, fj, R_ij, t_ij = pair
    res = verify_pair(fi, fj, INTRINSICS, VerificationConfig(min_overlap_estimate=0.0))
    assert res.geometric and abs(res.overlap_estimate - _true_overlap(R_ij, t_ij)) < 0.15
    strict = verify_pair(fi, fj, INTRINSICS, VerificationConfig(min_overlap_estimate=1.01))
    assert strict.geometric and not strict.verified
