"""Top-down 2D pose: image + Detections -> Keypoints2D (19 joints in JOINT_NAMES order, image pixels).

The second half of the top-down stage (`mug infer --stage top-down`, stage2d.Stage2D); the bottom-up stage is
multipose.py. Image frame as in poses.py; images are (H, W, 3) uint8 BGR. Crop geometry and decoders live in
decoders.py.

PoseEstimator runs MediaPipe's BlazePose landmark model (mugcli/models/pose_landmark_full.onnx, converted by
tools/convert_blazepose.py): an upright square crop 1.5x the person box (1.25x cuts sitting and crouching
people), then a second crop aligned with the first pass' hips and shoulders (MediaPipe's PoseLandmarksToRoi);
the pass whose COCO joints have the higher mean confidence is kept. All crops of one pass go through one
model call. A box that is not clearly upright (wider than tall, LYING_ASPECT: lying, reclining, sitting on
the floor) first goes through MediaPipe's pose detector (mugcli/models/pose_detection.onnx, RotationFinder): when it
sees the body turned by more than ROTATED_DEG, the first crop is its rotated ROI, as MediaPipe's own pipeline
does; the landmark model reads a person lying sideways in an upright crop badly (S5_SittingDown of Human3.6M,
reclined on the floor: 55-72 px mean joint error upright, 16-17 px in a crop turned 90°) and its confidences
do not tell (0.94 for a crop turned the wrong way, 97 px off).
The 33 BlazePose landmarks become COCO-17 + pelvis + neck; a joint's confidence is
visibility x presence.
TopDownEstimator runs a user's own COCO-17 top-down model (heatmaps with DARK decoding, or SimCC).
Both drop people whose pose score is low and people found twice (see remove_duplicates); a person's box
is the detection joined with the extent of its joints (see person_boxes).
"""
from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from .decoders import (
    box_affine,
    decode_heatmaps,
    decode_simcc,
    normalize_nchw,
    remove_duplicates,
    square_affine,
    to_image_px,
    warp_crops,
)
from .errors import MugError
from .joints import coco17_to_19
from .keypoints import Detections, Keypoints2D
from .models import BLAZEPOSE_DETECTOR, BLAZEPOSE_LANDMARK
from .runtime import DEFAULT_THREADS, create_session

log = logging.getLogger(__name__)

LANDMARK_PATH = BLAZEPOSE_LANDMARK
REBUILD_BLAZEPOSE = "rebuild it with tools/convert_blazepose.py (see tools/README.md)"

BLAZE_INPUT_PX = 256  # landmark model input: 256 x 256 RGB in [0, 1]
BLAZE_LANDMARKS = 39  # 33 body landmarks + 6 auxiliary (33: hips centre, 34: the ROI scale point)
BLAZE_TO_COCO17 = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
BOX_SCALE = 1.5  # first-pass crop side / long side of the person box
ROI_SCALE = 1.25  # second pass: MediaPipe PoseLandmarksToRoi scale of the aligned ROI
HEATMAP_KERNEL = 7  # MediaPipe RefineLandmarksFromHeatmap window (cells of the 64 x 64 heatmap)
HEATMAP_MIN_CONF = 0.5
PRE_DUPLICATE_FRACTION = 0.6  # stricter test between the passes: only clear duplicates skip the second pass
BOX_PAD = 0.1  # person box: the joints' extent grown by 10 % of its size on each side, joined with the detection
POSE_DETECTOR_PATH = BLAZEPOSE_DETECTOR
POSE_DETECTOR_PX = 224  # its input: 224 x 224 RGB in [-1, 1]; 2254 anchors
POSE_DETECTOR_MIN_SCORE = 0.5
LYING_ASPECT = 1.0  # boxes wider than tall go through the pose detector for their rotation
ROTATED_DEG = 45.0  # a detected rotation at least this far from upright replaces the upright first crop


def pose_detector_anchors(px: int = POSE_DETECTOR_PX) -> np.ndarray:
    """MediaPipe SsdAnchorsCalculator of the pose detector (strides 8, 16, 32, 32, 32; two anchors a cell,
    fixed size): (2254, 2) anchor centres in [0, 1]."""
    out = []
    for stride, per_cell in ((8, 2), (16, 2), (32, 6)):  # the three stride-32 layers share one grid
        n = int(np.ceil(px / stride))
        yy, xx = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        out.append(np.repeat(np.stack([xx.ravel(), yy.ravel()], 1), per_cell, axis=0))
    return np.concatenate(out).astype(np.float32)


class RotationFinder:
    """The person's MediaPipe ROI (cx, cy, side, rotation) in a square crop, from the BlazePose pose detector's
    hips-centre and scale keypoints (the strongest detection nearest the crop centre), or None."""

    def __init__(self, model_path: str | Path = POSE_DETECTOR_PATH, threads: int = DEFAULT_THREADS):
        self.session = create_session(model_path, threads, REBUILD_BLAZEPOSE)
        self.input_name = self.session.get_inputs()[0].name
        self.anchors = pose_detector_anchors()

    def __call__(self, image: np.ndarray, roi: tuple[float, float, float, float]):
        px = POSE_DETECTOR_PX
        m = square_affine(roi[0], roi[1], roi[2], 0.0, px)
        crop = warp_crops(image, [m], (px, px))[0]
        x = (crop[..., ::-1].astype(np.float32) * (2.0 / 255.0) - 1.0)[None]
        raw, logits = self.session.run(None, {self.input_name: x})
        score = _sigmoid(np.clip(logits[0, :, 0].astype(np.float64), -100, 100))
        ok = np.flatnonzero(score >= POSE_DETECTOR_MIN_SCORE)
        if not len(ok):
            return None
        centre = raw[0, ok, :2] / px + self.anchors[ok]
        best = ok[np.argmax(score[ok] - np.linalg.norm(centre - 0.5, axis=1))]
        kp = (raw[0, best, 4:8].reshape(2, 2) / px + self.anchors[best]) * px  # hips centre, scale point
        hips, scale = to_image_px(kp[None], m[None])[0]
        return aligned_roi(hips, scale)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


def person_boxes(det_xyxy: np.ndarray, points_xy: np.ndarray, image_wh: tuple[int, int]) -> np.ndarray:
    """(N, 4) person boxes: the detection box joined with the extent of the person's points (N, P, 2),
    grown by BOX_PAD, clipped to the image. A part-body detection (upper body only) so becomes a
    whole-body box once the pose model has seen the rest."""
    lo, hi = points_xy.min(axis=1), points_xy.max(axis=1)
    pad = BOX_PAD * (hi - lo)
    box = np.concatenate([np.minimum(lo - pad, det_xyxy[:, :2]), np.maximum(hi + pad, det_xyxy[:, 2:])], axis=1)
    return np.clip(box, 0.0, np.tile(np.asarray(image_wh, float), 2))


def refine_from_heatmap(xy_norm: np.ndarray, heat: np.ndarray) -> np.ndarray:
    """MediaPipe RefineLandmarksFromHeatmap: each landmark (normalised crop coordinates) moves to the
    confidence-weighted mean cell of a 7x7 heatmap window around it, when the window's best sigmoid
    confidence is >= 0.5. xy_norm (N, L, 2); heat (N, h, w, L) logits. Returns (N, L, 2)."""
    n, h, w, nl = heat.shape
    r = HEATMAP_KERNEL // 2
    col = np.floor(xy_norm[..., 0] * w).astype(np.int64)  # (N, L)
    row = np.floor(xy_norm[..., 1] * h).astype(np.int64)
    off = np.arange(-r, r + 1)
    rows = row[..., None, None] + off[None, None, :, None]  # (N, L, k, 1)
    cols = col[..., None, None] + off[None, None, None, :]  # (N, L, 1, k)
    valid = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    ni = np.arange(n)[:, None, None, None]
    li = np.arange(nl)[None, :, None, None]
    conf = _sigmoid(heat[ni, np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1), li]) * valid
    total = conf.sum(axis=(2, 3))
    refine = inside & (conf.max(axis=(2, 3)) >= HEATMAP_MIN_CONF) & (total > 0)
    safe = np.where(total > 0, total, 1.0)
    mx = (conf * cols).sum(axis=(2, 3)) / safe / w
    my = (conf * rows).sum(axis=(2, 3)) / safe / h
    out = xy_norm.copy()
    out[..., 0] = np.where(refine, mx, xy_norm[..., 0])
    out[..., 1] = np.where(refine, my, xy_norm[..., 1])
    return out


def aligned_roi(hips_xy: np.ndarray, scale_xy: np.ndarray) -> tuple[float, float, float, float]:
    """MediaPipe PoseLandmarksToRoi from the hips centre and the scale point (image pixels):
    (cx, cy, side px, rotation rad) with the hips-to-scale-point direction turned to point up."""
    dx, dy = float(scale_xy[0] - hips_xy[0]), float(scale_xy[1] - hips_xy[1])
    rot = np.pi / 2 - np.arctan2(-dy, dx)
    rot = rot - 2 * np.pi * np.floor((rot + np.pi) / (2 * np.pi))
    return float(hips_xy[0]), float(hips_xy[1]), 2.0 * np.hypot(dx, dy) * ROI_SCALE, float(rot)


class PoseEstimator:
    """BlazePose landmarks for every person box of an image."""

    def __init__(self, model_path: str | Path = LANDMARK_PATH, min_pose_score: float = 0.7,
                 second_pass: bool = True, heatmap_refine: bool = True, threads: int = DEFAULT_THREADS,
                 rotation: bool = True):
        hint = REBUILD_BLAZEPOSE if Path(model_path) == LANDMARK_PATH else "check the --pose-model path"
        self.session = create_session(model_path, threads, hint)
        self.rotation = RotationFinder(threads=threads) if rotation else None
        inp = self.session.get_inputs()[0]
        names = {o.name for o in self.session.get_outputs()}
        if list(inp.shape[1:]) != [BLAZE_INPUT_PX, BLAZE_INPUT_PX, 3] or not {"landmarks", "pose_flag"} <= names:
            raise MugError(f"{model_path}: not a BlazePose landmark model from tools/convert_blazepose.py "
                           f"(input {inp.shape}, outputs {sorted(names)}); {REBUILD_BLAZEPOSE}")
        self.input_name = inp.name
        self.batch_dynamic = not isinstance(inp.shape[0], int)
        self.outputs = ["landmarks", "pose_flag"] + (["heatmap"] if heatmap_refine and "heatmap" in names else [])
        self.min_pose_score, self.second_pass = min_pose_score, second_pass

    def preprocess(self, image: np.ndarray, rois: list[tuple[float, float, float, float]]):
        """Square ROIs (cx, cy, side, rotation) of a BGR image -> (N, 256, 256, 3) float32 RGB [0, 1] and affines."""
        affines = [square_affine(cx, cy, size, rot, BLAZE_INPUT_PX) for cx, cy, size, rot in rois]
        crops = warp_crops(image, affines, (BLAZE_INPUT_PX, BLAZE_INPUT_PX), border=cv2.BORDER_REPLICATE)
        return crops[..., ::-1].astype(np.float32) * (1.0 / 255.0), np.asarray(affines)

    def infer(self, batch: np.ndarray) -> list[np.ndarray]:
        if self.batch_dynamic or len(batch) == 1:
            return self.session.run(self.outputs, {self.input_name: batch})
        parts = [self.session.run(self.outputs, {self.input_name: b[None]}) for b in batch]
        return [np.concatenate(p) for p in zip(*parts, strict=True)]

    def postprocess(self, outputs: list[np.ndarray], affines: np.ndarray):
        """-> landmarks (N, 39, 2) image px, visibility x presence (N, 39), pose score (N,)."""
        lm = outputs[0].reshape(len(affines), BLAZE_LANDMARKS, 5)
        xy = lm[..., :2].astype(np.float64) / BLAZE_INPUT_PX
        if len(outputs) > 2:
            xy = refine_from_heatmap(xy, outputs[2])
        xy_img = to_image_px(xy * BLAZE_INPUT_PX, affines)
        conf = _sigmoid(lm[..., 3]) * _sigmoid(lm[..., 4])
        return xy_img, conf, outputs[1].reshape(-1).astype(np.float64)

    def run_rois(self, image: np.ndarray, rois: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        batch, affines = self.preprocess(image, rois)
        return self.postprocess(self.infer(batch), affines)

    def __call__(self, image: np.ndarray, detections: Detections) -> Keypoints2D:
        boxes = detections.box_xyxy.astype(np.float64)
        if len(boxes) == 0:
            return Keypoints2D.empty()
        rois = [(0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]), BOX_SCALE * max(b[2] - b[0], b[3] - b[1]), 0.0)
                for b in boxes]
        if self.rotation is not None:
            for i, b in enumerate(boxes):
                if b[2] - b[0] > LYING_ASPECT * (b[3] - b[1]):
                    turned = self.rotation(image, rois[i])
                    if turned is not None and abs(np.degrees(turned[3])) >= ROTATED_DEG:
                        rois[i] = turned
        xy, conf, flag = self.run_rois(image, rois)
        # Clear duplicates after the first pass need no second one (saves crops when boxes overlap).
        first = remove_duplicates(xy[:, BLAZE_TO_COCO17], person_boxes(boxes, xy[:, :33], image.shape[1::-1]),
                                  PRE_DUPLICATE_FRACTION)
        first.sort()
        boxes, xy, conf, flag = boxes[first], xy[first], conf[first], flag[first]
        if self.second_pass:
            rois2 = [aligned_roi(p[33], p[34]) for p in xy]
            ok = np.array([r[2] >= 8.0 for r in rois2])
            if ok.any():
                idx = np.flatnonzero(ok)
                xy2, conf2, flag2 = self.run_rois(image, [rois2[i] for i in idx])
                # The pose flag saturates near 1 for both passes; the joints' confidences tell them apart.
                # A pass that loses the person (flag below the minimum) never replaces one that keeps it.
                f1, ok1, ok2 = flag[idx], flag[idx] >= self.min_pose_score, flag2 >= self.min_pose_score
                surer = conf2[:, BLAZE_TO_COCO17].mean(axis=1) >= conf[idx][:, BLAZE_TO_COCO17].mean(axis=1)
                better = (surer & ok2) | (~ok1 & (flag2 > f1))
                take = idx[better]
                xy[take], conf[take], flag[take] = xy2[better], conf2[better], flag2[better]
        coco_xy = xy[:, BLAZE_TO_COCO17]
        coco_conf = conf[:, BLAZE_TO_COCO17]
        boxes = person_boxes(boxes, xy[:, :33], (image.shape[1], image.shape[0]))
        good = np.flatnonzero(flag >= self.min_pose_score)
        keep = good[remove_duplicates(coco_xy[good], boxes[good])]
        xy19, s19 = coco17_to_19(coco_xy[keep], coco_conf[keep])
        return Keypoints2D(xy19, s19, flag[keep].astype(np.float32), boxes[keep].astype(np.float32))


class TopDownEstimator:
    """A user's COCO-17 top-down ONNX model: input (N or 1, 3, H, W) float (RGB, ImageNet mean/std, as mmpose
    and rtmlib export), output heatmaps (N, 17, h, w) (decoded with DARK) or SimCC x (N, 17, W*r) and
    y (N, 17, H*r). The crop is the box grown 1.25x and widened to the input aspect (box_affine)."""

    def __init__(self, model_path: str | Path, min_pose_score: float = 0.3, dark: bool = True,
                 threads: int = DEFAULT_THREADS):
        self.session = create_session(model_path, threads, "check the --pose-model path")
        inp = self.session.get_inputs()[0]
        outs = self.session.get_outputs()
        if len(inp.shape) != 4 or inp.shape[1] != 3 or not all(isinstance(s, int) for s in inp.shape[2:]):
            raise MugError(f"{model_path}: a top-down pose model needs input (N, 3, H, W) of fixed H, W, "
                           f"got {inp.shape}")
        if len(outs) == 1 and len(outs[0].shape) == 4:
            self.kind = "heatmap"
        elif len(outs) == 2 and all(len(o.shape) == 3 for o in outs):
            self.kind = "simcc"
        else:
            raise MugError(f"{model_path}: outputs {[o.shape for o in outs]} are neither heatmaps (N, 17, h, w) "
                           "nor SimCC (N, 17, W*r), (N, 17, H*r)")
        joints = outs[0].shape[1]
        if isinstance(joints, int) and joints != 17:
            raise MugError(f"{model_path}: model gives {joints} keypoints; only COCO-17 models are supported")
        self.input_name = inp.name
        self.input_hw = (inp.shape[2], inp.shape[3])
        self.batch_dynamic = not isinstance(inp.shape[0], int)
        self.min_pose_score, self.dark = min_pose_score, dark

    def preprocess(self, image: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.input_hw
        affines = np.asarray([box_affine(b, (w, h)) for b in boxes])
        return normalize_nchw(warp_crops(image, list(affines), (w, h))), affines

    def infer(self, batch: np.ndarray) -> list[np.ndarray]:
        if self.batch_dynamic or len(batch) == 1:
            return self.session.run(None, {self.input_name: batch})
        parts = [self.session.run(None, {self.input_name: b[None]}) for b in batch]
        return [np.concatenate(p) for p in zip(*parts, strict=True)]

    def postprocess(self, outputs: list[np.ndarray], affines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """-> COCO-17 keypoints (N, 17, 2) image px and scores (N, 17) in 0..1."""
        if self.kind == "heatmap":
            xy, score = decode_heatmaps(outputs[0], self.input_hw, dark=self.dark)
        else:
            xy, score = decode_simcc(outputs[0], outputs[1], self.input_hw)
        return to_image_px(xy, affines), np.clip(score, 0.0, 1.0)

    def __call__(self, image: np.ndarray, detections: Detections) -> Keypoints2D:
        boxes = detections.box_xyxy.astype(np.float64)
        if len(boxes) == 0:
            return Keypoints2D.empty()
        batch, affines = self.preprocess(image, boxes)
        xy, score = self.postprocess(self.infer(batch), affines)
        person = score.mean(axis=1)
        boxes = person_boxes(boxes, xy, (image.shape[1], image.shape[0]))
        good = np.flatnonzero(person >= self.min_pose_score)
        keep = good[remove_duplicates(xy[good], boxes[good])]
        xy19, s19 = coco17_to_19(xy[keep], score[keep])
        return Keypoints2D(xy19, s19, person[keep].astype(np.float32), boxes[keep].astype(np.float32))


def load_pose_estimator(model_path: str | Path | None = None, second_pass: bool = True,
                        threads: int = DEFAULT_THREADS) -> PoseEstimator | TopDownEstimator:
    """The bundled BlazePose PoseEstimator, or for a user's model file the estimator its outputs call for
    (a BlazePose model from tools/convert_blazepose.py, else a heatmap or SimCC top-down model)."""
    if model_path is None or Path(model_path) == LANDMARK_PATH:
        return PoseEstimator(second_pass=second_pass, threads=threads)
    sess = create_session(model_path, threads, "check the --pose-model path")
    if {"landmarks", "pose_flag"} <= {o.name for o in sess.get_outputs()}:
        return PoseEstimator(model_path, second_pass=second_pass, threads=threads)
    return TopDownEstimator(model_path, threads=threads)
