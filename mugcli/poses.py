"""2D people: the values the image front-end produces and the poses JSON the user may give instead.

Image frame: origin at the top-left pixel corner, x right, y down, pixels.

Poses JSON schema (what `mug infer --poses` reads and `--save-poses` writes):

    {"layout": "coco17",                                                          # optional, see below
     "images": [{"name": "a.jpg", "width": W, "height": H,                       # pixels, 1 .. MAX_IMAGE_SIDE_PX
                 "intrinsics": {"fx": ..., "fy": ..., "cx": ..., "cy": ...},     # optional, pixels (fy: fx, c: centre)
                 "people": [{"keypoints": [[x, y, confidence], ...],           # one row per joint of the layout
                             "score": 0.9,                                      # optional, 0..1
                             "bbox": [x0, y0, x1, y1]}]}]}                      # optional, pixels

Layout: the joints and their order in "keypoints", a key of joints.LAYOUTS (coco17, h36m17, mpii16, body25, halpe26,
mug19 = our 19 joints in JOINT_NAMES order). load_poses' `layout` (--layout) decides, else the file's "layout", else
each person's row count: 17 coco17 (never h36m17: name it), 19 mug19, 16 mpii16, 25 body25, 26 halpe26. Rows are
[x, y, confidence] or [x, y] (confidence 1), or one flat list [x, y, c, x, y, c, ...]; a confidence is clipped to 0..1;
[0, 0, 0] is an absent joint. `--save-poses` writes "layout": "mug19", so its file reads back the same.

COCO keypoint results are read too: a list of {"image_id", "keypoints": [x, y, v, ...], "score", "bbox": [x, y, w, h]}
together with a COCO-style file whose "images" give each id's file_name, width and height; and a COCO dataset file
itself ({"images": [{"id", "file_name", "width", "height"}], "annotations": [...]}: the ground truth; a visibility
flag v of 1 or 2 counts as confidence 1, 0 as absent).

Refused, each as one MugError naming the file and the entry (an image of our schema; a COCO detection or image
record), the other entries going on when load_poses has an on_error: values that are not (finite) numbers; names that
are not non-empty strings; width/height outside 1 .. MAX_IMAGE_SIDE_PX; fx, fy outside FOCAL_RANGE_PX; a principal
point, keypoint or box corner far outside the image (x outside [-10 W, 11 W], y outside [-10 H, 11 H]); scores outside
0..1; more than MAX_PEOPLE people in one image; a row count that does not fit the layout. A file over MAX_POSES_BYTES
is refused before it is read; more than MAX_BAD_ENTRIES bad entries or MAX_POSES_IMAGES images stop the file.
"""
from __future__ import annotations

import re
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .constants import MAX_PEOPLE
from .errors import MugError
from .joints import JOINT_NAMES, LAYOUTS
from .jsonfile import MAX_JSON_BYTES, JsonStream, read_json  # noqa: F401  (read_json, MAX_JSON_BYTES: API)
from .keypoints import ImagePoses, stack_people
from .pose_values import (  # noqa: F401  (keypoints_from_rows, parse_intrinsics, _side, _too_many: the API)
    FAR_SIDES,
    _checked_rows,
    _map_people,
    _name,
    _number,
    _parse_box,
    _parse_person,
    _rows,
    _show,
    _show_name,
    _side,
    _too_many,
    _where_size,
    keypoints_from_rows,
    parse_intrinsics,
)

MAX_POSES_BYTES = 512 * 2**20
"""A poses (or COCO image list) file larger than this, bytes, is refused before it is read (512 MiB). Such files are
read entry by entry, their text a chunk at a time (jsonfile.JsonStream.open); `mug infer --poses` keeps a name and
a people count per image (open_poses), each image's arrays only while it is made."""
MAX_POSES_IMAGES = 300_000
"""Images of one poses file (or COCO image list) at most: a run keeps ~0.5 kB per image (its name, folder, place in
the batches), 424 MB at 404,383 images against 214 MB for a small file (`python benchmarks/bench_poses_memory.py
--mib 172 --people 1 --infer 100`); a larger set is split into several files, each run into the same --out."""
MAX_BAD_ENTRIES = 1000
"""Bad entries of one file after which load_poses stops with one MugError: a file this broken is no poses file."""


_ANNOTATIONS_KEY = re.compile(r'"annotations"\s*:')
_LAYOUT_KEY = re.compile(r'"layout"\s*:')


def _rejecter(path: Path, on_error):
    """Where bad entries go: raised at once without on_error, else passed on, the file stopped after MAX_BAD_ENTRIES."""
    count = [0]

    def reject(exc: MugError) -> None:
        if on_error is None:
            raise exc
        count[0] += 1
        if count[0] > MAX_BAD_ENTRIES:
            raise MugError(f"{path}: more than {MAX_BAD_ENTRIES} bad entries; is this a poses file?") from exc
        on_error(exc)

    return reject


def _check_layout(layout, where: str) -> str | None:
    if layout is not None and (not isinstance(layout, str) or layout not in LAYOUTS):
        raise MugError(f"{where}: layout {_show(layout)} is unknown; use one of {', '.join(LAYOUTS)}")
    return layout


def _parse_image(img, where: str, layout: str | None) -> ImagePoses:
    if not isinstance(img, dict):
        raise MugError(f'{where}: must be an object {{"name", "width", "height", "people"}}, got {_show(img)}')
    name = _name(img.get("name"), where)
    where = f"{where} ({_show_name(name)})"
    size = (_side(img.get("width"), f"{where}.width"), _side(img.get("height"), f"{where}.height"))
    intrinsics = parse_intrinsics(img.get("intrinsics"), where, size)
    people_in = img.get("people", [])
    if not isinstance(people_in, list):
        raise MugError(f'{where}.people: must be a list of {{"keypoints": [...]}}, got {_show(people_in)}')
    if len(people_in) > MAX_PEOPLE:
        raise _too_many(where, len(people_in))
    people = [_parse_person(p, f"{where}.people[{k}]", layout, size) for k, p in enumerate(people_in)]
    names = {p[1] for p in people}  # the image's layout when its people agree (joints.is_centre_layout)
    return ImagePoses(name, size[0], size[1], stack_people(_map_people(people)), intrinsics,
                      layout=names.pop() if len(names) == 1 else layout)


def _parse_images(images, path: Path, layout: str | None, reject, summary: bool = False) -> list:
    """Our schema's image entries (any iterable: a list, or a stream's elements) -> their ImagePoses (summary: only
    (name, people) of each, PosesFile reads them again when they are wanted)."""
    out = []
    for i, img in enumerate(images):
        if i >= MAX_POSES_IMAGES:
            raise _too_many_images(path)
        try:
            e = _parse_image(img, f"{path}: images[{i}]", layout)
            out.append((e.name, e.keypoints.num_people) if summary else e)
        except MugError as exc:
            reject(exc)
    return out


def _parse_object(stream: JsonStream, path: Path, layout: str | None, reject) -> tuple[list, int | None, str | None]:
    """A top-level object: our schema ({"layout", "images"}), or a COCO dataset file ("images" + "annotations"),
    read key by key. Our "images" are parsed as they stream by, unless a "layout" key comes after them (they are
    passed over and read again once it is known); a file with an "annotations" key keeps its "images" as they are
    (COCO image records are small) and streams the annotations when they come after them, as COCO writes them.
    -> (ImagePoses, None, None), or for our streamed "images" ((name, people) of each, the list's position, its
    layout): PosesFile reads them again from there."""
    coco = stream.search(_ANNOTATIONS_KEY)  # maybe a COCO dataset file; settled when its keys are read
    given = layout
    file_layout, seen_layout = None, False
    parsed = raw = images_at = annotations = None
    coco_images = None
    for key in stream.members():
        if key == "layout":
            file_layout, seen_layout = stream.value(), True
        elif key == "images":
            if stream.peek() != "[":
                raw = stream.value()  # not a list: refused below, as json would show it
            elif coco:
                raw = list(stream.elements())
            elif given is None and not seen_layout and stream.search(_LAYOUT_KEY, stream.pos):
                images_at = stream.pos  # a "layout" may follow: read them again once it is known
                stream.skip()
            else:
                lay = given if given is not None else _check_layout(file_layout, f"{path}: \"layout\"")
                images_at = stream.pos
                parsed = _parse_images(stream.elements(), path, lay, reject, summary=True)
        elif key == "annotations" and coco:
            if stream.peek() == "[" and isinstance(raw, list):  # after the image records: streamed
                coco_images = _coco_images(raw, path, reject)
                annotations = _add_detections(stream.elements(), coco_images, path, path, layout, reject)
            else:
                annotations = stream.value()
        else:
            stream.skip()
    stream.end()
    if annotations is not None and isinstance(annotations, list) or coco_images is not None:
        if coco_images is None:
            if not isinstance(raw, list):
                raise MugError(f'{path}: expected a COCO-style file with '
                               '"images": [{"id", "file_name", "width", "height"}]')
            coco_images = _coco_images(raw, path, reject)
            _add_detections(annotations, coco_images, path, path, layout, reject)
        return _coco_out(coco_images, reject), None, None
    if parsed is not None:
        return parsed, images_at, lay
    if raw is None and images_at is None:
        raise MugError(f'{path}: expected {{"images": [...]}} (see the poses schema in the README)')
    if raw is not None and not isinstance(raw, list):
        raise MugError(f'{path}: expected {{"images": [...]}} (see the poses schema in the README)')
    lay = given if given is not None else _check_layout(file_layout, f"{path}: \"layout\"")
    if raw is not None:
        return _parse_images(raw, path, lay, reject), None, None
    stream.pos = images_at
    return _parse_images(stream.elements(), path, lay, reject, summary=True), images_at, lay


def _too_many_images(path: Path) -> MugError:
    return MugError(f"{path}: more than {MAX_POSES_IMAGES} images; split it into files of at most {MAX_POSES_IMAGES} "
                    "(each run into the same --out)")


def _coco_id(value, where: str, what: str = "image_id"):
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise MugError(f"{where}: {what} must be an integer or a string, got {_show(value)}")
    return value


def _coco_images(records: list, images_path: Path, reject) -> tuple[dict, set]:
    """A COCO file's "images" records -> ({id: [where, name, (w, h), people]}, ids refused)."""
    if len(records) > MAX_POSES_IMAGES:
        raise _too_many_images(images_path)
    images: dict = {}
    refused: set = set()  # ids of image records refused (their detections go with them, unreported)
    for i, rec in enumerate(records):
        where = f"{images_path}: images[{i}]"
        try:
            if not isinstance(rec, dict):
                raise MugError(f'{where}: must be an object {{"id", "file_name", "width", "height"}}, '
                               f"got {_show(rec)}")
            key = _coco_id(rec.get("id"), where, "id")
            if key in images or key in refused:
                raise MugError(f"{where}: id {_show(key)} appears twice; give each image its own id")
            refused.add(key)  # until the record proves good
            name = _name(rec.get("file_name"), f"{where} (id {_show(key)})")
            where = f"{where} (id {_show(key)}, {_show_name(name)})"
            size = (_side(rec.get("width"), f"{where}.width"), _side(rec.get("height"), f"{where}.height"))
            images[key] = [where, name, size, [], 0]  # ..., people, how many detections name it
            refused.discard(key)
        except MugError as exc:
            reject(exc)
    return images, refused


def _add_detections(results, coco_images: tuple[dict, set], images_path: Path, path: Path, layout: str | None,
                    reject) -> None:
    """COCO keypoint results (any iterable) -> each person added to its image of coco_images (at most MAX_PEOPLE
    kept: an image with more is refused by _coco_out)."""
    images, refused = coco_images
    for k, det in enumerate(results):
        where = f"{path}: [{k}]"
        try:
            if not isinstance(det, dict) or "image_id" not in det or "keypoints" not in det:
                raise MugError(f'{where}: a COCO result needs "image_id" and "keypoints", got {_show(det)}')
            key = _coco_id(det["image_id"], where)
            if key in refused:
                continue
            if key not in images:
                raise MugError(f"{where}: image_id {_show(key)} is not in {images_path}")
            image = images[key]
            image[4] += 1
            if image[4] > MAX_PEOPLE:  # the image is refused at the end; no need to keep more of its people
                continue
            rows, name, pscore, box = _parse_person(det, f"{where} (image_id {_show(key)})", layout, image[2],
                                                    xywh=True)
            # one float32 array a person (rows, box, score): 0.35 kB, not the 1.3 kB of the parsed arrays
            image[3].append((np.concatenate([rows.ravel(), box, [np.nan if pscore is None else pscore]])
                             .astype(np.float32), name))
        except MugError as exc:
            reject(exc)


def _coco_out(coco_images: tuple[dict, set], reject) -> list[ImagePoses]:
    out = []
    for image in coco_images[0].values():
        where, name, size, packed, count = image
        image[3] = None  # each image's packed people freed as its arrays are made
        if count > MAX_PEOPLE:
            reject(_too_many(where, count))
            continue
        people = []
        for row, layout in packed:
            pscore = float(row[-1])
            people.append((row[:-5].astype(np.float64).reshape(-1, 3), layout, None if np.isnan(pscore) else pscore,
                           row[-5:-1].astype(np.float64)))
        names = {p[1] for p in people}
        out.append(ImagePoses(name, size[0], size[1], stack_people(_map_people(people)),
                              layout=names.pop() if len(names) == 1 else "coco17"))
    return out


def _read_coco_images(images_path: Path) -> list:
    """The "images" records of a COCO-style file (its other keys, "annotations" among them, streamed past)."""
    stream = JsonStream.open(images_path, "COCO image list", MAX_POSES_BYTES)
    records = None
    try:
        if stream.peek() != "{":
            stream.value()
            stream.end()
        else:
            for key in stream.members():
                if key == "images" and stream.peek() == "[":
                    records = list(stream.elements())
                else:
                    stream.skip()
            stream.end()
    finally:
        stream.close()
    if records is None:
        raise MugError(f'{images_path}: expected a COCO-style file with '
                       '"images": [{"id", "file_name", "width", "height"}]')
    return records


def load_poses(path: str | Path, coco_images: str | Path | None = None, on_error=None,
               layout: str | None = None) -> list[ImagePoses]:
    """Read a poses file in our schema, or COCO keypoint results plus a COCO-style image list (see the top).

    layout: the keypoints' layout (a key of joints.LAYOUTS); None: the file's "layout", else each person's row count.
    Raises only MugError. A bad entry (an image of our schema; a COCO detection or image record) raises, or, when
    on_error is given, is passed to on_error(MugError) and left out while every good entry comes out; more than
    MAX_BAD_ENTRIES of them stop the file with one MugError. A whole-file problem (unreadable, not JSON, no
    "images", an unknown layout) always raises. All entries in memory: open_poses holds one at a time."""
    return list(open_poses(path, coco_images, on_error, layout))


def open_poses(path: str | Path, coco_images: str | Path | None = None, on_error=None,
               layout: str | None = None) -> "PosesFile":
    """load_poses' file checked whole now (the same errors, the same on_error), its images read when they are
    wanted (PosesFile): what `mug infer --poses` runs on, so that a big file never sits in memory as arrays."""
    path = Path(path)
    layout = _check_layout(layout, "layout")
    reject = _rejecter(path, on_error)
    stamp = _stamp(path)
    stream = JsonStream.open(path, "poses file", MAX_POSES_BYTES)
    try:
        out, images_at, lay = _load(stream, path, coco_images, layout, reject)
    finally:
        stream.close()
    if images_at is None:
        return PosesFile.of(out)
    return PosesFile(path, [n for n, _ in out], [p for _, p in out], images_at=images_at, layout=lay, stamp=stamp)


def _stamp(path: Path) -> tuple | None:
    try:
        st = path.stat()
    except OSError:
        return None  # JsonStream.open says why
    return st.st_size, st.st_mtime_ns


class PosesFile:
    """The good images of a poses file (open_poses), in its order: names and people counts in hand, each image's
    keypoints parsed again from the file when it is wanted (iteration, reader()), so a run holds a name and a count
    per image, not every person's arrays (0.25 kB a person: 345 MB for a 512 MiB file of 100 people an image). COCO
    inputs are gathered from all over their file and stay in memory (PosesFile.of). A file changed since it was
    checked is refused (MugError) rather than read as something else."""

    def __init__(self, path: Path | None, names: list[str], people: list[int], entries: list | None = None,
                 images_at: int | None = None, layout: str | None = None, stamp: tuple | None = None):
        self.path, self.names, self.people = path, names, people
        self._entries, self._images_at, self._layout, self._stamp = entries, images_at, layout, stamp

    @classmethod
    def of(cls, entries: list[ImagePoses]) -> "PosesFile":
        """Entries already in memory."""
        return cls(None, [e.name for e in entries], [e.keypoints.num_people for e in entries], entries=list(entries))

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        if self._entries is not None:
            yield from self._entries
            return
        stream = JsonStream.open(self.path, "poses file", MAX_POSES_BYTES)
        try:
            if _stamp(self.path) != self._stamp:
                raise self._changed()
            stream.pos = self._images_at
            k = 0
            for i, img in enumerate(stream.elements()):
                try:
                    e = _parse_image(img, f"{self.path}: images[{i}]", self._layout)
                except MugError:
                    continue  # refused when the file was checked (open_poses' on_error)
                if k >= len(self.names) or (e.name, e.keypoints.num_people) != (self.names[k], self.people[k]):
                    raise self._changed()
                k += 1
                yield e
        finally:
            stream.close()
        if k != len(self.names):
            raise self._changed()

    def _changed(self) -> MugError:
        return MugError(f"{self.path}: the poses file changed while it was read; run the command again")

    def reader(self, keep: int = 64) -> "Callable[[int], ImagePoses | MugError]":
        """get(k) -> image k (or the MugError that stopped its reading), for the engine's reader threads: read on
        from the last one asked (a lock), the last `keep` kept; one asked before those reads the file again."""
        if self._entries is not None:
            return self._entries.__getitem__
        lock = threading.Lock()
        kept: OrderedDict = OrderedDict()
        state: list = [None, 0]  # the iteration in hand, the index it gives next

        def get(k: int):
            with lock:
                if k in kept:
                    return kept[k]
                if state[0] is None or k < state[1]:
                    state[:] = [iter(self), 0]
                try:
                    while state[1] <= k:
                        kept[state[1]] = next(state[0])
                        state[1] += 1
                        if len(kept) > keep:
                            kept.popitem(last=False)
                except StopIteration:
                    state[0] = None
                    return self._changed()
                except MugError as exc:
                    state[0] = None
                    return exc
                return kept[k]

        return get


def _load(stream: JsonStream, path: Path, coco_images, layout: str | None,
          reject) -> tuple[list, int | None, str | None]:
    first = stream.peek()
    if first == "[":
        if coco_images is None:
            stream.skip()  # a JSON error first, as a whole-file parse would report it (element by element)
            stream.end()
            raise MugError(f"{path}: COCO keypoint results need image sizes; pass --coco-images annotations.json")
        images_path = Path(coco_images)
        images = _coco_images(_read_coco_images(images_path), images_path, reject)
        _add_detections(stream.elements(), images, images_path, path, layout, reject)
        stream.end()
        return _coco_out(images, reject), None, None
    if first == "{":
        return _parse_object(stream, path, layout, reject)
    stream.value()
    stream.end()
    raise MugError(f'{path}: expected {{"images": [...]}} or a list of COCO keypoint results')


def poses_to_json(entries: list[ImagePoses]) -> dict:
    """The inverse of load_poses for our schema: "layout": "mug19", 19 keypoints a person in JOINT_NAMES order,
    x, y to 0.01 px, scores to 4 decimals (so the file reads back to the same file)."""
    images = []
    for e in entries:
        kp = e.keypoints
        people = []
        for n in range(kp.num_people):
            person = {"keypoints": [[round(float(x), 2), round(float(y), 2), round(float(c), 4)]
                                    for (x, y), c in zip(kp.xy[n], kp.score[n])],
                      "score": round(float(kp.person_score[n]), 4)}
            if np.all(np.isfinite(kp.box_xyxy[n])):
                person["bbox"] = [round(float(v), 2) for v in kp.box_xyxy[n]]
            people.append(person)
        item = {"name": e.name, "width": e.width, "height": e.height, "people": people}
        if e.intrinsics is not None:
            item["intrinsics"] = e.intrinsics
        elif e.exif_focal_px is not None:  # so that the poses mode re-run of this file uses the same camera
            f = round(float(e.exif_focal_px), 2)
            item["intrinsics"] = {"fx": f, "fy": f, "cx": e.width / 2.0, "cy": e.height / 2.0}
        images.append(item)
    return {"layout": "mug19", "joints": list(JOINT_NAMES), "images": images}
