"""Frame graph against an independent brute-force computation, and its cache."""

import math
import os
import shutil

import numpy as np
import pytest
from sampling_helpers import matrix, sequence_folder

from autoloop.data.tartanair import TartanAirSequence
from autoloop.sampling import SamplingConfig
from autoloop.sampling.frame_graph import CACHE_NAME, compute_frame_graph, load_frame_graph, pairwise_flow


def brute_force_distances(seq, stride, max_flow_grid, min_valid=0.7, frames=None):
    """The §f procedure written out per pair and per point with plain numpy (no batching)."""
    frames = list(range(len(seq))) if frames is None else frames
    off = stride // 2
    fx, fy, cx, cy = (v / stride for v in seq.intrinsics)
    disps, poses = [], []
    for f in frames:
        d = np.load(seq.depth_paths[f]).astype(np.float64)[off::stride, off::stride] / 5.0
        d[~np.isfinite(d)] = 1.0
        d[d < 0.01] = d.mean()
        disps.append(1.0 / d)
        C = matrix(seq.camera_to_world_np[f])
        C[:3, 3] /= 5.0
        poses.append(np.linalg.inv(C))  # world-to-camera
    h, w = disps[0].shape
    n = len(frames)
    out = np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            if a == b:
                continue
            mags, valid = [], []
            for src, dst in ((a, b), (b, a)):
                G = poses[dst] @ np.linalg.inv(poses[src])
                for v in range(h):
                    for u in range(w):
                        X = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
                        X1 = G[:3, :3] @ X + G[:3, 3] * disps[src][v, u]
                        ok = X1[2] > 0.2
                        valid.append(ok)
                        if ok:
                            du = fx * X1[0] / X1[2] + cx - u
                            dv = fy * X1[1] / X1[2] + cy - v
                            mags.append(min(math.hypot(du, dv), max_flow_grid))
            share = np.mean(valid)
            out[a, b] = np.inf if share < min_valid else np.sum(mags) / max(1, np.sum(valid))
    return out


@pytest.fixture(scope="module")
def room(scenes):
    return TartanAirSequence(sequence_folder(scenes, "room"))


def test_pairwise_flow_matches_brute_force(room):
    frames = [0, 2, 5, 9, 14, 30, 31, 45]
    stride, max_flow = 8, 6.0  # a coarse 6x8 grid and a clamp that some points hit
    expected = brute_force_distances(room, stride, max_flow, frames=frames)
    off = stride // 2
    grids = []
    for f in frames:
        d = np.load(room.depth_paths[f]).astype(np.float64)[off::stride, off::stride] / 5.0
        d[d < 0.01] = d.mean()
        grids.append(1.0 / d)
    c2w = room.camera_to_world_np[frames].copy()
    c2w[:, :3] /= 5.0
    got = pairwise_flow(c2w, np.stack(grids), [v / stride for v in room.intrinsics], max_flow)
    assert np.isfinite(expected).sum() > 20 and (expected[np.isfinite(expected)] == max_flow).sum() < 20
    np.testing.assert_array_equal(np.isinf(got), np.isinf(expected))
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=2e-5, atol=1e-5)


def test_sequence_graph_matches_brute_force_with_the_size_rules(room):
    """Stride, clamp and cutoff follow the documented 640x480 values scaled by hypot(W, H)/800."""
    cfg = SamplingConfig()
    factor = math.hypot(64, 48) / 800.0  # 0.1
    stride = round(16 * factor)  # 2: a 24x32 grid
    frames = list(range(0, 24, 3))
    sub = TartanAirSequence(room.path)
    sub.depth_paths = [room.depth_paths[f] for f in frames]
    sub.image_paths = [room.image_paths[f] for f in frames]
    sub.camera_to_world_np = room.camera_to_world_np[frames]
    graph = compute_frame_graph(sub, cfg)
    expected = brute_force_distances(room, stride, 100.0 * 16 * factor / stride, frames=frames) * stride
    cutoff = 256.0 * factor
    for a in range(len(frames)):
        for b in range(len(frames)):
            if a == b:
                assert graph.distance(a, b) == 0.0
            elif expected[a, b] < cutoff:
                assert graph.distance(a, b) == pytest.approx(expected[a, b], rel=1e-4)
            else:
                assert graph.distance(a, b) == float("inf")
    assert 5 < sum(len(graph.row(a)[0]) for a in range(len(frames))) < len(frames) ** 2 - len(frames)


def test_cache_is_written_reused_and_invalidated(scenes, tmp_path):
    folder = tmp_path / "seq"
    shutil.copytree(sequence_folder(scenes, "street"), folder)
    cfg = SamplingConfig()
    seq = TartanAirSequence(folder)
    graph = load_frame_graph(seq, cfg)
    cache = folder / CACHE_NAME
    assert cache.is_file()
    with np.load(cache, allow_pickle=False) as data:  # a plain npz, no pickle
        assert int(data["num_frames"]) == len(seq)
    stamp = cache.stat().st_mtime_ns
    again = load_frame_graph(TartanAirSequence(folder), cfg)
    assert cache.stat().st_mtime_ns == stamp  # reused, not rewritten
    np.testing.assert_array_equal(again.distances, graph.distances)
    assert not list(folder.glob(".*.tmp"))  # the atomic write left no temporary file

    # data change: one depth map rescaled (new size/mtime) -> recomputed, different distances
    path = seq.depth_paths[3]
    depth = np.load(path)
    np.save(path, depth * 3.0)
    os.utime(path, ns=(stamp + 10**9, stamp + 10**9))
    changed = load_frame_graph(TartanAirSequence(folder), cfg)
    assert cache.stat().st_mtime_ns != stamp
    assert changed.key != graph.key
    assert not np.array_equal(changed.row(3)[1], graph.row(3)[1]) or len(changed.row(3)[1]) != len(graph.row(3)[1])

    # a corrupt or truncated cache is recomputed, not trusted
    good = cache.read_bytes()
    for bad in (b"not an npz", good[: len(good) // 2]):
        cache.write_bytes(bad)
        rebuilt = load_frame_graph(TartanAirSequence(folder), cfg)
        np.testing.assert_array_equal(rebuilt.distances, changed.distances)


def test_graph_cache_dir_for_read_only_data(scenes, tmp_path):
    cfg = SamplingConfig(graph_cache_dir=tmp_path / "cache")
    seq = TartanAirSequence(sequence_folder(scenes, "room"))
    load_frame_graph(seq, cfg)
    assert len(list((tmp_path / "cache").glob("*" + CACHE_NAME))) == 1


def test_grid_inverse_depth_rules():
    """Sub-sampling at [s/2::s], ÷ DEPTH_SCALE, non-finite -> 1, < 0.01 -> the grid mean, inverted."""
    from autoloop.sampling.frame_graph import graph_inverse_depth

    depth = np.full((8, 8), 10.0, dtype=np.float32)
    depth[2, 2], depth[2, 6], depth[6, 2] = np.inf, np.nan, 0.02  # grid points of stride 4 sit at 2 and 6
    grid = graph_inverse_depth(depth, 4)
    scaled = np.array([[1.0, 1.0], [0.004, 2.0]])  # 10/5 = 2, inf and NaN -> 1, 0.02/5 < 0.01
    scaled[1, 0] = scaled.mean()
    np.testing.assert_allclose(grid, 1.0 / scaled)
