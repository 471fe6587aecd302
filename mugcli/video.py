"""Video in, people tracked through it out: `mug infer clip.mp4 --out DIR`, or a folder of frames or a poses file of
frames with --video (or a poses file with a "video" key).

Inputs: a clip in any container OpenCV's decoder reads (frames in their order, the frame rate from the clip), a
folder of frames (sorted by name), or a poses file whose entries are the frames in their order (its "fps" key, if
any, gives the frame rate); --fps overrides; without one a folder or poses file is taken at DEFAULT_FPS.

What DIR holds (docs/video.md):
  frames/<frame>/result.json  per frame the rows of a photo's result.json, each person with its "track" ID, and the
                              mesh files of --format when one is named (per frame none by default: the animations
                              hold the motion); <frame> is the frame number (clips) or the frame's name
  tracks.json                 the clip (frame rate, frames, size) and each track: frames seen, body height, animation
  track_XX.glb                each track's animation (anim.py), one keyframe per frame it was seen
  preview.mp4                 with --preview: the tracks' meshes over the frames, coloured and labelled by track
  poses_2d.jsonl              (clips and folders) each frame's 2D people from the 2D stage, one line a frame: what
                              a rerun resumes from (it decodes those frames again, but runs no 2D stage on them)
  failures.jsonl              the frames that failed (one that cannot be decoded fails alone), as for folders
A clip whose tracks.json exists is done: a rerun skips it (--overwrite redoes it). Tracking and smoothing take the
whole clip, so the result files are written at the end (motion.Clip keeps ~5 KB a person-frame until then).
"""
from __future__ import annotations

import json
import logging
import re
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np

from . import outputs
from .camera import make_camera
from .errors import MugError
from .joints import NUM_JOINTS
from .keypoints import ImagePoses, Keypoints2D
from .motion import Clip

if TYPE_CHECKING:
    from .poses import PosesFile

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv", ".flv", ".ts", ".3gp")
"""Files taken as clips without --video (any other file OpenCV decodes is a clip with --video)."""
DEFAULT_FPS = 30.0
CACHE = "poses_2d.jsonl"
MAX_GAP_S = 1.0
"""A track unseen this long (seconds) ends; shorter occlusions keep the ID."""


@dataclass(frozen=True)
class Frame:
    """One frame of a source: its number, name (folder name) and its people (ImagePoses, the image kept for the 2D
    stage) or the MugError that failed it. entry None: the 2D stage is still to run on `image`."""

    index: int
    name: str
    entry: ImagePoses | MugError | None = None
    image: np.ndarray | None = None
    size: tuple[int, int] | None = None  # the frame's own (width, height) when image is it reduced (read_photo)


@dataclass
class VideoSource:
    """Where the frames come from: frames() yields Frame in order; fps and where it came from; key: what identifies
    the input in the resume cache."""

    key: str
    fps: float
    fps_source: str
    frames: Callable[[], Iterator[Frame]]
    pixels: Callable[[], Iterator[tuple[int, np.ndarray | None]]]  # (index, BGR image) for the preview
    needs_2d: bool = True


def start_imports() -> None:
    """Import the tracker's scipy.optimize (≈ 1 s, more on a busy machine) in a thread, beside the models' loading."""
    import threading

    def load():
        import scipy.optimize  # noqa: F401

    threading.Thread(target=load, name="mug-imports", daemon=True).start()


def is_video_file(path: Path) -> bool:
    return Path(path).is_file() and Path(path).suffix.lower() in VIDEO_SUFFIXES


def _fps(given: float | None, own: float | None, own_source: str) -> tuple[float, str]:
    if given is not None:
        return float(given), "--fps"
    if own is not None and np.isfinite(own) and 0.1 <= own <= 1000:
        return float(own), own_source
    return DEFAULT_FPS, "default"


def clip_source(path: Path, fps: float | None = None) -> VideoSource:
    """A clip OpenCV decodes. A frame the decoder fails on fails alone (its Frame holds the MugError) as long as
    later frames decode; the clip's end is where decoding stops for good."""
    import cv2

    from .images import _decoder_messages  # ffmpeg prints its complaints on fd 2: logged instead

    path = Path(path)
    with _decoder_messages(path):
        cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise MugError(f"{path}: cannot open as a video (OpenCV decodes no frame of it); give an mp4, avi, mov, mkv "
                       "or webm clip, or a folder of frames with --video")
    own = cap.get(cv2.CAP_PROP_FPS)
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    cap.release()
    rate, src = _fps(fps, own, "clip")

    def images() -> Iterator[tuple[int, np.ndarray | None]]:
        cap = cv2.VideoCapture(str(path))
        i, misses = 0, 0
        try:
            while True:
                with _decoder_messages(path):
                    ok, img = cap.read()
                if ok and img is not None and img.size:
                    for k in range(i - misses, i):  # frames that failed before this good one
                        yield k, None
                    yield i, img
                    misses = 0
                elif i >= count or misses >= 4:  # the end (or the header's count was wrong)
                    if i - misses < count - 1:
                        log.warning("%s: no frame decodes after frame %d of the %d its header gives; the clip ends "
                                    "there", path, i - misses - 1, count)
                    return
                else:
                    misses += 1
                i += 1
        finally:
            cap.release()

    def frames() -> Iterator[Frame]:
        for i, img in images():
            name = f"{i:06d}"
            yield Frame(i, name, MugError(f"{path.name} frame {i}: cannot decode this frame") if img is None else None,
                        img)

    return VideoSource(f"clip {path.resolve()}", rate, src, frames, images)


def folder_source(folder: Path, fps: float | None = None) -> VideoSource:
    """A folder of frames, in the order of their sorted names; a file that cannot be decoded fails alone."""
    from .images import list_images, read_photo

    files = list_images(folder)
    if not files:
        raise MugError(f"{folder}: no frames (jpg, png, bmp, webp) in this folder; give a folder of frames")
    rate, src = _fps(fps, None, "")

    def images():
        for i, f in enumerate(files):
            try:
                yield i, read_photo(f)[0]
            except MugError:
                yield i, None

    def frames():
        for i, f in enumerate(files):
            try:
                image, w, h = read_photo(f)  # a large frame decoded reduced
                yield Frame(i, f.name, None, image, (w, h))
            except MugError as exc:
                yield Frame(i, f.name, exc)

    return VideoSource(f"folder {Path(folder).resolve()} {len(files)}", rate, src, frames, images)


_VIDEO_KEY = re.compile(r'"video"')


def poses_meta(path: Path, video: bool = False) -> dict:
    """The video keys of a poses file: {"video": true or the clip's file name, "fps": frames per second} (those it
    has; a "video" key makes it a video without --video). video False (no --video): a file whose bytes hold no
    "video" key is not parsed a second time (poses files may be hundreds of MB); either way the file is read a
    chunk at a time (JsonStream), never whole."""
    from .jsonfile import JsonStream
    from .poses import MAX_POSES_BYTES

    try:
        stream = JsonStream.open(path, "poses file", MAX_POSES_BYTES)
    except MugError:
        return {}  # open_poses has said why already
    try:
        if not video and not stream.search(_VIDEO_KEY):
            return {}
        if stream.peek() != "{":
            return {}
        out = {}
        for key in stream.members():
            if key in ("video", "fps"):
                out[key] = stream.value()
            else:
                stream.skip()
        return out
    except MugError:
        return {}  # open_poses has said why already
    finally:
        stream.close()


def poses_source(path: Path, entries: list[ImagePoses] | PosesFile, fps: float | None = None,
                 meta: dict | None = None) -> VideoSource:
    """A poses file's entries as the frames, in the file's order; its "fps" key gives the rate, its "video" key may
    name the clip (beside the poses file) whose pixels the preview draws on. meta: poses_meta(path), if read."""
    meta = poses_meta(path, True) if meta is None else meta
    own = meta.get("fps")
    if fps is None and "fps" in meta and not (isinstance(own, (int, float)) and not isinstance(own, bool)
                                             and np.isfinite(own) and 0.1 <= own <= 1000):
        raise MugError(f'{path}: "fps" is {own!r}, not a frame rate; give frames per second from 0.1 to 1000 '
                       "(or --fps)")
    rate, src = _fps(fps, float(own) if own is not None else None, "poses file")
    clip = meta.get("video")
    clip = Path(path).parent / clip if isinstance(clip, str) else None

    def frames():
        for i, e in enumerate(entries):
            yield Frame(i, e.name, e)

    def images():
        if clip is not None and clip.is_file():
            yield from clip_source(clip).pixels()
        else:
            for i in range(len(entries)):
                yield i, None

    return VideoSource(f"poses {Path(path).resolve()}", rate, src, frames, images, needs_2d=False)


# ---- the resume cache: each frame's 2D people ---------------------------------------------------------------------

def _entry_line(index: int, e: ImagePoses) -> str:
    kp = e.keypoints
    box = [None if not np.all(np.isfinite(b)) else b.astype(np.float64).tolist() for b in kp.box_xyxy]
    return json.dumps({"frame": index, "name": e.name, "width": e.width, "height": e.height,
                       "xy": kp.xy.astype(np.float64).tolist(), "score": kp.score.astype(np.float64).tolist(),
                       "person_score": kp.person_score.astype(np.float64).tolist(), "box": box})


def _read_cache(path: Path, key: str) -> dict[int, ImagePoses]:
    """The frames a previous run over the same input finished (a torn last line is dropped); the file rewritten to
    its good lines so that appending goes on cleanly."""
    if not path.is_file():
        return {}
    lines = path.read_text(errors="replace").splitlines()
    try:
        head = json.loads(lines[0]) if lines else {}
    except json.JSONDecodeError:
        head = {}
    if head.get("source") != key:
        return {}
    out, good = {}, [lines[0]]
    for line in lines[1:]:
        try:
            d = json.loads(line)
            n = len(d["xy"])
            box = np.array([b if b is not None else [np.nan] * 4 for b in d["box"]], np.float32).reshape(n, 4)
            kp = Keypoints2D(np.array(d["xy"], np.float32).reshape(n, NUM_JOINTS, 2),
                             np.array(d["score"], np.float32).reshape(n, NUM_JOINTS),
                             np.array(d["person_score"], np.float32).reshape(n), box)
            out[int(d["frame"])] = ImagePoses(d["name"], int(d["width"]), int(d["height"]), kp)
            good.append(line)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            break
    outputs.write_atomic(path, ("\n".join(good) + "\n").encode())
    return out


# ---- the run ------------------------------------------------------------------------------------------------------

@dataclass
class VideoReport:
    frames: int = 0
    done: int = 0
    resumed: int = 0  # frames whose 2D came from the resume cache
    skipped: int = 0  # the whole clip was done already
    tracks: int = 0
    failures: list = field(default_factory=list)  # (input, reason)
    seconds: float = 0.0
    stopped: str | None = None
    interrupted: bool = False

    def summary(self) -> str:
        if self.skipped:
            return f"{self.skipped} frames skipped (already done: tracks.json exists; --overwrite redoes the clip)"
        s = f"{self.frames} frames: {self.done} done"
        s += f" ({self.resumed} of them resumed from {CACHE})" if self.resumed else ""
        s += f", {len(self.failures)} failed" if self.failures else ""
        rate = self.frames / self.seconds if self.seconds > 0 else 0.0
        return s + f"; {self.tracks} tracks; {self.seconds:.1f} s ({rate:.1f} frames/s)"


def run_video(job, worker, source: VideoSource, smooth: bool = True,
              on_failure: Callable[[str], None] | None = None) -> VideoReport:
    """The whole clip: 2D stage per frame (clips, folders; resumable), reconstruction, tracks, smoothing, then every
    file (see the top). job: app.InferJob (its fmt is the per-frame mesh format); worker: app.Worker."""
    from .app import OutputError, _named, _prepare

    t0 = time.time()
    rep = VideoReport()
    _prepare(job)
    out = Path(job.out)
    if not job.overwrite and (out / "tracks.json").is_file():
        try:
            rep.skipped = int(json.loads((out / "tracks.json").read_text())["frames"])
        except (OSError, ValueError, KeyError, TypeError):
            rep.skipped = 1
        return rep
    fail = on_failure or (lambda msg: None)
    cache_path = out / CACHE
    cache = {} if job.overwrite or not source.needs_2d else _read_cache(cache_path, source.key)
    clip = Clip(worker.recon.assets, source.fps, max_gap=max(1, round(MAX_GAP_S * source.fps)))
    names: dict[int, str] = {}
    cache_fh = None
    if source.needs_2d:
        if not cache:
            outputs.write_atomic(cache_path, (json.dumps({"source": source.key}) + "\n").encode())
        cache_fh = open(cache_path, "a", encoding="utf-8")

    it = source.frames()

    def pull() -> Frame | None:  # in the reader thread: decode the next frame, run the 2D stage unless cached
        fr = next(it, None)
        if fr is None or fr.entry is not None or fr.image is None:
            return fr
        if fr.index in cache:
            return replace(fr, entry=cache[fr.index], image=None)
        ih, iw = fr.image.shape[:2]
        w, h = fr.size or (iw, ih)
        try:
            people = worker.stage(fr.image).scaled(w / iw, h / ih)
            return replace(fr, entry=ImagePoses(fr.name, w, h, people), image=None)
        except MugError as exc:
            return replace(fr, entry=exc, image=None)

    try:
        with ThreadPoolExecutor(1, thread_name_prefix="mug-video") as pool:  # one thread: frames stay in order
            pending = [pool.submit(pull) for _ in range(2)]
            while True:
                fr = pending.pop(0).result()
                if fr is None:
                    break
                pending.append(pool.submit(pull))
                rep.frames += 1
                if isinstance(fr.entry, MugError):
                    rep.failures.append((fr.name, _named(fr.name, fr.entry)))
                    fail(rep.failures[-1][1])
                    continue
                e = fr.entry
                if cache_fh is not None:
                    if fr.index in cache:
                        rep.resumed += 1
                    else:
                        cache_fh.write(_entry_line(fr.index, e) + "\n")
                        cache_fh.flush()
                camera = make_camera(e.width, e.height, job.focal, e.intrinsics or job.intrinsics, e.exif_focal_px,
                                     job.fov)
                try:
                    clip.add(fr.index, worker.recon.reconstruct(fr.name, e.keypoints, camera,
                                                                exact_2d=job.exact_2d))
                except MugError as exc:
                    rep.failures.append((fr.name, _named(fr.name, exc)))
                    fail(rep.failures[-1][1])
                    continue
                names[fr.index] = fr.name
        if cache_fh is not None:
            cache_fh.close()
        frames, motions = clip.finish(smooth, full=job.fmt != "none")
        rep.tracks = len(motions)
        from .video_files import write_all

        write_all(job, worker, source, frames, motions, names, smooth, rep)
        rep.done = len(frames)
    except OutputError as exc:
        rep.stopped = str(exc)
    except OSError as exc:
        rep.stopped = f"{out}: cannot write results ({exc.strerror or exc}); free space or fix permissions, then run " \
                      "the same command again to resume"
    except KeyboardInterrupt:
        rep.interrupted = True
    finally:
        if cache_fh is not None and not cache_fh.closed:
            cache_fh.close()
    rep.seconds = time.time() - t0
    from .app import write_failures

    write_failures(out, rep)
    return rep
