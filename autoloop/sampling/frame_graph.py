"""The frame graph: mean optical flow induced by the true motion between every two frames.

DPVO walks its training clips over this graph, which it reads from a pickle its users cannot
rebuild; here it is computed from a sequence's depth and poses and cached beside the data.
The procedure is the one ``dpvo_facts.md`` §f describes (DROID-SLAM's dense induced flow):

1. depth (metres) ÷ ``DEPTH_SCALE``, non-finite → 1 (DPVO's ``inf → 1``; NaN treated the same),
   sub-sampled at ``[s/2::s, s/2::s]`` (s = 16 at 640×480: a 30×40 grid), values < 0.01
   replaced by the grid's mean, inverse depth ``d = 1/depth``; intrinsics ÷ s; grid pixel
   coordinates are the grid indices (DPVO's convention).
2. for every ordered pair (i, j): the grid points of i, ``X = [(u−cx)/fx, (v−cy)/fy, 1, d]``
   (homogeneous), moved by ``G_ij = P_j P_i⁻¹`` (world-to-camera P, translations ÷
   ``DEPTH_SCALE``) and projected into j; a point is valid when its homogeneous Z > 0.2;
   flow magnitude clamped at ``max_flow`` grid px.
3. the distance of {i, j} is the mean magnitude over the valid points of *both* directions
   i→j and j→i, ``inf`` when fewer than ``min_valid`` (0.7) of them are valid, × s (full px).

One deliberate difference: the distance of a frame to itself is 0 (DPVO's builder gives
the diagonal a fake 0.1-unit motion, which its walk never needs).

Speed: the flow numerators ``X − rx·Z``, ``Y − ry·Z`` and Z are linear in nine per-point
features, so each source frame's targets are one small matrix product followed by a few
in-cache element-wise passes (single-threaded: with many small steps, threads only add
overhead). Pairs are first screened on a 1/3 sub-grid and only those that can be within
the stored cutoff are computed exactly. A 1000-frame sequence (30×40 grid) takes about 9 s on
a loaded 2-core machine (README).
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from autoloop.data.tartanair import DEPTH_SCALE, TartanAirSequence
from autoloop.geometry import quat_to_matrix
from autoloop.sampling.config import DataError, SamplingConfig

__all__ = ["GRAPH_VERSION", "CACHE_NAME", "MIN_DEPTH", "FrameGraph", "graph_inverse_depth", "pairwise_flow",
           "frame_graph_key", "load_frame_graph"]

#: bump when the computation changes (invalidates every cache)
GRAPH_VERSION = 1
#: cache file name inside the sequence folder (or the cache folder)
CACHE_NAME = ".autoloop_frame_graph.npz"
#: homogeneous Z below which a projected point is invalid (DROID-SLAM's MIN_DEPTH)
MIN_DEPTH = 0.2


def graph_inverse_depth(depth: np.ndarray, stride: int) -> np.ndarray:
    """``(h, w)`` float64 inverse depth of the graph grid of a metric depth map ``(H, W)`` (step 1)."""
    off = stride // 2
    grid = np.asarray(depth[off::stride, off::stride], dtype=np.float64) / DEPTH_SCALE
    grid[~np.isfinite(grid)] = 1.0
    grid[grid < 0.01] = grid.mean()
    return 1.0 / grid


def _world_to_camera(c2w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 3, 3) rotations and (N, 3) translations of ``P = C^-1`` (float64)."""
    rot = quat_to_matrix(c2w[:, 3:] / c2w[:, 3:].norm(dim=-1, keepdim=True)).transpose(1, 2)
    return rot, -(rot * c2w[:, None, :3]).sum(-1)


def _relative_motion(rot: torch.Tensor, trans: torch.Tensor, src: int, dst: torch.Tensor) -> torch.Tensor:
    """(M, 3, 4) float64 ``[R | t]`` of ``G = P_dst P_src^-1`` for one source and M targets
    (broadcast products: faster than a batched matrix multiply of 3×3 matrices)."""
    r = (rot[dst][:, :, None, :] * rot[src][None, None, :, :]).sum(-1)  # R_dst R_src^T
    t = trans[dst] - (r * trans[src][None, None, :]).sum(-1)
    return torch.cat([r, t[..., None]], dim=-1)


def _features(disp: torch.Tensor, rays: torch.Tensor) -> torch.Tensor:
    """(N, 9, P) per-point features ``[rx, ry, 1, d, rx², rx·ry, ry², rx·d, ry·d]`` of (N, P) inverse depths.

    With them the numerators of the flow are linear: for ``X, Y, Z = [R | t]·[rx, ry, 1, d]``,
    ``A = X − rx·Z`` and ``B = Y − ry·Z`` (flow ``= (fx·A/Z, fy·B/Z)``) and Z itself are one
    matrix product per pair with the coefficients of :func:`_coefficients`.
    """
    rx, ry = rays[0].expand_as(disp), rays[1].expand_as(disp)
    return torch.stack([rx, ry, torch.ones_like(disp), disp, rx * rx, rx * ry, ry * ry, rx * disp, ry * disp], dim=1)


def _coefficients(motion: torch.Tensor) -> torch.Tensor:
    """(3M, 9) float32 rows giving A, B, Z of each of M motions (M, 3, 4) from :func:`_features`."""
    m = motion
    zero = torch.zeros_like(m[:, 0, 0])
    a = [m[:, 0, 0] - m[:, 2, 2], m[:, 0, 1], m[:, 0, 2], m[:, 0, 3], -m[:, 2, 0], -m[:, 2, 1], zero, -m[:, 2, 3], zero]
    b = [m[:, 1, 0], m[:, 1, 1] - m[:, 2, 2], m[:, 1, 2], m[:, 1, 3], zero, -m[:, 2, 0], -m[:, 2, 1], zero, -m[:, 2, 3]]
    z = [m[:, 2, 0], m[:, 2, 1], m[:, 2, 2], m[:, 2, 3], zero, zero, zero, zero, zero]
    return torch.stack([torch.stack(a, -1), torch.stack(b, -1), torch.stack(z, -1)], dim=1).reshape(-1, 9).float()


def _directed_flow(coef: torch.Tensor, feats: torch.Tensor, fx: float, fy: float,
                   max_flow: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum of clamped flow magnitudes and number of valid points of M directed pairs.

    Args:
        coef: (3M, 9) from :func:`_coefficients`.
        feats: (9, P) features of the source frame.

    Returns:
        two (M,) float64 tensors.
    """
    abz = (coef @ feats).view(-1, 3, feats.shape[1])
    z = abz[:, 2]
    valid = z > MIN_DEPTH
    a = abz[:, 0] * abz[:, 0]
    if fx == fy:
        mag = a.addcmul_(abz[:, 1], abz[:, 1]).sqrt_().div_(z).clamp_(max=max_flow / fx).masked_fill_(~valid, 0.0)
        total = mag.sum(-1).double() * fx
    else:
        a.mul_(fx * fx).addcmul_(abz[:, 1], abz[:, 1], value=fy * fy)
        total = a.sqrt_().div_(z).clamp_(max=max_flow).masked_fill_(~valid, 0.0).sum(-1).double()
    return total, valid.sum(-1).double()


#: points per matrix product: small enough to stay in cache, and below torch's grain size for
#: splitting element-wise work over threads (see ``pairwise_flow``)
CHUNK_POINTS = 2 ** 16


def _flow_sums(pose, feats, fx, fy, max_flow, mask=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Directed (N, N) flow sums and valid counts (source row, target column) of every ordered
    pair, or of the pairs where ``mask`` (N, N) is True (zeros elsewhere)."""
    n, _, p = feats.shape
    flow_sum = torch.zeros(n, n, dtype=torch.float64)
    valid_sum = torch.zeros(n, n, dtype=torch.float64)
    per_chunk = max(1, CHUNK_POINTS // p)
    everyone = torch.arange(n)
    for src in range(n):
        targets = everyone if mask is None else torch.nonzero(mask[src])[:, 0]
        if len(targets) == 0:
            continue
        coef = _coefficients(_relative_motion(*pose, src, targets))
        for start in range(0, len(targets), per_chunk):
            tg = targets[start:start + per_chunk]
            f, v = _directed_flow(coef[3 * start:3 * (start + len(tg))], feats[src], fx, fy, max_flow)
            flow_sum[src, tg], valid_sum[src, tg] = f, v
    return flow_sum, valid_sum


def pairwise_flow(camera_to_world: np.ndarray, inverse_depth: np.ndarray, intrinsics: Sequence[float],
                  max_flow: float = 100.0, min_valid: float = 0.7, cutoff: Optional[float] = None,
                  coarse_step: int = 3) -> np.ndarray:
    """Symmetric ``(N, N)`` mean induced flow in grid pixels (steps 2–3, before × stride).

    Args:
        camera_to_world: (N, 7) poses ``[t, q_xyzw]`` in camera axes, translations in the
            units of the depth (÷ ``DEPTH_SCALE``).
        inverse_depth: (N, h, w) grid inverse depths (:func:`graph_inverse_depth`).
        intrinsics: ``(fx, fy, cx, cy)`` of the grid (full-resolution values ÷ stride).
        max_flow: clamp of each point's flow magnitude (grid px).
        min_valid: share of valid points (both directions) below which the distance is inf.
        cutoff: None computes every pair exactly. Otherwise pairs are first screened on every
            ``coarse_step``-th grid point in each direction, and only those whose screened
            distance is below ``2 × cutoff`` with at least ``min_valid − 0.2`` valid points are
            computed exactly; the others are set to inf (a sub-grid mean off by more than 2×
            from the full mean would need a pathological depth map).

    Returns:
        float32 (N, N), 0 on the diagonal, inf where too few points are valid (or screened out).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # many small ops: threads only add overhead (and collapse on a busy machine)
    try:
        return _pairwise_flow(camera_to_world, inverse_depth, intrinsics, max_flow, min_valid, cutoff, coarse_step)
    finally:
        torch.set_num_threads(threads)


def _pairwise_flow(camera_to_world, inverse_depth, intrinsics, max_flow, min_valid, cutoff, coarse_step):
    c2w = torch.as_tensor(np.asarray(camera_to_world, dtype=np.float64))
    pose = _world_to_camera(c2w)
    n = c2w.shape[0]
    h, w = inverse_depth.shape[1:]
    disp = torch.as_tensor(np.asarray(inverse_depth, dtype=np.float32))
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    rays = torch.stack([(u - cx) / fx, (v - cy) / fy]).float()  # (2, h, w)
    full = _features(disp.reshape(n, -1), rays.reshape(2, -1))

    mask = None
    if cutoff is not None and coarse_step > 1 and min(h, w) >= 2 * coarse_step:
        off = coarse_step // 2
        sub = rays[:, off::coarse_step, off::coarse_step].reshape(2, -1)
        coarse = _features(disp[:, off::coarse_step, off::coarse_step].reshape(n, -1), sub)
        f, c = _flow_sums(pose, coarse, fx, fy, max_flow)
        both = c + c.T
        c_dist = (f + f.T) / both.clamp(min=1)
        mask = (c_dist < 2 * cutoff) & (both / (2 * sub.shape[1]) >= min_valid - 0.2)
        mask.fill_diagonal_(False)
    f, c = _flow_sums(pose, full, fx, fy, max_flow, mask)
    both = c + c.T
    dist = (f + f.T) / both.clamp(min=1)
    dist[both < min_valid * 2 * h * w] = float("inf")
    if mask is not None:
        dist[~mask] = float("inf")
    dist.fill_diagonal_(0.0)
    return dist.float().numpy()


@dataclass
class FrameGraph:
    """Sparse frame graph of one sequence: for each frame, the frames closer than the cutoff.

    Attributes:
        num_frames: N.
        indptr: (N + 1,) CSR row offsets into ``neighbours`` / ``distances``.
        neighbours: frame indices j (sorted within each row), i itself excluded.
        distances: mean induced flow (full-resolution px of the sequence's images).
        key: the cache key it was computed for.
    """

    num_frames: int
    indptr: np.ndarray
    neighbours: np.ndarray
    distances: np.ndarray
    key: str = ""

    @classmethod
    def from_dense(cls, dist: np.ndarray, cutoff: float, key: str = "") -> "FrameGraph":
        n = dist.shape[0]
        keep = dist < cutoff
        np.fill_diagonal(keep, False)
        i, j = np.nonzero(keep)  # row-major: sorted by i then j
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(i, minlength=n), out=indptr[1:])
        return cls(n, indptr, j.astype(np.int32), dist[i, j].astype(np.float32), key)

    def row(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """``(neighbours, distances)`` of frame i."""
        a, b = self.indptr[i], self.indptr[i + 1]
        return self.neighbours[a:b], self.distances[a:b]

    def candidates(self, i: int, low: float, high: float) -> np.ndarray:
        """Frames whose distance to i lies strictly inside (low, high), ascending."""
        j, d = self.row(i)
        return j[(d > low) & (d < high)]

    def distance(self, i: int, j: int) -> float:
        """Distance of {i, j} (inf when not stored, 0 when i == j)."""
        if i == j:
            return 0.0
        nb, d = self.row(i)
        k = np.searchsorted(nb, j)
        return float(d[k]) if k < len(nb) and nb[k] == j else float("inf")

    def save(self, path: Path) -> None:
        """Write the graph as a compressed ``.npz`` atomically (temp file, fsync, rename)."""
        from autoloop.utils.io import atomic_path

        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, version=np.int64(GRAPH_VERSION), key=np.array(self.key),
                                    num_frames=np.int64(self.num_frames), indptr=self.indptr,
                                    neighbours=self.neighbours, distances=self.distances)

    @classmethod
    def load(cls, path: Path) -> Optional["FrameGraph"]:
        """The graph stored in ``path``, or None if the file is unreadable or of another version."""
        try:
            with np.load(path, allow_pickle=False) as data:
                if int(data["version"]) != GRAPH_VERSION:
                    return None
                return cls(int(data["num_frames"]), data["indptr"].astype(np.int64), data["neighbours"],
                           data["distances"], str(data["key"]))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None  # unreadable or truncated: recompute


def _grid_settings(sequence: TartanAirSequence, config: SamplingConfig) -> dict:
    width, height = sequence.image_size
    factor = config.size_factor(width, height)
    stride = max(1, int(round(config.graph_stride * factor)))
    return {
        "version": GRAPH_VERSION,
        "stride": stride,
        "max_flow_grid": config.graph_max_flow * factor / stride,
        "min_valid": config.graph_min_valid,
        "cutoff": config.graph_max_distance * factor,
        "image_size": [width, height],
        "intrinsics": [float(v) for v in sequence.intrinsics],
    }


def frame_graph_key(sequence: TartanAirSequence, config: SamplingConfig) -> str:
    """Hash of everything the graph depends on: settings, intrinsics and the names, sizes and
    modification times of the pose file and of every depth map (so any data change invalidates it)."""
    digest = hashlib.sha256(json.dumps(_grid_settings(sequence, config), sort_keys=True).encode())
    files = [sequence.path / "pose_left.txt", *(sequence.depth_paths or [])]
    for path in files:
        st = os.stat(path)
        digest.update(f"{path.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def _cache_path(sequence: TartanAirSequence, config: SamplingConfig) -> Path:
    if config.graph_cache_dir is None:
        return sequence.path / CACHE_NAME
    tag = hashlib.sha256(str(sequence.path.resolve()).encode()).hexdigest()[:16]
    return Path(config.graph_cache_dir) / f"{sequence.path.name}-{tag}{CACHE_NAME}"


def compute_frame_graph(sequence: TartanAirSequence, config: SamplingConfig, key: str = "") -> FrameGraph:
    """Compute the graph of ``sequence`` (needs depth) without touching any cache."""
    if sequence.depth_paths is None:
        raise DataError(f"{sequence.path}: no depth_left/*.npy; training (and its frame graph) needs depth")
    settings = _grid_settings(sequence, config)
    stride = settings["stride"]
    grids = []
    for index, path in enumerate(sequence.depth_paths):
        try:
            depth = np.load(path, mmap_mode="r", allow_pickle=False)  # only the sub-sampled rows are read
        except (OSError, ValueError) as err:
            raise DataError(f"{path}: cannot read depth map ({err})") from err
        if depth.ndim != 2 or (depth.shape[1], depth.shape[0]) != sequence.image_size:
            raise DataError(f"{path}: depth is {depth.shape}, expected (H, W) = "
                            f"({sequence.image_size[1]}, {sequence.image_size[0]}) like the images")
        grids.append(graph_inverse_depth(depth, stride))
    c2w = sequence.camera_to_world_np.copy()
    c2w[:, :3] /= DEPTH_SCALE
    intrinsics = [v / stride for v in sequence.intrinsics]
    dist = pairwise_flow(c2w, np.stack(grids), intrinsics, settings["max_flow_grid"], settings["min_valid"],
                         cutoff=settings["cutoff"] / stride)
    return FrameGraph.from_dense(dist * stride, settings["cutoff"], key)


def load_frame_graph(sequence: TartanAirSequence, config: SamplingConfig, *, use_cache: bool = True) -> FrameGraph:
    """The frame graph of ``sequence``, from its cache when the cache matches the data.

    The cache (``<sequence>/.autoloop_frame_graph.npz`` or under ``config.graph_cache_dir``) is
    recomputed when its key (:func:`frame_graph_key`) differs; when it cannot be written (a
    read-only dataset) the graph is only kept in memory.
    """
    key = frame_graph_key(sequence, config) if sequence.depth_paths is not None else ""
    path = _cache_path(sequence, config)
    if use_cache and path.is_file():
        cached = FrameGraph.load(path)
        if cached is not None and cached.key == key and cached.num_frames == len(sequence):
            return cached
    graph = compute_frame_graph(sequence, config, key)
    if use_cache:
        try:
            graph.save(path)
        except OSError:
            pass  # read-only data: keep the graph in memory only
    return graph
