"""2D people: the values the image front-end produces and the poses JSON the user may give instead.

Image frame: origin at the top-left pixel corner, x right, y down, pixels.

Poses JSON schema (what `mug infer --poses` reads and `--save-poses` writes):

    {"images": [{"name": "a.jpg", "width": W, "height": H,
                 "intrinsics": {"fx": ..., "fy": ..., "cx": ..., "cy": ...},      # optional
                 "people": [{"keypoints": [[x, y, confidence], ...],            # 17 (COCO) or 19 rows
                             "score": 0.9,                                       # optional
                             "bbox": [x0, y0, x1, y1]}]}]}                       # optional

COCO keypoint results are read too: a list of {"image_id", "keypoints": [51 numbers], "score"}
together with a COCO-style file whose "images" give each id's file_name, width and height.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import MugError
from .joints import JOINT_NAMES, NUM_JOINTS, coco17_to_19


@dataclass(frozen=True)
class Detections:
    """Person boxes in one image.
    box_xyxy: (N, 4) float32, pixels, image frame (x0, y0, x1, y1); score: (N,) float32 0..1"""

    box_xyxy: np.ndarray
    score: np.ndarray

    def __post_init__(self):
        _check(self.box_xyxy, (-1, 4), "box_xyxy")
        _check(self.score, (len(self.box_xyxy),), "score")


@dataclass(frozen=True)
class Keypoints2D:
    """2D joints of N people in JOINT_NAMES order.
    xy: (N, J, 2) float32, pixels, image frame; score: (N, J) float32 0..1 per-joint confidence;
    person_score: (N,) float32 0..1; box_xyxy: (N, 4) float32 pixels, NaN rows where no box is known."""

    xy: np.ndarray
    score: np.ndarray
    person_score: np.ndarray
    box_xyxy: np.ndarray

    def __post_init__(self):
        _check(self.xy, (-1, NUM_JOINTS, 2), "xy")
        n = len(self.xy)
        _check(self.score, (n, NUM_JOINTS), "score")
        _check(self.person_score, (n,), "person_score")
        _check(self.box_xyxy, (n, 4), "box_xyxy")

    @property
    def num_people(self) -> int:
        return len(self.xy)

    @staticmethod
    def empty() -> "Keypoints2D":
        return Keypoints2D(np.zeros((0, NUM_JOINTS, 2), np.float32), np.zeros((0, NUM_JOINTS), np.float32),
                           np.zeros(0, np.float32), np.zeros((0, 4), np.float32))


@dataclass(frozen=True)
class ImagePoses:
    """One image's entry of a poses file: its name, size in pixels, optional intrinsics, and people."""

    name: str
    width: int
    height: int
    keypoints: Keypoints2D
    intrinsics: dict | None = None  # {"fx", "fy", "cx", "cy"} in pixels, or None
    exif_focal_px: float | None = None  # a photo's EXIF focal length, pixels (images.exif_focal_px)
    image: np.ndarray | None = None  # the decoded photo (H, W, 3) uint8 BGR, for previews; None in poses mode

    def without_image(self) -> "ImagePoses":
        return replace(self, image=None)


def _check(a: np.ndarray, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(a, np.ndarray) or a.ndim != len(shape) or any(
        s != -1 and s != d for s, d in zip(shape, a.shape)
    ):
        got = getattr(a, "shape", type(a).__name__)
        raise ValueError(f"{name}: expected shape {shape}, got {got}")


def keypoints_from_rows(rows: list, where: str) -> tuple[np.ndarray, np.ndarray]:
    """One person's keypoint rows [[x, y, c], ...] (17 COCO or 19 ours) -> (19, 2) xy and (19,) score."""
    try:
        arr = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MugError(f"{where}: keypoints are not numbers; give [[x, y, confidence], ...]") from exc
    if arr.ndim == 1 and arr.size in (51, 57):
        arr = arr.reshape(-1, 3)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3) or arr.shape[0] not in (17, NUM_JOINTS):
        raise MugError(f"{where}: keypoints have shape {arr.shape}; give 17 (COCO) or 19 rows of [x, y, confidence]")
    if arr.shape[1] == 2:
        arr = np.concatenate([arr, np.ones((len(arr), 1))], axis=1)
    if not np.all(np.isfinite(arr)):
        raise MugError(f"{where}: keypoints contain NaN or infinity; mark a missing joint with confidence 0")
    xy, score = arr[:, :2].astype(np.float32), np.clip(arr[:, 2], 0.0, 1.0).astype(np.float32)
    if len(arr) == 17:
        xy19, s19 = coco17_to_19(xy[None], score[None])
        return xy19[0], s19[0]
    return xy, score


def _stack_people(people: list[tuple[np.ndarray, np.ndarray, float, np.ndarray]]) -> Keypoints2D:
    if not people:
        return Keypoints2D.empty()
    return Keypoints2D(
        xy=np.stack([p[0] for p in people]).astype(np.float32),
        score=np.stack([p[1] for p in people]).astype(np.float32),
        person_score=np.asarray([p[2] for p in people], np.float32),
        box_xyxy=np.stack([p[3] for p in people]).astype(np.float32),
    )


def read_json(path: Path, what: str = "poses file"):
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise MugError(f"{path}: cannot read {what} ({exc.strerror}); check the path") from exc
    except UnicodeDecodeError as exc:
        raise MugError(f"{path}: {what} is not UTF-8 text; save it as UTF-8 JSON") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise MugError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg}); fix the file") from exc


def _positive_int(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise MugError(f"{where}: must be a positive number of pixels, got {value!r}")
    return int(round(value))


def parse_intrinsics(obj, where: str) -> dict | None:
    """{"fx", "fy", "cx", "cy"} in pixels (fy defaults to fx) -> dict of floats; None stays None."""
    if obj is None:
        return None
    if not isinstance(obj, dict) or "fx" not in obj:
        raise MugError(f"{where}: intrinsics must be an object with fx (and fy, cx, cy) in pixels")
    out = {}
    for key in ("fx", "fy", "cx", "cy"):
        value = obj.get(key, obj["fx"] if key == "fy" else None)
        if value is None:
            out[key] = None
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise MugError(f"{where}: intrinsics {key} = {value!r} is not a finite number")
        out[key] = float(value)
    if out["fx"] <= 0 or out["fy"] <= 0:
        raise MugError(f"{where}: focal lengths must be positive, got fx={out['fx']}, fy={out['fy']}")
    return out


def _parse_ours(data: dict, path: Path, on_error) -> list[ImagePoses]:
    images = data.get("images")
    if not isinstance(images, list):
        raise MugError(f'{path}: expected {{"images": [...]}} (see the poses schema in the README)')
    out = []
    for i, img in enumerate(images):
        try:
            out.append(_parse_image(img, f"{path}: images[{i}]"))
        except MugError as exc:
            if on_error is None:
                raise
            on_error(exc)
    return out


def _parse_image(img, where: str) -> ImagePoses:
    if not isinstance(img, dict) or not isinstance(img.get("name"), str) or not img["name"]:
        raise MugError(f'{where}: needs a "name" string')
    where = f"{where} ({img['name']})"
    w = _positive_int(img.get("width"), f"{where}.width")
    h = _positive_int(img.get("height"), f"{where}.height")
    people_in = img.get("people", [])
    if not isinstance(people_in, list):
        raise MugError(f'{where}.people: must be a list of {{"keypoints": [...]}}')
    people = []
    for k, person in enumerate(people_in):
        pw = f"{where}.people[{k}]"
        if not isinstance(person, dict) or "keypoints" not in person:
            raise MugError(f'{pw}: needs "keypoints"')
        xy, score = keypoints_from_rows(person["keypoints"], pw)
        bbox = person.get("bbox")
        box = np.full(4, np.nan, np.float32) if bbox is None else _parse_box(bbox, pw)
        pscore = float(person.get("score", float(score.mean())))
        people.append((xy, score, pscore, box))
    return ImagePoses(img["name"], w, h, _stack_people(people), parse_intrinsics(img.get("intrinsics"), where))


def _parse_box(bbox, where: str) -> np.ndarray:
    arr = np.asarray(bbox, dtype=np.float64) if isinstance(bbox, (list, tuple)) else np.zeros(0)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise MugError(f"{where}.bbox: must be [x0, y0, x1, y1] in pixels")
    return arr.astype(np.float32)


def _parse_coco_results(results: list, images_path: Path | None, path: Path) -> list[ImagePoses]:
    if images_path is None:
        raise MugError(f"{path}: COCO keypoint results need image sizes; pass --coco-images annotations.json")
    meta = read_json(images_path)
    if not isinstance(meta, dict) or not isinstance(meta.get("images"), list):
        raise MugError(f'{images_path}: expected a COCO-style file with '
                       '"images": [{"id", "file_name", "width", "height"}]')
    by_id: dict = {}
    order = []
    for img in meta["images"]:
        try:
            where = f"{images_path}: image {img['id']}"
            by_id[img["id"]] = (str(img["file_name"]), _positive_int(img["width"], f"{where} width"),
                                _positive_int(img["height"], f"{where} height"), [])
            order.append(img["id"])
        except (KeyError, TypeError) as exc:
            raise MugError(f"{images_path}: each image needs id, file_name, width, height") from exc
    for k, det in enumerate(results):
        where = f"{path}: [{k}]"
        if not isinstance(det, dict) or "image_id" not in det or "keypoints" not in det:
            raise MugError(f'{where}: a COCO result needs "image_id" and "keypoints"')
        if det["image_id"] not in by_id:
            raise MugError(f"{where}: image_id {det['image_id']!r} is not in {images_path}")
        xy, score = keypoints_from_rows(det["keypoints"], where)
        # COCO results carry visibility-like scores; "bbox" is x, y, w, h.
        box = np.full(4, np.nan, np.float32)
        if "bbox" in det:
            b = _parse_box(det["bbox"], where)
            box = np.array([b[0], b[1], b[0] + b[2], b[1] + b[3]], np.float32)
        by_id[det["image_id"]][3].append((xy, score, float(det.get("score", score.mean())), box))
    return [ImagePoses(by_id[i][0], by_id[i][1], by_id[i][2], _stack_people(by_id[i][3])) for i in order]


def load_poses(path: str | Path, coco_images: str | Path | None = None, on_error=None,
               layout: str | None = None) -> list[ImagePoses]:
    """Read a poses file in our schema, or COCO keypoint results plus a COCO-style image list.

    A malformed image entry raises MugError, or, when on_error is given, is passed to on_error(MugError)
    and left out so the other images go on (our schema only; a bad COCO file fails whole)."""
    path = Path(path)
    data = read_json(path)
    if isinstance(data, list):
        return _parse_coco_results(data, None if coco_images is None else Path(coco_images), path)
    if isinstance(data, dict):
        return _parse_ours(data, path, on_error)
    raise MugError(f'{path}: expected {{"images": [...]}} or a list of COCO keypoint results')


def poses_to_json(entries: list[ImagePoses]) -> dict:
    """The inverse of load_poses for our schema (19 keypoints a person, in JOINT_NAMES order)."""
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
    return {"joints": list(JOINT_NAMES), "images": images}
