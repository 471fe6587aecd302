"""Body-model parameters of a predicted mesh: Anny's skeleton posed and shaped to fit it (numpy only).

The rig is Anny's own (104 bones, its skin weights cut to the 4 largest per vertex and renormalised, a shape basis of
RIG_SHAPES principal components of Anny's blendshape space), loaded from models/rig_assets.npz, which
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

The fit (fit_body): per-bone Kabsch on the vertices each bone dominates, in depth order, then damped Gauss-Newton on
the bones' rotations, the root translation and the shape, over a fixed sample of vertices plus the 19 joints.
"""
from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .errors import MugError
from .models import RIG_ASSETS, verified

FIT_ITERATIONS = 6
SAMPLE_STEP = 6  # every 6th full-mesh vertex (plus the coarse ones) enters the fit
TORSO = ("root", "pelvis.L", "pelvis.R", "spine05", "spine04", "spine03")
NOT_FITTED = ("finger", "metacarpal", "toe", "eye")  # bones the mesh cannot show: kept at their reference pose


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
    """(..., 3) rotation vectors (radians) -> (..., 3, 3)."""
    w = np.asarray(w, np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = w / np.maximum(theta[..., 0], 1e-12)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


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


def _slot_positions(S, t, vertices, idx):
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


# --- the fit ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _FitSet:
    rows: np.ndarray        # full-mesh vertices the fit uses
    fit_bones: np.ndarray   # bones it moves, depth order
    desc: np.ndarray        # (F, B) bool: bone b lies in the subtree of fit bone f
    dominant: list          # per fit bone: rows (positions in `rows`) whose largest weight is that bone
    regressor: np.ndarray   # (J, len(rows)) joint weights spread on the sample


_FIT_SETS: dict = {}


def _fit_set(rig: RigAssets, body) -> _FitSet:
    key = (id(rig), id(body))
    if key not in _FIT_SETS:
        _FIT_SETS.clear()
        _FIT_SETS[key] = _make_fit_set(rig, body)
    return _FIT_SETS[key]


def _make_fit_set(rig: RigAssets, body) -> _FitSet:
    V = len(rig.vertices_mean)
    rows = np.union1d(np.arange(0, V, SAMPLE_STEP), body.coarse_index)
    fit = np.array([b for lev in rig.levels for b in lev
                    if not any(s in rig.bone_names[b] for s in NOT_FITTED)])
    desc = np.zeros((len(fit), rig.num_bones), bool)
    for i, f in enumerate(fit):
        for b in range(rig.num_bones):
            a = b
            while a >= 0 and a != f:
                a = rig.parents[a] if a else -1
            desc[i, b] = a == f
    top = rig.skin_indices[rows, 0]
    owner = np.zeros(rig.num_bones, np.int64)  # each bone's nearest fitted ancestor (itself when fitted)
    for lev in rig.levels:
        for b in lev:
            owner[b] = b if b in fit else owner[rig.parents[b]]
    dominant = [np.flatnonzero(owner[top] == f) for f in fit]
    torso = [b for b, n in enumerate(rig.bone_names) if n in TORSO]
    dominant[0] = np.flatnonzero(np.isin(top, torso))  # the root's start: the whole torso, rigidly
    # the joints as weights on the sample: the coarse regressor (the joints of the upsampled coarse mesh, which the
    # network's joints are) moved onto the coarse vertices' rows
    reg = np.zeros((body.regressor_coarse.shape[0], len(rows)))
    reg[:, np.searchsorted(rows, body.coarse_index)] = body.regressor_coarse
    return _FitSet(rows, fit, desc, dominant, reg)


def fit_body(rig: RigAssets, body, vertices: np.ndarray, joints: np.ndarray | None = None, *,
             init: BodyParams | None = None, shape: np.ndarray | None = None, iterations: int = FIT_ITERATIONS,
             shape_prior: float = 1e-4, damping: float = 1e-3) -> BodyParams:
    """Fit Anny's pose and shape to one camera-space mesh (V, 3) m (body: the body assets, for the joint
    regressor and the coarse vertices). init: start from these parameters (a video's previous frame); shape: keep
    this shape fixed (one shape per track) instead of fitting it. Returns BodyParams with the fit's errors."""
    fs = _fit_set(rig, body)
    y = np.asarray(vertices, np.float64)[fs.rows]
    K = rig.num_shapes
    fixed_shape = shape is not None
    z = np.asarray(shape if fixed_shape else (init.shape if init is not None else np.zeros(K)), np.float64).copy()
    if init is not None:
        D, d0 = init.rotations.copy(), init.translation.copy()
    else:
        D, d0 = _initial_pose(rig, fs, y, z)
    F = len(fs.fit_bones)
    n_par = 3 * F + 3 + (0 if fixed_shape else K)
    lam = damping
    cost = np.inf
    D_prev, d0_prev, z_prev = D, d0, z
    for _ in range(iterations):
        rest = rest_body(rig, z, fs.rows)
        (W_rot, W_t), (S, t) = forward_kinematics(rig, rest, D, d0)
        idx, w = rig.skin_indices[fs.rows], rig.skin_weights[fs.rows]
        x = _slot_positions(S, t, rest.vertices, idx)                  # (N, 4, 3)
        v = (x * w[..., None]).sum(1)
        e = (v - y).ravel()
        new_cost = e @ e + shape_prior * (z @ z)
        if new_cost > cost:  # the last step went uphill: take it back, damp more
            D, d0, z = D_prev, d0_prev, z_prev
            lam *= 10
            if lam > 1e3:
                break
            continue
        cost, lam = new_cost, max(lam / 3, 1e-6)
        J = np.zeros((len(e), n_par))
        # rotation of fit bone f's subtree about its posed head: dv = omega x s, s = sum_{k in subtree} w_k (x_k - p)
        m = fs.desc[:, idx]                                          # (F, N, 4)
        wm = w[None] * m
        s = np.einsum("fvk,vki->fvi", wm, x) - wm.sum(2)[..., None] * W_t[fs.fit_bones][:, None]
        Jr = np.zeros((len(fs.rows), 3, F, 3))
        Jr[:, 0, :, 1], Jr[:, 0, :, 2] = s[..., 2].T, -s[..., 1].T
        Jr[:, 1, :, 0], Jr[:, 1, :, 2] = -s[..., 2].T, s[..., 0].T
        Jr[:, 2, :, 0], Jr[:, 2, :, 1] = s[..., 1].T, -s[..., 0].T
        J[:, :3 * F] = Jr.reshape(len(e), 3 * F)
        J[:, 3 * F:3 * F + 3] = np.tile(np.eye(3), (len(fs.rows), 1))
        if not fixed_shape:  # the shape's columns by forward differences, all K shapes in one batch
            eps = 1e-3
            rk = rest_body(rig, z + eps * np.eye(K), fs.rows)
            _, (Sk, tk) = forward_kinematics(rig, rk, D, d0)
            vk = skin(rig, rk.vertices, Sk, tk, fs.rows)                 # (K, N, 3)
            J[:, 3 * F + 3:] = ((vk - v) / eps).reshape(K, -1).T
        H = J.T @ J
        g = J.T @ e
        if not fixed_shape:
            H[3 * F + 3:, 3 * F + 3:] += shape_prior * np.eye(K)
            g[3 * F + 3:] += shape_prior * z
        H[np.diag_indices(n_par)] += lam * (np.diag(H) + 1e-6)
        step = -np.linalg.solve(H, g)
        D_prev, d0_prev, z_prev = D.copy(), d0.copy(), z.copy()
        omega = step[:3 * F].reshape(F, 3)
        # a world rotation at bone c's head is D_c <- (Q^T exp(omega) Q) D_c, Q = W_rot[parent] U_parent^T
        par = np.maximum(rig.parents[fs.fit_bones], 0)
        Q = W_rot[par] @ np.swapaxes(rig.reference[par], -1, -2)
        Q[fs.fit_bones == 0] = np.eye(3)
        # (projected back onto rotations: Anny's reference orientations are rotations only to float32 rounding, and
        # that error doubles down every level of the chain)
        D[fs.fit_bones] = nearest_rotation(np.swapaxes(Q, -1, -2) @ rotvec_to_matrix(omega) @ Q @ D[fs.fit_bones])
        d0 = d0 + step[3 * F:3 * F + 3]
        if not fixed_shape:
            z = z + step[3 * F + 3:]
    params = BodyParams(D, d0, z)
    return _with_errors(rig, body, params, vertices, joints)


def _with_errors(rig, body, params: BodyParams, vertices, joints) -> BodyParams:
    full = posed_vertices(rig, params)
    verr = float(np.linalg.norm(full - vertices, axis=1).mean() * 1000)
    jerr = float("nan")
    if joints is not None:
        fitted_joints = body.regressor_coarse @ full[body.coarse_index]
        jerr = float(np.linalg.norm(fitted_joints - joints, axis=1).mean() * 1000)
    return BodyParams(params.rotations, params.translation, params.shape, verr, jerr)


def _initial_pose(rig: RigAssets, fs: _FitSet, y: np.ndarray, z: np.ndarray):
    """Rotations from per-bone Kabsch, parents first: each fit bone turns about its posed head so that the vertices
    it dominates (rigidly carried by it) best match the target; the root also takes the translation."""
    D = np.broadcast_to(np.eye(3), (rig.num_bones, 3, 3)).copy()
    rest = rest_body(rig, z, fs.rows)
    d0 = np.zeros(3)
    for i, b in enumerate(fs.fit_bones):
        sel = fs.dominant[i]
        if len(sel) < 6:
            continue
        (W_rot, W_t), (S, t) = forward_kinematics(rig, rest, D, d0)
        src = rest.vertices[sel] @ S[b].T + t[b]
        if b == 0:  # the root: rigid motion of the torso, translation included
            cs, cd = src.mean(0), y[sel].mean(0)
            Rw = kabsch(src - cs, y[sel] - cd)
            D[0] = Rw @ D[0]
            d0 = Rw @ (d0 - cs) + cd
            continue
        p = W_t[b]
        Rw = kabsch(src - p, y[sel] - p)
        par = rig.parents[b]
        Q = W_rot[par] @ rig.reference[par].T
        D[b] = nearest_rotation(Q.T @ Rw @ Q @ D[b])
    return D, d0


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


def fit_track(rig: RigAssets, body, vertices: np.ndarray, joints: np.ndarray | None = None, name: str = "person",
              shape_frames: int = 5, iterations: int = FIT_ITERATIONS) -> Track:
    """A person's meshes over time (T, V, 3) (camera frame; joints (T, J, 3) or None) -> a Track with one shape: the
    median of free fits on `shape_frames` frames spread over the track, then every frame fitted with that shape,
    each started from the frame before."""
    T = len(vertices)
    pick = np.unique(np.linspace(0, T - 1, min(shape_frames, T)).round().astype(int))
    free = {int(t): fit_body(rig, body, vertices[t], None if joints is None else joints[t], iterations=iterations)
            for t in pick}
    shape = np.median(np.stack([f.shape for f in free.values()]), 0)
    out, prev = [], free[int(pick[0])]
    for t in range(T):
        prev = fit_body(rig, body, vertices[t], None if joints is None else joints[t], init=prev, shape=shape,
                        iterations=iterations if t == 0 else max(2, iterations // 2))
        out.append(prev)
    return Track(name, np.stack([p.rotations for p in out]), np.stack([p.translation for p in out]), shape,
                 np.array([[p.vertex_error_mm, p.joint_error_mm] for p in out]))


def fit_people(people: list, body) -> list:
    """pipeline.PersonMesh list -> the same with `body` set to each mesh's fitted BodyParams."""
    from dataclasses import replace

    rig = load_rig_assets()
    return [replace(p, body=fit_body(rig, body, p.vertices, p.joints)) for p in people]
