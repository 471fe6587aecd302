"""Bottom-up 2D pose, the default 2D stage: MoveNet MultiPose on the whole image -> Keypoints2D.

Images are (H, W, 3) uint8 BGR; Keypoints2D in JOINT_NAMES order, image pixels (poses.py). No person detector:
the model finds the people and their joints in one call (or one per window across a wide photo).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .constants import MULTIPOSE_MIN_SCORE
from .decoders import remove_duplicates
from .errors import MugError
from .joints import coco17_to_19
from .keypoints import Detections, Keypoints2D
from .models import MOVENET_MULTIPOSE
from .runtime import DEFAULT_THREADS, create_session

MULTIPOSE_PATH = MOVENET_MULTIPOSE
REBUILD_MOVENET = "rebuild it with tools/convert_movenet.py (see tools/README.md)"
MULTIPOSE_SIDE = 256  # MoveNet MultiPose input: the image's long side, px (the model's recommended size)
MULTIPOSE_STRIDE = 32  # both input sides must be multiples of this
MULTIPOSE_ROW = 56  # per person: 17 x (y, x, score), ymin, xmin, ymax, xmax, person score
ROW_BOX_XYXY = [52, 51, 54, 53]  # xmin, ymin, xmax, ymax within a row (the model writes y before x)
ROW_SCORE = 55
MULTIPOSE_MAX = 6  # people the model returns at most
MULTIPOSE_WIDE = 1.5  # images wider than this x their height go through square windows (multipose_windows)
MULTIPOSE_OVERLAP = 0.25
MULTIPOSE_MAX_WINDOWS = 16
MULTIPOSE_ONE_CALL = 2.0  # images up to this x as wide as tall: first one call at the windows' scale (run)
REFINE_GROW = 1.4  # refinement crop: a square this many times the person's box's long side, about its centre
REFINE_MAX_SIDE = 0.7  # refine only people whose crop would be smaller than this x the image's long side
REFINE_MAX_PEOPLE = 8  # at most this many crops an image (the smallest people first)
REFINE_MATCH_IOU = 0.3


class MultiPoseEstimator:
    """Bottom-up 2D pose, the default stage (`mug infer --stage bottom-up`): the whole image through Google's
    MoveNet MultiPose Lightning (mugcli/models/movenet_multipose.onnx, tools/convert_movenet.py) in one call, no person
    detector.

    The image (or each window of a landscape image wider than 3:2, see multipose_windows) is scaled so that its
    long side is MULTIPOSE_SIDE px and padded (black, right and bottom) to multiples of MULTIPOSE_STRIDE; the
    model gives up to MULTIPOSE_MAX people, each 17 COCO keypoints (y, x, score) and a box (ymin, xmin, ymax,
    xmax) normalised to that padded input, and a person score. People below min_pose_score are dropped. One
    call sees no more than 6 people and, at 256 px, few people smaller than about a tenth of the image."""

    def __init__(self, model_path: str | Path = MULTIPOSE_PATH, min_pose_score: float = MULTIPOSE_MIN_SCORE,
                 side: int = MULTIPOSE_SIDE, threads: int = DEFAULT_THREADS, refine: bool = False, tiles: int = 0,
                 batch_windows: bool = False):
        hint = REBUILD_MOVENET if Path(model_path) == MULTIPOSE_PATH else "check the model path"
        self.session = create_session(model_path, threads, hint)
        inp, out = self.session.get_inputs()[0], self.session.get_outputs()[0]
        if len(inp.shape) != 4 or inp.shape[3] != 3 or inp.type != "tensor(int32)" or len(out.shape) != 3 \
                or out.shape[2] != MULTIPOSE_ROW:
            raise MugError(f"{model_path}: not MoveNet MultiPose from tools/convert_movenet.py (input {inp.shape} "
                           f"{inp.type}, output {out.shape}); {REBUILD_MOVENET}")
        if side % MULTIPOSE_STRIDE or side <= 0:
            raise MugError(f"MultiPose input side {side} must be a positive multiple of {MULTIPOSE_STRIDE}")
        self.input_name, self.side, self.min_pose_score = inp.name, side, min_pose_score
        # batch_windows and a free batch dimension: windows of one size read in one call (infer). Off by default: on
        # 2 cores a batch was no faster than its calls one at a time (within 5 %, either way) and 10 % slower on one
        # thread (docs/2d-stage.md)
        self.batches = batch_windows and inp.shape[0] != 1
        self.refine = refine  # a second call on a crop about each person found (refine_people)
        self.tiles = tiles  # also an n x n grid of overlapping tiles (0: none)
        self.one_call = MULTIPOSE_ONE_CALL  # run: the widest image read in one call first (0: windows only)

    def preprocess(self, image: np.ndarray, short: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """BGR image -> (1, H, W, 3) int32 RGB input and the (x, y) factors from normalised input to image px. The
        long side scaled to self.side (short: the short side, as each square window of a wide image is)."""
        h, w = image.shape[:2]
        s = self.side / (min(h, w) if short else max(h, w))
        nw, nh = max(1, round(w * s)), max(1, round(h * s))
        small = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        pw, ph = (-(-v // MULTIPOSE_STRIDE) * MULTIPOSE_STRIDE for v in (nw, nh))
        canvas = np.zeros((ph, pw, 3), np.int32)
        canvas[:nh, :nw] = small[..., ::-1]
        return canvas[None], np.array([pw * w / nw, ph * h / nh])

    def postprocess(self, out: np.ndarray, to_px: np.ndarray, image_wh: tuple[int, int]) -> Keypoints2D:
        rows = out.reshape(-1, MULTIPOSE_ROW).astype(np.float64)
        rows = rows[rows[:, ROW_SCORE] >= self.min_pose_score]
        rows = rows[np.argsort(-rows[:, ROW_SCORE], kind="stable")]
        kp = rows[:, :51].reshape(-1, 17, 3)
        xy = kp[..., [1, 0]] * to_px
        box = np.clip(rows[:, ROW_BOX_XYXY] * np.tile(to_px, 2), 0.0, np.tile(np.asarray(image_wh, float), 2))
        xy19, s19 = coco17_to_19(xy, np.clip(kp[..., 2], 0.0, 1.0))
        return Keypoints2D(xy19.astype(np.float32), s19.astype(np.float32), rows[:, ROW_SCORE].astype(np.float32),
                           box.astype(np.float32))

    def infer(self, inputs: list[np.ndarray]) -> list[np.ndarray]:
        """Model outputs (1, 6, 56) for (1, H, W, 3) inputs: those of one size in one batched call when the model
        batches (tools/convert_movenet.py batch_decoder; the same rows as calls one at a time), else one call each."""
        if not self.batches:
            return [self.session.run(None, {self.input_name: x})[0] for x in inputs]
        outs: list[np.ndarray | None] = [None] * len(inputs)
        for shape in dict.fromkeys(x.shape for x in inputs):
            idx = [i for i, x in enumerate(inputs) if x.shape == shape]
            rows = self.session.run(None, {self.input_name: np.concatenate([inputs[i] for i in idx])})[0]
            for k, i in enumerate(idx):
                outs[i] = rows[k:k + 1]
        return outs

    def read_windows(self, image: np.ndarray, windows: list[tuple[int, int, int, int]]) -> list[Keypoints2D]:
        """The people of each window of a BGR image (x0, y0, width, height px; parts outside the image black), in
        image pixels; the windows of one size go through one model call."""
        h, w = image.shape[:2]
        inputs, scales = [], []
        for x0, y0, ww, wh in windows:
            ax, ay, bx, by = max(x0, 0), max(y0, 0), min(x0 + ww, w), min(y0 + wh, h)
            if (ax, ay, bx, by) == (x0, y0, x0 + ww, y0 + wh):
                crop = image[ay:by, ax:bx]  # inside the image (the whole image, most often): a view, OpenCV reads it
            else:
                crop = np.zeros((wh, ww, 3), np.uint8)
                crop[ay - y0:by - y0, ax - x0:bx - x0] = image[ay:by, ax:bx]
            x, to_px = self.preprocess(crop)
            inputs.append(x)
            scales.append(to_px)
        found = []
        for out, to_px, (x0, y0, ww, wh) in zip(self.infer(inputs), scales, windows):
            kp = self.postprocess(out, to_px, (ww, wh))
            off = np.array([x0, y0], np.float32)
            box = np.clip(kp.box_xyxy + np.tile(off, 2), 0, np.array([w, h, w, h], np.float32))
            found.append(Keypoints2D(kp.xy + off, kp.score, kp.person_score, box))
        return found

    def call(self, image: np.ndarray, x0: int, y0: int, ww: int, wh: int) -> Keypoints2D:
        """The people of one window of a BGR image (x0, y0, width, height px; parts outside the image black),
        in image pixels."""
        return self.read_windows(image, [(x0, y0, ww, wh)])[0]

    def refine_people(self, image: np.ndarray, people: Keypoints2D) -> Keypoints2D:
        """Each person small enough (REFINE_MAX_SIDE) read again from a square crop about its box (REFINE_GROW),
        at the model's full input size: the crop's person that overlaps the box best (IoU >= REFINE_MATCH_IOU)
        replaces it when surer (mean joint score); the crop's other people (cut by the crop) are not used."""
        h, w = image.shape[:2]
        box = people.box_xyxy.astype(np.float64)
        side = REFINE_GROW * np.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1])
        todo = [int(i) for i in np.argsort(side) if side[i] < REFINE_MAX_SIDE * max(w, h)][:REFINE_MAX_PEOPLE]
        xy, score, person, boxes = (list(getattr(people, f)) for f in ("xy", "score", "person_score", "box_xyxy"))
        crops = []
        for i in todo:
            c = (box[i, :2] + box[i, 2:]) / 2
            s = int(np.ceil(side[i]))
            crops.append((int(round(c[0] - s / 2)), int(round(c[1] - s / 2)), s, s))
        for i, kp in zip(todo, self.read_windows(image, crops)):  # square crops: one call for all
            if not kp.num_people:
                continue
            iou = _iou(kp.box_xyxy.astype(np.float64), box[i])
            k = int(np.argmax(iou))
            if iou[k] >= REFINE_MATCH_IOU and kp.score[k].mean() > people.score[i].mean():
                xy[i], score[i], boxes[i] = kp.xy[k], kp.score[k], kp.box_xyxy[k]
                person[i] = max(person[i], kp.person_score[k])
        return Keypoints2D(np.array(xy, np.float32).reshape(-1, 19, 2), np.array(score, np.float32).reshape(-1, 19),
                           np.array(person, np.float32), np.array(boxes, np.float32).reshape(-1, 4))

    def run(self, image: np.ndarray) -> tuple[Keypoints2D, bool]:
        """The people of a BGR image, and whether one model call returned MULTIPOSE_MAX of them (its limit:
        there may be more)."""
        h, w = image.shape[:2]
        windows = multipose_windows(w, h)
        if len(windows) > 1 and w <= self.one_call * h and self.tiles <= 1:
            # one call on the whole image at the windows' scale (its short side at self.side: people as large as
            # in a window), for one call's cost instead of 2-3 (12 -> 19 ms for 3 windows of a 16:9 photo); only
            # a call that returns its MULTIPOSE_MAX people (there may be more) is read again through the windows
            x, to_px = self.preprocess(image, short=True)
            people = self.postprocess(self.session.run(None, {self.input_name: x})[0], to_px, (w, h))
            if people.num_people < MULTIPOSE_MAX:
                if self.refine and people.num_people:
                    people = self.refine_people(image, people)
                return people, False
        if self.tiles > 1:
            windows = windows + tile_windows(w, h, self.tiles)
        parts = self.read_windows(image, windows)  # the windows lie inside the image: views, no black parts
        full = any(kp.num_people >= MULTIPOSE_MAX for kp in parts)
        people = parts[0] if len(parts) == 1 else merge(parts)
        if len(parts) > 1:
            # A person in two overlapping windows comes out twice, whole or cut by a window's edge: of duplicates the
            # larger box is kept, as for the top-down stage's.
            keep = remove_duplicates(people.xy.astype(np.float64), people.box_xyxy.astype(np.float64))
            keep = keep[np.argsort(-people.person_score[keep], kind="stable")]
            people = Keypoints2D(people.xy[keep], people.score[keep], people.person_score[keep],
                                 people.box_xyxy[keep])
        if self.refine and people.num_people:  # two people refined onto one: stage2d.one_per_person merges them
            people = self.refine_people(image, people)
        return people, full

    def __call__(self, image: np.ndarray, detections: Detections | None = None) -> Keypoints2D:
        """Keypoints2D of the people in a BGR image (detections are not used: the model finds the people)."""
        return self.run(image)[0]


def merge(parts: list[Keypoints2D]) -> Keypoints2D:
    return Keypoints2D(*(np.concatenate([getattr(p, f) for p in parts])
                         for f in ("xy", "score", "person_score", "box_xyxy")))


def _iou(boxes: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) IoU of boxes (N, 4) xyxy with one box b (4,)."""
    lo, hi = np.maximum(boxes[:, :2], b[:2]), np.minimum(boxes[:, 2:], b[2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1) + np.prod(b[2:] - b[:2])
    return inter / np.maximum(area - inter, 1e-9)


def tile_windows(w: int, h: int, n: int) -> list[tuple[int, int, int, int]]:
    """An n x n grid of windows over a w x h image, each 1 / n of a side plus MULTIPOSE_OVERLAP of it."""
    tw, th = int(np.ceil(w / n * (1 + MULTIPOSE_OVERLAP))), int(np.ceil(h / n * (1 + MULTIPOSE_OVERLAP)))
    xs = np.round(np.linspace(0, w - tw, n)).astype(int)
    ys = np.round(np.linspace(0, h - th, n)).astype(int)
    return [(int(x), int(y), tw, th) for y in ys for x in xs]


def multipose_windows(w: int, h: int) -> list[tuple[int, int, int, int]]:
    """MultiPose's windows (x0, y0, width, height px) of a w x h image: the whole image unless it is more than
    MULTIPOSE_WIDE times as wide as it is tall; then h x h squares side by side, overlapping by at least
    MULTIPOSE_OVERLAP (at 256 px the whole of a 16:9 photo would make its people a third smaller), at most
    MULTIPOSE_MAX_WINDOWS of them (wider ones for a panorama). Tall images stay whole: windows one above the
    other would cut every standing person in two."""
    if w <= MULTIPOSE_WIDE * h:
        return [(0, 0, w, h)]
    step = 1.0 - MULTIPOSE_OVERLAP
    n = int(np.ceil((w - h) / (step * h))) + 1
    side = h
    if n > MULTIPOSE_MAX_WINDOWS:
        n = MULTIPOSE_MAX_WINDOWS
        side = int(np.ceil(w / (1 + (n - 1) * step)))
    return [(int(x0), 0, side, h) for x0 in np.round(np.linspace(0, w - side, n)).astype(int)]
