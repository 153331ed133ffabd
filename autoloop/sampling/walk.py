"""Which frames make a clip: DPVO's walk over the frame graph, and loop clips around a pair.

DPVO's walk (``dpvo_facts.md`` §f, ``sample=True``): from the current frame, the candidates
are its graph neighbours with ``low < distance < high`` (10–75 px at 640×480); if any lies
ahead in time, jump to a random one of those; else step to the next frame if there is one;
else jump to any random candidate; else stay (frames may repeat). ``backward=True`` mirrors
"ahead" and "next" in time, which a loop clip uses for the frames before its loop frame.

Frames marked unusable (``usable[k]`` False: the database's bad frames) are never chosen.
All random draws come from one ``torch.Generator``.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from autoloop.sampling.frame_graph import FrameGraph

__all__ = ["randint", "dpvo_walk", "loop_clip_frames", "plain_clip_frames"]


def randint(high: int, generator: torch.Generator) -> int:
    """One integer uniform in ``[0, high)`` from ``generator``."""
    return int(torch.randint(int(high), (1,), generator=generator).item())


def dpvo_walk(graph: FrameGraph, start: int, count: int, low: float, high: float, generator: torch.Generator,
              backward: bool = False, usable: Optional[np.ndarray] = None) -> list[int]:
    """``count`` frames walked from ``start`` (included first) as DPVO samples a clip.

    Args:
        graph: the sequence's frame graph.
        start: first frame.
        count: number of frames returned (>= 1).
        low, high: the flow band (full-resolution px of this sequence).
        generator: source of every random choice.
        backward: walk back in time instead of forward.
        usable: (N,) bool, frames that may be chosen (None = all).
    """
    n = graph.num_frames
    step = -1 if backward else 1
    frames, ix = [int(start)], int(start)
    while len(frames) < count:
        cand = graph.candidates(ix, low, high)
        if usable is not None:
            cand = cand[usable[cand]]
        ahead = cand[cand < ix] if backward else cand[cand > ix]
        nxt = ix + step
        if len(ahead):
            ix = int(ahead[randint(len(ahead), generator)])
        elif 0 <= nxt < n and (usable is None or usable[nxt]):
            ix = nxt
        elif len(cand):
            ix = int(cand[randint(len(cand), generator)])
        frames.append(ix)
    return frames


def _segment(graph, anchor, count, low, high, generator, usable) -> tuple[list[int], int]:
    """``count`` frames holding ``anchor`` with at least one walked frame on each side of it
    (``count >= 3``): a random number before it (walked backward), the rest after it; also
    the anchor's position."""
    before = 1 + randint(count - 2, generator)  # 1 .. count - 2
    after = count - 1 - before  # >= 1
    back = dpvo_walk(graph, anchor, before + 1, low, high, generator, backward=True, usable=usable)
    ahead = dpvo_walk(graph, anchor, after + 1, low, high, generator, usable=usable)
    return back[::-1] + ahead[1:], before


def loop_clip_frames(graph: FrameGraph, a: int, b: int, num_frames: int, low: float, high: float,
                     generator: torch.Generator, usable: Optional[np.ndarray] = None,
                     with_positions: bool = False):
    """Frames of a loop clip for the pair (a, b): ``num_frames // 2`` walked around a, then the
    rest walked around b, each loop frame with ordinary frames before and after it.

    Returns:
        the frame list; with ``with_positions`` also the clip positions ``(ka, kb)`` of a and b
        (a walk may revisit a frame, so the first occurrence need not be the anchor).
    """
    if num_frames < 6:
        raise ValueError(f"a loop clip needs >= 6 frames (3 around each loop frame), got {num_frames}")
    first = num_frames // 2
    seg_a, ka = _segment(graph, a, first, low, high, generator, usable)
    seg_b, kb = _segment(graph, b, num_frames - first, low, high, generator, usable)
    frames = seg_a + seg_b
    return (frames, (ka, first + kb)) if with_positions else frames


def plain_clip_frames(graph: FrameGraph, start: int, num_frames: int, low: float, high: float,
                      generator: torch.Generator, usable: Optional[np.ndarray] = None) -> list[int]:
    """Frames of a plain DPVO clip: the forward walk from ``start``."""
    return dpvo_walk(graph, start, num_frames, low, high, generator, usable=usable)
