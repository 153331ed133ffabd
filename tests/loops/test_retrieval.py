"""Retrieval: ring-buffer search, top-k peaks and NMS against brute-force references."""

import numpy as np
import pytest

from autoloop.loops.pipeline.retrieval import Candidates, DescriptorRing, PairSuppressor, select_pairs, top_k_peaks


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _brute_candidates(desc, frames, query_frames, queries, buffer_size, min_gap, k, radius, thr):
    """Python-loop reference of the search (independent of the vectorised code)."""
    out = []
    for q, j in zip(queries, query_frames):
        scores = {}
        for d, i in zip(desc, frames):
            if min_gap <= j - i <= buffer_size:
                scores[int(i)] = float(np.dot(q, d))
        picked = []
        for _ in range(k):
            allowed = {i: s for i, s in scores.items() if all(abs(i - p) > radius for p, _ in picked)}
            if not allowed:
                break
            best = max(allowed.items(), key=lambda kv: (kv[1], -kv[0]))
            if best[1] < thr:
                break
            picked.append(best)
        out += [(i, int(j), s) for i, s in picked]
    return sorted(out)


def test_ring_search_matches_brute_force():
    rng = np.random.default_rng(0)
    n, dim = 260, 32
    desc = _unit(rng.normal(size=(n, dim))).astype(np.float32)
    # planted revisits: frames 200..229 look like 60..89 and 120..149 (two earlier visits)
    for j in range(200, 230):
        desc[j] = _unit(desc[j - 140] + 0.8 * desc[j - 80] + 0.2 * rng.normal(size=dim))
    ring = DescriptorRing(capacity=120 + 64, dim=dim)
    got = []
    for start in range(0, n, 64):
        block = np.arange(start, min(n, start + 64))
        for f in block:
            ring.add(int(f), desc[f])
        c = ring.search(desc[block], block, buffer_size=120, min_gap=30, top_k=2, radius=5, min_similarity=0.3)
        got += list(zip(c.i.tolist(), c.j.tolist(), c.similarity.tolist()))
    ref = []
    for start in range(0, n, 64):
        block = np.arange(start, min(n, start + 64))
        ref += _brute_candidates(desc, np.arange(n), block, desc[block], 120, 30, 2, 5, 0.3)
    got = sorted(got)
    assert [(a, b) for a, b, _ in got] == [(a, b) for a, b, _ in sorted(ref)]
    np.testing.assert_allclose([s for *_, s in got], [s for *_, s in sorted(ref)], atol=1e-5)
    # the buffer bound: the visit 140 frames back is out of a 120-frame buffer, the one 80 back is in
    planted = [(a, b) for a, b, sim in got if b >= 200 and sim > 0.6]
    assert planted and all(80 - 5 <= b - a <= 80 + 5 for a, b in planted)


def test_min_gap_and_threshold_exclude():
    rng = np.random.default_rng(1)
    d = _unit(rng.normal(size=(100, 16))).astype(np.float32)
    d[:] = d[0]  # every frame identical: only the gap decides
    ring = DescriptorRing(200, 16)
    for f in range(100):
        ring.add(f, d[f])
    c = ring.search(d[99:100], np.array([99]), buffer_size=1000, min_gap=40, top_k=10, radius=0, min_similarity=0.99)
    assert len(c) == 10 and (99 - c.i >= 40).all()
    none = ring.search(-d[99:100], np.array([99]), buffer_size=1000, min_gap=40, top_k=3, radius=0, min_similarity=0.5)
    assert len(none) == 0


def test_top_k_peaks_are_radius_apart():
    sims = np.array([[0.1, 0.9, 0.85, 0.2, 0.8, 0.7, 0.95]], np.float32)
    frames = np.arange(7)
    r, c, v = top_k_peaks(sims, frames, k=3, radius=1, min_similarity=0.0)
    assert c.tolist() == [6, 1, 4] and np.allclose(v, [0.95, 0.9, 0.8])


def _greedy_reference(cands, radius):
    order = sorted(range(len(cands)), key=lambda k: (-cands[k][2], cands[k][1], cands[k][0]))
    kept = []
    for k in order:
        i, j, _ = cands[k]
        if all(abs(i - a) > radius or abs(j - b) > radius for a, b, _ in kept):
            kept.append(cands[k])
    return sorted((a, b) for a, b, _ in kept)


@pytest.mark.parametrize("radius", [0, 3, 8])
def test_select_pairs_is_greedy_nms_when_all_verify(radius):
    rng = np.random.default_rng(2)
    i = rng.integers(0, 200, 300)
    j = i + rng.integers(50, 120, 300)
    s = rng.random(300).astype(np.float32)
    c = Candidates(i.astype(np.int64), j.astype(np.int64), s)
    acc, attempts = select_pairs(c, lambda a, b: (True, None), PairSuppressor(radius), PairSuppressor(radius), 10**6)
    ref = _greedy_reference(list(zip(i.tolist(), j.tolist(), s.tolist())), radius)
    assert sorted((a, b) for a, b, *_ in acc) == ref
    assert attempts == len(ref)


def test_select_pairs_failed_neighbourhood_and_budget():
    c = Candidates(np.array([10, 11, 40]), np.array([100, 101, 200]), np.array([0.9, 0.8, 0.7], np.float32))
    calls = []

    def verify(i, j):
        calls.append((i, j))
        return (i != 10), None

    acc, attempts = select_pairs(c, verify, PairSuppressor(3), PairSuppressor(3), 10)
    assert calls == [(10, 100), (40, 200)]  # (11, 101) lies next to a failed pair: not retried
    assert [(a, b) for a, b, *_ in acc] == [(40, 200)] and attempts == 2
    calls.clear()
    acc, attempts = select_pairs(c, verify, PairSuppressor(3), PairSuppressor(3), 1)
    assert calls == [(10, 100)] and attempts == 1 and acc == []


def test_suppressor_forgets_old_pairs():
    s = PairSuppressor(5)
    s.add(10, 100)
    assert s.is_suppressed(14, 104) and not s.is_suppressed(16, 100)
    s.forget_before(200)
    assert not s.is_suppressed(10, 100)
