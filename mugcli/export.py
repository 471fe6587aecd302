"""Writers: meshes as OBJ / PLY / GLB bytes (trimesh), and the one helper that touches the disk.

Vertices are written as given: camera frame (OpenCV axes: x right, y down, z forward), metres.
Blender and most viewers are y-up: there the people appear upside down unless rotated 180 degrees
about x (`mug infer --axes opengl` writes x right, y up, z backward instead).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

AXES = {"opencv": np.diag([1.0, 1.0, 1.0]), "opengl": np.diag([1.0, -1.0, -1.0])}


def _mesh(vertices: np.ndarray, faces: np.ndarray):
    import trimesh

    return trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)


def export_obj(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """(V, 3) float metres, (F, 3) int -> Wavefront OBJ text."""
    return _mesh(vertices, faces).export(file_type="obj", include_normals=False, include_texture=False).encode()


def export_ply(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """(V, 3), (F, 3) -> binary little-endian PLY."""
    return _mesh(vertices, faces).export(file_type="ply", encoding="binary")


def export_glb(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """(V, 3), (F, 3) -> binary glTF."""
    import trimesh

    return trimesh.Scene(_mesh(vertices, faces)).export(file_type="glb")


def export_scene_glb(meshes: list[tuple[str, np.ndarray, np.ndarray]]) -> bytes:
    """[(name, vertices, faces), ...] -> one GLB with a named node per person."""
    import trimesh

    scene = trimesh.Scene()
    for name, v, f in meshes:
        scene.add_geometry(_mesh(v, f), node_name=name, geom_name=name)
    return scene.export(file_type="glb")


EXPORTERS = {"obj": export_obj, "ply": export_ply, "glb": export_glb}


def export_scene(meshes: list[tuple[str, np.ndarray, np.ndarray]], fmt: str) -> bytes:
    """Everyone in one file: GLB keeps a node per person; OBJ/PLY concatenate the meshes."""
    if fmt == "glb":
        return export_scene_glb(meshes)
    if not meshes:
        return EXPORTERS[fmt](np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    offsets = np.cumsum([0] + [len(v) for _, v, _ in meshes])[:-1]
    verts = np.concatenate([v for _, v, _ in meshes])
    faces = np.concatenate([f + o for (_, _, f), o in zip(meshes, offsets)])
    return EXPORTERS[fmt](verts, faces)


def write_atomic(path: Path, data: bytes) -> None:
    """Write bytes to path through a temporary file beside it, so a reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_directory_atomic(target: Path, files: dict[str, bytes]) -> None:
    """Create directory `target` holding exactly `files` ({name: bytes}); built aside, then renamed,
    so an interrupted run leaves either the old directory or the complete new one."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp"))
    try:
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        if target.exists():
            old = target.with_name(f".{target.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=1) + "\n").encode()
