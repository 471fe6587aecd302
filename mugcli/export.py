"""What an image's folder holds, as bytes: mesh files (OBJ, PLY, GLB, NPZ) and result.json.

Axes: OBJ, PLY and NPZ hold the camera frame (OpenCV axes: x right, y down, z forward), metres, unless the user asks
for "opengl" (x right, y up, z backward). GLB holds glTF's own frame by definition (y up, metres: the "opengl" axes)
unless the user asks otherwise, so that every glTF viewer shows the people upright. result.json names the axes of
its numbers and of each file.

Writers return bytes (`export_<fmt>(vertices, faces) -> bytes`, EXPORTERS by suffix); an image's mesh files are
FileParts, made a person at a time as outputs.py writes them (a crowd's files never sit in memory whole); nothing
here touches the disk. OBJ, PLY and GLB are written by numpy in one
pass over the whole arrays (trimesh's OBJ text export took ~85 ms a person, and importing trimesh ~1 s); the OBJ
numbers are those of Python's "%.8f" of each coordinate (see _fixed8). The tests read every file back with trimesh.
"""
from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from .errors import MugError
from .gltf import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, glb_header, glb_index_type, glb_indices, pad4

SEEN_SCORE = 0.3
"""result.json's joints_seen: a joint scored this or more in the 2D was seen; the rest of the mesh is inferred
(align.PLACE_MIN_SCORE, the joints the placement fits)."""

AXES = {"opencv": np.diag([1.0, 1.0, 1.0]), "opengl": np.diag([1.0, -1.0, -1.0])}
FORMATS = ("obj", "ply", "glb", "npz", "none")
FORMAT_AXES = {"obj": "opencv", "ply": "opencv", "glb": "opengl", "npz": "opencv", "none": "opencv"}
"""The axes of each format's file when the user names none (--axes)."""


# --- mesh writers -----------------------------------------------------------------------------------------------

_QUADS = np.array([list(f"{i:04d}".encode()) for i in range(10_000)], np.uint8)  # "0000" .. "9999"


def _digits(values: np.ndarray, width: int) -> np.ndarray:
    """(n,) non-negative int64 -> (n, width) uint8 ASCII digits, right-aligned, leading zeros as spaces."""
    groups = -(-width // 4)
    blocks, v = [], values
    for _ in range(groups):
        blocks.append(_QUADS[v % 10_000])
        v = v // 10_000
    out = np.concatenate(blocks[::-1], axis=1)[:, groups * 4 - width:]
    ndig = np.ones(len(values), np.int64)
    for k in range(1, width):
        ndig += values >= 10 ** k
    out[np.arange(width)[None] < (width - ndig)[:, None]] = ord(" ")
    return out


def _fixed8(x: np.ndarray) -> np.ndarray:
    """(n,) float -> (n, w) uint8: each number as "%.8f" writes it, right-aligned in a fixed width with spaces.

    For float32 values (our vertices) x * 1e8 is exact in float64 (24 + 19 bits), so rint (half to even) gives the
    correctly rounded 8th decimal, as "%.8f" does."""
    x = np.asarray(x, np.float64)
    q = np.rint(x * 1e8)
    if not np.isfinite(q).all() or np.abs(q).max(initial=0) >= 9e17:
        raise MugError("mesh has NaN, infinite or huge coordinates; nothing written for it")
    a = np.abs(q).astype(np.int64)
    ipart = a // 100_000_000
    frac = a - ipart * 100_000_000
    iw = max(1, len(str(int(ipart.max(initial=0)))))
    ints = _digits(ipart, iw)
    body = np.concatenate([np.full((len(a), 1), ord(" "), np.uint8), ints], axis=1)
    # the sign just before the first digit; "%.8f" keeps the sign of -0.0 and of tiny negatives (-0.00000000)
    neg = np.flatnonzero(np.signbit(x))
    body[neg, (body[neg] == ord(" ")).sum(1) - 1] = ord("-")
    fr = np.concatenate([_QUADS[frac // 10_000], _QUADS[frac % 10_000]], axis=1)
    return np.concatenate([body, np.full((len(a), 1), ord("."), np.uint8), fr], axis=1)


def _lines(prefix: bytes, cols: list[np.ndarray]) -> bytes:
    """Rows of `prefix` + each column block (n, w_k) separated by one space, one line a row: the fixed-width
    padding is dropped (a space followed by a space), so the text is what "%.8f" / "%d" would print."""
    n = len(cols[0])
    parts = [np.frombuffer(prefix, np.uint8)[None].repeat(n, 0)]
    for c in cols:
        parts += [np.full((n, 1), ord(" "), np.uint8), c]
    parts.append(np.full((n, 1), ord("\n"), np.uint8))
    flat = np.concatenate(parts, axis=1).ravel()
    keep = np.ones(len(flat), bool)
    keep[:-1] = ~((flat[:-1] == 32) & (flat[1:] == 32))
    return flat[keep].tobytes()


def obj_vertex_lines(vertices: np.ndarray) -> bytes:
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    if not len(v):
        return b""
    f = _fixed8(v.ravel()).reshape(len(v), 3, -1)
    return _lines(b"v", [f[:, 0], f[:, 1], f[:, 2]])


_FACE_TEXT: dict[tuple[bytes, int], bytes] = {}
_FACE_TEXT_BYTES = 32 << 20  # what the kept face texts may hold (Anny's: 0.6 MB each, the first 50 scene positions)


def faces_key(faces: np.ndarray) -> bytes:
    """What obj_face_lines keeps a face array's text under (a hash of its values: 1 ms for Anny's)."""
    return hashlib.blake2b(np.asarray(faces, np.int64).reshape(-1, 3).tobytes(), digest_size=16).digest()


def obj_face_lines(faces: np.ndarray, offset: int = 0, fkey: bytes | None = None) -> bytes:
    """1-based "f a b c" lines of (F, 3) faces + offset; every person has the same faces, so the text of each
    (faces, offset) is made once per process and kept while they fit _FACE_TEXT_BYTES (one per scene position).
    fkey: faces_key(faces) when the caller has it (an image's files hash the faces once)."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    key = (fkey if fkey is not None else faces_key(f), int(offset))
    text = _FACE_TEXT.get(key)
    if text is None:
        f = f + (offset + 1)
        w = len(str(int(f.max(initial=0))))
        d = _digits(f.ravel(), w).reshape(len(f), 3, w)
        text = _lines(b"f", [d[:, 0], d[:, 1], d[:, 2]]) if len(f) else b""
        if sum(map(len, _FACE_TEXT.values())) + len(text) > _FACE_TEXT_BYTES:
            _FACE_TEXT.clear()
        _FACE_TEXT[key] = text
    return text


def export_obj(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """(V, 3) float metres, (F, 3) int -> Wavefront OBJ text (v lines, then 1-based f lines)."""
    return obj_vertex_lines(vertices) + obj_face_lines(faces)


def export_ply(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """(V, 3), (F, 3) -> binary little-endian PLY: float32 x y z, faces as uchar count + int32 indices."""
    v = np.ascontiguousarray(vertices, "<f4").reshape(-1, 3)
    if not np.isfinite(v).all():
        raise MugError("mesh has NaN or infinite coordinates; nothing written for it")
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    return _ply_header(len(v), len(f)) + v.tobytes() + _ply_faces(f)


def _ply_header(vertices: int, faces: int) -> bytes:
    return (f"ply\nformat binary_little_endian 1.0\nelement vertex {vertices}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {faces}\nproperty list uchar int vertex_indices\nend_header\n").encode()


def _ply_faces(f: np.ndarray) -> bytes:
    rec = np.empty(len(f), np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
    rec["n"], rec["i"] = 3, f
    return rec.tobytes()


def export_scene_glb(meshes: list[tuple[str, np.ndarray, np.ndarray]]) -> bytes:
    """[(name, vertices, faces), ...] (at least one) -> binary glTF 2.0 with a named node and mesh per person.

    Written with numpy: float32 positions (with their min/max, which glTF requires) and 16-bit indices where they fit
    (glb_indices) in one buffer, triangles, no materials. trimesh's exporter gives the same geometry but its import
    alone costs ~1 s (it pulls in scipy), more than the rest of a one-photo run (benchmarks/bench_pipeline.py)."""
    return b"".join(scene_glb_parts(meshes))


def bounds(v: np.ndarray) -> tuple[list, list]:
    """The per-column min and max of an (N, C) array as lists (a glTF accessor's "min", "max"): over the transposed
    copy, 20 times faster than v.min(0) on a (13718, 3) mesh (0.02 against 0.39 ms; axis-0 reductions of narrow
    arrays take numpy's slow path), the same values."""
    t = np.ascontiguousarray(np.asarray(v).T)
    return t.min(1).tolist(), t.max(1).tolist()


def scene_glb_parts(meshes: list[tuple[str, np.ndarray, np.ndarray]]) -> Iterator[bytes]:
    """export_scene_glb's bytes in order, a person's buffers at a time (its header is made from the sizes first)."""
    views, accessors, gmeshes, nodes, offset = [], [], [], [], 0
    for name, v, f in meshes:
        v = np.ascontiguousarray(v, "<f4").reshape(-1, 3)
        if not np.isfinite(v).all():
            raise MugError("mesh has NaN or infinite coordinates; nothing written for it")
        dtype, ctype = glb_index_type(len(v))  # the sizes first: the indices are made as they are written, below
        for nbytes, target in ((v.nbytes, ARRAY_BUFFER), (np.size(f) * np.dtype(dtype).itemsize, ELEMENT_ARRAY_BUFFER)):
            views.append({"buffer": 0, "byteOffset": offset, "byteLength": nbytes, "target": target})
            offset += nbytes + (-nbytes % 4)
        lo, hi = bounds(v) if len(v) else ([0.0] * 3, [0.0] * 3)
        accessors.append({"bufferView": len(views) - 2, "componentType": FLOAT, "count": len(v), "type": "VEC3",
                          "min": lo, "max": hi})
        accessors.append({"bufferView": len(views) - 1, "componentType": ctype, "count": int(np.size(f)),
                          "type": "SCALAR"})
        gmeshes.append({"name": name, "primitives": [{"attributes": {"POSITION": len(accessors) - 2},
                                                       "indices": len(accessors) - 1, "mode": 4}]})
        nodes.append({"name": name, "mesh": len(gmeshes) - 1})
    doc = {"asset": {"version": "2.0", "generator": "mugcli"}, "scene": 0,
           "scenes": [{"nodes": list(range(len(nodes)))}], "nodes": nodes, "meshes": gmeshes,
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": offset}]}
    yield glb_header(doc, offset)
    for _, v, f in meshes:
        yield pad4(np.ascontiguousarray(v, "<f4").tobytes(), b"\0")
        yield pad4(glb_indices(f, len(v))[0].tobytes(), b"\0")


def export_glb(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """(V, 3), (F, 3) -> binary glTF (one node)."""
    return export_scene_glb([("person", vertices, faces)])


EXPORTERS = {"obj": export_obj, "ply": export_ply, "glb": export_glb}
"""Per-person mesh writers by suffix; "npz" and "none" write no per-person files (see mesh_files)."""


def export_scene(meshes: list[tuple[str, np.ndarray, np.ndarray]], fmt: str) -> bytes:
    """Everyone in one file (at least one person): GLB keeps a node per person; OBJ/PLY concatenate the meshes."""
    return b"".join(scene_parts(meshes, fmt))


class _ImageText:
    """The OBJ text of one image's people, made once for both their person files and the scene file: each person's
    vertex lines (kept while they fit IMAGE_TEXT_BYTES: 0.45 MB a person) and the faces' key. Picklable: a worker
    process hands an image's FileParts to the parent in one piece, this shared."""

    def __init__(self, faces: np.ndarray):
        self.fkey = faces_key(faces)
        self.vertex_text: dict[int, bytes] = {}
        self.held = 0

    def vertex_lines(self, person: int, v: np.ndarray) -> bytes:
        text = self.vertex_text.get(person)
        if text is None:
            text = obj_vertex_lines(v)
            if self.held + len(text) <= IMAGE_TEXT_BYTES:
                self.vertex_text[person] = text
                self.held += len(text)
        return text


IMAGE_TEXT_BYTES = 16 << 20
"""The vertex text an image's OBJ files keep for the scene file (35 people of Anny's; the rest are made again)."""


def scene_parts(meshes: list[tuple[str, np.ndarray, np.ndarray]], fmt: str,
                text: _ImageText | None = None) -> Iterator[bytes]:
    """export_scene's bytes in order, a person at a time (what a crowd's scene file costs in memory); text: the
    image's OBJ text made for its person files (mesh_files)."""
    if fmt == "glb":
        yield from scene_glb_parts(meshes)
        return
    offsets = np.cumsum([0] + [len(v) for _, v, _ in meshes])[:-1]
    if fmt == "obj":
        for i, (_, v, _) in enumerate(meshes):
            yield obj_vertex_lines(v) if text is None else text.vertex_lines(i, v)
        for (_, _, f), o in zip(meshes, offsets):
            yield obj_face_lines(f, int(o), None if text is None else text.fkey)
        return
    yield _ply_header(sum(len(v) for _, v, _ in meshes), sum(len(f) for _, _, f in meshes))
    for _, v, _ in meshes:
        v = np.ascontiguousarray(v, "<f4").reshape(-1, 3)
        if not np.isfinite(v).all():
            raise MugError("mesh has NaN or infinite coordinates; nothing written for it")
        yield v.tobytes()
    for (_, _, f), o in zip(meshes, offsets):
        yield _ply_faces(np.asarray(f, np.int64).reshape(-1, 3) + o)


@dataclass(frozen=True, eq=False)
class FileParts:
    """A file made as it is written: make(*args) yields its bytes in order, so that an image's files never sit in
    memory whole (a crowd's OBJ files are 2 MB a person). Picklable (a module function and its arguments: worker
    processes hand them to the parent's writer); bytes(it) is the whole file."""

    make: Callable[..., Iterable[bytes]]
    args: tuple

    def parts(self) -> Iterator[bytes]:
        yield from self.make(*self.args)

    def __bytes__(self) -> bytes:
        return b"".join(self.parts())


def _person_parts(fmt: str, v: np.ndarray, faces: np.ndarray, text: _ImageText | None = None,
                  person: int = 0) -> Iterator[bytes]:
    if fmt == "obj":  # the face text is the same for everyone: made once (obj_face_lines)
        yield obj_vertex_lines(v) if text is None else text.vertex_lines(person, v)
        yield obj_face_lines(faces, 0, None if text is None else text.fkey)
    else:
        yield EXPORTERS[fmt](v, faces)


def mesh_files(fmt: str, vertices: list[np.ndarray], faces: np.ndarray, joints: list[np.ndarray],
               roots: list[np.ndarray]) -> dict[str, "bytes | FileParts"]:
    """The mesh files of one image in `fmt` ({file name: bytes or FileParts, made as written}); vertices, joints,
    roots already in the file's axes.

    obj/ply/glb: person_XX.<fmt> and scene.<fmt>; npz: people.npz (vertices (N, V, 3) float32, faces (F, 3) int32
    once, joints (N, J, 3) float32, roots (N, 3) float64); none: nothing. No people: no mesh files in any format."""
    if fmt not in FORMATS:
        raise MugError(f"format {fmt!r}: use one of {', '.join(FORMATS)}")
    if fmt == "none" or not vertices:
        return {}
    if fmt == "npz":
        buf = io.BytesIO()
        v = np.stack(vertices).astype(np.float32)
        if not np.isfinite(v).all():
            raise MugError("mesh has NaN or infinite coordinates; nothing written for it")
        np.savez(buf, vertices=v, faces=np.asarray(faces, np.int32), joints=np.stack(joints).astype(np.float32),
                 roots=np.stack(roots).astype(np.float64))
        return {"people.npz": buf.getvalue()}
    if not all(np.isfinite(v).all() for v in vertices):  # before anything is made (the files are made as written)
        raise MugError("mesh has NaN or infinite coordinates; nothing written for it")
    names = [f"person_{i:02d}" for i in range(len(vertices))]
    text = _ImageText(faces) if fmt == "obj" else None  # the vertex text made once for a person's and the scene file
    files: dict[str, bytes | FileParts] = {f"{n}.{fmt}": FileParts(_person_parts, (fmt, v, faces, text, i))
                                           for i, (n, v) in enumerate(zip(names, vertices))}
    files[f"scene.{fmt}"] = FileParts(scene_parts, ([(n, v, faces) for n, v in zip(names, vertices)], fmt, text))
    return files


# --- result.json ------------------------------------------------------------------------------------------------

def _r(a, nd=4) -> list:
    return np.round(np.asarray(a, np.float64), nd).tolist()


def result_to_json(res, mesh_names: list[str] | None, axes: str = "opencv", mesh_axes: str | None = None) -> dict:
    """The documented result.json of a pipeline.SceneResult: joints and roots in `axes`, metres; mesh_names: each
    person's mesh file (None: no per-person files); mesh_axes: the axes of the mesh files."""
    from .joints import JOINT_NAMES

    t = AXES[axes]
    people = []
    for i, p in enumerate(res.people):
        box = None if not np.all(np.isfinite(p.box_xyxy)) else _r(p.box_xyxy, 2)
        people.append({
            "id": i, "score": round(float(p.person_score), 4), "bbox": box,
            "keypoints_2d": np.concatenate([np.round(np.asarray(p.xy, np.float64), 2),
                                            np.round(np.asarray(p.score, np.float64), 4)[:, None]], 1).tolist(),
            "root_cam": _r(t @ p.root), "depth_measure": round(float(p.depth_measure), 6),
            "joints_3d_cam": _r(p.joints @ t.T), "mesh": None if mesh_names is None else mesh_names[i],
            "joints_seen": [bool(v) for v in (p.seen if p.seen is not None else p.score >= SEEN_SCORE)],
            "body_scale": round(float(p.scale), 4),
        })
        if getattr(p, "body", None) is not None:  # Reconstructor(rig=True): Anny's parameters (docs/rig.md)
            from .rig_export import body_model_json

            people[-1].update(body_model_json(p.body, i))
        if getattr(p, "layout_joints", None) is not None:  # the input layout's own joints (pipeline.py, issue 28)
            people[-1]["joints_3d_layout"] = _r(p.layout_joints @ t.T)
    cam = res.camera
    return {"image": {"name": res.name, "width": cam.width, "height": cam.height},
            "camera": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in cam.to_json().items()},
            "axes": axes, "mesh_axes": mesh_axes or axes, "units": "m", "joints": list(JOINT_NAMES),
            "model": {"trained": res.trained, "step": res.step, "align_steps": res.align_steps,
                      "placed": bool(getattr(res, "placed", False))},
            "dropped_people": res.dropped, "people_found": res.found,
            "left_out": {"too_few_joints": res.dropped, "duplicates": res.duplicates, "over_max_people": res.over_max},
            **layout_json(getattr(res, "layout", None)), "people": people}


def layout_json(layout: str | None) -> dict:
    """result.json's "layout" and "layout_joints" (the names of each person's "joints_3d_layout"): the input's keypoint
    layout, {} when there is none (photos)."""
    from .joints import LAYOUTS

    return {} if layout is None else {"layout": layout, "layout_joints": list(LAYOUTS[layout])}


def result_files(res, faces: np.ndarray, fmt: str = "obj", axes: str | None = None) -> dict[str, "bytes | FileParts"]:
    """All files of one pipeline.SceneResult but the preview: the mesh files in `fmt` (FileParts: made as written)
    and result.json ({name: bytes or FileParts}).
    axes: None for each format's own (FORMAT_AXES: camera axes, glTF's for GLB); result.json's numbers are in
    `axes` (camera axes when None)."""
    mesh_axes = axes or FORMAT_AXES.get(fmt, "opencv")
    t = AXES[mesh_axes]
    files = mesh_files(fmt, [p.vertices @ t.T for p in res.people], faces, [p.joints @ t.T for p in res.people],
                       [t @ p.root for p in res.people])
    names = [n for n in files if n.startswith("person_")] or None
    if fmt == "npz" and res.people:
        names = [f"people.npz#{i}" for i in range(len(res.people))]
    if any(getattr(p, "body", None) is not None for p in res.people):  # rig.glb and person_XX.bvh (docs/rig.md)
        from .rig_export import rig_files

        files.update(rig_files(res, faces))
    files["result.json"] = json_bytes(result_to_json(res, names, axes or "opencv", mesh_axes))
    return files


def json_bytes(obj) -> bytes:
    """Standard JSON (no NaN or Infinity: a value that is not finite is a bug upstream and raises MugError), ASCII,
    indented one space a level as json.dumps(indent=1) writes it, but each list without an object in it on one line
    (a person's 19 joints: one line, not 76): those lines are json's C encoder's, which json.dumps with an indent never
    uses (a result.json of 4 people, made and written: 1.1-1.8 -> 0.4-0.7 ms, benchmarks/bench_numpy_stages.py)."""
    out: list[str] = []
    try:
        _json_parts(obj, 0, out)
    except ValueError as exc:
        raise MugError("result has a value that is not finite (NaN or infinity); nothing written for it") from exc
    out.append("\n")
    return "".join(out).encode()


_JSON_LINE = json.JSONEncoder(allow_nan=False)  # no indent: the C encoder, separators ", " and ": "


def _no_object(items) -> bool:
    """True when no dict is in the list (at any depth)."""
    for x in items:
        t = type(x)
        if t is float or t is int or t is str or t is bool or x is None:
            continue
        if isinstance(x, dict) or (isinstance(x, (list, tuple)) and not _no_object(x)):
            return False
    return True


def _json_key(k) -> str:
    """A key as json.dumps writes it (it turns numbers, booleans and None into strings)."""
    if isinstance(k, str):
        return _JSON_LINE.encode(k)
    if k is None or isinstance(k, (bool, int, float)):
        return '"' + _JSON_LINE.encode(k) + '"'
    raise TypeError(f"keys must be str, int, float, bool or None, not {type(k).__name__}")


def _json_parts(obj, level: int, out: list[str]) -> None:
    """json_bytes' text of obj at indent level `level`, appended to out."""
    if isinstance(obj, dict) and obj:
        pad = "\n" + " " * (level + 1)
        sep = "{"
        for k, v in obj.items():
            out.append(sep + pad + _json_key(k) + ": ")
            _json_parts(v, level + 1, out)
            sep = ","
        out.append("\n" + " " * level + "}")
    elif isinstance(obj, (list, tuple)) and obj and not _no_object(obj):
        pad = "\n" + " " * (level + 1)
        sep = "["
        for v in obj:
            out.append(sep + pad)
            _json_parts(v, level + 1, out)
            sep = ","
        out.append("\n" + " " * level + "]")
    else:
        out.append(_JSON_LINE.encode(obj))
