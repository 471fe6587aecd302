"""Person detection: image -> Detections (person boxes, image pixels).

Image frame as in poses.py: origin at the top-left pixel corner, x right, y down, pixels; images are
(H, W, 3) uint8 BGR as images.read_image returns them.

The bundled model is SSDlite MobileNetV2 trained for persons (mugcli/models/ssdlite_person.onnx, converted by
tools/convert_ssdlite.py), run on the whole image and on 2x2 overlapping tiles (they find the small people:
docs/architecture.md, "Tiles in the top-down stage"), merged by NMS. A box that touches an inner tile edge is a
cut-off part of a person; it is dropped when most of it lies inside another box and kept otherwise.

User models (`Detector(path, kind=...)`, `--detector-model` with `--detector-kind`), all ONNX, batch 1 or dynamic.
Their kind is known, never guessed from shapes: `kind`, or the model's metadata key "mugcli.detector_kind" (both
given: they must agree); the model's inputs and outputs are then checked against that kind and refused (MugError)
when they do not match. Record the kind in a model once with
`m = onnx.load(p); onnx.helper.set_model_props(m, {"mugcli.detector_kind": "yolox"}); onnx.save(m, p)`.
  "ssd-raw"        what tools/convert_ssdlite.py writes (the bundled model): input (N, H, W, 3) float RGB in
                   [-1, 1], outputs box encodings (N, A, 4) (ty, tx, th, tw) and class logits (N, A, 2) over the TF
                   Object Detection API default SSD anchors (6 layers, strides 16..512, scales 0.2..0.95).
  "yolox"          input (1, 3, S, S) float BGR 0..255, image letterboxed at the top-left, padded with 114 (Megvii
                   YOLOX / rtmlib convention); output (1, A, 5 + C) raw head output: (dx, dy, log w, log h) in grid
                   cells of strides 8/16/32 (A = their cell count), objectness, C class scores.
  "yolox-decoded"  the same, its boxes (cx, cy, w, h) already in input pixels (an export with decode_in_inference).
  "yolox-e2e"      the same input; outputs `dets` (1, K, 5) (x0, y0, x1, y1, score) + `labels` (1, K) of an
                   end-to-end export with NMS.
                   The person class of the YOLOX kinds is 0 (COCO).
  "tfod"           a TF Object Detection API export: input (1, H, W, 3) uint8 RGB, outputs detection_boxes (1, K, 4)
                   (y0, x0, y1, x1 normalised), detection_scores (1, K), detection_classes (1, K) (person = 1).
"""
from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from .constants import DEFAULT_MAX_PEOPLE, DETECTOR_KINDS, DETECTOR_MIN_SCORE
from .errors import MugError
from .keypoints import Detections
from .models import SSDLITE_PERSON
from .runtime import DEFAULT_THREADS, create_session

log = logging.getLogger(__name__)

SSDLITE_PATH = SSDLITE_PERSON
REBUILD_SSDLITE = "rebuild it with tools/convert_ssdlite.py (see tools/README.md)"

SSD_INPUT_PX = 300  # the bundled SSDlite's training input: each window is stretched to 300 x 300
SSD_BOX_SCALES = (10.0, 10.0, 5.0, 5.0)  # faster_rcnn box coder scales (ty, tx, th, tw)
TILE_OVERLAP = 0.2  # each of the 2x2 tiles spans (1 + 0.2) / 2 = 60 % of the image side
CUT_EDGE_PX = 2.0  # a tile box within this many pixels of an inner tile edge is cut by it
CUT_INSIDE = 0.7  # a cut box is dropped when this fraction of it lies inside another box
DETECT_MAX_SIDE = 1280  # larger images are shrunk (INTER_AREA) before detection; boxes are scaled back
YOLOX_PAD = 114.0
KINDS = DETECTOR_KINDS
KIND_METADATA_KEY = "mugcli.detector_kind"
"""The ONNX metadata key (model props) that records a detector's kind."""
YOLOX_STRIDES = (8, 16, 32)
TFOD_OUTPUTS = {"detection_boxes", "detection_scores", "detection_classes"}


def ssd_feature_map_sizes(h: int, w: int) -> list[tuple[int, int]]:
    """SSDlite MobileNetV2 feature maps for an h x w input: stride 16, 32, then 4 more stride-2 layers (SAME pads)."""
    sizes = [(-(-h // 16), -(-w // 16))]
    for _ in range(5):
        fh, fw = sizes[-1]
        sizes.append((-(-fh // 2), -(-fw // 2)))
    return sizes


def ssd_anchors(sizes: list[tuple[int, int]], min_scale: float = 0.2, max_scale: float = 0.95,
                aspect_ratios: tuple[float, ...] = (1.0, 2.0, 0.5, 3.0, 1.0 / 3.0)) -> np.ndarray:
    """TF Object Detection API `ssd_anchor_generator` defaults (reduce_boxes_in_lowest_layer, interpolated
    scale 1.0). Returns (A, 4) float32 (y_center, x_center, height, width), normalised to the input; order
    per layer, then row, column, anchor, as the box predictor emits them."""
    n = len(sizes)
    scales = [min_scale + (max_scale - min_scale) * i / (n - 1) for i in range(n)] + [1.0]
    out = []
    for li, (fh, fw) in enumerate(sizes):
        if li == 0:
            layer = [(0.1, 1.0), (scales[0], 2.0), (scales[0], 0.5)]
        else:
            layer = [(scales[li], a) for a in aspect_ratios] + [(float(np.sqrt(scales[li] * scales[li + 1])), 1.0)]
        scale = np.array([s for s, _ in layer])
        root = np.sqrt(np.array([a for _, a in layer]))
        cy, cx = np.meshgrid((np.arange(fh) + 0.5) / fh, (np.arange(fw) + 0.5) / fw, indexing="ij")
        a = np.empty((fh, fw, len(layer), 4))
        a[..., 0], a[..., 1] = cy[..., None], cx[..., None]
        a[..., 2], a[..., 3] = scale / root, scale * root
        out.append(a.reshape(-1, 4))
    return np.concatenate(out).astype(np.float32)


def decode_ssd_boxes(enc: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Faster R-CNN box coder: enc (A, 4) (ty, tx, th, tw) on anchors (A, 4) -> (A, 4) (x0, y0, x1, y1) normalised."""
    ty, tx, th, tw = (enc / np.asarray(SSD_BOX_SCALES, np.float32)).T
    ya, xa, ha, wa = anchors.T
    h, w = np.exp(th) * ha, np.exp(tw) * wa
    yc, xc = ty * ha + ya, tx * wa + xa
    return np.stack([xc - w / 2, yc - h / 2, xc + w / 2, yc + h / 2], axis=1)


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box (4,) with boxes (K, 4), all x0, y0, x1, y1."""
    ix = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    inter = ix * iy
    union = (box[2] - box[0]) * (box[3] - box[1]) + (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float, max_out: int = 100) -> np.ndarray:
    """Greedy hard NMS (as tf.image.non_max_suppression). boxes (K, 4) x0, y0, x1, y1; returns the kept
    indices, best score first."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size and len(keep) < max_out:
        i = order[0]
        keep.append(i)
        order = order[1:][box_iou(boxes[i], boxes[order[1:]]) <= iou]
    return np.asarray(keep, np.int64)


def inside_fraction(boxes: np.ndarray) -> np.ndarray:
    """(K, K): the fraction of box i's area that lies inside box j (0 on the diagonal)."""
    a, b = boxes[:, None], boxes[None, :]
    ix = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    iy = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1e-9)
    frac = ix * iy / area[:, None]
    np.fill_diagonal(frac, 0.0)
    return frac


def tile_windows(w: int, h: int, overlap: float = TILE_OVERLAP) -> list[tuple[float, float, float, float]]:
    """The whole image, then 2x2 overlapping tiles, as (x0, y0, x1, y1) pixels."""
    tw, th = min(w, w / 2 * (1 + overlap)), min(h, h / 2 * (1 + overlap))
    wins = [(0.0, 0.0, float(w), float(h))]
    for y0 in (0.0, h - th):
        for x0 in (0.0, w - tw):
            wins.append((x0, y0, x0 + tw, y0 + th))
    return wins


def detector_kind(session, path, kind: str | None) -> str:
    """The kind of the detector at `path`: `kind`, or the one its metadata records (KIND_METADATA_KEY), or "ssd-raw"
    for the bundled SSDlite; then checked against the model's inputs and outputs. Raises MugError."""
    if kind is not None and kind not in KINDS:
        raise MugError(f"detector kind {kind!r} is unknown; use one of {', '.join(KINDS)}")
    recorded = session.get_modelmeta().custom_metadata_map.get(KIND_METADATA_KEY)
    if recorded is not None and recorded not in KINDS:
        raise MugError(f"{path}: its metadata records the detector kind {recorded!r}, which is unknown; "
                       f"record one of {', '.join(KINDS)}")
    if kind is not None and recorded is not None and kind != recorded:
        raise MugError(f"{path}: the kind given, {kind}, is not the one its metadata records ({recorded}); "
                       "give the recorded kind or none")
    bundled = "ssd-raw" if Path(path).resolve() == SSDLITE_PATH.resolve() else None
    kind = kind or recorded or bundled
    if kind is None:
        raise MugError(f"{path}: which kind of detector this is, is not known; give its kind ({', '.join(KINDS)}; "
                       f"see mugcli/detect.py) or record it in the model's metadata as {KIND_METADATA_KEY}")
    _check_kind(session, path, kind)
    return kind


def _check_kind(session, path, kind: str) -> None:
    """Refuse a model whose inputs and outputs are not those of `kind` (MugError)."""
    inp = session.get_inputs()[0]
    outs = session.get_outputs()
    names = {o.name.split(":")[0] for o in outs}
    shape = list(inp.shape)

    def refuse(expected: str):
        raise MugError(f"{path}: not a {kind} detector (input {shape}, outputs "
                       f"{[(o.name, list(o.shape)) for o in outs]}); a {kind} detector has {expected}")

    if kind == "ssd-raw":
        if not (len(shape) == 4 and shape[3] == 3 and len(outs) == 2 and len(outs[0].shape) == 3
                and outs[0].shape[-1] == 4 and outs[1].shape[-1] == 2):
            refuse("input (N, H, W, 3) and outputs (N, A, 4), (N, A, 2)")
    elif kind == "tfod":
        if not (len(shape) == 4 and shape[3] == 3 and TFOD_OUTPUTS <= names):
            refuse("input (1, H, W, 3) and outputs " + ", ".join(sorted(TFOD_OUTPUTS)))
    else:  # the YOLOX kinds
        if not (len(shape) == 4 and shape[1] == 3 and all(isinstance(v, int) for v in shape[2:4])):
            refuse("input (1, 3, S, S) of a fixed size")
        if kind == "yolox-e2e":
            if not {"dets", "labels"} <= names:
                refuse("outputs dets (1, K, 5) and labels (1, K)")
            return
        out = outs[0].shape
        if len(out) != 3 or (isinstance(out[-1], int) and out[-1] < 6):
            refuse("output (1, A, 5 + classes)")
        cells = yolox_cells(shape[2], shape[3])
        if kind == "yolox" and isinstance(out[1], int) and out[1] != cells:
            refuse(f"one output row per grid cell of strides {YOLOX_STRIDES} ({cells} for {shape[2]}x{shape[3]}, "
                   f"got {out[1]}); one whose boxes are already in input pixels is yolox-decoded")


def yolox_cells(h: int, w: int) -> int:
    """The grid cells of YOLOX's strides 8/16/32 for an h x w input."""
    return sum((h // st) * (w // st) for st in YOLOX_STRIDES)


class Detector:
    """Person boxes from one image, by an ONNX detector on the whole image and (tiles=True) on 2x2 tiles."""

    def __init__(self, model_path: str | Path = SSDLITE_PATH, min_score: float = DETECTOR_MIN_SCORE,
                 max_people: int = DEFAULT_MAX_PEOPLE, tiles: bool = True, nms_iou: float = 0.5,
                 min_box_px: float = 8.0, kind: str | None = None, threads: int = DEFAULT_THREADS):
        if kind is not None and kind not in KINDS:
            raise MugError(f"detector kind {kind!r} is unknown; use one of {', '.join(KINDS)}")
        if not 0.0 <= min_score <= 1.0:
            raise MugError(f"min_score {min_score} must be between 0 and 1")
        if max_people < 0:
            raise MugError(f"max_people {max_people} must be 0 or more")
        hint = REBUILD_SSDLITE if Path(model_path) == SSDLITE_PATH else "check the detector model's path"
        self.session = create_session(model_path, threads, hint)
        self.kind = detector_kind(self.session, model_path, kind)
        self.min_score, self.max_people, self.tiles = min_score, max_people, tiles
        self.nms_iou, self.min_box_px = nms_iou, min_box_px
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        self.batch_dynamic = not isinstance(inp.shape[0], int)
        self.input_uint8 = inp.type == "tensor(uint8)"
        self.input_hw = tuple(inp.shape[1:3]) if self.kind in ("ssd-raw", "tfod") else tuple(inp.shape[2:4])
        if self.kind == "ssd-raw":
            self.input_hw = (SSD_INPUT_PX, SSD_INPUT_PX)
            self.anchors = ssd_anchors(ssd_feature_map_sizes(*self.input_hw))
        log.debug("detector %s kind %s input %s", model_path, self.kind, inp.shape)

    # -- one batch of windows -------------------------------------------------------------------------
    def preprocess(self, image: np.ndarray, windows: list) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Windows (x0, y0, x1, y1) of a BGR image -> the model's input batch and, per window, the 2x3
        affine map from input pixels back to image pixels."""
        batch, back = [], []
        for x0, y0, x1, y1 in windows:
            if self.kind == "ssd-raw":
                oh, ow = self.input_hw
                sx, sy = (x1 - x0) / ow, (y1 - y0) / oh
                m = np.array([[sx, 0, x0], [0, sy, y0]])  # TF1 legacy resize: src = x0 + dst * s, no half pixel
                crop = cv2.warpAffine(image, m, (ow, oh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                      borderMode=cv2.BORDER_REPLICATE)
                batch.append(cv2.cvtColor(crop, cv2.COLOR_BGR2RGB).astype(np.float32) * (2.0 / 255.0) - 1.0)
                back.append(np.array([[x1 - x0, 0, x0], [0, y1 - y0, y0]]))  # from normalised coordinates
            elif self.kind.startswith("yolox"):
                oh, ow = self.input_hw
                r = min(ow / (x1 - x0), oh / (y1 - y0))
                m = np.array([[r, 0, -r * x0], [0, r, -r * y0]])
                crop = cv2.warpAffine(image, m, (ow, oh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                      borderValue=(YOLOX_PAD,) * 3)
                crop[int(np.ceil((y1 - y0) * r)):] = YOLOX_PAD
                crop[:, int(np.ceil((x1 - x0) * r)):] = YOLOX_PAD
                batch.append(crop.transpose(2, 0, 1).astype(np.float32))
                back.append(np.array([[1 / r, 0, x0], [0, 1 / r, y0]]))
            else:  # tfod: uint8 RGB at the window's own size (or the model's fixed size), boxes normalised
                crop = image[int(y0):int(np.ceil(y1)), int(x0):int(np.ceil(x1))]
                back.append(np.array([[crop.shape[1], 0, int(x0)], [0, crop.shape[0], int(y0)]], float))
                if all(isinstance(v, int) for v in self.input_hw):
                    crop = cv2.resize(crop, self.input_hw[::-1], interpolation=cv2.INTER_LINEAR)
                crop = cv2.cvtColor(crop, cv2.COLOR_BGR2RGB)
                batch.append(crop if self.input_uint8 else crop.astype(np.float32))
        return batch, back

    def infer(self, batch: list[np.ndarray]) -> list[list[np.ndarray]]:
        """One model call for the whole batch when the model allows it, else one per window; per window its outputs."""
        same = len({b.shape for b in batch}) == 1
        if self.batch_dynamic and same:
            outs = self.session.run(None, {self.input_name: np.stack(batch)})
            return [[o[i:i + 1] for o in outs] for i in range(len(batch))]
        return [self.session.run(None, {self.input_name: b[None]}) for b in batch]

    def postprocess(self, outputs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """One window's raw outputs -> boxes (K, 4) in the window's input frame and person scores (K,)."""
        if self.kind == "ssd-raw":
            enc, logits = outputs[0][0], outputs[1][0]
            score = 1.0 / (1.0 + np.exp(-logits[:, 1].astype(np.float64)))
            keep = score >= self.min_score
            return decode_ssd_boxes(enc[keep], self.anchors[keep]), score[keep]
        if self.kind.startswith("yolox"):
            return _decode_yolox(outputs, self.kind, [o.name for o in self.session.get_outputs()], self.input_hw,
                                 self.min_score)
        names = [o.name.split(":")[0] for o in self.session.get_outputs()]
        got = dict(zip(names, outputs, strict=True))
        boxes = got["detection_boxes"][0][:, [1, 0, 3, 2]]
        score, cls = got["detection_scores"][0], got["detection_classes"][0]
        keep = (score >= self.min_score) & (np.round(cls) == 1)
        return boxes[keep], score[keep]

    # -- whole image ------------------------------------------------------------------------------------
    def __call__(self, image: np.ndarray) -> Detections:
        """Person boxes of a BGR image, best score first, at most max_people."""
        h, w = image.shape[:2]
        shrink = min(1.0, DETECT_MAX_SIDE / max(h, w))
        small = image if shrink == 1.0 else cv2.resize(image, (round(w * shrink), round(h * shrink)),
                                                       interpolation=cv2.INTER_AREA)
        sh, sw = small.shape[:2]
        windows = tile_windows(sw, sh) if self.tiles else [(0.0, 0.0, float(sw), float(sh))]
        batch, back = self.preprocess(small, windows)
        boxes, scores, cut = [], [], []
        for (x0, y0, x1, y1), m, outs in zip(windows, back, self.infer(batch), strict=True):
            b, s = self.postprocess(outs)
            b = np.stack([b[:, 0] * m[0, 0] + m[0, 2], b[:, 1] * m[1, 1] + m[1, 2],
                          b[:, 2] * m[0, 0] + m[0, 2], b[:, 3] * m[1, 1] + m[1, 2]], axis=1).reshape(-1, 4)
            b = np.clip(b, [x0, y0, x0, y0], [x1, y1, x1, y1])
            e = CUT_EDGE_PX
            c = (((b[:, 0] <= x0 + e) & (x0 > 0)) | ((b[:, 1] <= y0 + e) & (y0 > 0))
                 | ((b[:, 2] >= x1 - e) & (x1 < sw)) | ((b[:, 3] >= y1 - e) & (y1 < sh)))
            boxes.append(b)
            scores.append(s)
            cut.append(c)
        b, s, c = np.concatenate(boxes) / shrink, np.concatenate(scores), np.concatenate(cut)
        ok = ((b[:, 2] - b[:, 0]) >= self.min_box_px) & ((b[:, 3] - b[:, 1]) >= self.min_box_px)
        b, s, c = b[ok], s[ok], c[ok]
        keep = nms(b, s, self.nms_iou)
        b, s, c = b[keep], s[keep], c[keep]
        if c.any():
            drop = c & (inside_fraction(b).max(axis=1) >= CUT_INSIDE)
            b, s = b[~drop], s[~drop]
        b, s = b[: self.max_people], s[: self.max_people]
        return Detections(b.astype(np.float32).reshape(-1, 4), s.astype(np.float32))


def _decode_yolox(outputs: list[np.ndarray], kind: str, names: list[str], input_hw: tuple[int, int],
                  min_score: float):
    """YOLOX outputs of one window -> person boxes (x0, y0, x1, y1) in input pixels and scores."""
    if kind == "yolox-e2e":
        dets, labels = outputs[names.index("dets")][0], outputs[names.index("labels")][0]
        keep = (dets[:, 4] >= min_score) & (np.round(labels) == 0)
        return dets[keep, :4].astype(np.float64), dets[keep, 4].astype(np.float64)
    pred = outputs[0][0].astype(np.float64)
    if pred.ndim != 2 or pred.shape[1] < 6:
        raise MugError(f"the {kind} detector's output has shape {outputs[0].shape}; expected (1, A, 5 + classes)")
    xy, wh = pred[:, :2], pred[:, 2:4]
    if kind == "yolox":  # raw offsets in grid cells
        oh, ow = input_hw
        if len(pred) != yolox_cells(oh, ow):
            raise MugError(f"the yolox detector gave {len(pred)} rows, not one per grid cell of strides "
                           f"{YOLOX_STRIDES} ({yolox_cells(oh, ow)}); one whose boxes are in input pixels is "
                           "yolox-decoded")
        grids, strides = [], []
        for st in YOLOX_STRIDES:
            gy, gx = np.meshgrid(np.arange(oh // st), np.arange(ow // st), indexing="ij")
            grids.append(np.stack([gx, gy], axis=-1).reshape(-1, 2))
            strides.append(np.full((gx.size, 1), st))
        grid, stride = np.concatenate(grids), np.concatenate(strides)
        xy, wh = (xy + grid) * stride, np.exp(wh) * stride
    score = pred[:, 4] * pred[:, 5]
    keep = score >= min_score
    xy, wh = xy[keep], wh[keep]
    return np.concatenate([xy - wh / 2, xy + wh / 2], axis=1), score[keep]
