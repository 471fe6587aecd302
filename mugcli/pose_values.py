"""The values of a poses file, checked one by one (poses.py reads the file): names, numbers, image sides, keypoint
rows in a layout, boxes, intrinsics and whole people. Each check raises MugError naming where the value is (the
file, the entry)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .constants import FOCAL_RANGE_PX, MAX_IMAGE_SIDE_PX, MAX_PEOPLE
from .errors import MugError
from .joints import LAYOUTS, layout_for_count, layout_to_19
from .keypoints import ImagePoses, stack_people

FAR_SIDES = 10
"""Keypoints, box corners and principal points may lie at most this many image sizes outside the image (as
camera.Camera's principal point): x in [-10 W, 11 W], y in [-10 H, 11 H]."""
_MAX_ROWS = max(len(names) for names in LAYOUTS.values())
MAX_POSES_BYTES = 512 * 2**20
"""A poses (or COCO image list) file larger than this, bytes, is refused before it is read (512 MiB). Such files are
read entry by entry, their text a chunk at a time (jsonfile.JsonStream.open); `mug infer --poses` keeps a name and
a people count per image (open_poses), each image's arrays only while it is made."""
MAX_POSES_IMAGES = 300_000
"""Images of one poses file (or COCO image list) at most: a run keeps ~0.5 kB per image (its name, folder, place in
the batches): 333 MB for 296,234 images of one person against 214 MB for a small file (`python
benchmarks/bench_poses_memory.py --mib 126 --people 1 --infer 100`); a larger set is split into several files,
each run into the same --out."""
MAX_BAD_ENTRIES = 1000
"""Bad entries of one file after which load_poses stops with one MugError: a file this broken is no poses file."""



def _show(value) -> str:
    """A short one-line picture of a JSON value for a message (never the whole of a big or deep value)."""
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return f"an object with {len(value)} keys"
    if isinstance(value, str):
        return json.dumps(value if len(value) <= 40 else value[:40] + "...")
    text = repr(value) if isinstance(value, (bool, float)) or value is None else str(value)
    return text if len(text) <= 24 else f"{text[:12]}...({len(text)} digits)"


def _show_name(name: str) -> str:
    """An image name as messages show it: as given when printable, else JSON-escaped; at most 80 characters."""
    short = name if len(name) <= 80 else name[:80] + "..."
    return short if short.isprintable() else json.dumps(short)


def _name(value, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise MugError(f'{where}: needs a "name" string (the image file name), got {_show(value)}')
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise MugError(f"{where}: name {_show_name(value)} is not valid Unicode (a lone surrogate); fix it") from exc
    return value


def _number(value, where: str, what: str = "") -> float:
    """A finite JSON number (not a bool) as a float, else MugError "<where>: <what> ..."."""
    where = f"{where}: {what}" if what else f"{where}:"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MugError(f"{where} must be a number, got {_show(value)}")
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise MugError(f"{where} {_show(value)} is not a finite number")
    return out


def _side(value, where: str) -> int:
    """An image width or height: a number of pixels, 1 .. MAX_IMAGE_SIDE_PX, rounded to an int."""
    if value is None:
        raise MugError(f"{where}: missing; give the image size in pixels")
    v = _number(value, where)
    if not 1 <= round(v) <= MAX_IMAGE_SIDE_PX:
        raise MugError(f"{where}: {_show(value)} px is not an image size; give a positive number of pixels, "
                       f"at most {MAX_IMAGE_SIDE_PX}")
    return int(round(v))


def _far(v, side):
    """Coordinates v (pixels) along image sides of `side` pixels (arrays broadcast) -> True where far outside the
    image (FAR_SIDES); side None (no image known): only beyond what float32 holds without overflow."""
    if side is None:
        return np.abs(v) > (FAR_SIDES + 1) * MAX_IMAGE_SIDE_PX
    return (v < -FAR_SIDES * np.asarray(side)) | (v > (FAR_SIDES + 1) * np.asarray(side))


def _where_size(size: tuple[int, int] | None) -> str:
    return "the image" if size is None else f"the {size[0]}x{size[1]} image"


# ---- keypoints, boxes, intrinsics --------------------------------------------------------------------------------

def _rows(rows, where: str) -> np.ndarray:
    """Keypoint rows [[x, y, c] or [x, y], ...] or a flat [x, y, c, ...] -> (K, 3) float64, all finite."""
    if isinstance(rows, (np.ndarray, tuple)):
        rows = rows.tolist() if isinstance(rows, np.ndarray) else list(rows)
    if not isinstance(rows, list) or not rows:
        raise MugError(f"{where}: must be a list of [x, y, confidence] rows, got {_show(rows)}")
    if not any(isinstance(r, (list, tuple)) for r in rows):  # flat, as COCO writes them
        if len(rows) % 3 or len(rows) > 3 * _MAX_ROWS:
            raise MugError(f"{where}: a flat list of {len(rows)} numbers; give x, y, confidence per joint")
        rows = [rows[i:i + 3] for i in range(0, len(rows), 3)]
    if len(rows) > _MAX_ROWS:
        raise MugError(f"{where}: {len(rows)} rows; no layout has more than {_MAX_ROWS} joints")
    if all(type(row) is list and len(row) == 3 for row in rows) \
            and all(type(v) is float or type(v) is int for row in rows for v in row):  # the usual file: at once
        try:
            out = np.array(rows, np.float64)
        except OverflowError:  # an int beyond float range
            out = np.full((len(rows), 3), np.inf)
        if not np.isfinite(out).all():
            raise MugError(f"{where}: keypoints contain NaN or infinity; mark a missing joint [0, 0, 0]")
        return out
    for r, row in enumerate(rows):
        if not isinstance(row, (list, tuple)) or len(row) not in (2, 3):
            raise MugError(f"{where}[{r}]: must be [x, y, confidence], got {_show(row)}")
        for v in row:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise MugError(f"{where}[{r}]: keypoints are not numbers ({_show(v)}); give [x, y, confidence]")
    try:
        out = np.array([row if len(row) == 3 else [*row, 1.0] for row in rows], np.float64)
    except OverflowError:  # an int beyond float range
        out = np.full((len(rows), 3), np.inf)
    if not np.isfinite(out).all():
        raise MugError(f"{where}: keypoints contain NaN or infinity; mark a missing joint [0, 0, 0]")
    return out


def keypoints_from_rows(rows, where: str, layout: str | None = None,
                        size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One person's keypoint rows [[x, y, c], ...] in `layout` (a key of joints.LAYOUTS; None: by the row count,
    17 -> coco17, 19 -> mug19, 16/25/26 -> mpii16/body25/halpe26) -> (19, 2) float32 xy pixels and (19,) float32
    score in JOINT_NAMES order (joints.layout_to_19). size: the image's (width, height) in pixels; a point far outside
    it (FAR_SIDES) is refused. Raises MugError naming `where`."""
    arr, name = _checked_rows(rows, where, layout, size)
    xy19, s19 = layout_to_19(arr[None, :, :2], np.clip(arr[None, :, 2], 0.0, 1.0), name)
    return xy19[0], s19[0]


def _checked_rows(rows, where: str, layout: str | None, size: tuple[int, int] | None) -> tuple[np.ndarray, str]:
    """keypoints_from_rows' checks: (K, 3) float64 rows and their layout's name."""
    arr = _rows(rows, where)
    k = len(arr)
    name = layout if layout is not None else layout_for_count(k)
    if name is None:
        counts = ", ".join(f"{len(LAYOUTS[n])} ({n})" for n in LAYOUTS if layout_for_count(len(LAYOUTS[n])) == n)
        raise MugError(f"{where}: {k} rows fit no layout by their count; give {counts} rows or name the layout")
    if name not in LAYOUTS:
        raise MugError(f"{where}: layout {_show(name)} is unknown; use one of {', '.join(LAYOUTS)}")
    if k != len(LAYOUTS[name]):
        raise MugError(f"{where}: {k} rows, but layout {name} has {len(LAYOUTS[name])} joints; "
                       "give one row per joint or the right layout")
    far = np.flatnonzero(_far(arr[:, :2], size).any(axis=1))
    if len(far):
        x, y = arr[far[0], :2]
        raise MugError(f"{where}[{far[0]}]: ({x:.6g}, {y:.6g}) px lies far outside {_where_size(size)}; "
                       "give keypoints in pixels of this image")
    return arr, name


def _parse_box(bbox, where: str, size: tuple[int, int] | None, xywh: bool = False) -> np.ndarray:
    """[x0, y0, x1, y1] (xywh: COCO's [x, y, w, h]) pixels -> (4,) float32 x0, y0, x1, y1; None -> NaN."""
    if bbox is None:
        return np.full(4, np.nan, np.float32)
    form = "[x, y, width, height]" if xywh else "[x0, y0, x1, y1]"
    if not isinstance(bbox, list) or len(bbox) != 4:
        raise MugError(f"{where}: must be {form} in pixels, got {_show(bbox)}")
    bad = [v for v in bbox if isinstance(v, bool) or not isinstance(v, (int, float))]
    if bad:
        raise MugError(f"{where}: must be {form} in pixels, got {_show(bad[0])} in it")
    b = [_number(v, where, "a box value") for v in bbox]
    if xywh:
        b = [b[0], b[1], b[0] + b[2], b[1] + b[3]]
    box = np.asarray(b, np.float64)
    if box[2] < box[0] or box[3] < box[1]:
        raise MugError(f"{where}: must be {form} in pixels with the far corner after the near one, got {b}")
    if _far(box.reshape(2, 2), size).any():
        raise MugError(f"{where}: {b} lies far outside {_where_size(size)}; give the box in pixels of this image")
    return box.astype(np.float32)


def parse_intrinsics(obj, where: str, size: tuple[int, int] | None = None) -> dict | None:
    """{"fx", "fy", "cx", "cy"} in pixels (fy defaults to fx; cx, cy to None, the image centre) -> dict of floats;
    None stays None. fx, fy must lie in FOCAL_RANGE_PX; with size (width, height) in pixels, cx and cy must lie within
    FAR_SIDES image sizes of the image (as camera.Camera checks). Raises MugError naming `where`."""
    if obj is None:
        return None
    if not isinstance(obj, dict) or obj.get("fx") is None:
        raise MugError(f"{where}: intrinsics must be an object with fx (and fy, cx, cy) in pixels, got {_show(obj)}")
    lo, hi = FOCAL_RANGE_PX
    out: dict = {}
    for key in ("fx", "fy", "cx", "cy"):
        value = obj.get(key)
        if value is None and key == "fy":
            value = obj["fx"]
        if value is None:
            out[key] = None
            continue
        v = _number(value, where, f"intrinsics {key}")
        side = None if size is None else size[key == "cy"]
        if key in ("fx", "fy") and not lo <= v <= hi:
            raise MugError(f"{where}: intrinsics {key} = {v:g} px is outside {lo:g} to {hi:g} px; "
                           "give the camera's focal length in pixels")
        if key in ("cx", "cy") and _far(v, side):
            raise MugError(f"{where}: intrinsics {key} = {v:g} px lies far outside {_where_size(size)}; "
                           "give the principal point in pixels of this image")
        out[key] = v
    return out


def _parse_person(person, where: str, layout: str | None, size: tuple[int, int], xywh: bool = False) -> tuple:
    """One person, checked: (rows (K, 3), layout name, score or None, box); _map_people maps them to our joints."""
    if not isinstance(person, dict) or "keypoints" not in person:
        raise MugError(f'{where}: must be an object {{"keypoints": [[x, y, confidence], ...]}}, got {_show(person)}')
    arr, name = _checked_rows(person["keypoints"], f"{where}.keypoints", layout, size)
    box = _parse_box(person.get("bbox"), f"{where}.bbox", size, xywh)
    pscore = person.get("score")
    if pscore is not None:
        pscore = _number(pscore, f"{where}.score")
        if not 0.0 <= pscore <= 1.0:
            raise MugError(f"{where}.score: {pscore:g} is outside 0..1; give a confidence from 0 to 1")
    return arr, name, pscore, box


def _map_people(people: list[tuple]) -> list[tuple]:
    """_parse_person's people of one image -> (xy (19, 2), score (19,), person score, box), each layout's people
    mapped at once (joints.layout_to_19); a person without a score gets the mean of its joints' scores."""
    out: list = [None] * len(people)
    for name in dict.fromkeys(p[1] for p in people):
        idx = [i for i, p in enumerate(people) if p[1] == name]
        rows = np.stack([people[i][0] for i in idx])
        xy19, s19 = layout_to_19(rows[:, :, :2], np.clip(rows[:, :, 2], 0.0, 1.0), name)
        for j, i in enumerate(idx):
            _, _, pscore, box = people[i]
            out[i] = (xy19[j], s19[j], float(s19[j].mean()) if pscore is None else pscore, box)
    return out


def _too_many(where: str, n: int) -> MugError:
    return MugError(f"{where}: {n} people, more than the {MAX_PEOPLE} one image may hold; keep the best-scored "
                    f"{MAX_PEOPLE} or split the image")


def _too_many_images(path: Path) -> MugError:
    return MugError(f"{path}: more than {MAX_POSES_IMAGES} images; split it into files of at most {MAX_POSES_IMAGES} "
                    "(each run into the same --out)")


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
