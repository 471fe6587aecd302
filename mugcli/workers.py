"""The local engine's worker processes: both cores busy on a folder of photos.

Each worker process holds its own models (app.Worker, one onnxruntime thread per session) and does whole images:
decode, 2D stage, MUG, the files' bytes (app.Worker.read and make). The parent loads no model: it hands the images
out in input order, at most `ahead` in flight (so memory stays bounded whatever the folder's size), takes the
results back in the same order and writes them with app.run_entries' writer thread, so the folders are those of
the one-process loop, byte for byte (tests/test_workers.py). Why processes: the 2D stage and MUG are small models
whose onnxruntime calls do not fill two cores with two threads; two one-thread processes did 7.3 images/s where one
two-thread process did 5.0 (docs/architecture.md, benchmarks/bench_pipeline.py --engines).

Ctrl-C belongs to the parent (workers ignore SIGINT and finish the image in hand); a worker that dies (killed, out of
memory) stops the run with the images in flight named, the finished ones kept, and a rerun resumes.
"""
from __future__ import annotations

import multiprocessing
import signal
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from .errors import MugError

MAX_PROCESSES = 4
"""Worker processes at most when picked automatically (auto_processes); more gain little for these small models."""
MIN_IMAGES_PER_PROCESS = 4
"""Below this many images to do per worker the start-up of the workers (≈ 1 s each, in parallel) costs more than
it saves: the one-process loop runs them."""

_worker = None  # the worker process's app.Worker


def auto_processes(cores: int, images: int) -> int:
    """The processes of `--processes 0`: one per usable core (at most MAX_PROCESSES), fewer for a short folder;
    1 (no worker processes) on one core."""
    n = min(cores, MAX_PROCESSES, images // MIN_IMAGES_PER_PROCESS)
    return n if n >= 2 else 1


def _start(job) -> None:
    """A worker process's initializer: safe streams, SIGINT left to the parent, the models loaded."""
    global _worker
    from . import app, terminal

    terminal.guard_streams()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _worker = app.Worker(job, images=True)


def _started() -> None:
    """A task that only makes the pool start a worker process (WorkerPool.__init__)."""


def _one(path: Path, name: str):
    """One image in a worker process: (files, record), a failed record, or the MugError of its reading."""
    entry = _worker.read(path, name)
    return entry if isinstance(entry, MugError) else _worker.make(entry)


class WorkerPool:
    """`processes` worker processes (spawned: no state shared with the parent's threads) running job's images."""

    def __init__(self, job, processes: int):
        self.processes = processes
        self.ahead = 2 * processes  # one image running and one waiting in each worker
        child_job = replace(job, threads=job.threads or 1)
        self._pool = ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_start, initargs=(child_job,))
        # Ctrl-C signals the whole process group: the workers must ignore SIGINT from their first instruction (their
        # imports run before the initializer), and a process started with SIGINT ignored keeps it ignored (Python
        # installs its KeyboardInterrupt handler only over the default). So all of them start now, one per task
        # (the pool starts a process for a task that finds none idle), with SIGINT ignored here meanwhile.
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            for _ in range(processes):
                self._pool.submit(_started)
        finally:
            signal.signal(signal.SIGINT, old)

    def submit(self, item: tuple[Path, str]) -> Future:
        return self._pool.submit(_one, *item)

    def close(self, wait: bool = True) -> None:
        """Stop: the tasks not started are dropped (the pool cancels them itself: cancelling its futures from here
        races with its result thread), the workers finish the image in hand and exit."""
        self._pool.shutdown(wait=wait, cancel_futures=True)
