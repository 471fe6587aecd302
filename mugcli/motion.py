"""A clip's people as motions: per-frame reconstructions -> tracks (track.Tracker) -> one smooth motion per person.

Clip collects each frame's pipeline.SceneResult, gives every person a track ID as the frame arrives, and keeps per
person-frame only what the motion needs (the 2D joints, the root, the root-relative coarse mesh: ~5 KB), so a long
clip stays small in memory. finish() turns each track into a TrackMotion, gives it one body size (steady_size),
smooths it over time (smooth_motion) and rebuilds every frame's SceneResult from the smoothed motions (full meshes
upsampled again), in the people's input order.

Frames: camera (OpenCV axes, metres) for 3D, image pixels for 2D; times in seconds (frame number / fps).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .body import BodyAssets
from .joints import PARENTS
from .pipeline import PersonMesh, SceneResult
from .track import Detection, OneEuro, Tracker, segments, smooth_track, spread

FILTERS = {"xy": OneEuro(1.0, 0.3), "root": OneEuro(0.5, 0.3), "pose": OneEuro(2.0, 2.0)}
"""One-Euro settings (track.smooth_track, two passes) of the 2D joints (scale: the person's 2D size), the root (scale:
1 m) and the root-relative coarse mesh (scale: 1 m). Chosen among five on the MuPoTS-3D odd sequences
(benchmarks/bench_video.py, docs/video.md): the pose's (2 Hz, 2) keeps clean accuracy (PA-MPJPE 72.60 -> 72.64 mm)
and brings the jitter of noisy 2D to the ground truth's (32x -> 1.0x); (3 Hz, 2) jitters more (1.3x) for nothing,
(2 Hz, 0.3) smooths more and costs 0.25 mm clean."""
BONES = [(j, p) for j, p in enumerate(PARENTS) if p >= 0]


@dataclass(frozen=True)
class TrackMotion:
    """One person through the clip, at the frames where they were seen.
    id: the track ID; frames: (T,) int, increasing; xy: (T, J, 2) px; score: (T, J) 0..1; root: (T, 3) m camera
    frame; coarse: (T, Vc, 3) float32 m, root-relative camera axes; scale: (T,) the factor steady_size applied."""

    id: int
    frames: np.ndarray
    xy: np.ndarray
    score: np.ndarray
    root: np.ndarray
    coarse: np.ndarray
    scale: np.ndarray


def steady_size(coarse: np.ndarray, regressor_coarse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One body size per track: each frame's root-relative coarse mesh (T, Vc, 3) scaled about the root so that its
    skeleton's total bone length (the 19 regressed joints; pose-independent) is the track's median.
    Returns (scaled (T, Vc, 3), factors (T,))."""
    joints = np.einsum("jc,tcd->tjd", regressor_coarse, coarse)
    length = sum(np.linalg.norm(joints[:, j] - joints[:, p], axis=-1) for j, p in BONES)  # (T,)
    factor = np.median(length) / np.maximum(length, 1e-6)
    return (coarse * factor[:, None, None]).astype(np.float32), factor


def smooth_motion(m: TrackMotion, fps: float, max_gap: int, filters: dict = FILTERS) -> TrackMotion:
    """The motion filtered over time (track.smooth_track, zero lag), each run of frames without a gap longer than
    max_gap on its own. Joints not seen (score 0) keep their values."""
    xy, root, coarse = m.xy.astype(np.float64), m.root.copy(), m.coarse.astype(np.float64)
    size = float(np.median([spread(a, s) for a, s in zip(m.xy, m.score)]))
    for s in segments(m.frames, max_gap):
        if s.stop - s.start < 3:
            continue
        t = m.frames[s] / fps
        xy[s] = smooth_track(m.xy[s], t, filters["xy"], size)
        root[s] = smooth_track(m.root[s], t, filters["root"], 1.0)
        coarse[s] = smooth_track(m.coarse[s], t, filters["pose"], 1.0)
    xy = np.where((m.score > 0)[..., None], xy, m.xy)
    return replace(m, xy=xy.astype(np.float32), root=root, coarse=coarse.astype(np.float32))


class Clip:
    """Per-frame results in, tracks assigned as they come (add), smoothed per-frame results and motions out (finish).
    """

    def __init__(self, assets: BodyAssets, fps: float, max_gap: int = 30):
        self.assets, self.fps, self.max_gap = assets, float(fps), max_gap
        self.tracker = Tracker(max_gap=max_gap)
        self.frames: dict[int, SceneResult] = {}  # frame -> its result without people
        self.rows: dict[int, list] = {}  # frame -> [(track, xy, score, person score, box, root, coarse, depth measure)]

    def add(self, frame: int, result: SceneResult) -> list[int]:
        """One frame's reconstruction (frames in increasing order) -> its people's track IDs."""
        dets = [Detection(p.xy, p.score, p.root) for p in result.people]
        ids = self.tracker.update(frame, dets)
        ci = self.assets.coarse_index
        self.frames[frame] = replace(result, people=[])
        self.rows[frame] = [(tid, p.xy, p.score, p.person_score, p.box_xyxy, np.asarray(p.root, np.float64),
                             (p.vertices[ci] - p.root).astype(np.float32), p.depth_measure)
                            for tid, p in zip(ids, result.people)]
        return ids

    def motions(self) -> list[TrackMotion]:
        """Each track's raw motion (as reconstructed frame by frame), by ID."""
        per: dict[int, list] = {}
        for f in sorted(self.rows):
            for row in self.rows[f]:
                per.setdefault(row[0], []).append((f, row))
        out = []
        for tid in sorted(per):
            fr = np.array([f for f, _ in per[tid]])
            rows = [r for _, r in per[tid]]
            out.append(TrackMotion(tid, fr, np.stack([r[1] for r in rows]), np.stack([r[2] for r in rows]),
                                   np.stack([r[5] for r in rows]), np.stack([r[6] for r in rows]), np.ones(len(fr))))
        return out

    def finish(self, smooth: bool = True, full: bool = True
               ) -> tuple[list[tuple[int, SceneResult, list[int]]], list[TrackMotion]]:
        """(frame, SceneResult, track IDs) for every frame, in order, and the motions. smooth: one body size per
        track and the motion filtered (else the per-frame reconstructions as they were). full: each PersonMesh's
        vertices are the full mesh (V, 3); False: the coarse mesh (Vc, 3), camera frame (no upsampling: ≈ 1.2 ms a
        person, for runs that write no per-frame meshes)."""
        motions = self.motions()
        if smooth:
            done = []
            for m in motions:
                coarse, factor = steady_size(m.coarse, self.assets.regressor_coarse)
                done.append(smooth_motion(replace(m, coarse=coarse, scale=factor), self.fps, self.max_gap))
            motions = done
        where = {(m.id, int(f)): (m, i) for m in motions for i, f in enumerate(m.frames)}
        out = []
        for f in sorted(self.frames):
            people, ids = [], []
            rows = self.rows[f]
            if rows:
                ms = [where[(r[0], f)] for r in rows]
                coarse = np.stack([m.coarse[i] for m, i in ms])
                verts = self.assets.upsample(coarse) if full else coarse
                joints = np.einsum("jc,ncd->njd", self.assets.regressor_coarse, coarse)
                for k, (r, (m, i)) in enumerate(zip(rows, ms)):
                    root = m.root[i]
                    people.append(PersonMesh((verts[k] + root).astype(np.float32),
                                             (joints[k] + root).astype(np.float32), root, r[7], m.xy[i], r[2], r[3],
                                             r[4]))
                    ids.append(r[0])
            out.append((f, replace(self.frames[f], people=people), ids))
        return out, motions
