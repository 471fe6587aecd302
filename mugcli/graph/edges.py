"""Edges of the multi-human graph (paper section 3.1) and the Chebyshev graph operators.

Joint nodes of a scene are numbered person-major: node n * J + j is joint j of person n.
Intra-human: skeleton edges between joints (joints.SKELETON_EDGES), mesh edges from the coarse faces,
and directed joint -> mesh edges from each mesh node's two nearest joints.
Inter-human: every pair of root joints, and any two joints of different people closer than epsilon
pixels in the 1000-px frame (only joints that are present: score >= MIN_JOINT_SCORE).

The operator given to the Chebyshev convolutions is the scaled Laplacian with lambda_max = 2:
L~ = L - I = -D^-1/2 A D^-1/2 (an isolated node's row is zero). A scene's (scene_laplacian) is made a person's
block at a time and then the entries across people: 2.1 ms for 64 people close together where scaled_laplacian of
the whole adjacency took 11.1 (medians of 15 calls, 2026-12-25; the same bits, tests/test_graph.py). The network
reads it whole, (19N)^2: an ONNX network that read it in parts (a batched matmul of the blocks, a Gather and a
ScatterElements add of the entries across people) computed the same numbers but took 17 / 220 / 9,855 ms for 2 /
16 / 64 people against 6.7 / 13.4 / 104 ms whole (onnxruntime 1.32, 2 threads, beside a training run): its
scatter-add is slow, and the epsilon edges of a crowd are many (91,413 for 64 people drawn close together).
"""
from __future__ import annotations

import warnings

import numpy as np

from ..joints import NUM_JOINTS, ROOT, SKELETON_EDGES

# Inter-human edge modes, for the paper's ablation: "full" = root-root + epsilon edges,
# "root" = root-to-root only, "none" = people are disconnected.
INTER_MODES = ("full", "root", "none")


def skeleton_adjacency() -> np.ndarray:
    """(J, J) float32 symmetric 0/1 adjacency of one person's skeleton."""
    a = np.zeros((NUM_JOINTS, NUM_JOINTS), np.float32)
    for i, j in SKELETON_EDGES:
        a[i, j] = a[j, i] = 1.0
    return a


def mesh_adjacency(coarse_faces: np.ndarray, num_coarse: int) -> np.ndarray:
    """(Vc, Vc) float32 symmetric 0/1 adjacency from the triangle edges."""
    a = np.zeros((num_coarse, num_coarse), np.float32)
    for k in range(3):
        i, j = coarse_faces[:, k], coarse_faces[:, (k + 1) % 3]
        a[i, j] = a[j, i] = 1.0
    return a


def joint_to_mesh(nearest_joints: np.ndarray) -> np.ndarray:
    """(Vc, J) float32: each mesh node receives the mean of its two nearest joints (directed edges)."""
    m = np.zeros((len(nearest_joints), NUM_JOINTS), np.float32)
    for k in range(nearest_joints.shape[1]):
        m[np.arange(len(nearest_joints)), nearest_joints[:, k]] += 1.0 / nearest_joints.shape[1]
    return m


def inter_human_edges(xy_frame: np.ndarray, present: np.ndarray, epsilon_px: float, mode: str = "full") -> np.ndarray:
    """(E, 2) int64 node pairs (i < j) joining different people.

    xy_frame: (N, J, 2) joint positions in the 1000-px frame; present: (N, J) bool. Only people whose seen joints'
    boxes lie within epsilon of each other are compared joint by joint: 64 people in a grid 20-28 -> 1.4 ms
    against every pair of the scene's joints, the same edges (tests/test_graph.py).
    """
    if mode not in INTER_MODES:
        raise ValueError(f"inter-human mode {mode!r}: use one of {INTER_MODES}")
    n = len(xy_frame)
    if n < 2 or mode == "none":
        return np.zeros((0, 2), np.int64)
    pa, pb = np.triu_indices(n, k=1)
    j = NUM_JOINTS
    keys = [(pa * j + ROOT) * (n * j) + pb * j + ROOT]  # every pair of roots; a node pair (a, b) is a * (n J) + b
    if mode == "full" and epsilon_px > 0:
        # only people whose seen joints' boxes lie within epsilon of each other can have a pair closer than it
        ok = np.asarray(present, bool)
        seen = np.where(ok[..., None], xy_frame, np.nan)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a person with no joint seen: NaN box, no pairs
            lo, hi = np.nanmin(seen, 1), np.nanmax(seen, 1)
        near = ((lo[pb] - hi[pa] < epsilon_px) & (lo[pa] - hi[pb] < epsilon_px)).all(-1)
        ca, cb = pa[near], pb[near]
        a, b = xy_frame[ca], xy_frame[cb]                               # (P, J, 2)
        dx, dy = a[:, :, None, 0] - b[:, None, :, 0], a[:, :, None, 1] - b[:, None, :, 1]
        d = np.sqrt(dx * dx + dy * dy)  # np.linalg.norm's arithmetic (the same bits), without its (..., 2) array
        p, ja, jb = np.nonzero((d < epsilon_px) & ok[ca][:, :, None] & ok[cb][:, None, :])
        keys.append((ca[p] * j + ja) * (n * j) + cb[p] * j + jb)
    keys = np.sort(np.concatenate(keys))  # sorted and unique: row-major, as np.argwhere of the pair matrix gave
    keys = keys[np.concatenate([[True], keys[1:] != keys[:-1]])]  # (np.unique hashes: 5x slower here)
    return np.stack([keys // (n * j), keys % (n * j)], 1).astype(np.int64)


def scene_joint_adjacency(num_people: int, inter_edges: np.ndarray) -> np.ndarray:
    """(N*J, N*J) float32 0/1 adjacency: block-diagonal skeletons plus the inter-human edges."""
    a = np.kron(np.eye(num_people, dtype=np.float32), skeleton_adjacency())
    if len(inter_edges):
        a[inter_edges[:, 0], inter_edges[:, 1]] = 1.0
        a[inter_edges[:, 1], inter_edges[:, 0]] = 1.0
    return a


def scene_laplacian(num_people: int, inter_edges: np.ndarray) -> np.ndarray:
    """(N*J, N*J) float32 L~ of a scene: scaled_laplacian(scene_joint_adjacency(...)) to the bit, made a person's
    block at a time and the entries across people, without the (N*J, N*J) adjacency (module docstring)."""
    s = skeleton_adjacency()
    j = NUM_JOINTS
    deg = np.tile(s.sum(1), num_people)  # float32, as adjacency.sum(1)
    if len(inter_edges):
        np.add.at(deg, inter_edges.ravel(), np.float32(1.0))
    inv = np.where(deg > 0, 1.0 / np.sqrt(np.maximum(deg, 1e-12)), 0.0)
    lap = np.zeros((num_people * j, num_people * j), np.float32)
    for k in range(num_people):
        d = inv[k * j:(k + 1) * j]
        lap[k * j:(k + 1) * j, k * j:(k + 1) * j] = -(d[:, None] * s * d[None, :])
    if len(inter_edges):
        a, b = inter_edges[:, 0], inter_edges[:, 1]
        lap[a, b] = lap[b, a] = -(inv[a] * np.float32(1.0) * inv[b])
    return lap


def scaled_laplacian(adjacency: np.ndarray) -> np.ndarray:
    """(n, n) 0/1 symmetric adjacency -> (n, n) float32 L~ = -D^-1/2 A D^-1/2."""
    deg = adjacency.sum(1)
    inv = np.where(deg > 0, 1.0 / np.sqrt(np.maximum(deg, 1e-12)), 0.0)
    return (-(inv[:, None] * adjacency * inv[None, :])).astype(np.float32)
