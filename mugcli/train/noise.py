"""2D input as a real 2D stage gives it, for training scenes: detector errors (simulate_detector: the "v1" simulator of
the held-out set, and the one fitted to the bottom-up stage's errors on real photos, benchmarks/noise_model.py),
people cut by the image's frame (cut_frame) and joints hidden by other people and objects (occlusion_misses).

Frames: image pixels (x right, y down); xy (N, 17, 2) COCO-ordered exact joints in, noisy ones and scores out.
"""
from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..constants import MIN_JOINT_SCORE
from ..joints import FACE_JOINTS, FLIP_INDEX, JOINT_INDEX
from .config import PHOTO_SCENE, SceneConfig

_SWAPPED_LIMBS = tuple((JOINT_INDEX[f"left_{a}"], JOINT_INDEX[f"left_{b}"]) for a, b in (("elbow", "wrist"),
                                                                                        ("knee", "ankle")))
_MISSED_LIMBS = tuple(tuple(JOINT_INDEX[f"{side}_{j}"] for j in limb) for limb in (("shoulder", "elbow", "wrist"),
                                                                                   ("hip", "knee", "ankle"))
                      for side in ("left", "right"))
DETECTOR_ERRORS = frozenset({"jitter", "outliers", "inversion", "limb swap", "other person", "misses"})


NOISE_MODELS = ("v1", "fitted")
# The "fitted" model (benchmarks/noise_model.py, the bottom-up 2D stage on ../shared/data/images): each joint's error
# is a random direction times size x exp(N(log median, SIGMA)), times a per-person factor exp(N(0, PERSON_SIGMA))
# (some people are detected worse as a whole), a per-group factor and a crowding one (the person's joint box, padded
# by 10 %, overlaps another's: "crowded", else "alone"); then the structured errors of v1 (inversion,
# limb swap, another person's joints, misses); the score follows the error actually made, plus noise.
FITTED = {"median": 0.026, "sigma": 0.85, "person_sigma": 0.45, "face": 0.5, "arms": 1.0, "legs": 1.15,
          "crowded": 1.2, "alone": 0.65, "score_at": 0.45, "score_slope": 0.16, "score_sigma": 0.15, "score_ref": 0.05,
          "inversion": 0.02, "miss": 0.045}
_GROUP_OF_JOINT = np.array(["face"] * 5 + ["arms"] * 6 + ["legs"] * 6)


def _swap_limbs(rng, xy: np.ndarray, p: int, errors: frozenset) -> None:
    """Person p's arm or leg mirrored onto the other side, each pair with chance 0.02 (in place)."""
    for pair in _SWAPPED_LIMBS:
        if rng.random() < 0.02 and "limb swap" in errors:
            a = list(pair)
            b = [FLIP_INDEX[k] for k in a]
            xy[p, a + b] = xy[p, b + a]


def _take_from_neighbour(rng, xy: np.ndarray, p: int, s: float, rate: float, errors: frozenset) -> np.ndarray:
    """With chance `rate`, a quarter of person p's joints taken from the nearest person (mean joint distance under
    0.6 x p's size s), in place; returns the (17,) bool mask of the joints taken."""
    steal = np.zeros(17, bool)
    if len(xy) > 1 and rng.random() < rate and "other person" in errors:
        d = np.linalg.norm(xy[p, None] - xy[:, :], axis=-1).mean(1)
        d[p] = np.inf
        q = int(np.argmin(d))
        if d[q] < 0.6 * s:
            steal = rng.random(17) < 0.25
            xy[p, steal] = xy[q, steal]
    return steal


def simulate_detector(rng, xy: np.ndarray, size_px: np.ndarray, errors: frozenset = DETECTOR_ERRORS,
                      level: float = 1.0, model: str = "v1") -> tuple[np.ndarray, np.ndarray]:
    """Detector-like errors on (N, 17, 2) exact COCO joints; size_px (N,) person size. Returns xy, score.
    errors: which kinds of DETECTOR_ERRORS to make (all in training; fewer for benchmarks/noise_model.py's
    breakdown); the random draws are the same whichever are made.
    level: strength; scales the jitter and the rates of outliers and of joints taken from another person
    (the held-out set is 1, whose draws are those of the simulator before level existed; see
    benchmarks/noise_model.py --level for the real 2D stage against it).
    model: "v1", the held-out set's (mug eval), or "fitted", fitted to the real 2D stage (training scenes,
    SceneConfig.noise_model; level 1 is the real bottom-up stage, level L scales its errors by sqrt(L))."""
    if model == "fitted":
        return _simulate_fitted(rng, xy, size_px, errors, level)
    if model != "v1":
        raise ValueError(f"noise model {model!r}: one of {NOISE_MODELS}")
    n = len(xy)
    xy = xy.copy()
    score = rng.uniform(0.45, 1.0, (n, 17))
    for p in range(n):
        s = size_px[p]
        jitter = rng.normal(0.0, rng.uniform(0.004, 0.03) * level * s, (17, 2))
        if "jitter" in errors:
            xy[p] += jitter
        bad = rng.random(17) < 0.04 * level  # outliers
        shift = rng.normal(0.0, 0.12 * s, (bad.sum(), 2))
        if "outliers" in errors:
            xy[p, bad] += shift
            score[p, bad] = rng.uniform(MIN_JOINT_SCORE, 0.6, bad.sum())  # detected, wrongly: present
        if rng.random() < 0.04 and "inversion" in errors:  # whole-body left/right inversion (front/back confusion)
            xy[p] = xy[p, list(FLIP_INDEX[:17])]
        _swap_limbs(rng, xy, p, errors)
        steal = _take_from_neighbour(rng, xy, p, s, 0.15 * level, errors)
        score[p, steal] *= 0.6
        miss = rng.random(17) < 0.05
        if rng.random() < 0.05:  # a whole limb missed
            limb = _MISSED_LIMBS[int(rng.integers(len(_MISSED_LIMBS)))]
            miss[list(limb)] = True
        if "misses" in errors:
            score[p, miss] = rng.uniform(0.0, 0.09, miss.sum())  # below MIN_JOINT_SCORE: absent
    return xy, score


def _simulate_fitted(rng, xy: np.ndarray, size_px: np.ndarray, errors: frozenset, level: float):
    """simulate_detector's "fitted" model (FITTED)."""
    f = FITTED
    n = len(xy)
    exact = xy
    xy = xy.copy()
    group = np.array([f[g] for g in _GROUP_OF_JOINT])
    scale = f["median"] * np.sqrt(level)
    lo, hi = exact.min(1), exact.max(1)
    pad = 0.1 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    overlap = ((np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None])) > 0).all(-1)
    np.fill_diagonal(overlap, False)
    for p in range(n):
        s = size_px[p]
        crowd = f["crowded"] if overlap[p].any() else f["alone"]
        r = scale * crowd * group * np.exp(rng.normal(0.0, f["person_sigma"]) + rng.normal(0.0, f["sigma"], 17))
        ang = rng.uniform(0.0, 2 * np.pi, 17)
        if "jitter" in errors:
            xy[p] += (r * s)[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
        if rng.random() < f["inversion"] and "inversion" in errors:
            xy[p] = xy[p, list(FLIP_INDEX[:17])]
        _swap_limbs(rng, xy, p, errors)
        _take_from_neighbour(rng, xy, p, s, 0.15 * np.sqrt(level), errors)
    err = np.linalg.norm(xy - exact, axis=-1) / np.maximum(size_px, 1e-6)[:, None]
    score = f["score_at"] - f["score_slope"] * np.log(np.maximum(err, 1e-4) / f["score_ref"])
    score = np.clip(score + rng.normal(0.0, f["score_sigma"], score.shape), MIN_JOINT_SCORE, 1.0)
    for p in range(n):
        miss = rng.random(17) < f["miss"]
        if rng.random() < 0.05:  # a whole limb missed
            miss[list(_MISSED_LIMBS[int(rng.integers(len(_MISSED_LIMBS)))])] = True
        if "misses" in errors:
            score[p, miss] = rng.uniform(0.0, 0.09, miss.sum())
    return xy, score


# frame cuts: the bottom border through a person at these heights, as fractions of the way from the shoulders'
# midpoint to the ankles' (chest, waist, thighs, knees); a side border through the person's joint box
_CUT_LEVELS = {"chest": 0.2, "waist": 0.45, "thighs": 0.6, "knees": 0.75}
_SIDE_CUT = 0.25  # share of the cuts made by a side border instead
_FACE = list(FACE_JOINTS)
_LEGS = [JOINT_INDEX[f"{s}_{j}"] for s in ("left", "right") for j in ("knee", "ankle")]
_SIDES = [[JOINT_INDEX[f"{s}_{j}"] for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")]
          for s in ("left", "right")]


def photo_scene(cfg: SceneConfig) -> SceneConfig:
    """cfg with the training scenes' departures (config.PHOTO_SCENE)."""
    from dataclasses import replace

    return replace(cfg, **PHOTO_SCENE)


def cut_frame(rng, cam: Camera, xy: np.ndarray) -> Camera:
    """A smaller image window (same focal length and image-plane position) whose border cuts one person:
    the bottom border at chest, waist, thighs or knees, or (_SIDE_CUT of the time) a side border through the
    person. xy: (N, J, 2) exact projections, pixels. Returns cam unchanged when no person allows it."""
    xy17 = xy[:, :17]
    whole = np.flatnonzero(((xy17 >= 0) & (xy17 < [cam.width, cam.height])).all((1, 2)))
    if not len(whole):
        return cam
    p = xy17[int(rng.choice(whole))]
    x0, y0, w, h = 0.0, 0.0, float(cam.width), float(cam.height)
    if rng.random() < _SIDE_CUT:
        lo, hi = p[:, 0].min(), p[:, 0].max()
        x = lo + rng.uniform(0.3, 0.7) * (hi - lo)
        if rng.random() < 0.5:
            x0, w = x, w - x
        else:
            w = x
    else:
        top = (p[JOINT_INDEX["left_shoulder"]] + p[JOINT_INDEX["right_shoulder"]]) / 2
        bottom = (p[JOINT_INDEX["left_ankle"]] + p[JOINT_INDEX["right_ankle"]]) / 2
        frac = list(_CUT_LEVELS.values())[int(rng.integers(len(_CUT_LEVELS)))]
        h = top[1] + frac * (bottom[1] - top[1])
    if w < 0.35 * cam.width or h < 0.35 * cam.height or min(w, h) < 160:
        return cam
    return Camera(cam.fx, cam.fy, cam.cx - x0, cam.cy - y0, int(w), int(h), cam.source)


def occlusion_misses(rng, cfg: SceneConfig, xy: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N, 17) joints hidden by occlusion runs: the face (cfg.face_miss of the people; of the others, eyes_ears_miss
    keep only the nose, as Human3.6M-style layouts give it), both legs (legs_miss), one
    side (side_miss), and joints inside a nearer person's joint box (behind_miss each). xy: (N, 17, 2) pixels,
    depth: (N,) root depths, m."""
    n = len(xy)
    hidden = np.zeros((n, 17), bool)
    for p in range(n):
        if rng.random() < cfg.face_miss:
            hidden[p, _FACE] = True
        elif rng.random() < cfg.eyes_ears_miss:
            hidden[p, _FACE[1:]] = True
        if rng.random() < cfg.legs_miss:
            hidden[p, _LEGS] = True
        if rng.random() < cfg.side_miss:
            hidden[p, _SIDES[int(rng.integers(2))]] = True
    lo, hi = xy.min(1), xy.max(1)
    for q in range(n):  # q in front of p
        inside = ((xy > lo[q]) & (xy < hi[q])).all(-1) & (depth > depth[q] + 0.3)[:, None]
        hidden |= inside & (rng.random((n, 17)) < cfg.behind_miss)
    return hidden
