"""Rigged people as bytes: a skinned, camera-placed glTF 2.0 binary (GLB) and BVH motion, from rig.BodyParams.

GLB (glTF's axes: y up, x right, z toward the viewer; metres): per person a node `person_XX` holding Anny's 104
bones as a node hierarchy (names = Anny's bone names), a skinned mesh node `person_XX_mesh` at the scene's root
(glTF ignores a skinned mesh node's own transform), inverse bind matrices of the rest skeleton, 4 joints and weights
per vertex; the joints' rotations and the root's translation hold the photo's pose, and the camera sits at the
origin looking down -z (a glTF camera node with the photo's vertical field of view and aspect ratio; the full
intrinsics in its `extras`). The rest pose stands upright (y up, facing +z). write_animated_glb adds one glTF
animation (the bones' rotations and the root's translation over time, LINEAR).

BVH: the same skeleton (OFFSETs of the rest skeleton, y up, facing +z, metres), the root's position and every
bone's rotation as ZXY Euler angles in degrees, in glTF's axes; optional marker joints `mug_<joint>` (rigid
children of the bone that carries each of the 19 joints) for comparing with result.json's joints.

Nothing here touches the disk; outputs.py writes. The tests read the files with the Khronos glTF validator,
Blender, bvhio and our own BVH reader (train/bvh.py).
"""
from __future__ import annotations

import math

import numpy as np

from .errors import MugError
from .gltf import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, UNSIGNED_BYTE, glb_header, glb_indices, pad4
from .rig import BodyParams, RigAssets, Track, forward_kinematics, matrix_to_quat, rest_body, skin

# Anny's rest frame (x left of the subject, y behind, z up) -> glTF's (y up, the subject facing +z)
ANNY_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# camera frame (OpenCV: y down, z forward) -> glTF's camera frame (y up, z backward)
CAM_TO_GLTF = np.diag([1.0, -1.0, -1.0])
END_SITE_M = 0.05  # a leaf bone's BVH End Site: this far along the bone


def _globals(rig: RigAssets, track: Track, vertices: bool = True):
    """Per frame the bones' global poses in glTF's axes: rotations (T, B, 3, 3), positions (T, B, 3); and the rest
    skeleton in glTF's axes: orientations (B, 3, 3), heads (B, 3), and the rest body (no vertices unless asked)."""
    rest = rest_body(rig, track.shape, None if vertices else np.zeros(0, np.int64))
    (W_rot, W_t), skinning = forward_kinematics(rig, rest, track.rotations, track.translations)
    return CAM_TO_GLTF @ W_rot, W_t @ CAM_TO_GLTF.T, ANNY_TO_GLTF @ rest.orientations, \
        rest.heads @ ANNY_TO_GLTF.T, rest, skinning


def _locals(rig: RigAssets, rot: np.ndarray, pos: np.ndarray):
    """Global poses (..., B, 3, 3), (..., B, 3) -> each bone's pose in its parent's frame (the root's: global)."""
    par = np.maximum(rig.parents, 0)
    prt = np.swapaxes(rot[..., par, :, :], -1, -2)
    lrot = prt @ rot
    lpos = np.einsum("...bij,...bj->...bi", prt, pos - pos[..., par, :])
    lrot[..., 0, :, :], lpos[..., 0, :] = rot[..., 0, :, :], pos[..., 0, :]
    return lrot, lpos


def exact_rest_vertices(rig: RigAssets, rest_vertices: np.ndarray, vertices: np.ndarray, skinning) -> np.ndarray:
    """Rest vertices (Anny's frame) that the frame-0 pose skins onto `vertices` (camera frame) exactly: each vertex
    through the inverse of its blended transform (where that is near-singular, the model's own rest vertex)."""
    S, t = skinning[0][0].reshape(-1, 9), skinning[1][0]
    w, idx = rig.skin_weights, rig.skin_indices
    A = sum(w[:, k, None] * S[idx[:, k]] for k in range(idx.shape[1])).T        # 9 x (V,): the blended matrices
    r = (np.asarray(vertices, np.float64) - sum(w[:, k, None] * t[idx[:, k]] for k in range(idx.shape[1]))).T
    a, b, c, d, e, f, g, h, i = A
    co = (e * i - f * h, c * h - b * i, b * f - c * e,      # the adjugate, row by row
          f * g - d * i, a * i - c * g, c * d - a * f,
          d * h - e * g, b * g - a * h, a * e - b * d)
    det = a * co[0] + b * co[3] + c * co[6]
    ok = det > 0.05  # blended rotations collapse (det -> 0) only where two bones turn far apart
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    x = np.stack([(co[3 * k] * r[0] + co[3 * k + 1] * r[1] + co[3 * k + 2] * r[2]) * inv for k in range(3)], 1)
    rest = np.where(ok[:, None], x, rest_vertices)
    return rest


class _Glb:
    """A growing glTF document and its binary buffer."""

    def __init__(self):
        self.doc = {"asset": {"version": "2.0", "generator": "mugcli"}, "scene": 0, "scenes": [{"nodes": []}],
                    "nodes": [], "meshes": [], "accessors": [], "bufferViews": [], "buffers": [], "skins": []}
        self.blobs, self.offset = [], 0

    def accessor(self, array: np.ndarray, ctype: int, kind: str, target: int | None = None, minmax: bool = False,
                 normalized: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": self.offset, "byteLength": len(data)}
        if target:
            view["target"] = target
        self.doc["bufferViews"].append(view)
        self.blobs.append(pad4(data, b"\0"))
        self.offset += len(self.blobs[-1])
        n = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[kind]
        acc = {"bufferView": len(self.doc["bufferViews"]) - 1, "componentType": ctype,
               "count": int(array.size // n), "type": kind}
        if normalized:
            acc["normalized"] = True
        if minmax:
            cols = np.asarray(array, np.float64).reshape(-1, n).T.copy()  # rows: fast reductions (export.bounds)
            acc["min"], acc["max"] = cols.min(1).tolist(), cols.max(1).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def node(self, node: dict, root: bool = False) -> int:
        self.doc["nodes"].append(node)
        i = len(self.doc["nodes"]) - 1
        if root:
            self.doc["scenes"][0]["nodes"].append(i)
        return i

    def bytes(self) -> bytes:
        doc = {k: v for k, v in self.doc.items() if v != []}
        doc["buffers"] = [{"byteLength": self.offset}]
        binary = b"".join(self.blobs)
        return glb_header(doc, len(binary)) + binary


def _camera_node(g: _Glb, camera) -> None:
    if camera is None:
        return
    yfov = 2.0 * math.atan(camera.height / (2.0 * camera.fy))
    g.doc["cameras"] = [{"type": "perspective", "name": "camera",
                         "perspective": {"yfov": yfov, "aspectRatio": camera.width * camera.fy / (camera.height
                                                                                                  * camera.fx),
                                         "znear": 0.01, "zfar": 1000.0},
                         "extras": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
                                    "width": camera.width, "height": camera.height}}]
    g.node({"name": "camera", "camera": 0}, root=True)


def _trs(q: np.ndarray, t: np.ndarray) -> dict:
    return {"rotation": [float(x) for x in q], "translation": [float(x) for x in t]}


def write_rigged_glb(rig: RigAssets, faces: np.ndarray, tracks: list[Track], camera=None,
                     exact_vertices: list | None = None, fps: float | None = None) -> bytes:
    """Skinned GLB of everyone (module docstring). tracks: one Track per person (T = 1 for a photo; T > 1 adds an
    animation at `fps`, required then); exact_vertices: per person None or the (V, 3) camera-space mesh that frame
    0 must show exactly (the bind mesh is then that mesh carried back to rest: exact_rest_vertices)."""
    if not tracks:
        raise MugError("rigged GLB: no people to write")
    T = len(tracks[0].rotations)
    if any(len(tr.rotations) != T or len(tr.translations) != T for tr in tracks):
        raise MugError("rigged GLB: every track needs the same number of frames; pad or split the tracks")
    if T > 1 and not (fps and fps > 0):
        raise MugError(f"rigged GLB: an animation needs fps > 0, got {fps}")
    g = _Glb()
    _camera_node(g, camera)
    faces_acc = g.accessor(*glb_indices(np.asarray(faces).ravel(), len(rig.vertices_mean)), "SCALAR",
                           ELEMENT_ARRAY_BUFFER)
    w = rig.skin_weights.astype("<f4")
    joints_acc = None
    anim = {"channels": [], "samplers": []} if T > 1 else None
    time_acc = g.accessor((np.arange(T) / fps).astype("<f4"), FLOAT, "SCALAR", minmax=True) if T > 1 else None
    for p, tr in enumerate(tracks):
        rot, pos, rest_rot, rest_pos, rest, skinning = _globals(rig, tr)
        lrot, lpos = _locals(rig, rot, pos)
        q = matrix_to_quat(lrot)                     # (T, B, 4)
        verts = rest.vertices if exact_vertices is None or exact_vertices[p] is None else \
            exact_rest_vertices(rig, rest.vertices, exact_vertices[p], skinning)
        verts = verts @ ANNY_TO_GLTF.T
        if not np.isfinite(verts).all() or not np.isfinite(lpos).all():
            raise MugError(f"{tr.name}: rig has NaN or infinite values; nothing written for it")
        first = len(g.doc["nodes"])
        bones = [g.node({"name": name, **_trs(q[0, b], lpos[0, b])}) for b, name in enumerate(rig.bone_names)]
        for b in range(1, rig.num_bones):
            g.doc["nodes"][first + rig.parents[b]].setdefault("children", []).append(bones[b])
        g.node({"name": tr.name, "children": [bones[0]]}, root=True)
        ibm = np.zeros((rig.num_bones, 4, 4))
        ibm[:, :3, :3] = np.swapaxes(rest_rot, -1, -2)
        ibm[:, :3, 3] = -np.einsum("bji,bj->bi", rest_rot, rest_pos)
        ibm[:, 3, 3] = 1.0
        ibm_acc = g.accessor(np.swapaxes(ibm, -1, -2).astype("<f4"), FLOAT, "MAT4")  # column-major
        g.doc["skins"].append({"name": tr.name, "inverseBindMatrices": ibm_acc, "joints": bones,
                               "skeleton": len(g.doc["nodes"]) - 1})
        if joints_acc is None:
            joints_acc = g.accessor(np.where(w > 0, rig.skin_indices, 0).astype("u1"), UNSIGNED_BYTE, "VEC4",
                                    ARRAY_BUFFER)
            weights_acc = g.accessor(w, FLOAT, "VEC4", ARRAY_BUFFER)
        pos_acc = g.accessor(verts.astype("<f4"), FLOAT, "VEC3", ARRAY_BUFFER, minmax=True)
        g.doc["meshes"].append({"name": tr.name, "primitives": [{
            "attributes": {"POSITION": pos_acc, "JOINTS_0": joints_acc, "WEIGHTS_0": weights_acc},
            "indices": faces_acc, "mode": 4}]})
        g.node({"name": f"{tr.name}_mesh", "mesh": len(g.doc["meshes"]) - 1, "skin": len(g.doc["skins"]) - 1},
               root=True)
        if anim is not None:
            for b in range(rig.num_bones):
                _channel(g, anim, time_acc, bones[b], "rotation", q[:, b].astype("<f4"), "VEC4")
            _channel(g, anim, time_acc, bones[0], "translation", lpos[:, 0].astype("<f4"), "VEC3")
    if anim is not None:
        anim["name"] = "motion"
        g.doc["animations"] = [anim]
    return g.bytes()


def _channel(g: _Glb, anim: dict, time_acc: int, node: int, path: str, values: np.ndarray, kind: str) -> None:
    anim["samplers"].append({"input": time_acc, "output": g.accessor(values, FLOAT, kind), "interpolation": "LINEAR"})
    anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": path}})


def write_animated_glb(rig: RigAssets, faces: np.ndarray, tracks: list[Track], fps: float, camera=None) -> bytes:
    """A video's people as one skinned, animated GLB: each Track (T, B, 3, 3) rotations, (T, 3) root translations,
    one shape; frames at `fps`."""
    return write_rigged_glb(rig, faces, tracks, camera, None, fps)


def posed_gltf_vertices(rig: RigAssets, track: Track, frame: int = 0) -> np.ndarray:
    """The mesh a glTF viewer shows for a track's frame without exact vertices: (V, 3) glTF axes."""
    rest = rest_body(rig, track.shape)
    _, (S, t) = forward_kinematics(rig, rest, track.rotations[frame], track.translations[frame])
    return skin(rig, rest.vertices, S, t) @ CAM_TO_GLTF.T


# --- BVH --------------------------------------------------------------------------------------------------------

def euler_zxy(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) degrees (z, x, y) with R = Rz(z) Rx(x) Ry(y) (BVH "Zrotation Xrotation Yrotation")."""
    x = np.arcsin(np.clip(R[..., 2, 1], -1.0, 1.0))
    z = np.arctan2(-R[..., 0, 1], R[..., 1, 1])
    y = np.arctan2(-R[..., 2, 0], R[..., 2, 2])
    gimbal = np.abs(R[..., 2, 1]) > 1 - 1e-9   # x = +-90 degrees: put everything in z
    z = np.where(gimbal, np.arctan2(R[..., 1, 0], R[..., 0, 0]), z)
    y = np.where(gimbal, 0.0, y)
    return np.degrees(np.stack([z, x, y], -1))


def marker_offsets(rig: RigAssets, body, track: Track, joints: np.ndarray):
    """Markers for bvh_text: for each of the 19 joints, (name, bone, offset (3,) in the bone's BVH frame) so that on
    frame 0 the marker lies at `joints` (J, 3) camera frame. The bone is the one whose skin weights carry most of
    the joint's regressor."""
    from .joints import JOINT_NAMES

    rot, pos, rest_rot, *_ = _globals(rig, track, vertices=False)
    dense = np.zeros((body.num_coarse, rig.num_bones))
    np.add.at(dense, (np.arange(body.num_coarse)[:, None], rig.skin_indices[body.coarse_index]),
              rig.skin_weights[body.coarse_index])
    owner = np.argmax(body.regressor_coarse @ dense, axis=1)
    G = rot[0] @ np.swapaxes(rest_rot, -1, -2)  # BVH global rotation of each bone (rest offsets, glTF's rest frame)
    out = []
    for j, name in enumerate(JOINT_NAMES):
        b = owner[j]
        world = CAM_TO_GLTF @ np.asarray(joints[j], np.float64)
        out.append((f"mug_{name}", int(b), G[b].T @ (world - pos[0, b])))
    return out


def bvh_text(rig: RigAssets, track: Track, frame_time: float, markers: list | None = None, nd: int = 6) -> str:
    """BVH text of one Track (T frames of `frame_time` s): rest OFFSETs in metres (y up, facing +z), root position
    channels (glTF axes, metres), ZXY Euler rotation channels (degrees) on every bone; markers from marker_offsets
    (None: none)."""
    if not frame_time > 0:
        raise MugError(f"BVH: frame time must be positive, got {frame_time}")
    rot, pos, rest_rot, rest_pos, *_ = _globals(rig, track, vertices=False)
    G = rot @ np.swapaxes(rest_rot, -1, -2)       # (T, B, 3, 3) each bone's global BVH rotation: posed from rest
    par = np.maximum(rig.parents, 0)
    L = np.swapaxes(G[:, par], -1, -2) @ G
    L[:, 0] = G[:, 0]
    ang = euler_zxy(L)                            # (T, B, 3)
    offsets = rest_pos - rest_pos[par]
    offsets[0] = 0.0  # the root's place is all in its position channels
    children = [[] for _ in rig.bone_names]
    for b in range(1, rig.num_bones):
        children[rig.parents[b]].append(b)
    by_bone: dict[int, list] = {}
    for m in markers or []:
        by_bone.setdefault(m[1], []).append(m)
    f = f"{{:.{nd}f}}"
    lines = ["HIERARCHY"]

    def emit(b: int, depth: int) -> None:
        ind = "  " * depth
        head = "ROOT" if b == 0 else "JOINT"
        chans = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if b == 0 else \
            "CHANNELS 3 Zrotation Xrotation Yrotation"
        lines.extend([f"{ind}{head} {rig.bone_names[b]}", f"{ind}{{",
                      f"{ind}  OFFSET " + " ".join(f.format(v) for v in offsets[b]), f"{ind}  {chans}"])
        for c in children[b]:
            emit(c, depth + 1)
        for name, _, off in by_bone.get(b, []):
            lines.extend([f"{ind}  JOINT {name}", f"{ind}  {{",
                          f"{ind}    OFFSET " + " ".join(f.format(v) for v in off),
                          f"{ind}    CHANNELS 3 Zrotation Xrotation Yrotation", f"{ind}    End Site", f"{ind}    {{",
                          f"{ind}      OFFSET 0.0 0.0 0.0", f"{ind}    }}", f"{ind}  }}"])
        if not children[b] and b not in by_bone:
            tail = END_SITE_M * rest_rot[b][:, 1]
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET " + " ".join(f.format(v) for v in tail),
                          f"{ind}  }}"])
        lines.append(f"{ind}}}")

    emit(0, 0)
    T = len(ang)
    lines.extend(["MOTION", f"Frames: {T}", f"Frame Time: {frame_time:.6f}"])
    order = []

    def walk(b: int) -> None:
        order.append(b)
        for c in children[b]:
            walk(c)
        order.extend([-1] * len(by_bone.get(b, [])))  # markers: 3 zero rotations each, after the bone's children

    walk(0)
    cols = np.concatenate([pos[:, 0], np.concatenate([np.zeros((T, 3)) if b < 0 else ang[:, b] for b in order], 1)],
                          1)
    row = " ".join([f"%.{nd}f"] * cols.shape[1])
    lines.extend(row % tuple(r) for r in cols.tolist())
    return "\n".join(lines) + "\n"


# --- the files of one image --------------------------------------------------------------------------------------

RIG_GLB = "rig.glb"


def body_model_json(params: BodyParams, index: int) -> dict:
    """The entries of a person in result.json for its rig: body_model (rig.BodyParams.to_json) and its BVH file."""
    from .rig import load_rig_assets

    return {"body_model": params.to_json(load_rig_assets()), "rig": RIG_GLB, "bvh": f"person_{index:02d}.bvh"}


def rig_files(res, faces: np.ndarray) -> dict[str, bytes]:
    """rig.glb (everyone, skinned, the frame-0 mesh exactly the predicted one, with the camera) and person_XX.bvh
    (one frame, with the 19 joints as markers) of a pipeline.SceneResult whose people carry `body`."""
    from .body import load_body_assets
    from .rig import load_rig_assets

    rig, body = load_rig_assets(), load_body_assets()
    people = [p for p in res.people if p.body is not None]
    tracks = [Track.of(f"person_{i:02d}", p.body) for i, p in enumerate(res.people) if p.body is not None]
    files = {RIG_GLB: write_rigged_glb(rig, faces, tracks, res.camera, [p.vertices for p in people])}
    for tr, p in zip(tracks, people):
        files[f"{tr.name}.bvh"] = bvh_text(rig, tr, 1 / 30, marker_offsets(rig, body, tr, p.joints)).encode()
    return files
