"""Accuracy measures on numpy arrays (millimetres out, metres in), shared by `mug eval` and benchmarks."""
from __future__ import annotations

import numpy as np


def procrustes(pred: np.ndarray, target: np.ndarray):
    """Similarity (scale (...,), rotation (..., 3, 3), means (..., 1, 3) of pred and target) that best maps
    each pred (..., K, 3) onto target (..., K, 3): target ~ scale * (pred - mp) @ r.T + mt."""
    mp, mt = pred.mean(-2, keepdims=True), target.mean(-2, keepdims=True)
    p, t = pred - mp, target - mt
    h = np.swapaxes(p, -1, -2) @ t  # (..., 3, 3)
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones_like(s)
    fix[..., -1] = d
    r = np.swapaxes(vt, -1, -2) @ (fix[..., :, None] * np.swapaxes(u, -1, -2))  # (..., 3, 3)
    scale = (s * fix).sum(-1) / np.maximum((p ** 2).sum((-1, -2)), 1e-12)
    return scale, r, mp, mt


def procrustes_align(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Similarity-align (scale, rotation, translation) each pred (..., K, 3) onto target (..., K, 3)."""
    scale, r, mp, mt = procrustes(pred, target)
    return scale[..., None, None] * (pred - mp) @ np.swapaxes(r, -1, -2) + mt


def rotation_error_deg(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Angle (degrees) of the Procrustes rotation between pred and target (..., K, 3): for whole-body joints,
    mostly the error of the body's global orientation."""
    r = procrustes(pred, target)[1]
    cos = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def mpjpe(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Mean per-point error (mm) of (..., K, 3) metres, one value per leading index."""
    return np.linalg.norm(pred - target, axis=-1).mean(-1) * 1000.0


def pa_mpjpe(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MPJPE after Procrustes alignment, mm."""
    return mpjpe(procrustes_align(pred, target), target)


def depth_order_correct(pred_z: np.ndarray, true_z: np.ndarray, min_gap_m: float = 0.0) -> tuple[int, int]:
    """(correct, total) ordered pairs of people whose front/back order the prediction gets right.
    Pairs whose true depths differ by less than min_gap_m are left out."""
    i, j = np.triu_indices(len(true_z), k=1)
    gap = true_z[i] - true_z[j]
    keep = np.abs(gap) > min_gap_m
    ok = np.sign(pred_z[i] - pred_z[j])[keep] == np.sign(gap)[keep]
    return int(ok.sum()), int(keep.sum())
