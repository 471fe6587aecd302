"""One person's motion through a clip as an animated glTF (GLB): what `mug infer --video` writes per track.

TrackAnimation is what every animation writer takes: times (T,) s, roots (T, 3) and the root-relative body per
keyframe. The writer here, export_mesh_animation, needs no rig: a node "track" carries the root (a translation
channel, linear, one keyframe per frame), and under it one node per keyframe holds that frame's coarse mesh (431
vertices; 5 KB a frame), shown from its time until the next keyframe's by a scale channel (STEP, 0 or 1). A rig writer
(a skinned mesh with the body model's skeleton, animated by (T, bones, 3, 3) rotations) keeps the same "track" node and
root channel and replaces the per-keyframe meshes by a skin: it fills TrackAnimation.rotations and registers itself
in ANIMATION_WRITERS.

Axes: the file's (export.AXES; glTF's own "opengl" by default: y up, z backward), metres; times in seconds of the
clip (frame / fps), so every track's file plays in step with the clip and with the others.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MugError
from .export import AXES, bounds
from .gltf import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, glb_header, glb_indices, pad4


@dataclass(frozen=True)
class TrackAnimation:
    """times: (T,) float s, increasing; roots: (T, 3) m, camera frame (OpenCV axes); coarse: (T, Vc, 3) float32 m,
    root-relative camera axes; faces: (Fc, 3) int, the coarse mesh's triangles; rotations: (T, bones, 3, 3) of a rig,
    or None (the mesh writer needs none)."""

    name: str
    times: np.ndarray
    roots: np.ndarray
    coarse: np.ndarray
    faces: np.ndarray
    rotations: np.ndarray | None = None

    def __post_init__(self):
        t = len(self.times)
        if t < 1 or self.roots.shape != (t, 3) or self.coarse.shape[0] != t or np.any(np.diff(self.times) <= 0):
            raise ValueError(f"TrackAnimation: {t} times (increasing), roots {self.roots.shape}, "
                             f"coarse {self.coarse.shape} do not fit")


class _Glb:
    """A glTF document and its one binary buffer, built up accessor by accessor."""

    def __init__(self):
        self.doc = {"asset": {"version": "2.0", "generator": "mugcli"}, "scene": 0, "scenes": [{"nodes": [0]}],
                    "nodes": [], "meshes": [], "accessors": [], "bufferViews": [], "animations": []}
        self.blobs, self.offset = [], 0

    def view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        v = {"buffer": 0, "byteOffset": self.offset, "byteLength": len(data)}
        if target:
            v["target"] = target
        if stride:  # required where several vertex accessors share the view
            v["byteStride"] = stride
        self.doc["bufferViews"].append(v)
        self.blobs.append(pad4(data, b"\0"))
        self.offset += len(self.blobs[-1])
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, view: int, ctype: int, count: int, kind: str, byte_offset: int = 0, lo=None, hi=None) -> int:
        a = {"bufferView": view, "componentType": ctype, "count": count, "type": kind}
        if byte_offset:
            a["byteOffset"] = byte_offset
        if lo is not None:
            a["min"], a["max"] = lo, hi
        self.doc["accessors"].append(a)
        return len(self.doc["accessors"]) - 1

    def bytes(self) -> bytes:
        self.doc["buffers"] = [{"byteLength": self.offset}]
        if not self.doc["animations"]:
            del self.doc["animations"]
        binary = b"".join(self.blobs)
        return glb_header(self.doc, len(binary)) + binary


def export_mesh_animation(anim: TrackAnimation, axes: str = "opengl") -> bytes:
    """The track as a GLB: root translation channel + one coarse mesh node per keyframe (see the top)."""
    t = AXES[axes]
    roots = (anim.roots @ t.T).astype("<f4")
    poses = (anim.coarse @ t.T.astype(np.float32)).astype("<f4")
    if not (np.isfinite(roots).all() and np.isfinite(poses).all()):
        raise MugError(f"{anim.name}: motion has NaN or infinite values; nothing written for it")
    times = np.ascontiguousarray(anim.times, "<f4")
    n = len(times)
    g = _Glb()
    g.doc["nodes"].append({"name": anim.name, "translation": roots[0].tolist(), "children": list(range(1, n + 1))})
    idx, ctype = glb_indices(anim.faces, poses.shape[1])
    faces = g.accessor(g.view(idx.tobytes(), ELEMENT_ARRAY_BUFFER), ctype, anim.faces.size, "SCALAR")
    pos_view = g.view(poses.tobytes(), ARRAY_BUFFER, 12)
    stride = poses.shape[1] * 12
    for i in range(n):
        pos = g.accessor(pos_view, FLOAT, poses.shape[1], "VEC3", i * stride, *bounds(poses[i]))
        g.doc["meshes"].append({"name": f"{anim.name}_{i:05d}", "primitives": [{"attributes": {"POSITION": pos},
                                                                               "indices": faces, "mode": 4}]})
        g.doc["nodes"].append({"name": f"{anim.name}_{i:05d}", "mesh": i, "scale": [1.0 if i == 0 else 0.0] * 3})
    if n > 1:
        time_view = g.view(times.tobytes())
        t_all = g.accessor(time_view, FLOAT, n, "SCALAR", 0, [float(times[0])], [float(times[-1])])
        root_out = g.accessor(g.view(roots.tobytes()), FLOAT, n, "VEC3")
        # scale keyframes: [0, 1, 0] at times[i-1: i+2] (the first [1, 0], the last [0, 1]); the value before the
        # first keyframe is the first one's, so each mesh is hidden until its time, then shown until the next one's
        steps = np.array([[1, 1, 1], [0, 0, 0], [1, 1, 1], [0, 0, 0]], "<f4")  # shared: [1,0] at 0, [0,1,0] at 12
        step_view = g.view(steps.tobytes())
        first = g.accessor(step_view, FLOAT, 2, "VEC3")
        middle = g.accessor(step_view, FLOAT, 3, "VEC3", 12) if n > 2 else None
        last = g.accessor(step_view, FLOAT, 2, "VEC3", 12)
        samplers = [{"input": t_all, "output": root_out, "interpolation": "LINEAR"}]
        channels = [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]
        for i in range(n):
            lo, hi = max(i - 1, 0), min(i + 2, n)
            ins = g.accessor(time_view, FLOAT, hi - lo, "SCALAR", lo * 4, [float(times[lo])], [float(times[hi - 1])])
            out = first if i == 0 else last if i == n - 1 else middle
            samplers.append({"input": ins, "output": out, "interpolation": "STEP"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": i + 1, "path": "scale"}})
        g.doc["animations"].append({"name": anim.name, "samplers": samplers, "channels": channels})
    return g.bytes()


ANIMATION_WRITERS = {"mesh": export_mesh_animation}
"""Animation writers by kind: TrackAnimation, axes -> GLB bytes. A rig writer registers itself as "rig"."""
