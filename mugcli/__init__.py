"""mugcli: 3D body meshes of everyone in a photo, in camera space (MUG, multi-human graph network), CPU-only.

The library in two calls:

    import mugcli
    scene = mugcli.reconstruct("photo.jpg")             # detector-free 2D stage -> MUG -> camera-space meshes
    for person in scene.people:
        person.vertices, person.joints, person.root     # (13718, 3), (19, 3), (3,) metres, OpenCV camera axes
    mugcli.write(scene, "meshes/", fmt="glb")           # the folder `mug infer` writes

    scene = mugcli.reconstruct_poses(xy, score, width=1280, height=720)   # 2D poses you already have

`import mugcli` is light: the models load on the first call and stay loaded (one Reconstructor per process).
The arguments are checked as `mug infer` checks its options and poses files (the same functions: poses.py), and
every problem is a MugError naming the argument. Data flow and stages: docs/architecture.md; each stage module
stays usable on its own (stage2d.Stage2D, pipeline.Reconstructor, export.result_files, ...).
"""
from __future__ import annotations  # noqa: I001  (terminal first: Ctrl-C while `mug` starts exits 130)

from . import terminal  # noqa: F401
import re
from contextlib import contextmanager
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


@contextmanager
def _library_errors():
    """MugErrors of the stages say `--out`, `--model`... where the CLI gave the value; a library caller gave an
    argument: the message names it (out, model) instead."""
    try:
        yield
    except MugError as exc:
        msg = re.sub(r"(?<![\w-])--([a-z][a-z-]*)", lambda m: m.group(1).replace("-", "_"), str(exc))
        if msg == str(exc):
            raise
        raise MugError(msg) from exc


def _py(value):
    """A numpy scalar as the Python number it holds (the checks of poses.py take Python numbers); else unchanged."""
    return value.item() if isinstance(value, np.generic) else value


def _checked_threads(threads):
    from .runtime import MAX_THREADS

    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int)
                                or not 0 <= threads <= MAX_THREADS):
        raise MugError(f"threads = {threads!r}: give a whole number from 0 to {MAX_THREADS} (0 or None: automatic)")
    return threads


def _camera(width: int, height: int, focal, fov, intrinsics, exif_px=None) -> Camera:
    """make_camera after the checks `mug infer` makes of --intrinsics, --focal and --fov (poses.parse_intrinsics,
    camera.Camera and camera.focal_from_fov): one MugError line for a bad value."""
    from .poses import parse_intrinsics

    if isinstance(intrinsics, dict):  # numpy numbers are numbers here
        intrinsics = {key: _py(v) for key, v in intrinsics.items()}
    k = parse_intrinsics(intrinsics, "camera", (width, height))
    for name, value in (("focal", focal), ("fov", fov)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float, np.number))):
            raise MugError(f"{name} = {value!r}: give a number ({'pixels' if name == 'focal' else 'degrees'})")
    return make_camera(width, height, None if focal is None else float(focal), k, exif_px,
                       None if fov is None else float(fov))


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
                threads: int | None = None, rig: bool = False) -> "SceneResult":
    """A photo (JPEG, PNG, BMP, WEBP) -> SceneResult: everyone's camera-space mesh, joints and root, and the camera.
    rig=True: each person also carries Anny's fitted pose and shape (person.body, a rig.BodyParams; docs/rig.md),
    and `write` adds rig.glb and person_XX.bvh.

    The camera: intrinsics {"fx", "fy", "cx", "cy"} px, else focal (px), else fov (degrees across the long side),
    else the photo's EXIF focal length, else a 60 degree field of view. stage: "bottom-up" (default) or
    "top-down". Raises MugError for a file that is not a readable image."""
    from .images import exif_focal_px, read_photo

    with _library_errors():
        threads = _checked_threads(threads)
        image, w, h = read_photo(photo)  # a large photo decoded reduced; its people back in its own pixels
        camera = _camera(w, h, focal, fov, intrinsics, exif_focal_px(photo, w, h))
        people = _stage(stage, threads)(image).scaled(w / image.shape[1], h / image.shape[0])
        scene = _reconstructor(None if model is None else str(model), threads).reconstruct(Path(photo).name,
                                                                                           people, camera)
        return _with_rig(scene) if rig else scene


def reconstruct_poses(xy: np.ndarray, score: np.ndarray, width: int, height: int, *, name: str = "image",
                      layout: str = "coco17", focal: float | None = None, fov: float | None = None,
                      intrinsics: dict | None = None, model: str | Path | None = None,
                      threads: int | None = None, rig: bool = False, exact_2d: bool = False) -> "SceneResult":
    """2D poses you already have -> SceneResult. xy: (N, K, 2) pixels, score: (N, K) 0..1, in `layout`'s joint order
    (joints.LAYOUTS: coco17, h36m17, mpii16, mpi17, body25, halpe26, mug19); one person may be xy (K, 2), score (K,);
    width, height: the image's size in pixels. Checked as a poses file's entry is (poses.keypoints_from_rows): finite
    keypoints near the image, scores clipped to 0..1, at most MAX_PEOPLE people; a bad one raises MugError;
    rig: as in reconstruct; exact_2d: the 2D is exact (ground truth, annotations, projected mocap), not a 2D
    detector's (the network is told: docs/accuracy.md). The result's people also hold their joints in that layout
    (PersonMesh.layout_joints)."""
    from .constants import MAX_PEOPLE
    from .joints import LAYOUTS
    from .keypoints import Keypoints2D
    from .poses import _side, _too_many, keypoints_from_rows

    with _library_errors():
        threads = _checked_threads(threads)
        size = (_side(_py(width), "width"), _side(_py(height), "height"))
        if layout not in LAYOUTS:
            raise MugError(f"layout {layout!r} is unknown; use one of {', '.join(LAYOUTS)}")
        try:
            xy, score = np.asarray(xy, np.float64), np.asarray(score, np.float64)
        except (TypeError, ValueError) as exc:
            raise MugError(f"poses: xy and score must be arrays of numbers ({exc})") from exc
        if xy.ndim == 2 and score.ndim == 1:  # one person
            xy, score = xy[None], score[None]
        k = len(LAYOUTS[layout])
        if xy.ndim != 3 or xy.shape[1:] != (k, 2) or score.shape != xy.shape[:2]:
            raise MugError(f"poses: xy has shape {xy.shape} and score {score.shape}; layout {layout} wants xy "
                           f"(N, {k}, 2) and score (N, {k}) pixels and 0..1 in its joint order")
        if len(xy) > MAX_PEOPLE:
            raise _too_many("poses", len(xy))
        rows = np.concatenate([xy, score[..., None]], axis=-1)
        people19 = [keypoints_from_rows(r, f"poses: person {i}", layout, size) for i, r in enumerate(rows)]
        n = len(people19)
        xy19 = np.array([p[0] for p in people19], np.float32).reshape(n, -1, 2)
        s19 = np.array([p[1] for p in people19], np.float32).reshape(n, -1)
        people = Keypoints2D(xy19, s19, s19.mean(1) if n else np.zeros(0, np.float32),
                             np.full((n, 4), np.nan, np.float32))
        camera = _camera(*size, focal, fov, intrinsics)
        scene = _reconstructor(None if model is None else str(model), threads).reconstruct(
            name, people, camera, layout=layout, exact_2d=bool(exact_2d))
        return _with_rig(scene) if rig else scene


def _with_rig(scene: "SceneResult") -> "SceneResult":
    """The scene with each person's Anny pose and shape fitted (rig_fit.fit_people), on the loaded network's
    results (one Reconstructor for both)."""
    from dataclasses import replace

    from .body import load_body_assets
    from .rig_fit import fit_people

    return replace(scene, people=fit_people(scene.people, load_body_assets()))


def write(scene: "SceneResult", out: str | Path, fmt: str = "obj", axes: str | None = None,
          preview: bool = False, image: np.ndarray | None = None) -> Path:
    """Write a SceneResult as `mug infer` does: out/<image name>/ with the mesh files, result.json (and preview.jpg);
    returns that folder. fmt: one of export.FORMATS; axes: None for each format's own (camera axes; glTF's for GLB),
    or one of export.AXES ("opencv", "opengl"); image: the photo under the preview, (H, W, 3) uint8 BGR of the
    scene's size. A bad argument raises MugError."""
    from . import export, outputs
    from .body import load_body_assets
    from .render import preview_jpeg

    if fmt not in export.FORMATS:
        raise MugError(f"fmt = {fmt!r}: use one of {', '.join(export.FORMATS)}")
    if axes is not None and axes not in export.AXES:
        raise MugError(f"axes = {axes!r}: use one of {', '.join(export.AXES)}, or None for each format's own")
    if image is not None:
        shape = getattr(image, "shape", None)
        want = (scene.camera.height, scene.camera.width, 3)
        if shape != want or getattr(image, "dtype", None) != np.uint8:
            raise MugError(f"image: {shape} {getattr(image, 'dtype', type(image).__name__)}; give the photo as "
                           f"({want[0]}, {want[1]}, 3) uint8 BGR (cv2.imread) or None")
    with _library_errors():
        faces = load_body_assets().faces
        files = export.result_files(scene, faces, fmt, axes)
        if preview:
            files["preview.jpg"] = preview_jpeg(scene, faces, image)
        if not str(out).strip():  # Path("") is "." and would write into the working folder
            raise MugError("out is empty; give a folder (it is created if missing)")
        out = outputs.check_output_root(Path(out))
        return outputs.write_result_folder(out, outputs.folder_parts(scene.name), files)


def __getattr__(name: str):  # the result types, without importing the pipeline at `import mugcli`
    if name in ("SceneResult", "PersonMesh"):
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(name)
