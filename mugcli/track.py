"""People through time: one ID per person across a clip (Tracker), and smooth motion (one_euro, smooth_track).

Frames are numbered 0, 1, ... (a failed frame leaves a gap); times are seconds (frame / fps). 2D values are image
pixels (origin top-left, x right, y down); 3D values are camera axes (OpenCV: x right, y down, z forward), metres.

Tracking is online, frame by frame: every live track predicts where its person is now (constant velocity from its
last two sightings, held for at most MAX_PREDICT frames), and the frame's people are matched to those predictions by
the Hungarian algorithm (scipy.optimize.linear_sum_assignment) on a cost mixing three cues:
  * 2D joints: the mean distance of the joints both see, in units of the track's 2D size (the RMS spread of its
    joints around their mean, ~ a third of a standing person's height);
  * boxes: 1 - IoU of the boxes around the confident joints;
  * 3D roots: the distance between roots, depth counted DEPTH_WEIGHT, in units of ROOT_SCALE x the track's depth
    (monocular depth errs by ~10 % and more, so two people side by side at one depth differ clearly, one far behind
    the other too).
A pair whose 2D distance exceeds MAX_JOINT_DIST or whose 3D distance exceeds MAX_ROOT_DIST, from the prediction and
from the last sighting both (a person who turns back is still that person), is never matched. A person
nobody matches starts a new track; a track unmatched for more than max_gap frames ends (short occlusions keep the ID).

Smoothing is offline, over each whole track: a One-Euro filter (Casiez et al., CHI 2012) run forwards and backwards
and averaged, so that the lag of one direction cancels the lead of the other (a causal One-Euro lags a moving
joint by ~1/(2 pi fc) seconds, which costs accuracy). Units are given per signal by a scale (the person's size), so
one set of cut-offs fits pixels and metres alike.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

TWO_PASS = "filtfilt"
MAX_PREDICT = 5
"""Frames a track's constant-velocity prediction runs on at most; past that the last position is held."""
MAX_JOINT_DIST = 1.5
"""2D gate: the mean joint distance, in units of the track's 2D size (RMS joint spread), above which no match."""
MAX_ROOT_DIST = 3.0
"""3D gate: the root distance, in units of ROOT_SCALE x depth, above which no match."""
ROOT_SCALE = 0.15
"""Root distances are measured in units of this fraction of the track's depth (relative: depth errs in proportion)."""
DEPTH_WEIGHT = 1.0 / 3.0
"""Root depth differences count this much against sideways ones: a monocular depth may jump by a third between two
frames of a half-hidden person (measured on the shared football clip), its sideways position follows the 2D."""
_AXIS_WEIGHT = np.array([1.0, 1.0, DEPTH_WEIGHT])
MIN_SCORE = 0.1
"""2D joints scored below this are not compared (absent or guessed)."""
WEIGHTS = (1.0, 0.5, 0.5)
"""Cost weights of the 2D-joint, box and 3D-root cues."""


@dataclass(frozen=True)
class Detection:
    """One person of one frame as the tracker sees it. xy: (J, 2) px; score: (J,) 0..1; root: (3,) m camera frame,
    or None when no 3D is known."""

    xy: np.ndarray
    score: np.ndarray
    root: np.ndarray | None = None


@dataclass
class _Track:
    id: int
    frame: int  # last frame seen
    xy: np.ndarray  # (J, 2) px, last seen
    seen: np.ndarray  # (J,) bool: joints ever seen with a score >= MIN_SCORE (their last position is in xy)
    size: float  # px, RMS joint spread (smoothed)
    root: np.ndarray | None
    vel_xy: np.ndarray  # (J, 2) px / frame
    vel_root: np.ndarray  # (3,) m / frame
    hits: int = 1


def joint_box(xy: np.ndarray, score: np.ndarray) -> np.ndarray:
    """(J, 2) px, (J,) -> (4,) box of the confident joints (all joints if none is), x0, y0, x1, y1 px."""
    ok = score >= MIN_SCORE
    pts = xy[ok] if ok.any() else xy
    return np.concatenate([pts.min(0), pts.max(0)]).astype(np.float64)


def spread(xy: np.ndarray, score: np.ndarray) -> float:
    """RMS distance of the confident joints from their mean, px (at least 1)."""
    ok = score >= MIN_SCORE
    pts = xy[ok] if ok.sum() >= 2 else xy
    return max(float(np.sqrt(((pts - pts.mean(0)) ** 2).sum(1).mean())), 1.0)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    inter = max(w, 0.0) * max(h, 0.0)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


@dataclass
class Tracker:
    """Online tracker: `update(frame, detections)` -> one track ID per detection (IDs 0, 1, ... in order of
    appearance). max_gap: frames a track may go unseen and still be matched (short occlusions, missed detections)."""

    max_gap: int = 30
    weights: tuple = WEIGHTS
    _tracks: list = field(default_factory=list)
    _next: int = 0

    def _predict(self, t: _Track, frame: int) -> tuple[np.ndarray, np.ndarray | None]:
        dt = min(frame - t.frame, MAX_PREDICT)
        xy = t.xy + t.vel_xy * dt
        root = None if t.root is None else t.root + t.vel_root * dt
        return xy, root

    def cost(self, t: _Track, frame: int, d: Detection) -> float:
        """The matching cost of track t against detection d at `frame` (inf: gated out)."""
        xy, root = self._predict(t, frame)
        both = t.seen & (d.score >= MIN_SCORE)
        if both.sum() < 2:
            return math.inf
        d2 = float(np.linalg.norm(d.xy[both] - xy[both], axis=1).mean()) / t.size
        if min(d2, float(np.linalg.norm(d.xy[both] - t.xy[both], axis=1).mean()) / t.size) > MAX_JOINT_DIST:
            return math.inf  # gated on the nearer of the prediction and the last sighting: a turn is no new person
        # like with like: the boxes of the joints (a 2D stage's box may be wider than its joints' and a track
        # has only joints)
        d_box = 1.0 - _iou(joint_box(xy, t.seen.astype(np.float32)), joint_box(d.xy, d.score))
        d3 = 0.0
        if root is not None and d.root is not None:
            unit = ROOT_SCALE * max(float(root[2]), 0.5)
            d3 = float(np.linalg.norm((d.root - root) * _AXIS_WEIGHT)) / unit
            if min(d3, float(np.linalg.norm((d.root - t.root) * _AXIS_WEIGHT)) / unit) > MAX_ROOT_DIST:
                return math.inf
        w2, wb, w3 = self.weights
        return w2 * d2 + wb * d_box + w3 * d3

    def update(self, frame: int, detections: list[Detection]) -> list[int]:
        """Match one frame's people to the live tracks; returns each detection's track ID."""
        from scipy.optimize import linear_sum_assignment

        self._tracks = [t for t in self._tracks if frame - t.frame <= self.max_gap]
        ids = [-1] * len(detections)
        if self._tracks and detections:
            c = np.array([[self.cost(t, frame, d) for d in detections] for t in self._tracks])
            big = 1e6
            rows, cols = linear_sum_assignment(np.where(np.isfinite(c), c, big))
            for r, k in zip(rows, cols):
                if np.isfinite(c[r, k]):
                    self._refresh(self._tracks[r], frame, detections[k])
                    ids[k] = self._tracks[r].id
        for k, d in enumerate(detections):
            if ids[k] < 0:
                ids[k] = self._start(frame, d)
        return ids

    def _start(self, frame: int, d: Detection) -> int:
        ok = d.score >= MIN_SCORE
        j = len(d.xy)
        t = _Track(self._next, frame, d.xy.astype(np.float64), ok.copy(), spread(d.xy, d.score),
                   None if d.root is None else np.asarray(d.root, np.float64), np.zeros((j, 2)), np.zeros(3))
        self._tracks.append(t)
        self._next += 1
        return t.id

    def _refresh(self, t: _Track, frame: int, d: Detection) -> None:
        dt = frame - t.frame
        ok = d.score >= MIN_SCORE
        xy = d.xy.astype(np.float64)
        a = 0.5  # velocity: mean of the last step and the velocity before, per frame
        step = np.where((ok & t.seen)[:, None], (xy - t.xy) / dt, t.vel_xy)
        t.vel_xy = a * step + (1 - a) * t.vel_xy
        if d.root is not None and t.root is not None:
            t.vel_root = a * (np.asarray(d.root) - t.root) / dt + (1 - a) * t.vel_root
        if d.root is not None:
            t.root = np.asarray(d.root, np.float64)
        t.xy = np.where(ok[:, None], xy, t.xy + t.vel_xy * dt)
        t.seen = t.seen | ok
        t.size = 0.7 * t.size + 0.3 * spread(d.xy, d.score)
        t.frame, t.hits = frame, t.hits + 1


# ---- smoothing ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class OneEuro:
    """One-Euro filter settings: min_cutoff Hz (the cut-off at rest: lower = smoother), beta (how fast the cut-off
    rises with speed, per unit of the signal's scale per second: higher = less lag on fast moves), d_cutoff Hz (of
    the speed estimate)."""

    min_cutoff: float = 1.0
    beta: float = 0.5
    d_cutoff: float = 1.0


def _alpha(cutoff: np.ndarray | float, dt: float) -> np.ndarray | float:
    tau = 1.0 / (2.0 * math.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


def one_euro(x: np.ndarray, t: np.ndarray, f: OneEuro = OneEuro(), scale: float = 1.0) -> np.ndarray:
    """Causal One-Euro filter along axis 0. x: (T, ...) samples at times t: (T,) seconds, increasing (gaps allowed);
    scale: the signal's unit for beta (a person's size: metres or pixels). Each element is filtered on its own, its
    cut-off raised by its own speed. Returns (T, ...) float64."""
    x = np.asarray(x, np.float64)
    out = np.empty_like(x)
    if not len(x):
        return out
    out[0] = prev = x[0]
    dx = np.zeros_like(x[0])
    for i in range(1, len(x)):
        dt = float(t[i] - t[i - 1])
        if dt <= 0:
            raise ValueError("one_euro: times must increase")
        a_d = _alpha(f.d_cutoff, dt)
        dx = a_d * (x[i] - prev) / dt + (1 - a_d) * dx
        cutoff = f.min_cutoff + f.beta * np.abs(dx) / scale
        a = _alpha(cutoff, dt)
        prev = a * x[i] + (1 - a) * prev
        out[i] = prev
    return out


def smooth_track(x: np.ndarray, t: np.ndarray, f: OneEuro = OneEuro(), scale: float = 1.0) -> np.ndarray:
    """Zero-lag One-Euro: the mean of the filter run forwards and backwards over the whole track (see the top).
    x: (T, ...), t: (T,) seconds. Returns (T, ...) float64."""
    fwd = one_euro(x, t, f, scale)
    if TWO_PASS == "average":
        bwd = one_euro(np.asarray(x)[::-1], -np.asarray(t, np.float64)[::-1], f, scale)[::-1]
        return 0.5 * (fwd + bwd)
    return one_euro(fwd[::-1], -np.asarray(t, np.float64)[::-1], f, scale)[::-1]


def segments(frames: np.ndarray, max_gap: int) -> list[slice]:
    """Slices of a track's sorted frame numbers split where a gap exceeds max_gap frames (smoothed apart)."""
    cuts = np.flatnonzero(np.diff(frames) > max_gap) + 1
    edges = [0, *cuts.tolist(), len(frames)]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]
