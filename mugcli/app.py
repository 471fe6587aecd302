"""Batch jobs behind `mug infer`: inputs in, one result folder per image out, failures listed, nothing lost.

Worker does one image end to end (2D stage, reconstruction, files) and holds the sessions; the local engine below
(run_images, run_poses) and the Ray engine (distributed.py) both call it, so both write the same folders.
A job goes on past a bad input and lists it (failures.jsonl in --out); an image whose result.json exists is skipped
unless overwrite is set, so an interrupted run resumes where it stopped. A disk fault (full, read-only) stops the
job: it is not the input's fault and would fail every image after it.

Folder runs overlap the stages: a reader thread decodes the next images and a writer thread formats and writes the
last one's files while the models run (onnxruntime and numpy release the GIL); at most PREFETCH images are in
flight, so memory stays bounded whatever the folder's size. The results are those of the plain loop.
"""
from __future__ import annotations

import errno
import json
import logging
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from . import export, outputs
from .camera import make_camera
from .constants import EPSILON_PX
from .errors import MugError
from .keypoints import ImagePoses
from .poses import poses_to_json

log = logging.getLogger(__name__)

PREFETCH = 2
"""Images decoded ahead of the models, and result folders waiting for the writer, at most."""
DISK_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EIO, errno.EACCES, errno.EPERM}


def _named(name: str, exc: Exception) -> str:
    """The error's message, with the image's name in front unless it already names it (or its path)."""
    msg = str(exc)
    return msg if name in msg.split(":", 1)[0] or msg.startswith(name) else f"{name}: {msg}"


class OutputError(MugError):
    """Writing the results failed for a reason that is not the input's (disk full, read-only): the job stops."""


@dataclass(frozen=True)
class InferJob:
    """What `mug infer` was asked to do; the defaults are the CLI's."""

    out: Path
    fmt: str = "obj"
    axes: str | None = None  # None: each format's own (export.FORMAT_AXES): camera axes, glTF's for GLB
    focal: float | None = None
    fov: float | None = None
    intrinsics: dict | None = None  # applies to images without their own intrinsics
    epsilon: float = EPSILON_PX
    inter: str = "full"
    align: int = 0  # Gauss-Newton steps pulling each mesh onto its 2D joints (align.py); 0 = the network's meshes
    model: Path | None = None
    assets: Path | None = None
    overwrite: bool = False
    threads: int | None = None
    preview: bool = False  # also write preview.jpg (meshes over the photo + bird's-eye view)
    photos: Path | None = None  # poses mode: the folder of the poses file, where previews look for the photos
    stage: dict = field(default_factory=dict)  # the 2D stage's options (stage2d.Stage2D keyword arguments)


@dataclass(frozen=True)
class ImageRecord:
    """What became of one input image: status "done", "skipped" or "failed"."""

    name: str
    status: str
    people: int = 0
    error: str | None = None
    folder: str | None = None
    camera_source: str | None = None


@dataclass
class Report:
    done: int = 0
    skipped: int = 0
    people: int = 0
    default_camera: int = 0
    failures: list = field(default_factory=list)  # (input, reason)
    seconds: float = 0.0
    stopped: str | None = None  # why the job stopped early (a disk fault), or None
    interrupted: bool = False  # stopped by Ctrl-C (SIGINT): what was finished is kept

    def add(self, rec: ImageRecord) -> None:
        if rec.status == "done":
            self.done += 1
            self.people += rec.people
            self.default_camera += rec.camera_source == "default"
        elif rec.status == "skipped":
            self.skipped += 1
        else:
            self.failures.append((rec.name, rec.error))

    def summary(self) -> str:
        total = self.done + self.skipped + len(self.failures)
        s = f"{total} images: {self.done} done ({self.people} people), {self.skipped} skipped (already done)"
        s += f", {len(self.failures)} failed" if self.failures else ""
        if self.default_camera:
            s += f"; {self.default_camera} with the default camera (60° field of view: give --focal, --fov or " \
                 "--intrinsics for true depths)"
        rate = self.done / self.seconds if self.seconds > 0 else 0.0
        return s + f"; {self.seconds:.1f} s ({rate:.1f} images/s)"


class Worker:
    """The per-image work of a job, with its sessions loaded once: the Reconstructor (network + body assets) at
    construction, the 2D stage on the first image."""

    def __init__(self, job: InferJob, images: bool = False):
        """images: the job reads photos, so the 2D stage is loaded at once, in a thread beside the network."""
        from .pipeline import Reconstructor
        from .runtime import DEFAULT_THREADS

        self.job = job
        self.threads = job.threads or DEFAULT_THREADS
        kw = {"epsilon_px": job.epsilon, "inter": job.inter, "threads": self.threads, "align_steps": job.align}
        if job.model is not None:
            kw["model"] = job.model
        if job.assets is not None:
            kw["assets"] = job.assets
        self._stage = None
        self._stage_future: Future | None = None
        if images:  # the 2D stage's imports and session load alongside the network's (~0.3 s of a one-photo run)
            self._loader = ThreadPoolExecutor(1, thread_name_prefix="mug-load")
            self._stage_future = self._loader.submit(self._make_stage)
            self._loader.shutdown(wait=False)
        self.recon = Reconstructor(**kw)

    def _make_stage(self):
        from .stage2d import Stage2D

        return Stage2D(threads=self.threads, **self.job.stage)

    @property
    def stage(self):
        if self._stage is None:
            self._stage = self._stage_future.result() if self._stage_future is not None else self._make_stage()
        return self._stage

    def done_already(self, parts: tuple[str, ...]) -> bool:
        return not self.job.overwrite and (self.job.out.joinpath(*parts) / "result.json").is_file()

    def read(self, path: Path, name: str) -> ImagePoses | MugError:
        """Decode a photo and run the 2D stage: its ImagePoses (the image itself kept for a preview)."""
        from .images import exif_focal_px, read_image

        try:
            image = read_image(path)
            h, w = image.shape[:2]
            return ImagePoses(name, w, h, self.stage(image), None, exif_focal_px(path, w, h), image)
        except MugError as exc:
            return exc

    def reconstruct(self, entry: ImagePoses) -> tuple[dict[str, bytes], ImageRecord]:
        """One image's people -> its files ({name: bytes}) and record (not yet written)."""
        from .render import preview_jpeg

        job = self.job
        camera = make_camera(entry.width, entry.height, job.focal, entry.intrinsics or job.intrinsics,
                             entry.exif_focal_px, job.fov)
        result = self.recon.reconstruct(entry.name, entry.keypoints, camera, layout=entry.layout)
        files = export.result_files(result, self.recon.assets.faces, job.fmt, job.axes)
        if job.preview:
            image = entry.image if entry.image is not None else self._photo_of(entry)
            files["preview.jpg"] = preview_jpeg(result, self.recon.assets.faces, image)
        return files, ImageRecord(entry.name, "done", len(result.people), camera_source=camera.source)

    def _photo_of(self, entry: ImagePoses):
        """Poses mode: the photo a poses entry names, in the poses file's folder (job.photos) and of the entry's
        size, for its preview; None (a grey background) when there is none."""
        from .images import read_image

        if self.job.photos is None:
            return None
        root = self.job.photos.resolve()
        path = (root / entry.name).resolve()
        if root not in path.parents or not path.is_file():
            return None
        try:
            image = read_image(path)
        except MugError:
            return None
        return image if image.shape[:2] == (entry.height, entry.width) else None

    def write(self, parts: tuple[str, ...], files: dict[str, bytes], rec: ImageRecord) -> ImageRecord:
        try:
            folder = outputs.write_result_folder(self.job.out, parts, files)
        except OutputError:
            raise
        except MugError as exc:  # this image's folder is refused (a link or a file in the way): it fails alone
            return ImageRecord(rec.name, "failed", error=_named(rec.name, exc))
        except OSError as exc:
            if exc.errno in DISK_ERRNOS:
                raise OutputError(f"{self.job.out}: cannot write results ({exc.strerror}); free space or fix "
                                  "permissions, then run the same command again to resume") from exc
            raise OutputError(f"{self.job.out.joinpath(*parts)}: cannot write ({exc.strerror or exc}); "
                              "check --out") from exc
        return ImageRecord(rec.name, "done", rec.people, folder=str(folder), camera_source=rec.camera_source)

    def process(self, entry: ImagePoses | MugError, name: str, parts: tuple[str, ...]) -> ImageRecord:
        """The whole of one image, written; a bad input is a failed record, a disk fault raises OutputError."""
        if isinstance(entry, MugError):
            return ImageRecord(name, "failed", error=_named(name, entry))
        try:
            files, rec = self.reconstruct(entry)
        except MugError as exc:
            return ImageRecord(name, "failed", error=_named(name, exc))
        return self.write(parts, files, rec)


def collect_images(inputs: list[Path], recursive: bool) -> list[tuple[Path, str]]:
    """(path, name) of every image to process; a folder's images are named by their path inside it."""
    from .images import list_images

    out = []
    for p in inputs:
        if p.is_dir():
            out += [(f, f.relative_to(p).as_posix()) for f in list_images(p, recursive)]
        elif p.exists():
            out.append((p, p.name))
        else:
            raise MugError(f"{p}: no such file or folder; check the path")
    return out


def _prepare(job: InferJob) -> None:
    outputs.check_output_root(job.out)
    removed = outputs.remove_leftovers(job.out)
    if removed:
        log.info("%s: removed %d folders left by an interrupted run", job.out, removed)


def _finish(job: InferJob, report: Report, t0: float) -> Report:
    report.seconds = time.time() - t0
    write_failures(job.out, report)
    return report


def write_failures(out: Path, report: Report) -> None:
    """failures.jsonl in --out: one {"input", "error"} line per failure (removed when a run has none)."""
    path = Path(out) / "failures.jsonl"
    lines = [json.dumps({"input": name, "error": err}) for name, err in report.failures]  # ASCII: any file name
    if report.stopped:
        lines.append(json.dumps({"input": None, "error": report.stopped}))
    try:
        if lines:
            outputs.write_atomic(path, ("\n".join(lines) + "\n").encode())
        else:
            path.unlink(missing_ok=True)
    except OSError as exc:
        log.warning("%s: cannot write the failure list (%s)", path, exc.strerror)


def run_entries(job: InferJob, worker: Worker, items: list, read: Callable, on_record: Callable | None = None,
                read_skipped: bool = False) -> Report:
    """The local engine: items [(name, item)], `read(item)` -> ImagePoses | MugError, in order, reading ahead and
    writing behind in threads. on_record(ImageRecord) after each image (the CLI's progress and error lines);
    read_skipped: also read the images already done (their 2D poses are wanted). Returns the Report;
    failures.jsonl written in --out."""
    t0 = time.time()
    report = Report()
    _prepare(job)
    folders = outputs.assign_folders([name for name, _ in items])
    emit = on_record or (lambda rec: None)

    def record(rec: ImageRecord) -> None:
        report.add(rec)
        emit(rec)

    todo, seen = [], set()
    for name, item in items:
        parts = folders[name]
        if name in seen:
            record(ImageRecord(name, "failed", error=f"{name}: appears twice in the input; give each image a "
                                                     "distinct name"))
            continue
        seen.add(name)
        if isinstance(parts, MugError):
            record(ImageRecord(name, "failed", error=_named(name, parts)))
        elif worker.done_already(parts):
            if read_skipped:
                read(item)
            record(ImageRecord(name, "skipped"))
        else:
            todo.append((name, item, parts))
    reads: deque[Future] = deque()
    writes: deque[tuple[Future, ImageRecord]] = deque()
    with ThreadPoolExecutor(1, thread_name_prefix="mug-read") as reader, \
            ThreadPoolExecutor(1, thread_name_prefix="mug-write") as writer:
        try:
            it = iter(todo)
            for nxt in it:
                reads.append(reader.submit(read, nxt[1]))
                if len(reads) >= PREFETCH:
                    break
            for name, _, parts in todo:
                entry = reads.popleft().result()
                nxt = next(it, None)
                if nxt is not None:
                    reads.append(reader.submit(read, nxt[1]))
                if isinstance(entry, MugError):
                    record(ImageRecord(name, "failed", error=_named(name, entry)))
                    continue
                try:
                    files, rec = worker.reconstruct(entry)
                except MugError as exc:
                    record(ImageRecord(name, "failed", error=_named(name, exc)))
                    continue
                writes.append((writer.submit(worker.write, parts, files, rec), rec))
                while len(writes) > PREFETCH or (writes and writes[0][0].done()):
                    record(writes.popleft()[0].result())
            while writes:
                record(writes.popleft()[0].result())
        except OutputError as exc:
            report.stopped = str(exc)
        except KeyboardInterrupt:
            report.interrupted = True
        finally:
            for f in reads:
                f.cancel()
            for f, _ in writes:  # KeyboardInterrupt: let the writes in flight finish, count them
                try:
                    record(f.result())
                except (MugError, OSError):
                    pass
    return _finish(job, report, t0)


def run_poses(job: InferJob, worker: Worker, entries: list[ImagePoses], on_record: Callable | None = None) -> Report:
    """Every image of a poses file (read with poses.load_poses) -> its result folder."""
    return run_entries(job, worker, [(e.name, e) for e in entries], lambda e: e, on_record)


def run_images(job: InferJob, worker: Worker, inputs: list[Path], recursive: bool = False,
               save_poses: Path | None = None, on_record: Callable | None = None) -> Report:
    """Photos -> 2D people (stage2d.Stage2D) -> result folders. With save_poses, every image is read (also those
    already done) and the 2D poses are written there in the poses schema (checked writable before any work)."""
    if save_poses is not None:
        check_writable_file(save_poses, "--save-poses")
    items = collect_images(list(inputs), recursive)
    saved: dict[str, ImagePoses] = {}

    def read(path_name):
        entry = worker.read(*path_name)
        if save_poses is not None and not isinstance(entry, MugError):
            saved[entry.name] = entry.without_image()
        return entry

    report = run_entries(job, worker, [(name, (path, name)) for path, name in items], read, on_record,
                         read_skipped=save_poses is not None)
    if save_poses is not None:
        try:
            outputs.write_atomic(save_poses, export.json_bytes(poses_to_json([saved[n] for _, n in items
                                                                             if n in saved])))
        except OSError as exc:
            report.stopped = f"--save-poses {save_poses}: cannot write ({exc.strerror}); the results are written"
    return report


def check_writable_file(path: Path, what: str) -> None:
    """A file we will write at the end: its folder must exist (or be creatable) and be writable now."""
    path = Path(path)
    if path.is_dir():
        raise MugError(f"{what} {path}: is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.parent / f"{outputs.TMP_PREFIX}probe"
        outputs.write_atomic(probe, b"")
        probe.unlink()
    except OSError as exc:
        raise MugError(f"{what} {path}: cannot write there ({exc.strerror or exc}); choose a writable place") from exc
