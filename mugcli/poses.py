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
from pathlib import Path

import numpy as np

from .errors import MugError
from .joints import JOINT_NAMES, LAYOUTS
from .jsonfile import MAX_JSON_BYTES, JsonStream, read_json  # noqa: F401  (read_json, MAX_JSON_BYTES: API)
from .keypoints import ImagePoses
from .pose_values import (  # noqa: F401  (keypoints_from_rows, parse_intrinsics, _side, _too_many: the API)
    FAR_SIDES,
    MAX_BAD_ENTRIES,
    MAX_POSES_BYTES,
    MAX_POSES_IMAGES,
    _checked_rows,
    _name,
    _number,
    _parse_box,
    _parse_images,
    _rows,
    _show,
    _side,
    _too_many,
    _where_size,
    keypoints_from_rows,
    parse_intrinsics,
)
from .posefile import PosesFile, _add_detections, _coco_file, _coco_images, _Found, _read_coco_images, _stamp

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
    coco_images = found = None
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
                raw = None
                found = _Found.of(path)
                _add_detections(stream.elements(found and found.starts), coco_images, path, path, layout, reject,
                                found and found.starts, found)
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
        return _coco_file(path, coco_images, found, layout, reject), None, None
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
    if isinstance(out, PosesFile):
        return out
    if images_at is None:
        return PosesFile.of(out)
    return PosesFile(path, [n for n, _ in out], [p for _, p in out], images_at=images_at, layout=lay, stamp=stamp)


def _load(stream: JsonStream, path: Path, coco_images, layout: str | None,
          reject) -> tuple[list, int | None, str | None]:
    first = stream.peek()
    if first == "[":
        if coco_images is None:
            stream.skip()  # a JSON error first, as a whole-file parse would report it (element by element)
            stream.end()
            raise MugError(f"{path}: COCO keypoint results need image sizes; pass --coco-images annotations.json")
        images_path = Path(coco_images)
        images = _read_coco_images(images_path, reject)
        found = _Found.of(path)
        _add_detections(stream.elements(found and found.starts), images, images_path, path, layout, reject,
                        found and found.starts, found)
        stream.end()
        return _coco_file(path, images, found, layout, reject), None, None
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
