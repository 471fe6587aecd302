"""Crops and output decoders for top-down 2D pose models (pure functions on arrays).

Frames: "image" pixels as in poses.py; "input" pixels of the model's H x W crop (origin top-left, x right,
y down). A 2x3 affine `m` maps image to input pixels: [u, v] = m[:, :2] @ [x, y] + m[:, 2].

Heatmap outputs (HRNet, SimpleBaseline, ViTPose style): (N, K, h, w); cell (row i, column j) stands for
input pixel (j * W / w, i * H / h), as in mmpose's MSRAHeatmap codec. SimCC outputs (RTMPose style):
x (N, K, W * r) and y (N, K, H * r) 1D scores per joint, bin b standing for input pixel b / r.
"""
from __future__ import annotations

import cv2
import numpy as np

from .joints import JOINT_INDEX, LIMB_NAMES

BOX_PADDING = 1.25  # mmpose/rtmlib top-down crop: the box grown by 25 %, then widened to the input aspect
IMAGENET_MEAN_RGB = (123.675, 116.28, 103.53)
IMAGENET_STD_RGB = (58.395, 57.12, 57.375)


def box_affine(box_xyxy: np.ndarray, input_wh: tuple[int, int], padding: float = BOX_PADDING) -> np.ndarray:
    """2x3 affine from image to input pixels for an upright crop around a box (mmpose `get_warp_matrix`,
    no rotation): the box centre goes to the input centre, the padded box, widened or heightened to the
    input's aspect ratio, fills the input."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    w_in, h_in = input_wh
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    bw, bh = max(x1 - x0, 1.0) * padding, max(y1 - y0, 1.0) * padding
    if bw / bh > w_in / h_in:
        bh = bw * h_in / w_in
    else:
        bw = bh * w_in / h_in
    k = w_in / bw
    return np.array([[k, 0.0, w_in / 2 - k * cx], [0.0, k, h_in / 2 - k * cy]])


def square_affine(cx: float, cy: float, size: float, rotation: float, out_px: int) -> np.ndarray:
    """2x3 affine from image pixels to an out_px square crop of side `size` px centred at (cx, cy), turned
    by `rotation` radians (MediaPipe ROI convention: the crop's up direction is the image's up turned
    clockwise by `rotation`)."""
    c, s = np.cos(rotation), np.sin(rotation)
    k = out_px / size
    a = np.array([[c * k, s * k], [-s * k, c * k]])
    t = np.array([out_px / 2, out_px / 2]) - a @ np.array([cx, cy])
    return np.hstack([a, t[:, None]])


def warp_crops(image: np.ndarray, affines: list[np.ndarray], out_wh: tuple[int, int],
               border: int = cv2.BORDER_CONSTANT) -> np.ndarray:
    """(N, H, W, 3) uint8 crops of an image, one per 2x3 affine (image -> input pixels)."""
    w, h = out_wh
    crops = [cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=border) for m in affines]
    return np.stack(crops) if crops else np.zeros((0, h, w, 3), np.uint8)


def to_image_px(xy_input: np.ndarray, affines: np.ndarray) -> np.ndarray:
    """Input-pixel points (N, K, 2) back to image pixels with the inverses of (N, 2, 3) affines."""
    out = np.empty_like(xy_input, dtype=np.float64)
    for n, m in enumerate(affines):
        inv = cv2.invertAffineTransform(np.asarray(m, np.float64))
        out[n] = xy_input[n] @ inv[:, :2].T + inv[:, 2]
    return out


def dark_refine(heatmaps: np.ndarray, xy: np.ndarray, blur_kernel: int = 11) -> np.ndarray:
    """DARK sub-pixel refinement (Zhang et al., CVPR 2020; mmpose `refine_keypoints_dark`).

    heatmaps (N, K, h, w); xy (N, K, 2) integer argmax cells (x = column, y = row). The heatmap is blurred
    with a Gaussian (max kept), its log taken, and one Newton step on the log's Taylor expansion moves each
    peak by -H^-1 g. Peaks within 2 cells of the border stay as they are. Returns (N, K, 2) float cells."""
    n_, k_, h, w = heatmaps.shape
    out = xy.astype(np.float64).copy()
    for n in range(n_):
        for k in range(k_):
            hm = heatmaps[n, k].astype(np.float64)
            peak = hm.max()
            hm = cv2.GaussianBlur(hm, (blur_kernel, blur_kernel), 0)
            if hm.max() > 0:
                hm *= peak / hm.max()
            hm = np.log(np.maximum(hm, 1e-10))
            x, y = int(xy[n, k, 0]), int(xy[n, k, 1])
            if not (1 < x < w - 2 and 1 < y < h - 2):
                continue
            dx = 0.5 * (hm[y, x + 1] - hm[y, x - 1])
            dy = 0.5 * (hm[y + 1, x] - hm[y - 1, x])
            dxx = 0.25 * (hm[y, x + 2] - 2 * hm[y, x] + hm[y, x - 2])
            dyy = 0.25 * (hm[y + 2, x] - 2 * hm[y, x] + hm[y - 2, x])
            dxy = 0.25 * (hm[y + 1, x + 1] - hm[y - 1, x + 1] - hm[y + 1, x - 1] + hm[y - 1, x - 1])
            det = dxx * dyy - dxy * dxy
            if abs(det) < 1e-12:
                continue
            inv = np.array([[dyy, -dxy], [-dxy, dxx]]) / det
            step = -inv @ np.array([dx, dy])
            if np.all(np.abs(step) <= 1.0):  # a Newton step beyond one cell means the peak is not Gaussian
                out[n, k] += step
    return out


def decode_heatmaps(heatmaps: np.ndarray, input_hw: tuple[int, int], dark: bool = True,
                    blur_kernel: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """Heatmaps (N, K, h, w) -> keypoints (N, K, 2) in input pixels and scores (N, K) (the peak values)."""
    n, k, h, w = heatmaps.shape
    flat = heatmaps.reshape(n, k, -1)
    idx = flat.argmax(axis=2)
    score = np.take_along_axis(flat, idx[..., None], axis=2)[..., 0]
    xy = np.stack([idx % w, idx // w], axis=-1).astype(np.float64)
    if dark:
        xy = dark_refine(heatmaps, xy, blur_kernel)
    xy *= np.array([input_hw[1] / w, input_hw[0] / h])
    return xy, score.astype(np.float32)


def decode_simcc(simcc_x: np.ndarray, simcc_y: np.ndarray, input_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """SimCC (N, K, W * r) and (N, K, H * r) -> keypoints (N, K, 2) input pixels, scores (N, K) (the smaller
    of the two 1D maxima, as mmpose's `get_simcc_maximum`)."""
    ratio_x = simcc_x.shape[-1] / input_hw[1]
    ratio_y = simcc_y.shape[-1] / input_hw[0]
    ix, iy = simcc_x.argmax(axis=-1), simcc_y.argmax(axis=-1)
    vx, vy = simcc_x.max(axis=-1), simcc_y.max(axis=-1)
    xy = np.stack([ix / ratio_x, iy / ratio_y], axis=-1).astype(np.float64)
    return xy, np.minimum(vx, vy).astype(np.float32)


def normalize_nchw(crops_bgr: np.ndarray, rgb: bool = True) -> np.ndarray:
    """(N, H, W, 3) uint8 BGR crops -> (N, 3, H, W) float32 with ImageNet mean/std (mmpose's default)."""
    x = crops_bgr[..., ::-1] if rgb else crops_bgr
    mean = np.asarray(IMAGENET_MEAN_RGB if rgb else IMAGENET_MEAN_RGB[::-1], np.float32)
    std = np.asarray(IMAGENET_STD_RGB if rgb else IMAGENET_STD_RGB[::-1], np.float32)
    return ((x.astype(np.float32) - mean) / std).transpose(0, 3, 1, 2).copy()


# Duplicate test on nose, shoulders .. ankles (COCO indices): the same person when at least 30 % of them
# lie within 10 % of the smaller person's size of each other (a part-body box gives a pose that differs
# from the whole-body one in the limbs it did not see). Of duplicates the larger person box is kept.
DUPLICATE_JOINTS = tuple(JOINT_INDEX[n] for n in ("nose",) + LIMB_NAMES)
DUPLICATE_DIST = 0.1
DUPLICATE_FRACTION = 0.3


def remove_duplicates(xy: np.ndarray, boxes: np.ndarray, fraction: float = DUPLICATE_FRACTION) -> np.ndarray:
    """Indices of the people to keep, largest box first. xy (N, >=17, 2) COCO-ordered pixels; boxes (N, 4)."""
    size_px = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    kept: list[int] = []
    for i in np.argsort(-area, kind="stable"):
        dup = False
        for j in kept:
            d = np.linalg.norm(xy[i, DUPLICATE_JOINTS] - xy[j, DUPLICATE_JOINTS], axis=1)
            if (d < DUPLICATE_DIST * min(size_px[i], size_px[j])).mean() >= fraction:
                dup = True
                break
        if not dup:
            kept.append(int(i))
    return np.asarray(kept, np.int64)
