"""`mug infer --engine ray`: the local engine's per-image work (app.Worker) as Ray Data batch inference on a cluster.

The driver lists the images (a folder, a text file of paths, a glob), assigns their output folders
(outputs.assign_folders, the local engine's rule), skips those whose result.json exists, and hands the rest to
Ray Data: `from_items` rows (index, path, name, folder) -> `map_batches` over a fixed pool of actors. Each actor
builds ONE app.Worker (sessions and body assets loaded once per actor) and, for each row, runs `Worker.read` and
`Worker.process`, which writes the image's result folder itself, atomically, with the local engine's code; only
a small record per image comes back to the driver. There is no scheduler of ours: Ray Data batches, balances,
restarts a dead actor and retries its batch (MAX_RESTARTS). A killed run leaves complete folders and temporary
ones (outputs.TMP_PREFIX) that the next run removes before it starts (app._prepare); that run skips what is done.

Every node must see the images and --out at the same absolute path (a shared file system); the driver resolves
relative paths against its working folder before sending them. Ray is an optional extra, imported inside run().
"""
from __future__ import annotations

import contextlib
import dataclasses
import glob
import logging
import math
import os
import re
import socket
import time
import warnings
from pathlib import Path
from typing import Callable

from . import app, outputs
from .errors import MugError
from .images import IMAGE_SUFFIXES

log = logging.getLogger(__name__)

RAY_HINT = "--engine ray needs Ray: pip install 'mugcli[ray]'"
MAX_RESTARTS = 4
"""Times Ray restarts a dead actor, and retries a batch whose actor died, before the job stops (bounded, so an
image that kills its worker every time cannot loop forever; Ray Data's own default is unbounded)."""
MAX_ACTOR_CPUS = 4
"""An actor's CPUs (= its onnxruntime threads) at most, unless --threads asks for more: the models are small and
more threads per image gain little, more actors scale."""
MAX_BLOCKS = 10_000
"""Blocks of the input dataset at most: one a batch up to there (beyond, a task takes several batches)."""
RECORD_COLUMNS = ("index", "name", "status", "people", "error", "camera_source", "folder")
_GLOB_CHARS = re.compile(r"[*?\[]")


@dataclasses.dataclass(frozen=True)
class ActorPlan:
    """The actor pool of a run: `actors` actors of `cpus` Ray CPUs each, every one running onnxruntime on
    `threads` threads."""

    actors: int
    cpus: float
    threads: int


def plan_actors(cluster_cpus: float, node_cpus: float | None = None, workers: int | None = None,
                threads: int | None = None) -> ActorPlan:
    """Size the actor pool from the cluster's CPUs so Ray Data's own tasks always find a free CPU (two 1-CPU
    actors on 2 cores left none for a dataset's read tasks and stalled; from_items has none, but keep the room).

    One CPU is kept free on clusters of 4 CPUs or more, a quarter of them on smaller ones. By default a big cluster
    gets one 1-CPU actor per remaining CPU, a small one an actor per core on fractional CPUs (2 CPUs: two actors of
    0.75). `workers` sets the number of actors, which then share the remaining CPUs (at most MAX_ACTOR_CPUS each,
    or `threads`, and never more than the biggest node holds: such an actor could never start). onnxruntime
    threads: `threads` when given, else the actor's whole CPUs (at least 1)."""
    if not cluster_cpus > 0:
        raise MugError(f"the Ray cluster has {cluster_cpus:g} CPUs; add worker nodes or start Ray with --num-cpus")
    reserve = 1.0 if cluster_cpus >= 4 else cluster_cpus / 4
    usable = cluster_cpus - reserve
    if workers is None:
        workers = max(1, int(usable) if cluster_cpus >= 4 else math.ceil(usable))
    cap = min(threads or MAX_ACTOR_CPUS, node_cpus or cluster_cpus)
    cpus = round(min(usable / workers, cap), 4)
    return ActorPlan(workers, cpus, threads or max(1, int(cpus + 1e-6)))


# --- the images of a run --------------------------------------------------------------------------------------

def collect_sources(inputs: list[Path | str], recursive: bool = False, exclude: Path | None = None,
                    unreadable: list | None = None) -> list[tuple[Path, str]]:
    """(path, name) of every image of the SOURCEs: a folder (its images, named by their path inside it; sub-folders
    with recursive; exclude and unreadable as app.collect_images), an image file, a text file of paths (any file whose
    suffix is not an image's), or a glob ("photos/**/*.jpg", named by their path below the pattern's fixed part;
    files inside `exclude`, the run's --out, left out)."""
    out = []
    for src in inputs:
        p = Path(src)
        if p.is_dir():
            out += app.collect_images([p], recursive, exclude, unreadable)
        elif p.is_file():
            out += [(p, p.name)] if p.suffix.lower() in IMAGE_SUFFIXES else read_path_list(p)
        elif _GLOB_CHARS.search(str(src)):
            skip = None if exclude is None else os.path.realpath(exclude) + os.sep
            out += [(f, n) for f, n in expand_glob(str(src))
                    if skip is None or not os.path.realpath(f).startswith(skip)]
        else:
            raise MugError(f"{src}: no such file or folder; check the path (or quote a glob pattern)")
    return out


def read_path_list(path: Path) -> list[tuple[Path, str]]:
    """A text file of image paths, one a line (UTF-8; blank lines and lines starting with # skipped); relative
    paths are relative to the file's folder. Each image is named by its line, so sub-folders are kept in --out.
    Paths are not checked here (a list may hold millions on a shared file system): a missing one is a failed
    image."""
    try:
        text = path.read_bytes().decode("utf-8-sig")  # a BOM (Windows editors write one) is no part of a path
    except OSError as exc:
        raise MugError(f"{path}: cannot read ({exc.strerror or exc}); check the path and its permissions") from exc
    except UnicodeDecodeError as exc:
        raise MugError(f"{path}: neither an image (.jpg .png .bmp .webp) nor a UTF-8 text file of image paths; "
                       "pass photos, a folder, a list of paths or a glob") from exc
    if "\x00" in text:
        raise MugError(f"{path}: neither an image (.jpg .png .bmp .webp) nor a text file of image paths; "
                       "pass photos, a folder, a list of paths or a glob")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            out.append((path.parent / line, Path(line).as_posix()))
    return out


def expand_glob(pattern: str) -> list[tuple[Path, str]]:
    """The files matching a glob ("**" spans sub-folders; hidden files skipped), sorted, each named by its path
    below the pattern's part without wildcards."""
    fixed = []
    for part in Path(pattern).parts:
        if _GLOB_CHARS.search(part):
            break
        fixed.append(part)
    base = Path(*fixed) if fixed else Path(".")
    found = sorted(Path(f) for f in glob.glob(pattern, recursive=True) if os.path.isfile(f))
    if not found:
        raise MugError(f"{pattern}: no file matches; check the pattern")
    return [(f, f.relative_to(base).as_posix()) for f in found]


# --- the actors -----------------------------------------------------------------------------------------------

class ImageActor:
    """The map_batches class: one app.Worker per actor (sessions and assets loaded once), rows in, records out."""

    def __init__(self, job: app.InferJob):
        try:
            self.worker, self.setup_error = app.Worker(job), None
        except MugError as exc:  # a bad --model or assets: every image would fail the same way, the job stops
            self.worker, self.setup_error = None, str(exc)

    def __call__(self, batch: dict) -> dict:
        out = {c: [] for c in RECORD_COLUMNS}
        for index, path, name, folder in zip(batch["index"], batch["path"], batch["name"], batch["folder"]):
            rec = self.one(Path(str(path)), str(name), tuple(str(folder).split("/")))
            for c, v in zip(RECORD_COLUMNS, (int(index), rec.name, rec.status, rec.people, rec.error or "",
                                             rec.camera_source or "", rec.folder or "")):
                out[c].append(v)
            if rec.status == "stopped":
                break
        return out

    def one(self, path: Path, name: str, parts: tuple[str, ...]) -> app.ImageRecord:
        """One image read, reconstructed and written (its folder appears whole or not at all): its record."""
        if self.worker is None:
            return app.ImageRecord(name, "stopped", error=self.setup_error)
        try:
            return self.worker.process(self.worker.read(path, name), name, parts)
        except app.OutputError as exc:  # disk full, read-only: not this image's fault, the job stops
            return app.ImageRecord(name, "stopped", error=str(exc))


# --- the driver -----------------------------------------------------------------------------------------------

def _import_ray():
    try:
        import ray
        import ray.data  # noqa: F401  (the [data] part of the extra)
    except ImportError as exc:
        raise MugError(RAY_HINT) from exc
    return ray


def _absolute(job: app.InferJob) -> app.InferJob:
    """The job with every path absolute: the actors do not run in the driver's working folder."""
    def a(p):
        return None if p is None else Path(p).absolute()

    stage = {k: (a(v) if k in ("detector_model", "pose_model") else v) for k, v in job.stage.items()}
    return dataclasses.replace(job, out=a(job.out), model=a(job.model), assets=a(job.assets), stage=stage)


def _check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """A host:port (or ray://host:port) address must answer before ray.init, which would wait minutes for it."""
    m = re.fullmatch(r"(?:ray://)?\[?([^\]/]+?)\]?:(\d+)/?", address)
    if m is None:
        return  # "auto", "local" and the like: Ray finds them itself
    try:
        socket.create_connection((m[1], int(m[2])), timeout=timeout_s).close()
    except OSError as exc:
        raise MugError(f"--address {address}: nothing answers there ({exc.strerror or exc}); check the head's address "
                       "(`ray status` on the head), or leave --address out for a Ray on this machine") from exc


def _connect(ray, address: str | None) -> bool:
    """ray.init quietly unless Ray already runs in this process; True when we called it (and must shut down)."""
    if ray.is_initialized():
        return False
    if address:
        _check_reachable(address)
    else:  # a Ray of this machine alone: its node on 127.0.0.1 (Ray picks the machine's other address otherwise)
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        ray.init(address=address or None, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.WARNING)
    except Exception as exc:  # noqa: BLE001 - Ray raises bare Exception too ("node timed out during startup")
        where = f"--address {address}" if address else "a local Ray instance"
        raise MugError(f"{where}: cannot start or join Ray ({str(exc).splitlines()[0]}); check the head's address "
                       "(`ray status` on the head), or leave --address out for a Ray on this machine") from exc
    return True


def _cluster_cpus(ray) -> tuple[float, float]:
    """(all CPUs, the biggest alive node's CPUs) of the cluster."""
    nodes = [n.get("Resources", {}).get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")]
    return float(ray.cluster_resources().get("CPU", 0.0)), float(max(nodes, default=0.0)) or None


def _records(ds):
    """The dataset's records as each batch is done (iter_rows would hold one batch back)."""
    for batch in ds.iter_batches(batch_size=None, batch_format="numpy", prefetch_batches=0):
        for values in zip(*(batch[c] for c in RECORD_COLUMNS)):
            row = dict(zip(RECORD_COLUMNS, values))
            yield app.ImageRecord(str(row["name"]), str(row["status"]), int(row["people"]), str(row["error"]) or None,
                                  str(row["folder"]) or None, str(row["camera_source"]) or None)


def run(job: app.InferJob, inputs: list[Path | str], address: str | None = None, workers: int | None = None,
        batch_size: int = 8, recursive: bool = False, on_record: Callable | None = None) -> app.Report:
    """Every image of `inputs` (folders, images, text files of paths, globs: collect_sources) -> its result folder
    in job.out, on the Ray cluster at `address` ("auto", "ray://head:10001"; None: RAY_ADDRESS, else a Ray started
    on this machine for the run and stopped after it; a Ray already running in this process is used as it is).

    `workers` actors (default: plan_actors) each take `batch_size` images at a time. Images whose result.json
    exists are skipped unless job.overwrite. on_record(ImageRecord) is called on the driver as records arrive
    (in no fixed order). Returns the app.Report of the local engine: failures in input order (also written to
    failures.jsonl in job.out), `stopped` set when a disk fault, an unusable model or Ray itself (workers dead
    past MAX_RESTARTS) stopped the job, `interrupted` on Ctrl-C. What was finished is kept either way."""
    t0 = time.time()
    outputs.check_not_uri(job.out)
    ray = _import_ray()
    job = _absolute(job)
    unreadable: list = []
    items = collect_sources(list(inputs), recursive, job.out, unreadable)
    report = app.Report()
    app._prepare(job)
    emit = on_record or (lambda rec: None)
    order: dict[str, int] = {name: -1 for name, _ in unreadable}

    def record(rec: app.ImageRecord) -> None:
        report.add(rec)
        emit(rec)

    for name, err in unreadable:
        record(app.ImageRecord(name, "failed", error=str(err)))
    for i, (_, name) in enumerate(items):
        order.setdefault(name, i)
    todo = app.sort_items(job, [(name, (i, path)) for i, (path, name) in enumerate(items)], record)  # the local rule
    rows = [{"index": i, "path": str(Path(path).absolute()), "name": name, "folder": "/".join(parts)}
            for name, (i, path), parts in todo]
    if rows:
        _run_rows(ray, job, rows, address, workers, batch_size, report, record)
    report.failures.sort(key=lambda f: order.get(f[0], len(order)))
    report.seconds = time.time() - t0
    app.write_failures(job.out, report)
    return report


def _run_rows(ray, job, rows, address, workers, batch_size, report, record) -> None:
    ours = _connect(ray, address)
    ctx = ray.data.DataContext.get_current()
    saved = ctx.print_on_execution_start
    try:
        plan = plan_actors(*_cluster_cpus(ray), workers=workers, threads=job.threads)
        # One task a batch (small retries, steady progress); a short list is split so that every actor gets work,
        # and no more actors start than there are batches.
        batch = max(1, min(batch_size, math.ceil(len(rows) / plan.actors)))
        blocks = min(math.ceil(len(rows) / batch), MAX_BLOCKS)
        actors = min(plan.actors, blocks)
        log.info("Ray: %d actors of %g CPUs, %d onnxruntime threads each, %d images in batches of %d", actors,
                 plan.cpus, plan.threads, len(rows), batch)
        ctx.print_on_execution_start = log.isEnabledFor(logging.INFO)
        with warnings.catch_warnings():
            # Ray Data takes actor options only as **ray_remote_args, deprecated since 2.51 with nothing in their
            # place yet: without them a batch that kills its actor is retried forever.
            warnings.simplefilter("ignore", DeprecationWarning)
            ds = ray.data.from_items(rows, override_num_blocks=blocks).map_batches(
                ImageActor, fn_constructor_args=(dataclasses.replace(job, threads=plan.threads),),
                batch_size=batch, batch_format="numpy", num_cpus=plan.cpus,
                compute=ray.data.ActorPoolStrategy(size=actors, max_tasks_in_flight_per_actor=1),
                max_restarts=MAX_RESTARTS, max_task_retries=MAX_RESTARTS)
        with contextlib.closing(_records(ds)) as records:  # closing it stops the dataset's execution
            for rec in records:
                if rec.status == "stopped":
                    report.stopped = rec.error
                    break
                record(rec)
    except KeyboardInterrupt:
        report.interrupted = True
    except ray.exceptions.RayError as exc:
        if isinstance(exc, ray.exceptions.RayTaskError) and not _is_infrastructure(ray, exc):
            raise  # a bug in our code on a worker: keep its traceback
        report.stopped = (f"Ray stopped the job ({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); finished "
                          "results are kept, run the same command again to resume")
    finally:
        ctx.print_on_execution_start = saved
        if ours:  # stops the Ray we started, or leaves the cluster we joined
            ray.shutdown()


def _is_infrastructure(ray, exc) -> bool:
    """A task error caused by Ray losing a worker, a node or an object (not by our code)."""
    lost = (ray.exceptions.ActorDiedError, ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
            ray.exceptions.ObjectLostError, ray.exceptions.OutOfMemoryError)
    cause = exc
    while cause is not None:
        if isinstance(cause, lost):
            return True
        cause = cause.__cause__
    return False
