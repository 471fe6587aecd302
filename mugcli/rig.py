"""Body-model parameters of a predicted mesh: Anny's skeleton posed and shaped to fit it (numpy only).

The rig is Anny's own (104 bones, its skin weights cut to the 4 largest per vertex and renormalised, a shape basis of
12 principal components of Anny's blendshape space), loaded from models/rig_assets.npz, which
tools/build_rig_assets.py writes from the `anny` package. Inference never imports anny or torch.

Conventions (docs/rig.md):
- Pose: one rotation D_c per bone, Anny's "local-ref" parameterisation (anny.Anny(pose_parameterization="local-ref"),
  its default): each bone's rotation relative to its reference pose, in world-aligned axes at its head; identity
  rotations give Anny's reference pose. The root's D_0 and translation d_0 are its world pose, and that world is the
  camera frame (OpenCV axes, metres): Anny posed with these parameters gives the camera-space mesh directly.
- Shape: z (RIG_SHAPES,), unit-variance coordinates of the basis; Anny's own blendshape coefficients are
  beta = beta_mean + z @ beta_basis (`anny_blendshape_coeffs`), which anny's
  RiggedModelWithLinearBlendShapes.forward(pose, beta) takes.
- A rotation is a (..., 3, 3) matrix acting on column vectors; rotation vectors are axis * angle, radians.

The fit of these parameters to a mesh: rig_fit.py.
"""
from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .align import rodrigues
from .errors import MugError
from .models import RIG_ASSETS, verified


@dataclass(frozen=True)
class RigAssets:
    """bone_names (B,), parents (B,) int (-1 root); reference (B, 3, 3): Anny's reference orientations;
    vertices_mean (V, 3), vertices_basis (K, V, 3); heads_mean (B, 3), heads_basis (K, B, 3);
    orient_mean / orient_basis (B, 3, 3) / (K, B, 3, 3): the matrices whose nearest rotation is each bone's rest
    orientation; beta_mean (A,), beta_basis (K, A): Anny's blendshape coefficients of a shape;
    skin_indices (V, 4) int64, skin_weights (V, 4) float32 (rows sum to 1); all in Anny's frame (Z up, metres)."""

    bone_names: tuple
    parents: np.ndarray
    reference: np.ndarray
    vertices_mean: np.ndarray
    vertices_basis: np.ndarray
    heads_mean: np.ndarray
    heads_basis: np.ndarray
    orient_mean: np.ndarray
    orient_basis: np.ndarray
    beta_mean: np.ndarray
    beta_basis: np.ndarray
    skin_indices: np.ndarray
    skin_weights: np.ndarray
    anny_version: str
    levels: tuple = field(default=(), compare=False)

    @property
    def num_bones(self) -> int:
        return len(self.bone_names)

    @property
    def num_shapes(self) -> int:
        return len(self.vertices_basis)


_FIELDS = ("parents", "reference", "vertices_mean", "vertices_basis", "heads_mean", "heads_basis", "orient_mean",
           "orient_basis", "beta_mean", "beta_basis", "skin_indices", "skin_weights")


def depth_levels(parents: np.ndarray) -> tuple:
    """Bones grouped by depth (root first): a tuple of index arrays, each bone's parent in the level before."""
    depth = np.zeros(len(parents), np.int64)
    for b in range(1, len(parents)):
        depth[b] = depth[parents[b]] + 1
    return tuple(np.flatnonzero(depth == d) for d in range(depth.max() + 1))


@lru_cache(maxsize=2)
def load_rig_assets(path: str | Path = RIG_ASSETS) -> RigAssets:
    path = verified(Path(path))
    try:
        with np.load(path) as data:
            fields = {k: data[k] for k in _FIELDS}
            names, version = tuple(str(n) for n in data["bone_names"]), str(data["anny_version"])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise MugError(f"{path}: cannot load rig assets ({type(exc).__name__}); reinstall mugcli, or rebuild them "
                       "with python tools/build_rig_assets.py") from exc
    fields = {k: (v.astype(np.int64) if k in ("parents", "skin_indices") else v.astype(np.float64))
              for k, v in fields.items()}
    return RigAssets(names, anny_version=version, levels=depth_levels(fields["parents"]), **fields)


# --- rotations --------------------------------------------------------------------------------------------------

def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors (radians) -> (..., 3, 3) float64 (align.rodrigues: one Rodrigues formula)."""
    return rodrigues(np.asarray(w, np.float64))


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) rotation vectors, angle in [0, pi] (by way of the quaternion)."""
    q = matrix_to_quat(R)  # x y z w, w >= 0
    s = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    return q[..., :3] * (angle / np.maximum(s, 1e-12))[..., None]


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions x y z w with w >= 0 (glTF's order)."""
    m = np.asarray(R, np.float64).reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # 4 w^2, 4 x^2, 4 y^2, 4 z^2: each row from the largest of them, for stability
    k = np.argmax(np.stack([1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2], 1), 1)
    a = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]   # 4w (x, y, z)
    b = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]   # 4xy, 4xz, 4yz
    rows = np.stack([  # (w, x, y, z) times 4 * (the chosen component)
        np.stack([1 + d0 + d1 + d2, a[0], a[1], a[2]], 1), np.stack([a[0], 1 + d0 - d1 - d2, b[0], b[1]], 1),
        np.stack([a[1], b[0], 1 - d0 + d1 - d2, b[2]], 1), np.stack([a[2], b[1], b[2], 1 - d0 - d1 + d2], 1)], 1)
    wxyz = rows[np.arange(len(m)), k]
    q = np.concatenate([wxyz[:, 1:], wxyz[:, :1]], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    return q.reshape(np.shape(R)[:-2] + (4,))


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> the rotation nearest to each in Frobenius norm (roma.special_procrustes)."""
    u, _, vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotation R minimising sum w ||R src - dst||^2 for (N, 3) centred point sets."""
    w = np.ones(len(src)) if w is None else w
    return nearest_rotation((dst * w[:, None]).T @ src)


# --- the body model ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RestBody:
    """One shape at rest, Anny's frame: vertices (V', 3) (the rows asked for), heads (B, 3), orientations (B, 3, 3)."""

    vertices: np.ndarray
    heads: np.ndarray
    orientations: np.ndarray


def rest_body(rig: RigAssets, shape: np.ndarray, rows: np.ndarray | None = None) -> RestBody:
    z = np.asarray(shape, np.float64)
    vm, vb = (rig.vertices_mean, rig.vertices_basis) if rows is None else (rig.vertices_mean[rows],
                                                                           rig.vertices_basis[:, rows])
    verts = vm + np.tensordot(z, vb, 1)
    heads = rig.heads_mean + np.tensordot(z, rig.heads_basis, 1)
    orient = nearest_rotation(rig.orient_mean + np.tensordot(z, rig.orient_basis, 1))
    return RestBody(verts, heads, orient)


def forward_kinematics(rig: RigAssets, rest: RestBody, rotations: np.ndarray, translation: np.ndarray):
    """Anny's "local-ref" forward kinematics (anny.utils.kinematics.forward_kinematic) for (..., B, 3, 3) rotations
    and (..., 3) root translations. Returns the posed bone poses (rot (..., B, 3, 3), pos (..., B, 3): each bone's
    posed orientation and head) and the skinning transforms (S (..., B, 3, 3), t (..., B, 3)): x -> S x + t maps
    rest to posed."""
    D = np.asarray(rotations, np.float64)
    par = rig.parents.copy()
    par[0] = 0
    U, R, h = rig.reference, rest.orientations, rest.heads
    A = U @ np.swapaxes(R, -1, -2)
    A[..., 0, :, :] = np.eye(3)
    off = np.einsum("...bij,...bj->...bi", A[..., par, :, :], h - h[..., par, :])
    Upt = np.swapaxes(U[par], -1, -2)
    K_rot = Upt @ D @ U
    K_t = np.einsum("bij,...bj->...bi", Upt, off)
    lead = np.broadcast_shapes(D.shape[:-3], R.shape[:-3], np.shape(translation)[:-1])
    K_rot = np.broadcast_to(K_rot, lead + K_rot.shape[-3:])
    K_t = np.broadcast_to(K_t, lead + K_t.shape[-2:])
    W_rot = np.empty(lead + (rig.num_bones, 3, 3))
    W_t = np.empty(lead + (rig.num_bones, 3))
    W_rot[..., 0, :, :] = U[0].T @ D[..., 0, :, :] @ U[0]
    W_t[..., 0, :] = np.asarray(translation, np.float64) @ U[0]
    for lev in rig.levels[1:]:
        p = par[lev]
        W_rot[..., lev, :, :] = W_rot[..., p, :, :] @ K_rot[..., lev, :, :]
        W_t[..., lev, :] = np.einsum("...bij,...bj->...bi", W_rot[..., p, :, :], K_t[..., lev, :]) + W_t[..., p, :]
    S = W_rot @ np.swapaxes(R, -1, -2)
    t = W_t - np.einsum("...bij,...bj->...bi", S, h)
    return (W_rot, W_t), (S, t)


def skin(rig: RigAssets, vertices: np.ndarray, S: np.ndarray, t: np.ndarray, rows: np.ndarray | None = None):
    """Linear blend skinning of rest (V', 3) vertices with the top-4 weights of `rows` (all when None)."""
    idx = rig.skin_indices if rows is None else rig.skin_indices[rows]
    w = rig.skin_weights if rows is None else rig.skin_weights[rows]
    A = sum(w[:, k, None, None] * S[..., idx[:, k], :, :] for k in range(idx.shape[1]))   # blended (..., V', 3, 3)
    b = sum(w[:, k, None] * t[..., idx[:, k], :] for k in range(idx.shape[1]))
    return (A * vertices[..., None, :]).sum(-1) + b


def slot_positions(S, t, vertices, idx):
    """(N, 4, 3): each vertex carried rigidly by each of its 4 bones."""
    return np.stack([(S[idx[:, k]] * vertices[:, None, :]).sum(-1) + t[idx[:, k]] for k in range(idx.shape[1])], 1)


def posed_vertices(rig: RigAssets, params: "BodyParams", rows: np.ndarray | None = None) -> np.ndarray:
    """The mesh (V', 3) of the parameters, camera frame, metres."""
    rest = rest_body(rig, params.shape, rows)
    _, (S, t) = forward_kinematics(rig, rest, params.rotations, params.translation)
    return skin(rig, rest.vertices, S, t, rows)


@dataclass(frozen=True)
class BodyParams:
    """One person's body-model parameters (module docstring): rotations (B, 3, 3) local-ref, translation (3,) m
    (the root bone's head, camera frame), shape (K,); fit errors in mm against the mesh they were fitted to
    (mean vertex distance, mean joint distance; NaN when not fitted)."""

    rotations: np.ndarray
    translation: np.ndarray
    shape: np.ndarray
    vertex_error_mm: float = float("nan")
    joint_error_mm: float = float("nan")

    def rotvecs(self) -> np.ndarray:
        return matrix_to_rotvec(self.rotations)

    def anny_blendshape_coeffs(self, rig: RigAssets) -> np.ndarray:
        return rig.beta_mean + self.shape @ rig.beta_basis

    def to_json(self, rig: RigAssets, nd: int = 6) -> dict:
        """The documented `body_model` entry of result.json (docs/rig.md)."""
        return {"model": "anny", "anny_version": rig.anny_version, "pose_parameterization": "local-ref",
                "frame": "camera (OpenCV axes), metres", "rotation": "axis-angle, radians",
                "bones": list(rig.bone_names),
                "rotations": np.round(self.rotvecs(), nd).tolist(),
                "root_translation": np.round(self.translation, nd).tolist(),
                "shape": np.round(self.shape, nd).tolist(),
                "anny_blendshape_coeffs": np.round(self.anny_blendshape_coeffs(rig), nd).tolist(),
                "fit_vertex_error_mm": round(float(self.vertex_error_mm), 2),
                "fit_joint_error_mm": round(float(self.joint_error_mm), 2)}


def params_from_json(entry: dict) -> BodyParams:
    return BodyParams(rotvec_to_matrix(np.asarray(entry["rotations"], np.float64)),
                      np.asarray(entry["root_translation"], np.float64), np.asarray(entry["shape"], np.float64),
                      float(entry.get("fit_vertex_error_mm", np.nan)), float(entry.get("fit_joint_error_mm", np.nan)))


@dataclass(frozen=True)
class Track:
    """One person over T frames, for the writers (rig_export): rotations (T, B, 3, 3) local-ref, translations (T, 3)
    m, camera frame (OpenCV), shape (K,) (one per track); errors (T, 2) mm (vertex, joint) or None. A photo's person
    is T = 1 (Track.of)."""

    name: str
    rotations: np.ndarray
    translations: np.ndarray
    shape: np.ndarray
    errors: np.ndarray | None = None

    @staticmethod
    def of(name: str, params: BodyParams) -> "Track":
        return Track(name, params.rotations[None], params.translation[None], params.shape,
                     np.array([[params.vertex_error_mm, params.joint_error_mm]]))

    def frame(self, t: int) -> BodyParams:
        e = (np.nan, np.nan) if self.errors is None else self.errors[t]
        return BodyParams(self.rotations[t], self.translations[t], self.shape, float(e[0]), float(e[1]))
