"""The whole chain: 2D people -> scene graph -> MUG network -> camera-space meshes -> files.

Reconstructor holds the loaded network and body assets; each stage stays callable alone, and the
poses-JSON mode enters at `reconstruct` with Keypoints2D it read from a file.
Frames: camera (OpenCV axes, metres) for everything 3D; image pixels for everything 2D.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from . import export
from .body import DEFAULT_ASSETS, BodyAssets, load_body_assets
from .camera import Camera, backproject, measure_to_depth
from .constants import EPSILON_PX, MIN_JOINT_SCORE
from .errors import MugError
from .graph.features import MIN_PRESENT_JOINTS, build_scene_graph
from .joints import JOINT_NAMES, ROOT
from .poses import Keypoints2D
from .runtime import DEFAULT_MODEL, DEFAULT_THREADS, MugNet

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PersonMesh:
    """One reconstructed person. vertices: (V, 3) float32 m, camera frame; joints: (J, 3) float32 m,
    camera frame (the joint regressor applied to the mesh); root: (3,) float64 m; depth_measure: D~;
    xy: (J, 2) px and score: (J,) the 2D input; person_score: 0..1; box_xyxy: (4,) px or NaN."""

    vertices: np.ndarray
    joints: np.ndarray
    root: np.ndarray
    depth_measure: float
    xy: np.ndarray
    score: np.ndarray
    person_score: float
    box_xyxy: np.ndarray


@dataclass(frozen=True)
class SceneResult:
    """All people of one image, in the order of the input (not sorted by depth)."""

    name: str
    camera: Camera
    people: list
    dropped: int  # people given but left out: fewer than MIN_PRESENT_JOINTS confident joints
    trained: bool
    step: int


class Reconstructor:
    """2D people of one image + its camera -> SceneResult."""

    def __init__(self, model: str | Path = DEFAULT_MODEL, assets: str | Path = DEFAULT_ASSETS,
                 epsilon_px: float = EPSILON_PX, inter: str = "full", threads: int = DEFAULT_THREADS):
        self.assets: BodyAssets = load_body_assets(assets)
        self.net = MugNet(model, assets, threads)
        self.epsilon_px, self.inter = epsilon_px, inter

    def reconstruct(self, name: str, keypoints: Keypoints2D, camera: Camera) -> SceneResult:
        keep = (keypoints.score >= MIN_JOINT_SCORE).sum(1) >= MIN_PRESENT_JOINTS
        if (~keep).any():
            log.warning("%s: %d people with fewer than %d confident joints left out", name, int((~keep).sum()),
                        MIN_PRESENT_JOINTS)
        kp = Keypoints2D(keypoints.xy[keep], keypoints.score[keep], keypoints.person_score[keep],
                         keypoints.box_xyxy[keep])
        graph = build_scene_graph(kp.xy, kp.score, camera.width, camera.height, self.assets, self.epsilon_px,
                                  self.inter, self.net.whole_pose, camera=camera)
        out = self.net(graph)
        depth = measure_to_depth(out.depth_measure, camera.long_edge, camera.focal)
        roots = backproject(graph.xy_px[:, ROOT], depth, camera)
        full = self.assets.upsample(out.vertices)  # (N, V, 3) root-relative
        people = []
        for n in range(kp.num_people):
            verts = (full[n] + roots[n]).astype(np.float32)
            people.append(PersonMesh(verts, (self.assets.regressor @ verts).astype(np.float32), roots[n],
                                     float(out.depth_measure[n]), kp.xy[n], kp.score[n], float(kp.person_score[n]),
                                     kp.box_xyxy[n]))
        return SceneResult(name, camera, people, int((~keep).sum()), self.net.trained, self.net.step)


def _r(a, nd=4) -> list:
    return np.round(np.asarray(a, np.float64), nd).tolist()


def result_to_json(res: SceneResult, mesh_names: list[str], axes: str = "opencv") -> dict:
    """The documented result.json (see README): camera-space joints and roots in `axes`, metres."""
    t = export.AXES[axes]
    people = []
    for i, (p, mesh) in enumerate(zip(res.people, mesh_names)):
        box = None if not np.all(np.isfinite(p.box_xyxy)) else _r(p.box_xyxy, 2)
        people.append({
            "id": i, "score": round(p.person_score, 4), "bbox": box,
            "keypoints_2d": [[*_r(xy, 2), round(float(c), 4)] for xy, c in zip(p.xy, p.score)],
            "root_cam": _r(t @ p.root), "depth_measure": round(p.depth_measure, 6),
            "joints_3d_cam": _r(p.joints @ t.T), "mesh": mesh,
        })
    cam = res.camera
    return {"image": {"name": res.name, "width": cam.width, "height": cam.height},
            "camera": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in cam.to_json().items()},
            "axes": axes, "units": "m", "joints": list(JOINT_NAMES),
            "model": {"trained": res.trained, "step": res.step}, "dropped_people": res.dropped, "people": people}


def output_dir_for(out_root: Path, name: str) -> Path:
    """DIR/<image name without extension>; a relative sub-path in the name is kept, '..' and roots are not."""
    parts = [p for p in PurePosixPath(name.replace("\\", "/")).with_suffix("").parts if p not in ("", ".", "..", "/")]
    if not parts:
        raise MugError(f"image name {name!r} gives no output folder; name the image")
    return Path(out_root, *parts)


def preview_jpeg(res: SceneResult, faces: np.ndarray, image: np.ndarray | None = None, max_side: int = 1600) -> bytes:
    """preview.jpg: the meshes over the photo (grey when none) beside a bird's-eye view of the scene."""
    import cv2

    from . import render

    roots = np.array([p.root for p in res.people]).reshape(-1, 3)
    pic = render.preview(image, roots, [p.vertices for p in res.people], faces, res.camera)
    s = max_side / max(pic.shape[:2])
    if s < 1:
        pic = cv2.resize(pic, (round(pic.shape[1] * s), round(pic.shape[0] * s)), interpolation=cv2.INTER_AREA)
    return render.encode_jpeg(pic)


def write_result(out_root: Path, res: SceneResult, faces: np.ndarray, fmt: str = "obj",
                 axes: str = "opencv", extra_files: dict[str, bytes] | None = None) -> Path:
    """Write person_XX.<fmt>, scene.<fmt>, result.json (and extra_files, e.g. preview.jpg) into DIR/<name>/
    atomically; returns the folder."""
    if fmt not in export.EXPORTERS:
        raise MugError(f"format {fmt!r}: use one of {', '.join(export.EXPORTERS)}")
    t = export.AXES[axes]
    names = [f"person_{i:02d}.{fmt}" for i in range(len(res.people))]
    meshes = [(n.rsplit(".", 1)[0], p.vertices @ t.T, faces) for n, p in zip(names, res.people)]
    files = {n: export.EXPORTERS[fmt](v, f) for n, (_, v, f) in zip(names, meshes)}
    files[f"scene.{fmt}"] = export.export_scene(meshes, fmt)
    files["result.json"] = export.json_bytes(result_to_json(res, names, axes))
    files.update(extra_files or {})
    target = output_dir_for(out_root, res.name)
    export.write_directory_atomic(target, files)
    return target
