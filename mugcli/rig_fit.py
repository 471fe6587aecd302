"""Anny's pose and shape fitted to a predicted mesh (numpy only): rig.BodyParams per person, rig.Track per video track.

fit_body: per-bone Kabsch on the vertices each bone dominates, parents first, then damped Gauss-Newton
(Levenberg-Marquardt) on the bones' rotations, the root translation and the shape, over a fixed sample of the mesh's
vertices (docs/rig.md has the method and its measured errors).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .rig import (
    BodyParams,
    RigAssets,
    Track,
    forward_kinematics,
    kabsch,
    load_rig_assets,
    nearest_rotation,
    posed_vertices,
    rest_body,
    rotvec_to_matrix,
    skin,
    slot_positions,
)

FIT_ITERATIONS = 20
"""Gauss-Newton steps at most; a fit ends sooner once it is close (RMS vertex distance below FIT_CLOSE_M) and a step
lowers the cost by less than FIT_CONVERGED of it. Six steps left some of run 15's meshes half-fitted (36 people of
the shared photos: worst 94 mm mean vertex distance; 20 steps: 20 mm); a far fit keeps going, however slowly."""
FIT_CONVERGED = 1e-3
FIT_CLOSE_M = 0.010
TRACK_ITERATIONS = 3  # a video's later frames, each started from the frame before (fit_track)
SAMPLE_STEP = 6  # every 6th full-mesh vertex (plus the coarse ones) enters the fit
TORSO = ("root", "pelvis.L", "pelvis.R", "spine05", "spine04", "spine03")
NOT_FITTED = ("finger", "metacarpal", "toe", "eye")  # bones the mesh cannot show: kept at their reference pose


@dataclass(frozen=True)
class _FitSet:
    rows: np.ndarray        # full-mesh vertices the fit uses
    fit_bones: np.ndarray   # bones it moves, depth order
    desc: np.ndarray        # (F, B) bool: bone b lies in the subtree of fit bone f
    dominant: list          # per fit bone: rows (positions in `rows`) whose largest weight is that bone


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
    return _FitSet(rows, fit, desc, dominant)


def fit_body(rig: RigAssets, body, vertices: np.ndarray, joints: np.ndarray | None = None, *,
             init: BodyParams | None = None, shape: np.ndarray | None = None, iterations: int = FIT_ITERATIONS,
             shape_prior: float = 1e-4, damping: float = 1e-3) -> BodyParams:
    """Fit Anny's pose and shape to one camera-space mesh (V, 3) m. body: the body assets (their coarse vertices
    join the fit's sample; their regressor measures the joint error against `joints` (J, 3), None: not measured).
    init: start from these parameters (a video's previous frame); shape: keep this shape fixed (one shape per
    track) instead of fitting it. Returns BodyParams with the fit's errors."""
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
        x = slot_positions(S, t, rest.vertices, idx)                  # (N, 4, 3)
        v = (x * w[..., None]).sum(1)
        e = (v - y).ravel()
        new_cost = e @ e + shape_prior * (z @ z)
        if new_cost > cost:  # the last step went uphill: take it back, damp more
            D, d0, z = D_prev, d0_prev, z_prev
            lam *= 10
            if lam > 1e3:
                break
            continue
        converged = cost - new_cost < FIT_CONVERGED * new_cost and new_cost < FIT_CLOSE_M ** 2 * len(y)
        cost, lam = new_cost, max(lam / 3, 1e-6)
        if converged:
            break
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
        try:
            step = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:  # a degenerate mesh: keep the last good parameters
            break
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
    depth = {int(b): d for d, lev in enumerate(rig.levels) for b in lev}
    fk_depth = -1
    for i, b in enumerate(fs.fit_bones):
        sel = fs.dominant[i]
        if len(sel) < 6:
            continue
        if depth[int(b)] != fk_depth:  # bones of one depth do not move each other: one forward pass a level
            (W_rot, W_t), (S, t) = forward_kinematics(rig, rest, D, d0)
            fk_depth = depth[int(b)]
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
                        iterations=iterations if t == 0 else TRACK_ITERATIONS)
        out.append(prev)
    return Track(name, np.stack([p.rotations for p in out]), np.stack([p.translation for p in out]), shape,
                 np.array([[p.vertex_error_mm, p.joint_error_mm] for p in out]))


def fit_people(people: list, body) -> list:
    """pipeline.PersonMesh list -> the same with `body` set to each mesh's fitted BodyParams (None for a mesh that
    is not finite: the pipeline refuses it next, naming the image)."""
    rig = load_rig_assets()
    return [replace(p, body=fit_body(rig, body, p.vertices, p.joints) if np.isfinite(p.vertices).all() else None)
            for p in people]
