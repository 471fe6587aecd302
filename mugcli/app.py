"""Batch jobs behind `mug infer`: inputs in, one result folder per image out, failures listed, nothing lost.

Worker does one image end to end (2D stage, reconstruction, files) and holds the sessions; the local engine below
(run_images, run_poses) and the Ray engine (distributed.py) both call it, so both write the same folders.
A job goes on past a bad input and lists it (failures.jsonl in --out): whatever fails while one image is read, made
or written (a MugError, or an error of OpenCV, onnxruntime or memory below us: Worker.make) fails that image alone,
with its reason. An image whose result.json exists is skipped unless overwrite is set, so an interrupted run resumes
where it stopped; both engines sort their inputs with sort_items (duplicates refused, folders assigned, done ones
skipped). A disk fault (full, read-only --out) stops the job: it is not the input's fault and would fail every image
after it; a file or an unwritable folder in one image's way fails that image.

Folder runs overlap the stages: a reader thread decodes the next images and a writer thread formats and writes the
last one's files while the models run (onnxruntime and numpy release the GIL); at most PREFETCH images are in
flight, so memory stays bounded whatever the folder's size. The results are those of the plain loop.
"""
from __future__ import annotations

import errno
import json
import logging
import math
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import export, outputs
from .camera import make_camera
from .constants import EPSILON_PX, MAX_PEOPLE
from .errors import MugError
from .keypoints import ImagePoses

log = logging.getLogger(__name__)

PREFETCH = 2
"""Images decoded ahead of the models, and result folders waiting for the writer, at most."""
READ_THREADS = 2
"""Reader threads of a one-process folder run: two images decoded and through the 2D stage at once (its sessions
are shared; onnxruntime runs calls from several threads), beside the network in the main thread."""
DISK_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EIO, errno.EACCES, errno.EPERM}
"""Write errors that stop the job (the disk, not the image): always ENOSPC, EDQUOT and EIO; the others only when
--out itself can no longer be written (a read-only sub-folder in the way fails its image alone)."""
EPSILON_RANGE_PX = (0.0, 1e4)


def _named(name: str, exc: Exception) -> str:
    """The error's message, with the image's name in front unless it already names it (or its path)."""
    msg = str(exc)
    return msg if name in msg.split(":", 1)[0] or msg.startswith(name) else f"{name}: {msg}"


def _reason(name: str, exc: Exception) -> str:
    """Why one image failed, one line: a MugError's message, else what went wrong where (the traceback is logged at
    debug level, `mug -v`): whatever fails while one image is made fails that image alone."""
    if isinstance(exc, MugError):
        return _named(name, exc)
    log.debug("%s: failed", name, exc_info=exc)
    if isinstance(exc, MemoryError):
        return f"{name}: out of memory while making its results; free memory, or run this image alone"
    first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
    first = first.rsplit(" error: ", 1)[-1]  # OpenCV's "OpenCV(5.1) /path/x.cpp:359: error: (-215:...) ..."
    kind = type(exc).__name__ if type(exc).__module__ == "builtins" else f"{type(exc).__module__}.{type(exc).__name__}"
    return (f"{name}: cannot make its results ({kind}{': ' + first[:200] if first else ''}); the other images go "
            "on (run with -v for the details, and please report it)")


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
    rig: bool = False  # also fit Anny's skeleton and write rig.glb + person_XX.bvh (rig.py, docs/rig.md)
    exact_2d: bool = False  # poses mode: the 2D is exact (ground truth), not a detector's (graph/features.py (j))

    def __post_init__(self):
        lo, hi = EPSILON_RANGE_PX
        if isinstance(self.epsilon, bool) or not isinstance(self.epsilon, (int, float)) \
                or not (math.isfinite(self.epsilon) and lo <= self.epsilon <= hi):
            raise MugError(f"epsilon = {self.epsilon!r}: give a number of pixels from {lo:g} to {hi:g}")
        score = self.stage.get("min_score")
        if score is not None and (isinstance(score, bool) or not isinstance(score, (int, float))
                                  or not (math.isfinite(score) and 0 <= score <= 1)):
            raise MugError(f"min_score = {score!r}: give a number from 0 to 1")


@dataclass(frozen=True)
class ImageRecord:
    """What became of one input image: status "done", "skipped" or "failed"."""

    name: str
    status: str
    people: int = 0
    error: str | None = None
    folder: str | None = None
    camera_source: str | None = None
    left_out: int = 0  # people the image's 2D stage or reconstruction left out (result.json's left_out says why)


@dataclass
class Report:
    done: int = 0
    skipped: int = 0
    people: int = 0
    left_out: int = 0
    default_camera: int = 0
    failures: list = field(default_factory=list)  # (input, reason)
    seconds: float = 0.0
    stopped: str | None = None  # why the job stopped early (a disk fault), or None
    interrupted: bool = False  # stopped by Ctrl-C (SIGINT): what was finished is kept

    def add(self, rec: ImageRecord) -> None:
        if rec.status == "done":
            self.done += 1
            self.people += rec.people
            self.left_out += rec.left_out
            self.default_camera += rec.camera_source == "default"
        elif rec.status == "skipped":
            self.skipped += 1
        else:
            self.failures.append((rec.name, rec.error))

    def summary(self) -> str:
        total = self.done + self.skipped + len(self.failures)
        left = f", {self.left_out} left out: see left_out in result.json" if self.left_out else ""
        s = f"{total} images: {self.done} done ({self.people} people{left}), {self.skipped} skipped (already done)"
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
        # more threads than cores cannot run at once, and each session's pool of them costs memory: a pool of 256
        # on a small machine failed to start under a memory cap (and hung the top-down stage)
        self.threads = min(job.threads or DEFAULT_THREADS, usable_cores())
        kw = {"epsilon_px": job.epsilon, "inter": job.inter, "threads": self.threads, "align_steps": job.align,
              "rig": job.rig}
        if job.model is not None:
            kw["model"] = job.model
        if job.assets is not None:
            kw["assets"] = job.assets
        self._stage = None
        self._stage_future: Future | None = None
        self._stage_lock = threading.Lock()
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
            with self._stage_lock:  # the reader threads may ask at once
                if self._stage is None:
                    self._stage = self._stage_future.result() if self._stage_future is not None \
                        else self._make_stage()
        return self._stage

    def done_already(self, parts: tuple[str, ...]) -> bool:
        return done_already(self.job, parts)

    def read(self, path: Path, name: str) -> ImagePoses | MugError:
        """Decode a photo and run the 2D stage: its ImagePoses (the image itself kept for a preview); any failure
        is this image's (a MugError with the reason)."""
        from .images import exif_focal_px, read_photo

        try:
            image, w, h = read_photo(path)  # a large photo decoded reduced; its people back in its own pixels
            people = self.stage(image).scaled(w / image.shape[1], h / image.shape[0])
            return ImagePoses(name, w, h, people, None, exif_focal_px(path, w, h), image)
        except Exception as exc:  # noqa: BLE001 - one image's failure, whatever it is, is that image's alone
            return exc if isinstance(exc, MugError) else MugError(_reason(name, exc))

    def make(self, entry: ImagePoses) -> tuple[dict[str, bytes], ImageRecord] | ImageRecord:
        """reconstruct(entry), or the failed record of this image when anything in it fails (a MugError, or an
        error of a library below: OpenCV, onnxruntime, memory): one image never stops the job."""
        try:
            return self.reconstruct(entry)
        except Exception as exc:  # noqa: BLE001 - see _reason
            return ImageRecord(entry.name, "failed", error=_reason(entry.name, exc))

    def make_many(self, entries: list[ImagePoses], wanted: list[bool] | None = None) -> list:
        """make() of several images, their MUG network calls shared (pipeline.Reconstructor.reconstruct_many):
        each one's (files, record) or failed record, in order; None for those not wanted (made only for the
        shared calls: engine._make_group)."""
        if len(entries) == 1 and (wanted is None or wanted[0]):
            return [self.make(entries[0])]
        out: list = [None] * len(entries)
        scenes, at = [], []
        for i, entry in enumerate(entries):
            try:
                scenes.append(self._scene_of(entry))
                at.append(i)
            except Exception as exc:  # noqa: BLE001 - see _reason
                out[i] = None if wanted is not None and not wanted[i] else ImageRecord(
                    entry.name, "failed", error=_reason(entry.name, exc))
        for i, result in zip(at, self.recon.reconstruct_many(scenes)):
            entry = entries[i]
            if wanted is not None and not wanted[i]:
                out[i] = None
                continue
            try:
                if isinstance(result, BaseException):
                    raise result
                out[i] = self._files_of(entry, result)
            except Exception as exc:  # noqa: BLE001 - see _reason
                out[i] = ImageRecord(entry.name, "failed", error=_reason(entry.name, exc))
        return out

    def reconstruct(self, entry: ImagePoses) -> tuple[dict[str, bytes], ImageRecord]:
        """One image's people -> its files ({name: bytes}) and record (not yet written)."""
        return self._files_of(entry, self.recon.reconstruct(*self._scene_of(entry)))

    def _scene_of(self, entry: ImagePoses) -> tuple:
        """An entry, checked -> what the reconstructor reads: (name, keypoints, camera, layout, exact_2d)."""
        job = self.job
        n = entry.keypoints.num_people
        if n > MAX_PEOPLE:
            raise MugError(f"{entry.name}: {n} people, more than the {MAX_PEOPLE} one image may hold; keep the "
                           f"best-scored {MAX_PEOPLE}")
        image = entry.image
        if image is not None and not _photo_of_size(image, entry.width, entry.height):
            shape = getattr(image, "shape", type(image).__name__)
            raise MugError(f"{entry.name}: its image is {shape} {getattr(image, 'dtype', '')}, not the "
                           f"({entry.height}, {entry.width}, 3) uint8 BGR photo of the entry's size (or that photo "
                           "reduced); pass that photo")
        camera = make_camera(entry.width, entry.height, job.focal, entry.intrinsics or job.intrinsics,
                             entry.exif_focal_px, job.fov)
        return entry.name, entry.keypoints, camera, entry.layout, job.exact_2d

    def _files_of(self, entry: ImagePoses, result) -> tuple[dict[str, bytes], ImageRecord]:
        """An image's SceneResult -> its files and record."""
        from .render import preview_jpeg

        job = self.job
        files = export.result_files(result, self.recon.assets.faces, job.fmt, job.axes)
        if job.preview:
            image = entry.image if entry.image is not None else self._photo_of(entry)
            files["preview.jpg"] = preview_jpeg(result, self.recon.assets.faces, image)
        return files, ImageRecord(entry.name, "done", len(result.people), camera_source=result.camera.source,
                                  left_out=result.found - len(result.people))

    def _photo_of(self, entry: ImagePoses):
        """Poses mode: the photo a poses entry names, in the poses file's folder (job.photos) and of the entry's
        size, for its preview (a large one decoded reduced: images.read_photo); None (a grey background) when there
        is none."""
        from .images import read_photo

        if self.job.photos is None:
            return None
        root = self.job.photos.resolve()
        path = (root / entry.name).resolve()
        if root not in path.parents or not path.is_file():
            return None
        try:
            image, w, h = read_photo(path)
        except MugError:
            return None
        return image if (w, h) == (entry.width, entry.height) else None

    def write(self, parts: tuple[str, ...], files: dict[str, bytes], rec: ImageRecord) -> ImageRecord:
        return write_folder(self.job, parts, files, rec)

    def process(self, entry: ImagePoses | MugError, name: str, parts: tuple[str, ...]) -> ImageRecord:
        """The whole of one image, written; a bad input is a failed record, a disk fault raises OutputError."""
        if isinstance(entry, MugError):
            return ImageRecord(name, "failed", error=_named(name, entry))
        made = self.make(entry)
        return made if isinstance(made, ImageRecord) else self.write(parts, *made)


def _photo_of_size(image, width: int, height: int) -> bool:
    """Whether image is a (H, W, 3) uint8 BGR photo of width x height pixels, or that photo reduced (as
    images.read_photo decodes a large one): no larger, the same shape to within a pixel's rounding."""
    if not (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3):
        return False
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return True
    return 0 < w <= width and 0 < h <= height and abs(w / width - h / height) <= 1.0 / min(w, h)


def write_folder(job: InferJob, parts: tuple[str, ...], files: dict[str, bytes], rec: ImageRecord) -> ImageRecord:
    """Write one image's folder: its record "done", or "failed" when this folder alone cannot be written (a
    link, a file or an unwritable folder in the way, a name the file system refuses); OutputError when --out
    itself cannot take more (disk full, read-only)."""
    out = job.out
    try:
        folder = outputs.write_result_folder(out, parts, files)
    except MugError as exc:  # this image's folder is refused (a link or a file in the way): it fails alone
        return ImageRecord(rec.name, "failed", error=_named(rec.name, exc))
    except OSError as exc:
        if exc.errno in DISK_ERRNOS and (exc.errno not in (errno.EACCES, errno.EPERM, errno.EROFS)
                                         or not _writable(out)):
            raise OutputError(f"{out}: cannot write results ({exc.strerror}); free space or fix "
                              "permissions, then run the same command again to resume") from exc
        return ImageRecord(rec.name, "failed", error=f"{rec.name}: cannot write {out.joinpath(*parts)} "
                           f"({exc.strerror or exc}); move away what is in the way or rename the image")
    except Exception as exc:  # noqa: BLE001 - see _reason
        return ImageRecord(rec.name, "failed", error=_reason(rec.name, exc))
    return ImageRecord(rec.name, "done", rec.people, folder=str(folder), camera_source=rec.camera_source,
                       left_out=rec.left_out)


def usable_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _writable(out: Path) -> bool:
    try:
        outputs.probe_writable(out)
    except OSError:
        return False
    return True


def done_already(job: InferJob, parts: tuple[str, ...]) -> bool:
    """The image's result.json exists (and overwrite is off): the image is skipped."""
    return not job.overwrite and (job.out.joinpath(*parts) / "result.json").is_file()


def collect_images(inputs: list[Path], recursive: bool, exclude: Path | None = None,
                   unreadable: list | None = None) -> list[tuple[Path, str]]:
    """(path, name) of every image to process; a folder's images are named by their path inside it. exclude: the
    run's --out, whose files are never inputs (images.list_images). unreadable: a list that gets (name, MugError)
    for each folder that cannot be listed (without it the first one raises)."""
    from .images import list_images

    out = []
    for p in inputs:
        if p.is_dir():
            def on_error(where, err, p=p):
                unreadable.append((where.relative_to(p).as_posix() + "/" if where != p else f"{p}/", err))

            out += [(f, f.relative_to(p).as_posix()) for f in
                    list_images(p, recursive, exclude, on_error if unreadable is not None else None)]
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


def sort_items(job: InferJob, items: list, record: Callable, read_skipped: Callable | None = None) -> list:
    """Both engines' first step: items [(name, item)] -> the [(name, item, folder parts)] to do. An item whose name
    comes again, or whose name gives no folder (outputs.assign_folders), is recorded failed; one done already
    (result.json there, overwrite off) is recorded skipped, after read_skipped(item) when given."""
    folders = outputs.assign_folders([name for name, _ in items])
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
        elif done_already(job, parts):
            if read_skipped is not None:
                read_skipped(item)
            record(ImageRecord(name, "skipped"))
        else:
            todo.append((name, item, parts))
    return todo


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


def check_writable_file(path: Path, what: str) -> None:
    """A file we will write at the end: its folder must exist (or be creatable) and be writable now."""
    path = Path(path)
    if path.is_dir():
        raise MugError(f"{what} {path}: is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        outputs.probe_writable(path.parent)
    except OSError as exc:
        raise MugError(f"{what} {path}: cannot write there ({exc.strerror or exc}); choose a writable place") from exc
