"""mugcli: 3D body meshes of everyone in a photo, in camera space (MUG, multi-human graph network), CPU-only.

The library in two calls:

    import mugcli
    scene = mugcli.reconstruct("photo.jpg")             # detector-free 2D stage -> MUG -> camera-space meshes
    for person in scene.people:
        person.vertices, person.joints, person.root     # (13718, 3), (19, 3), (3,) metres, OpenCV camera axes
    mugcli.write(scene, "meshes/", fmt="glb")           # the folder `mug infer` writes

    scene = mugcli.reconstruct_poses(xy, score, width=1280, height=720)   # 2D poses you already have

`import mugcli` is light: the models load on the first call and stay loaded (one Reconstructor per process).
Data flow and stages: DESIGN.md; each stage module stays usable on its own (stage2d.Stage2D, pipeline.Reconstructor,
export.mesh_files, ...).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .camera import Camera, make_camera
from .errors import MugError
from .joints import JOINT_NAMES

if TYPE_CHECKING:
    from .pipeline import SceneResult

__all__ = ["Camera", "JOINT_NAMES", "MugError", "SceneResult", "PersonMesh", "reconstruct", "reconstruct_poses",
           "write", "__version__"]
__version__ = "0.2.0"


@lru_cache(maxsize=2)
def _reconstructor(model: str | None, threads: int | None):
    from .pipeline import Reconstructor

    kw = {} if model is None else {"model": model}
    if threads:
        kw["threads"] = threads
    return Reconstructor(**kw)


@lru_cache(maxsize=4)
def _stage(stage: str | None, threads: int | None):
    from .runtime import DEFAULT_THREADS
    from .stage2d import Stage2D

    return Stage2D(stage=stage, threads=threads or DEFAULT_THREADS)


def reconstruct(photo: str | Path, *, focal: float | None = None, fov: float | None = None,
                intrinsics: dict | None = None, stage: str | None = None, model: str | Path | None = None,
                threads: int | None = None) -> "SceneResult":
    """A photo (JPEG, PNG, BMP, WEBP) -> SceneResult: everyone's camera-space mesh, joints and root, and the camera.

    The camera: intrinsics {"fx", "fy", "cx", "cy"} px, else focal (px), else fov (degrees across the long side),
    else the photo's EXIF focal length, else a 60 degree field of view. stage: "bottom-up" (default) or
    "top-down". Raises MugError for a file that is not a readable image."""
    from .images import exif_focal_px, read_image

    image = read_image(photo)
    h, w = image.shape[:2]
    people = _stage(stage, threads)(image)
    camera = make_camera(w, h, focal, intrinsics, exif_focal_px(photo, w, h), fov)
    return _reconstructor(None if model is None else str(model), threads).reconstruct(Path(photo).name, people,
                                                                                      camera)


def reconstruct_poses(xy: np.ndarray, score: np.ndarray, width: int, height: int, *, name: str = "image",
                      layout: str = "coco17", focal: float | None = None, fov: float | None = None,
                      intrinsics: dict | None = None, model: str | Path | None = None,
                      threads: int | None = None) -> "SceneResult":
    """2D poses you already have -> SceneResult. xy: (N, K, 2) pixels, score: (N, K) 0..1, in `layout`'s joint order
    (joints.LAYOUTS: coco17, h36m17, mpii16, mpi17, body25, halpe26, mug19); width, height: the image's size in
    pixels. The result's people also hold their joints in that layout (PersonMesh.layout_joints)."""
    from .joints import layout_to_19
    from .keypoints import Keypoints2D

    xy = np.asarray(xy, np.float32)
    score = np.asarray(score, np.float32)
    try:
        xy19, s19 = layout_to_19(xy.reshape(-1, *xy.shape[-2:]), score.reshape(-1, score.shape[-1]), layout)
    except ValueError as exc:
        raise MugError(f"poses: {exc}; give xy (N, K, 2) and score (N, K) in that layout's order") from exc
    n = len(xy19)
    people = Keypoints2D(xy19, s19, s19.mean(1) if n else np.zeros(0, np.float32), np.full((n, 4), np.nan, np.float32))
    camera = make_camera(int(width), int(height), focal, intrinsics, None, fov)
    return _reconstructor(None if model is None else str(model), threads).reconstruct(name, people, camera,
                                                                                      layout=layout)


def write(scene: "SceneResult", out: str | Path, fmt: str = "obj", axes: str | None = None,
          preview: bool = False, image: np.ndarray | None = None) -> Path:
    """Write a SceneResult as `mug infer` does: out/<image name>/ with the mesh files, result.json (and preview.jpg);
    returns that folder. axes: None for each format's own (camera axes; glTF's for GLB)."""
    from . import export, outputs
    from .body import load_body_assets
    from .render import preview_jpeg

    faces = load_body_assets().faces
    files = export.result_files(scene, faces, fmt, axes)
    if preview:
        files["preview.jpg"] = preview_jpeg(scene, faces, image)
    out = outputs.check_output_root(Path(out))
    return outputs.write_result_folder(out, outputs.folder_parts(scene.name), files)


def __getattr__(name: str):  # the result types, without importing the pipeline at `import mugcli`
    if name in ("SceneResult", "PersonMesh"):
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(name)
