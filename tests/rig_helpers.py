"""Readers for the rig tests, written from the glTF 2.0 specification and independent of mugcli/rig_export.py:
GLB chunks, accessors, node TRS and animations, skinning; the Khronos validator (npm gltf-validator, through node)
and Blender (a background script importing the file), each None/skipped where not installed."""
from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np

_CTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_glb(data: bytes):
    magic, version, total = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and total == len(data)
    n, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    doc = json.loads(data[20:20 + n])
    m, kind = struct.unpack_from("<I4s", data, 20 + n)
    assert kind == b"BIN\0"
    return doc, data[28 + n:28 + n + m]


def accessor(doc, bins, i):
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = _CTYPES[acc["componentType"]]
    w = _WIDTH[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    a = np.frombuffer(bins, dtype, acc["count"] * w, start).reshape(acc["count"], w)
    return a


def _trs_matrix(t, q, s=(1, 1, 1)):
    x, y, z, w = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r * np.asarray(s)
    m[:3, 3] = t
    return m


def glb_skinned_vertices(doc, bins, mesh_node_index: int, frame: int | None = None) -> np.ndarray:
    """World positions of the vertices of the mesh_node_index-th skinned mesh node, as a glTF viewer skins them:
    jointMatrix = global(joint) @ inverseBind; frame: take the animation's keyframe values (None: the nodes')."""
    nodes = doc["nodes"]
    trs = {i: [np.asarray(n.get("translation", [0, 0, 0]), float), np.asarray(n.get("rotation", [0, 0, 0, 1]),
                                                                             float)] for i, n in enumerate(nodes)}
    if frame is not None:
        for anim in doc.get("animations", []):
            for ch in anim["channels"]:
                values = accessor(doc, bins, anim["samplers"][ch["sampler"]]["output"])[frame].astype(float)
                trs[ch["target"]["node"]][{"translation": 0, "rotation": 1}[ch["target"]["path"]]] = values
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}

    def world(i):
        m = _trs_matrix(*trs[i])
        return m if i not in parent else world(parent[i]) @ m

    node = [n for n in nodes if "skin" in n][mesh_node_index]
    skin = doc["skins"][node["skin"]]
    prim = doc["meshes"][node["mesh"]]["primitives"][0]
    pos = accessor(doc, bins, prim["attributes"]["POSITION"]).astype(float)
    jnt = accessor(doc, bins, prim["attributes"]["JOINTS_0"]).astype(int)
    wgt = accessor(doc, bins, prim["attributes"]["WEIGHTS_0"]).astype(float)
    ibm = accessor(doc, bins, skin["inverseBindMatrices"]).astype(float).reshape(-1, 4, 4).transpose(0, 2, 1)
    mats = np.stack([world(j) for j in skin["joints"]]) @ ibm
    ph = np.concatenate([pos, np.ones((len(pos), 1))], 1)
    out = np.zeros((len(pos), 4))
    for k in range(4):
        out += wgt[:, k, None] * np.einsum("vij,vj->vi", mats[jnt[:, k]], ph)
    return out[:, :3]


def _validator_dir() -> Path | None:
    cands = [os.environ.get("GLTF_VALIDATOR_DIR")]
    if shutil.which("npm"):
        try:
            cands.append(subprocess.run(["npm", "root", "-g"], capture_output=True, text=True, timeout=30).stdout
                         .strip())
        except (OSError, subprocess.TimeoutExpired):
            pass
    for c in cands:
        if c and (Path(c) / "gltf-validator").is_dir():
            return Path(c)
    return None


_JS = """const fs = require('fs'); const v = require('gltf-validator');
v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])), {maxIssues: 100}).then(r => {
  console.log(JSON.stringify({errors: r.issues.numErrors, warnings: r.issues.numWarnings,
    messages: r.issues.messages.slice(0, 10).map(m => m.code + ' ' + m.message + ' ' + (m.pointer || ''))}));
});"""


def validate_glb(data: bytes, tmp: Path | None = None) -> dict | None:
    """The Khronos glTF validator's counts for a GLB ({"errors", "warnings", "messages"}); None when node or the
    gltf-validator package is not installed."""
    root = _validator_dir()
    if root is None or shutil.which("node") is None:
        return None
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "file.glb"
        f.write_bytes(data)
        r = subprocess.run(["node", "-e", _JS, str(f)], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "NODE_PATH": str(root)})
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


_BLENDER = """import json, sys
import bpy
import numpy
if not hasattr(numpy, "bool"):  # Debian's Blender 3.4 glTF importer still says np.bool (gone in numpy 1.24)
    numpy.bool = bool
src, out = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
dg = bpy.context.evaluated_depsgraph_get()
res = {"armatures": sorted(o.name for o in bpy.data.objects if o.type == "ARMATURE"),
       "bones": {o.name: len(o.data.bones) for o in bpy.data.objects if o.type == "ARMATURE"},
       "cameras": [o.name for o in bpy.data.objects if o.type == "CAMERA"], "meshes": {}}
for o in bpy.data.objects:
    if o.type == "MESH":
        ev = o.evaluated_get(dg)
        m = ev.to_mesh()
        arm = o.find_armature()
        res["meshes"][o.name] = {"armature": arm.name if arm else None,
                                 "vertices": [list(o.matrix_world @ v.co) for v in m.vertices]}
        ev.to_mesh_clear()
json.dump(res, open(out, "w"))
"""


def blender_vertices(glb: Path, tmp: Path) -> dict:
    """Blender (background) imports the GLB; its armatures, cameras and each mesh's posed world vertices
    (Blender's axes: z up)."""
    script, out = tmp / "dump.py", tmp / "blender.json"
    script.write_text(_BLENDER)
    r = subprocess.run(["blender", "-b", "--factory-startup", "--python", str(script), "--", str(glb), str(out)],
                       capture_output=True, text=True, timeout=300)
    assert out.is_file(), r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(out.read_text())
