"""DPVO's clip walk and loop-clip frames, checked rule by rule on hand-made graphs."""

import numpy as np
import pytest
import torch

from autoloop.sampling.frame_graph import FrameGraph
from autoloop.sampling.walk import dpvo_walk, loop_clip_frames, plain_clip_frames


def chain_graph(n, step_flow=4.0, cutoff=256.0):
    """Frames on a line: distance |i - j| * step_flow (so the band (10, 75) holds 3..18 frames away)."""
    idx = np.arange(n)
    return FrameGraph.from_dense(np.abs(idx[:, None] - idx[None, :]) * step_flow, cutoff)


def check_dpvo_rules(graph, frames, low, high, backward=False, usable=None):
    """Each step: a random band candidate ahead if any, else the next frame, else any candidate, else stay."""
    n = graph.num_frames
    for cur, nxt in zip(frames[:-1], frames[1:]):
        cand = [j for j in range(n) if low < graph.distance(cur, j) < high and (usable is None or usable[j])]
        ahead = [j for j in cand if (j < cur if backward else j > cur)]
        step = cur - 1 if backward else cur + 1
        if ahead:
            assert nxt in ahead
        elif 0 <= step < n and (usable is None or usable[step]):
            assert nxt == step
        elif cand:
            assert nxt in cand
        else:
            assert nxt == cur


def test_forward_walk_follows_dpvo_rules_and_is_seeded():
    graph = chain_graph(60)
    g = torch.Generator().manual_seed(3)
    frames = dpvo_walk(graph, 5, 15, 10.0, 75.0, g)
    assert len(frames) == 15 and frames[0] == 5
    check_dpvo_rules(graph, frames, 10.0, 75.0)
    steps = np.diff(frames[:5])
    assert (steps >= 3).all() and (steps <= 18).all()  # band 10..75 at 4 px per frame: not consecutive frames
    again = dpvo_walk(graph, 5, 15, 10.0, 75.0, torch.Generator().manual_seed(3))
    assert again == frames


def test_walk_at_the_end_and_without_candidates():
    graph = chain_graph(20)
    frames = dpvo_walk(graph, 10, 30, 10.0, 75.0, torch.Generator().manual_seed(0))
    check_dpvo_rules(graph, frames, 10.0, 75.0)
    assert max(frames) == 19 and min(frames[10:]) < 19  # jumps back from the end to a candidate
    lonely = FrameGraph.from_dense(np.where(np.eye(4) > 0, 0.0, np.inf), 256.0)
    assert dpvo_walk(lonely, 1, 5, 10.0, 75.0, torch.Generator()) == [1, 2, 3, 3, 3]


def test_backward_walk_and_unusable_frames():
    graph = chain_graph(60)
    usable = np.ones(60, bool)
    usable[30:50:2] = False
    frames = dpvo_walk(graph, 55, 12, 10.0, 75.0, torch.Generator().manual_seed(1), backward=True, usable=usable)
    check_dpvo_rules(graph, frames, 10.0, 75.0, backward=True, usable=usable)
    assert all(usable[f] for f in frames[1:])
    assert frames[1] < frames[0]


@pytest.mark.parametrize("seed", range(5))
def test_loop_clip_holds_both_frames_with_frames_on_each_side(seed):
    graph = chain_graph(200)
    a, b, n = 40, 150, 15
    frames, (ka, kb) = loop_clip_frames(graph, a, b, n, 10.0, 75.0, torch.Generator().manual_seed(seed),
                                        with_positions=True)
    assert len(frames) == n and frames[ka] == a and frames[kb] == b
    first, second = frames[: n // 2], frames[n // 2:]
    for seg, anchor in ((first, a), (second, b)):
        k = ka if anchor == a else kb - n // 2
        assert seg[k] == anchor and 1 <= k <= len(seg) - 2  # ordinary frames before and after the loop frame
        check_dpvo_rules(graph, seg[k:], 10.0, 75.0)
        check_dpvo_rules(graph, seg[: k + 1][::-1], 10.0, 75.0, backward=True)
    plain = plain_clip_frames(graph, 7, n, 10.0, 75.0, torch.Generator().manual_seed(seed))
    check_dpvo_rules(graph, plain, 10.0, 75.0)
    with pytest.raises(ValueError, match=">= 6 frames"):
        loop_clip_frames(graph, a, b, 5, 10.0, 75.0, torch.Generator())
