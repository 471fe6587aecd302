"""Binary glTF 2.0 (GLB) building blocks shared by the mesh writers (export.py), the rig writers (rig_export.py) and
the video's mesh animations (anim.py):
chunk padding, the index type of a triangle list, and the container's header. Specification: the Khronos glTF 2.0
specification, "GLB File Format Specification" and "Accessor Data Types"."""
from __future__ import annotations

import json

import numpy as np

ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963  # bufferView targets
UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT, FLOAT = 5121, 5123, 5125, 5126  # accessor componentTypes


def pad4(data: bytes, fill: bytes) -> bytes:
    """data padded to a multiple of 4 bytes (GLB chunks and buffer views start 4-byte aligned)."""
    return data + fill * (-len(data) % 4)


def glb_index_type(num_vertices: int) -> tuple[str, int]:
    """The dtype and accessor componentType of a triangle list over num_vertices vertices: unsigned 16-bit where
    every index fits under 65535 (the type's largest value, which glTF forbids in indices), else 32-bit. Anny's mesh
    (13,718 vertices) fits: a person's GLB is a third smaller (330 against 494 KB)."""
    return ("<u2", UNSIGNED_SHORT) if num_vertices <= 65535 else ("<u4", UNSIGNED_INT)


def glb_indices(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, int]:
    """Triangle indices as glTF stores them (glb_index_type), and their accessor's componentType."""
    dtype, ctype = glb_index_type(num_vertices)
    return np.ascontiguousarray(faces, dtype), ctype


def glb_header(doc: dict, bin_length: int) -> bytes:
    """The GLB header, the JSON chunk of doc and the BIN chunk's header, for a BIN chunk of bin_length bytes (a
    multiple of 4) that follows."""
    js = pad4(json.dumps(doc, separators=(",", ":")).encode(), b" ")
    total = 12 + 8 + len(js) + 8 + bin_length
    return b"".join([b"glTF", np.array([2, total], "<u4").tobytes(), np.array([len(js)], "<u4").tobytes(), b"JSON",
                     js, np.array([bin_length], "<u4").tobytes(), b"BIN\0"])
