"""Precision and recall of a sequence's verified pairs against ground-truth loops.

* **Precision**: the fraction of verified pairs (with a ground-truth overlap) that are
  ground-truth loops (``autoloop.loops.truth.groundtruth.is_ground_truth_loop``).
* **Recall** (per query frame): query frames j are sampled every ``recall_query_stride``
  frames; j is a *loop query* when some frame i in its retrieval window
  ``[j - buffer_size, j - min_frame_gap]`` makes (i, j) a ground-truth loop. It is recalled
  when a verified pair (i', j') that is a ground-truth loop has ``|j' - j| <= nms_radius``:
  non-maximum suppression keeps one pair per ``nms_radius`` frames on purpose, so a revisit is
  covered when every one of its frames is within that distance of a kept true pair.
* **Event recall**: loop queries are grouped into revisit events (runs of loop queries with
  gaps of at most ``2 * nms_radius + stride``); an event is recalled when a true pair lies in
  it (within ``nms_radius`` of its ends).

Finding the loop queries must not cost more than the pipeline, nor hold more than the ring
buffer: ``LoopQueryFinder`` streams the frames in and keeps, per frame of the retrieval
window, a coarse grid of world points from its 1/8-resolution depth; a query projects those
of every frame of its window at once (one array operation) and checks only frames whose
coarse overlap reaches ``COARSE_MIN`` with the exact overlap at full resolution, best first.
"""

from __future__ import annotations

import numpy as np

from autoloop.geometry.pose_rows import pose_rows_to_matrices
from autoloop.loops.config import LoopConfig
from autoloop.loops.truth.groundtruth import is_ground_truth_loop, overlap

__all__ = ["evaluate_sequence", "LoopQueryFinder", "COARSE_MIN", "RECALL_DEFINITION"]

#: coarse overlap that sends a frame to the exact check (the exact threshold is min_overlap)
COARSE_MIN = 0.3
#: exact checks per query at most (best coarse first)
MAX_EXACT = 3
#: coarse grid: every COARSE_STEP-th pixel of the 1/8-resolution depth
COARSE_STEP = 10

RECALL_DEFINITION = (
    "recall = fraction of sampled query frames j having a ground-truth loop partner i in "
    "[j - buffer_size, j - min_frame_gap] that lie within nms_radius frames (in j) of a verified pair "
    "that is itself a ground-truth loop"
)


class LoopQueryFinder:
    """Streams frames in; tells, for sampled query frames, whether they have a GT loop partner.

    Memory is bounded like the retrieval buffer: per frame of the window only its coarse
    world points (``(P, 3)`` float32, P ~ 50) are kept, in a ring of ``buffer_size + 1``.

    Args:
        seq: a ``LoopSequence`` with poses and depth.
        cfg: the config.
        factor: the low-resolution factor of the depth maps given to ``add``.
    """

    def __init__(self, seq, cfg: LoopConfig, factor: int):
        from autoloop.loops.truth.groundtruth import DepthCache

        self.seq, self.cfg, self.factor = seq, cfg, factor
        self.T_wc = pose_rows_to_matrices(seq.camera_to_world)  # (N, 4, 4)
        self.T_cw = np.linalg.inv(self.T_wc)
        self.cache = DepthCache(seq)
        self.checked: list[int] = []
        self.loops: list[int] = []
        self._grid = None
        self._count = 0

    def _setup(self, shape: tuple[int, int]) -> None:
        fx, fy, cx, cy = self.seq.intrinsics
        hl, wl = shape
        off, f = COARSE_STEP // 2, self.factor
        vl, ul = np.meshgrid(np.arange(off, hl, COARSE_STEP), np.arange(off, wl, COARSE_STEP), indexing="ij")
        self._grid = (vl.ravel(), ul.ravel())
        u, v = ul.ravel() * f + f // 2, vl.ravel() * f + f // 2
        self._ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(u.shape)], 1)  # (P, 3)
        capacity = self.cfg.retrieval.buffer_size + 1
        self._frames = np.full(capacity, -1, np.int64)  # ring of the window's frames
        self._points = np.zeros((capacity, len(u), 3), np.float32)  # their world points
        self._valid = np.zeros((capacity, len(u)), bool)

    def add(self, frame: int, lowres: np.ndarray) -> None:
        """Frame ``frame`` with its depth sampled at ``[f//2::f, f//2::f]``."""
        if self._grid is None:
            self._setup(lowres.shape)
        vl, ul = self._grid
        z = lowres[vl, ul].astype(np.float64)
        valid = np.isfinite(z) & (z > 0)
        pts = self._ray * np.where(valid, z, 0.0)[:, None]
        slot = self._count % len(self._frames)
        self._count += 1
        self._frames[slot] = frame
        self._points[slot] = pts @ self.T_wc[frame, :3, :3].T + self.T_wc[frame, :3, 3]
        self._valid[slot] = valid

    def query(self, j: int, lowres_j: np.ndarray) -> bool:
        """Check query frame j (already added): is (i, j) a GT loop for some i of its window?"""
        rc, gc = self.cfg.retrieval, self.cfg.ground_truth
        fx, fy, cx, cy = self.seq.intrinsics
        self.checked.append(j)
        if self._grid is None:
            return False
        window = (self._frames >= 0) & (self._frames <= j - rc.min_frame_gap) & (self._frames >= j - rc.buffer_size)
        if not window.any():
            return False
        cand = self._frames[window]
        pts_w = self._points[window]  # (F, P, 3)
        valid = self._valid[window]
        p = pts_w @ self.T_cw[j, :3, :3].T.astype(np.float32) + self.T_cw[j, :3, 3].astype(np.float32)
        zj = p[..., 2]
        front = zj > 1e-6
        safe = np.where(front, zj, 1.0)
        f = self.factor
        hl, wl = lowres_j.shape
        col = np.rint((fx * p[..., 0] / safe + cx - f // 2) / f).astype(np.int64)
        row = np.rint((fy * p[..., 1] / safe + cy - f // 2) / f).astype(np.int64)
        inside = front & valid & (col >= 0) & (col < wl) & (row >= 0) & (row < hl)
        observed = lowres_j[np.clip(row, 0, hl - 1), np.clip(col, 0, wl - 1)]
        # looser depth test than the exact one: the low-res lookup is off by up to half a cell
        agree = inside & (np.abs(zj - observed) <= 3 * gc.depth_tolerance * np.abs(observed))
        coarse = agree.sum(1) / np.maximum(valid.sum(1), 1)
        for k in np.argsort(-coarse, kind="stable")[:MAX_EXACT]:
            if coarse[k] < COARSE_MIN:
                break
            i = int(cand[k])
            exact = overlap(self.cache.get(i), self.cache.get(j), self.seq.camera_to_world[i],
                            self.seq.camera_to_world[j], self.seq.intrinsics, gc.overlap_stride, gc.depth_tolerance)
            if is_ground_truth_loop(i, j, exact, rc.min_frame_gap, gc.min_overlap):
                self.loops.append(j)
                return True
        return False


def evaluate_sequence(pairs, cfg: LoopConfig, finder: LoopQueryFinder) -> dict:
    """Precision, recall and event recall of one sequence's pairs (see module docstring)."""
    rc, gc = cfg.retrieval, cfg.ground_truth
    checked, loops = finder.checked, finder.loops
    with_gt = [p for p in pairs if p.gt_overlap is not None]
    true_j = np.array(sorted(p.j for p in with_gt if is_ground_truth_loop(p.i, p.j, p.gt_overlap,
                                                                         rc.min_frame_gap, gc.min_overlap)),
                      np.int64)

    def near_true(lo: int, hi: int) -> bool:
        if true_j.size == 0:
            return False
        k = np.searchsorted(true_j, lo - rc.nms_radius)
        return bool(k < true_j.size and true_j[k] <= hi + rc.nms_radius)

    recalled = sum(near_true(j, j) for j in loops)
    events: list[list[int]] = []
    for j in loops:
        if events and j - events[-1][-1] <= 2 * rc.nms_radius + gc.recall_query_stride:
            events[-1].append(j)
        else:
            events.append([j])
    recalled_events = sum(near_true(e[0], e[-1]) for e in events)
    return {
        "queries_checked": len(checked),
        "loop_queries": len(loops),
        "recalled_queries": int(recalled),
        "recall": (recalled / len(loops)) if loops else None,
        "pairs_with_gt": len(with_gt),
        "true_pairs": int(true_j.size),
        "precision": (true_j.size / len(with_gt)) if with_gt else None,
        "gt_events": len(events),
        "recalled_events": int(recalled_events),
        "event_recall": (recalled_events / len(events)) if events else None,
    }
