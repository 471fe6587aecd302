"""The local engine: a job's images in this process (run_entries: a reader thread, the models here, a writer
thread) or in worker processes (run_images, WorkerPool), whose files are the same byte for byte.

Worker processes: both cores busy on a folder of photos.
Each worker process holds its own models (app.Worker, one onnxruntime thread per session) and does whole images:
decode, 2D stage, MUG, the files' bytes (app.Worker.read and make). The parent loads no model: it hands the images
out in input order, at most `ahead` in flight (so memory stays bounded whatever the folder's size), takes the
results back in the same order and writes them with run_entries' writer thread, so the folders are those of
the one-process loop, byte for byte (tests/test_engine.py). Why processes: the 2D stage and MUG are small models
whose onnxruntime calls do not fill two cores with two threads; two one-thread processes did 7.3 images/s where one
two-thread process did 5.0 (docs/architecture.md, benchmarks/bench_pipeline.py --engines).

Ctrl-C belongs to the parent (workers ignore SIGINT and finish the image in hand); a worker that dies (killed, out of
memory) stops the run with the images in flight named, the finished ones kept, and a rerun resumes.
"""
from __future__ import annotations

import multiprocessing
import signal
import time
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path
from typing import Callable, Iterable

from . import app, export, outputs
from .errors import InputChanged, MugError
from .keypoints import ImagePoses
from .poses import PosesFile, poses_to_json
from .runtime import BATCH_PEOPLE

MAX_PROCESSES = 4
"""Worker processes at most when picked automatically (auto_processes); more gain little for these small models."""
MIN_IMAGES_PER_PROCESS = 50
"""Below this many images to do per worker the start-up of the workers (their imports and model loads) costs more
than they save: the one-process loop runs them (`--processes 0`). On 2 cores they save nothing measurable even on 200
photos (docs/architecture.md), so `mug infer`'s default is one process."""

POSES_BATCH = 8
"""Images of a poses file made together (run_entries batch): their MUG calls shared where the network allows it
(runtime.MugSession.batches: the shipped int8 network quantises each person's activations on their own), 1.83 ->
0.93 ms a person at 4 people an image (benchmarks/bench_pipeline.py --quick, 2026-12-25; a whole poses run gains
less: the files and the placement are most of an image's work). Photos are made one by one: their 2D stage, not
MUG, sets the pace, and their files stay those of the worker processes byte for byte (a batched call rounds the last
float bits differently)."""

_worker = None  # the worker process's app.Worker


def auto_processes(cores: int, images: int) -> int:
    """The processes of `--processes 0`: one per usable core (at most MAX_PROCESSES), fewer for a short folder;
    1 (no worker processes) on one core."""
    n = min(cores, MAX_PROCESSES, images // MIN_IMAGES_PER_PROCESS)
    return n if n >= 2 else 1


def run_images(job: app.InferJob, worker: "app.Worker | Callable[[], app.Worker]", inputs: list[Path],
               recursive: bool = False, save_poses: Path | None = None, on_record: Callable | None = None,
               processes: int = 1) -> app.Report:
    """Photos -> result folders (_run_images), with worker processes: `processes` of them (never more than the
    usable cores; 0: as auto_processes picks for the images to do; 1: none, this process runs them with `worker`)."""
    def pool(todo: int):
        cores = app.usable_cores()  # more processes than cores cannot run at once, and each holds its models
        n = min(processes, cores) if processes else auto_processes(cores, todo)
        return WorkerPool(job, n) if n > 1 else None

    return _run_images(job, worker, inputs, recursive, save_poses, on_record, pool=pool)


def _start(job) -> None:
    """A worker process's initializer: safe streams, SIGINT left to the parent, the models loaded."""
    global _worker
    from . import terminal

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

    def close(self) -> None:
        """Stop: the tasks not started are dropped (the pool cancels them itself: cancelling its futures from here
        races with its result thread), the workers finish the image in hand and exit, and are joined. Joined here,
        not at the interpreter's exit: the `mug` command leaves by os._exit (cli._finish), which killed the pool's
        thread before it had told the workers to stop, and they waited for work for ever (each with its models,
        ~200 MB, and the run's stderr, so that a caller reading it hung)."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def run_entries(job: app.InferJob, worker: "app.Worker | Callable[[], app.Worker]", items: list, read: Callable,
                on_record: Callable | None = None, read_skipped: bool = False, failed: Iterable[tuple[str, str]] = (),
                pool: Callable | None = None, batch: int = 1, people: Callable | None = None) -> app.Report:
    """The local engine: items [(name, item)], `read(item)` -> ImagePoses | MugError, in order, reading ahead and
    writing behind in threads. on_record(app.ImageRecord) after each image (the CLI's progress and error lines);
    read_skipped: also read the images already done (their 2D poses are wanted); failed: (input, reason) of inputs
    that failed before the run (a poses file's bad entries, an unreadable folder), recorded first; pool: given the
    number of items to do, a WorkerPool that reads and makes them in worker processes, or None for this
    process; worker: a app.Worker or a function that makes one (called only when this process makes the images);
    batch: up to this many consecutive items (ImagePoses; at most runtime.BATCH_PEOPLE people) made together, their
    MUG calls shared (app.Worker.make_many), in groups fixed by the items alone (_groups), never by timing or by
    what is done already, so a run's files are the same bytes each time, resumed or not; people(item): its number of
    people (None: an item that is an ImagePoses, or the item's read failure: made alone).
    Returns the app.Report; failures.jsonl written in --out."""
    t0 = time.time()
    report = app.Report()
    app._prepare(job)
    emit = on_record or (lambda rec: None)

    def record(rec: app.ImageRecord) -> None:
        report.add(rec)
        emit(rec)

    for name, reason in failed:
        record(app.ImageRecord(name, "failed", error=reason))
    todo = app.sort_items(job, items, record, read if read_skipped else None)
    workers = pool(len(todo)) if pool is not None else None
    reads: deque[Future] = deque()
    writes: deque[tuple[Future, app.ImageRecord]] = deque()
    with ThreadPoolExecutor(app.READ_THREADS if workers is None else 1, thread_name_prefix="mug-read") as reader, \
            ThreadPoolExecutor(1, thread_name_prefix="mug-write") as writer:
        if workers is None:  # this process: a reader thread decodes and runs the 2D stage, the models run here
            w = worker if isinstance(worker, app.Worker) else worker()
            make, make_many = w.make, w.make_many
            submit, ahead = (lambda item: reader.submit(read, item)), max(app.PREFETCH, app.READ_THREADS, batch)
        else:  # worker processes do whole images: what comes back is made already
            submit, ahead, make, make_many = workers.submit, workers.ahead, (lambda made: made), None
            batch = 1
        groups, members = _groups(items, batch, people or _people_of)
        name = None
        try:
            it = iter(todo)
            for nxt in it:
                reads.append(submit(nxt[1]))
                if len(reads) >= ahead:
                    break

            def take():  # the next item's entry (ImagePoses | MugError), the next read started behind it
                entry = reads.popleft().result()
                nxt = next(it, None)
                if nxt is not None:
                    reads.append(submit(nxt[1]))
                return entry

            k = 0
            while k < len(todo):
                group, entries = [todo[k]], [take()]
                k += 1
                gid = groups.get(group[0][0])
                while gid is not None and k < len(todo) and groups.get(todo[k][0]) == gid:
                    group.append(todo[k])
                    entries.append(take())
                    k += 1
                made_all = _make_group(make_many, read, members[gid], group, entries) if gid is not None \
                    else [None] * len(entries)
                for (name, _, parts), entry, made in zip(group, entries, made_all):
                    if isinstance(entry, InputChanged):
                        raise entry
                    if isinstance(entry, MugError):
                        record(app.ImageRecord(name, "failed", error=app._named(name, entry)))
                        continue
                    if made is None:
                        made = make(entry)
                    if isinstance(made, app.ImageRecord):
                        record(made)
                        continue
                    files, rec = made
                    writes.append((writer.submit(app.write_folder, job, parts, files, rec), rec))
                    while len(writes) > app.PREFETCH or (writes and writes[0][0].done()):
                        record(writes.popleft()[0].result())
            while writes:
                record(writes.popleft()[0].result())
        except (app.OutputError, InputChanged) as exc:  # the disk or the input file: the run stops, one line
            report.stopped = str(exc)
        except KeyboardInterrupt:
            report.interrupted = True
        except BrokenProcessPool as exc:  # a worker process died (killed, out of memory) with images in hand
            report.stopped = (f"a worker process died ({exc}) while {name} was in hand; the finished results are kept: "
                              "run the same command again to resume (--processes 1 runs in one process)")
        finally:
            if workers is not None:
                workers.close()
            else:
                for f in reads:
                    f.cancel()
            for f, _ in writes:  # KeyboardInterrupt: let the writes in flight finish, count them
                try:
                    record(f.result())
                except (MugError, OSError):
                    pass
    return app._finish(job, report, t0)


def _make_group(make_many: Callable, read: Callable, members: list, group: list, entries: list) -> list:
    """The images of one group to do (group: their todo rows, entries: what read gave) made with the group's
    others (members: the whole group, done already or not: read again, made with them, not written), so that every
    MUG call holds the same images whatever is done already. -> what make gives for each entry (None: make it
    alone: a read failure, or a group of one)."""
    doing = {row[0]: entry for row, entry in zip(group, entries)}
    full = [doing[name] if name in doing else read(item) for name, item in members]
    good = [(e, name in doing) for (name, _), e in zip(members, full) if isinstance(e, ImagePoses)]
    if len(good) < 2:
        return [None] * len(entries)
    made = make_many([e for e, _ in good], wanted=[mine for _, mine in good])
    by_entry = {id(e): m for (e, mine), m in zip(good, made) if mine}
    return [by_entry.get(id(e)) for e in entries]


def _people_of(item) -> int | None:
    return item.keypoints.num_people if isinstance(item, ImagePoses) else None


def _groups(items: list, batch: int, people_of: Callable = _people_of) -> tuple[dict, list]:
    """The images made together when batch > 1: consecutive items [(name, item)] of the whole input, up to `batch`
    images and BATCH_PEOPLE people (people_of(item)) a group, fixed by the input alone (a resumed run makes each group
    as the first run did, so its files are the same bytes). ({name: group}, [[(name, item), ...] per group])."""
    if batch <= 1:
        return {}, []
    groups: dict = {}
    members: list[list] = []
    people = 0
    for pair in items:
        name, item = pair
        n = people_of(item)
        if n is None or name in groups:
            continue
        if not members or len(members[-1]) >= batch or people + n > BATCH_PEOPLE:
            members.append([])
            people = 0
        groups[name] = len(members) - 1
        members[-1].append(pair)  # the input's own pair: no copy kept (a poses file may hold 10^5 images)
        people += n
    return groups, members


def run_poses(job: app.InferJob, worker: app.Worker, entries: "PosesFile | list[ImagePoses]",
              on_record: Callable | None = None, rejected: Iterable[tuple[str, str]] = ()) -> app.Report:
    """Every image of a poses file (poses.open_poses, or load_poses' list) -> its result folder, each image read
    from the file as its turn comes. rejected: (input, reason) of the file's entries that were refused (its
    on_error), listed first among the failures (failures.jsonl)."""
    if not isinstance(entries, PosesFile):
        entries = PosesFile.of(entries)
    counts = entries.people
    return run_entries(job, worker, [(n, k) for k, n in enumerate(entries.names)], entries.reader(), on_record,
                       failed=rejected, batch=POSES_BATCH, people=counts.__getitem__)


def _run_images(job: app.InferJob, worker: "app.Worker | Callable[[], app.Worker]", inputs: list[Path],
                recursive: bool = False, save_poses: Path | None = None, on_record: Callable | None = None,
                pool: Callable | None = None) -> app.Report:
    """Photos -> 2D people (stage2d.Stage2D) -> result folders. With save_poses, every image is read (also those
    already done) and the 2D poses are written there in the poses schema (checked writable before any work).
    worker: a app.Worker, or a function that makes one (called only when this process runs the images); pool: given
    the number of images to do, the worker processes to run them (run_images) or None for this process (with
    save_poses always this process: the skipped images are read here)."""
    if save_poses is not None:
        app.check_writable_file(save_poses, "--save-poses")
    outputs.check_not_uri(job.out)
    unreadable: list = []
    items = app.collect_images(list(inputs), recursive, job.out, unreadable)
    saved: dict[str, ImagePoses] = {}
    box: list = [worker] if isinstance(worker, app.Worker) else []

    def local() -> app.Worker:
        if not box:
            box.append(worker())
        return box[0]

    def read(path_name):
        entry = local().read(*path_name)
        if save_poses is not None and not isinstance(entry, MugError):
            saved[entry.name] = entry.without_image()
        return entry

    report = run_entries(job, local, [(name, (path, name)) for path, name in items], read, on_record,
                         read_skipped=save_poses is not None, failed=[(n, str(e)) for n, e in unreadable],
                         pool=None if save_poses is not None else pool)
    if save_poses is not None:
        try:
            outputs.write_atomic(save_poses, export.json_bytes(poses_to_json([saved[n] for _, n in items
                                                                             if n in saved])))
        except OSError as exc:
            report.stopped = f"--save-poses {save_poses}: cannot write ({exc.strerror}); the results are written"
    return report
