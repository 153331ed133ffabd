"""Running sequences: in this process or in worker processes, with progress bars.

Each sequence job is a dict (config, codebook state, database path, sequence path, ...).
``run_sequence`` processes one and writes it to the database in one transaction; it reports
through ``emit`` (messages ``start``, ``progress``, ``done``, ``failed``). Worker processes
are started with 'spawn' (no state inherited from the parent's threads) and get their job
through a file, so the start-up pipe stays small. The parent watches them: one that dies
without reporting (killed, out of memory) has its sequence marked 'failed' and the others go
on; one that finds its parent gone stops without writing.
"""

from __future__ import annotations

import os
import queue as queue_mod
import sys
import time
import traceback
from pathlib import Path
from typing import Callable, Optional

from autoloop.loops.config import LoopConfig
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError, SequenceRecord

__all__ = ["CALIBRATION_KEY", "Progress", "run_sequence", "run_processes", "record_failure"]

#: codebook-table entry holding the similarity calibration ``[unrelated, reference]``
CALIBRATION_KEY = "similarity_calibration"


def run_sequence(job: dict, emit: Callable[[tuple], None]) -> None:
    """Process one sequence and write it to the database; report through ``emit``."""
    from autoloop.config import from_dict
    from autoloop.data.trajectory_io import DatasetError
    from autoloop.loops.descriptors.base import create_descriptor
    from autoloop.loops.pipeline.stages import process_sequence
    from autoloop.loops.pipeline.sources import BadFrameError, LoopSequence
    from autoloop.utils.faults import fault_point

    name = job["name"]
    cfg = from_dict(LoopConfig, job["config"])
    parent = job.get("parent_pid")

    def progress(done: int) -> None:
        if parent is not None and os.getppid() != parent:
            raise SystemExit(3)  # the build process is gone: stop without writing
        fault_point("loops.progress", name, done)  # tests: die mid-sequence, deterministically
        emit(("progress", name, done))

    try:
        seq = LoopSequence(name, job["path"])
        emit(("start", name, len(seq)))
        from autoloop.loops.pipeline.retrieval import SimilarityCalibration

        state = dict(job["state"])
        calibration = SimilarityCalibration.from_array(state.pop(CALIBRATION_KEY, [0.0, 1.0]))
        descriptor = create_descriptor(cfg.descriptor)
        descriptor.load_state(state)
        result = process_sequence(seq, cfg, descriptor, skip_bad=job["skip_bad"], threads=job["threads"],
                                  progress=progress, calibration=calibration,
                                  prefetched=job.get("prefetched") or None)
        t0 = time.perf_counter()
        with LoopDatabase.open(job["db"]) as db:
            db.write_sequence(result.record, result.pairs, result.bad_frames)
            timing = {**result.record.timing, "database": round(time.perf_counter() - t0, 4)}
            db.update_timing(name, timing)
        emit(("done", name, {"pairs": len(result.pairs), "bad": len(result.bad_frames),
                             "time_s": result.record.time_s, "stats": result.record.stats}))
    except (BadFrameError, DatasetError, FileNotFoundError, ValueError, LoopDatabaseError) as err:
        message = str(err)
        if isinstance(err, BadFrameError):
            message += f" (frame {err.frame} of sequence {name})"
        record_failure(job, message)
        emit(("failed", name, message, "input"))
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as err:  # noqa: BLE001 - a bug: record it, then stop the build
        record_failure(job, f"{type(err).__name__}: {err}")
        emit(("failed", name, traceback.format_exc(), "error"))


def record_failure(job: dict, message: str) -> None:
    try:
        with LoopDatabase.open(job["db"]) as db:
            db.write_sequence(SequenceRecord(name=job["name"], path=job["name"], status="failed",
                                             error=message, finished_at=time.strftime("%Y-%m-%dT%H:%M:%S")), [])
    except Exception:  # noqa: BLE001 - the error itself is reported by the caller
        pass


def _worker_entry(job_file: str, messages) -> None:
    """Entry point of a worker process (the job comes through a file: the spawn pipe stays small)."""
    import pickle

    try:
        with open(job_file, "rb") as fh:
            job = pickle.load(fh)
        run_sequence(job, messages.put)
    except KeyboardInterrupt:
        os._exit(130)
    except SystemExit as err:
        os._exit(int(err.code or 0))


class Progress:
    """tqdm bars: one overall (frames) and one per running sequence."""

    def __init__(self, total_frames: int, enabled: bool):
        self.enabled = enabled
        self.bars: dict[str, object] = {}
        self.last: dict[str, int] = {}
        self.slots: list[Optional[str]] = []
        if enabled:
            from tqdm import tqdm

            self._tqdm = tqdm
            self.overall = tqdm(total=total_frames, desc="all sequences", unit="frame", position=0,
                                dynamic_ncols=True)

    def start(self, name: str, frames: int) -> None:
        if not self.enabled:
            return
        slot = self.slots.index(None) if None in self.slots else len(self.slots)
        if slot == len(self.slots):
            self.slots.append(None)
        self.slots[slot] = name
        label = name if len(name) <= 40 else "..." + name[-37:]
        self.bars[name] = self._tqdm(total=frames, desc=label, unit="frame", position=slot + 1, leave=False,
                                     dynamic_ncols=True)
        self.last[name] = 0

    def update(self, name: str, done: int) -> None:
        if not self.enabled or name not in self.bars:
            return
        step = done - self.last[name]
        self.last[name] = done
        self.bars[name].update(step)
        self.overall.update(step)

    def finish(self, name: str, frames: Optional[int] = None) -> None:
        if not self.enabled or name not in self.bars:
            return
        if frames is not None:
            self.update(name, frames)
        self.bars.pop(name).close()
        self.slots[self.slots.index(name)] = None

    def write(self, text: str) -> None:
        if self.enabled:
            self._tqdm.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    def close(self) -> None:
        if self.enabled:
            for bar in self.bars.values():
                bar.close()
            self.overall.close()



def run_processes(jobs, n_workers, handle, should_stop, out, bars, failures) -> None:
    import multiprocessing as mp

    # one BLAS / OpenMP thread per worker: the parallelism is already across frames and workers
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    ctx = mp.get_context("spawn")
    messages = ctx.Queue()
    running: dict[str, object] = {}
    finished: set[str] = set()

    def drain(block: float) -> None:
        try:
            msg = messages.get(timeout=block)
        except queue_mod.Empty:
            return
        while True:
            if msg[0] in ("done", "failed"):
                finished.add(msg[1])
            handle(msg)
            try:
                msg = messages.get_nowait()
            except queue_mod.Empty:
                return

    import pickle
    import tempfile

    import itertools

    job_dir = tempfile.TemporaryDirectory(prefix="autoloop_loops_jobs_")
    counter = itertools.count()
    try:
        while (jobs or running) and not should_stop():
            while jobs and len(running) < n_workers and not should_stop():
                job = {**jobs.popleft(), "parent_pid": os.getpid()}
                job_file = Path(job_dir.name) / f"job{next(counter)}.pkl"
                with open(job_file, "wb") as fh:
                    pickle.dump(job, fh)
                proc = ctx.Process(target=_worker_entry, args=(str(job_file), messages), daemon=False)
                proc.start()
                running[job["name"]] = (proc, job)
            drain(0.2)
            for name, (proc, job) in list(running.items()):
                if proc.is_alive():
                    continue
                proc.join()
                drain(0.05)
                del running[name]
                if name not in finished:  # died without reporting: killed, out of memory, ...
                    code = proc.exitcode
                    why = f"worker process died (signal {-code})" if code and code < 0 else f"worker exited with code {code}"
                    record_failure(job, why)
                    bars.finish(name)
                    failures.append(f"{name}: {why}")
                    bars.write(f"  {name}: FAILED ({why}); other sequences go on")
    finally:
        for proc, _ in running.values():
            if proc.is_alive():
                proc.terminate()
        for proc, _ in running.values():
            proc.join(timeout=10)
        job_dir.cleanup()
