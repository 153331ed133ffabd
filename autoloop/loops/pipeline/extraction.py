"""Loading and SIFT of frames ahead of the pipeline, in parallel, in threads or processes.

With one extraction worker, frames are extracted in a background thread (OpenCV releases
the GIL) so that loading overlaps the rest of the pipeline. With several, they go to a pool
of processes: SIFT's Python-side work (building a KeyPoint object per keypoint) then no
longer waits for the GIL while the main thread retrieves and verifies. Either way each call
is single-threaded, so a frame's features do not depend on how it was extracted.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Optional

from autoloop.loops.config import FeatureConfig
from autoloop.loops.features import FrameFeatures, SiftExtractor

__all__ = ["FrameExtractor", "extract_frame"]

# per-process state of pool workers (set by _init_worker)
_WORKER: dict = {}


def extract_frame(seq, extractor: SiftExtractor, frame: int, keep_image: bool, lowres_factor: Optional[int],
                  cached: Optional[FrameFeatures] = None):
    """``(image or None, features, low-res depth or None, seconds loading, seconds SIFT)``."""
    t0 = time.perf_counter()
    image = seq.load_image(frame) if (cached is None or keep_image) else None
    lowres = None
    if lowres_factor:
        f = lowres_factor
        lowres = seq.load_depth(frame)[f // 2::f, f // 2::f].copy()
    t1 = time.perf_counter()
    feats = cached if cached is not None else extractor.extract(image)
    t2 = time.perf_counter()
    return (image if keep_image else None), feats, lowres, t1 - t0, t2 - t1


def _exit_with_parent(parent: int, period: float = 0.5) -> None:
    """Daemon thread of a pool worker: exit when the parent process is gone.

    A pool worker blocks on its task queue; if the build is SIGKILLed (no clean shutdown) it
    would wait there forever, an orphan holding the terminal's pipes open.
    """
    import threading

    def watch():
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker(name: str, path: str, features: FeatureConfig, parent: int) -> None:
    import cv2

    from autoloop.loops.pipeline.sources import LoopSequence

    _exit_with_parent(parent)
    cv2.setNumThreads(1)
    _WORKER["seq"] = LoopSequence(name, Path(path))
    _WORKER["extractor"] = SiftExtractor(features)


def _worker_task(frame: int, keep_image: bool, lowres_factor: Optional[int]):
    return extract_frame(_WORKER["seq"], _WORKER["extractor"], frame, keep_image, lowres_factor)


class FrameExtractor:
    """Submits frames for loading + SIFT; ``submit(frame)`` returns a future of ``extract_frame``.

    Args:
        seq: the sequence (a ``LoopSequence``).
        features: SIFT settings.
        workers: parallel extractions (1: a background thread; more: that many processes).
        keep_image: return the images too (image-based descriptor backends).
        lowres_factor: also return the depth sampled every this many pixels (None: no depth).
        prefetched: frames whose features are already known (not extracted again).
    """

    def __init__(self, seq, features: FeatureConfig, workers: int, keep_image: bool,
                 lowres_factor: Optional[int], prefetched: Optional[dict[int, FrameFeatures]] = None):
        self.seq, self.keep_image, self.lowres_factor = seq, keep_image, lowres_factor
        self.prefetched = prefetched or {}
        self.extractor = SiftExtractor(features)
        self._pool: Executor
        self._local = ThreadPoolExecutor(max_workers=1)
        if workers > 1:
            import multiprocessing as mp

            self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                             initializer=_init_worker,
                                             initargs=(seq.name, str(seq.path), features, os.getpid()))
            self._remote = True
        else:
            self._pool, self._remote = self._local, False

    def submit(self, frame: int) -> Future:
        cached = self.prefetched.get(frame)
        if cached is not None or not self._remote:
            # known features need no SIFT; depth and images are read locally
            return self._local.submit(extract_frame, self.seq, self.extractor, frame, self.keep_image,
                                      self.lowres_factor, cached)
        return self._pool.submit(_worker_task, frame, self.keep_image, self.lowres_factor)

    def close(self) -> None:
        self._local.shutdown(wait=True, cancel_futures=True)
        if self._remote:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "FrameExtractor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
