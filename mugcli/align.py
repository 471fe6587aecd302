"""Fitting the network's bodies to the 2D: placement (`place`, by default: each root and body scale against the seen
joints, the network's depth a prior), seated hidden legs (`sit`), and the optional alignment (`align`, --align): a
few Gauss-Newton steps on each person's root and limb-bone rotations that bring the mesh's projected joints onto the
2D input, regularised by the network's pose.

Unknowns per person: a root offset t (3, metres) and one rotation vector per segment (SEGMENTS: the whole body, the
upper body, and upper arm, forearm, thigh, shin on each side: 10 x 3), applied in the camera frame about the
segment's pivot joint, a parent's rotation carrying its children. Residuals: the visible joints' (score >=
MIN_JOINT_SCORE) reprojection error in units of the person's 2D size (the diagonal of its present joints' extent),
weighted by sqrt(score) and Huber-weighted beyond HUBER (IRLS; a step is taken only where it lowers the Huber cost);
and priors sqrt(PRIOR_ROT) x each rotation (radians), sqrt(PRIOR_XY) x t_x, t_y and sqrt(PRIOR_Z) x t_z, both over
the root's depth. The Jacobian is numerical (forward differences), all people at once. The coarse mesh follows its
bones (rigid segments blended over the first BLEND of each bone from its parent's joint, so that the surface stays
whole); the joints are the regressor on the aligned mesh, as without alignment.
Frames: camera (OpenCV axes, metres); pixels for 2D.
"""
from __future__ import annotations

import numpy as np

from .camera import Camera, project_points
from .constants import MIN_JOINT_SCORE
from .joints import JOINT_INDEX, NUM_JOINTS, ROOT

ITERATIONS = 5
PRIOR_ROT = 0.02
PRIOR_XY = 0.5
PRIOR_Z = 50.0
HUBER = 0.05
DAMPING = 1e-4
BLEND = 0.25
_EPS = 1e-4
_J = JOINT_INDEX
_UPPER = [_J[n] for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "neck")] + [
    _J[f"{s}_{j}"] for s in ("left", "right") for j in ("shoulder", "elbow", "wrist")]
# Rotating segments, parents first: (pivot joint, the joints it carries). The whole body about the root; the upper
# body (spine bend) about the root; then upper arm, forearm, thigh and shin of each side about their proximal joint.
SEGMENTS = ((ROOT, tuple(range(NUM_JOINTS))), (ROOT, tuple(_UPPER))) + tuple(
    seg for s in ("left", "right") for a, b, c in (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle"))
    for seg in ((_J[f"{s}_{a}"], (_J[f"{s}_{b}"], _J[f"{s}_{c}"])), (_J[f"{s}_{b}"], (_J[f"{s}_{c}"],))))
# Bones whose surface blends from the proximal joint's motion to the distal one's (vertex_bones)
BONES = ((ROOT, _J["neck"]),) + tuple((_J[f"{s}_{a}"], _J[f"{s}_{b}"]) for s in ("left", "right")
                                      for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"),
                                                   ("knee", "ankle")))
NUM_PARAMS = 3 + 3 * len(SEGMENTS)


def rodrigues(w: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors, radians -> (..., 3, 3) rotation matrices."""
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = w / np.maximum(theta[..., 0], 1e-12)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def _transforms(joints: np.ndarray, params: np.ndarray):
    """Per joint the rigid motion x' = R x + t that the segments carrying it compose to (each rotation about its
    pivot's moved position). joints (..., J, 3) root-relative m, params (..., NUM_PARAMS) -> R (..., J, 3, 3),
    t (..., J, 3); the root offset params[..., :3] is not included."""
    shape = joints.shape[:-2]
    R = np.broadcast_to(np.eye(3), shape + (NUM_JOINTS, 3, 3)).copy()
    t = np.zeros(shape + (NUM_JOINTS, 3))
    for k, (pivot, carried) in enumerate(SEGMENTS):
        w = params[..., 3 + 3 * k: 6 + 3 * k]
        if not w.any():  # no rotation: this segment moves nothing (sit turns the legs alone)
            continue
        Rs = rodrigues(w)[..., None, :, :]
        c = (np.einsum("...ij,...j->...i", R[..., pivot, :, :], joints[..., pivot, :]) + t[..., pivot, :])[..., None, :]
        idx = list(carried)
        R[..., idx, :, :] = Rs @ R[..., idx, :, :]
        t[..., idx, :] = c + np.einsum("...ij,...j->...i", Rs, t[..., idx, :] - c)
    return R, t


def _move(points: np.ndarray, R, t, joint: np.ndarray) -> np.ndarray:
    """points (..., K, 3) moved by the motion of joint[k] (a (K,) index array)."""
    return np.einsum("...kij,...kj->...ki", R[..., joint, :, :], points) + t[..., joint, :]


def posed_joints(joints: np.ndarray, params: np.ndarray, motion=None) -> np.ndarray:
    """(..., J, 3) root-relative joints moved by the segment rotations of params, plus the root offset (motion:
    _transforms(joints, params) when the caller has it)."""
    R, t = _transforms(joints, params) if motion is None else motion
    return _move(joints, R, t, np.arange(NUM_JOINTS)) + params[..., None, :3]


def vertex_bones(nearest_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Vc,) proximal and distal joint of each coarse vertex's bone (BONES), from its two nearest joints
    (BodyAssets); both the nearest joint where the two are not a bone (the vertex follows that joint)."""
    table = np.full((2, NUM_JOINTS, NUM_JOINTS), -1)  # [proximal, distal] of the bone between two joints
    for p, d in BONES:
        table[:, p, d] = table[:, d, p] = p, d
    j1, j2 = nearest_joints[:, 0], nearest_joints[:, 1]
    prox, dist = table[:, j1, j2]
    bone = prox >= 0
    return np.where(bone, prox, j1).astype(nearest_joints.dtype), np.where(bone, dist, j1).astype(nearest_joints.dtype)


def pose_vertices(vertices: np.ndarray, joints: np.ndarray, params: np.ndarray, prox: np.ndarray,
                  dist: np.ndarray, motion=None) -> np.ndarray:
    """(N, Vc, 3) root-relative coarse vertices moved with their bones (blended from the proximal joint's motion
    over the first BLEND of the bone); the root offset params[:, :3] goes to the root, not here (motion:
    _transforms(joints, params) when the caller has it)."""
    R, t = _transforms(joints, params) if motion is None else motion
    axis = joints[:, dist] - joints[:, prox]
    s = np.einsum("nvd,nvd->nv", vertices - joints[:, prox], axis) / np.maximum((axis ** 2).sum(-1), 1e-12)
    w = np.where(prox == dist, 1.0, np.clip(s / BLEND, 0.0, 1.0))[..., None]
    return (1 - w) * _move(vertices, R, t, prox) + w * _move(vertices, R, t, dist)


def _residuals(params, joints, roots, xy, weight, size, camera: Camera) -> np.ndarray:
    """(..., 2 J + NUM_PARAMS) residuals for params (..., NUM_PARAMS); the other arrays broadcast against it."""
    joints = np.broadcast_to(joints, params.shape[:-1] + joints.shape[-2:])
    cam = posed_joints(joints, params) + roots[..., None, :]
    z = np.maximum(cam[..., 2], 1e-3)
    proj = np.stack([camera.fx * cam[..., 0] / z + camera.cx, camera.fy * cam[..., 1] / z + camera.cy], -1)
    r2d = (proj - xy) * (weight / size[..., None])[..., None]
    depth = roots[..., 2:3]
    prior = np.concatenate([np.sqrt(PRIOR_XY) * params[..., :2] / depth, np.sqrt(PRIOR_Z) * params[..., 2:3] / depth,
                            np.sqrt(PRIOR_ROT) * params[..., 3:]], -1)
    return np.concatenate([r2d.reshape(r2d.shape[:-2] + (-1,)), prior], -1)


def align(vertices: np.ndarray, joints: np.ndarray, roots: np.ndarray, xy: np.ndarray, score: np.ndarray,
          camera: Camera, nearest_joints: np.ndarray, iterations: int = ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Aligned (N, Vc, 3) root-relative coarse vertices and (N, 3) roots. vertices / joints (N, J, 3): the network's,
    root-relative, m; roots (N, 3) m camera frame; xy (N, J, 2) px and score (N, J) the 2D input."""
    n = len(vertices)
    if n == 0 or iterations <= 0:
        return vertices, roots
    joints, roots = np.asarray(joints, np.float64), np.asarray(roots, np.float64)
    present = score >= MIN_JOINT_SCORE
    xy = np.where(present[..., None], np.asarray(xy, np.float64), 0.0)
    base = np.sqrt(np.where(present, np.clip(score, 0, 1), 0.0))
    pts = np.where(present[..., None], xy, np.nan)
    pts[~present.any(1)] = 0.0
    size = np.nan_to_num(np.linalg.norm(np.nanmax(pts, 1) - np.nanmin(pts, 1), axis=-1), nan=1.0)
    size = np.maximum(size, 1.0)
    params = np.zeros((n, NUM_PARAMS))
    steps = np.concatenate([np.zeros((1, NUM_PARAMS)), _EPS * np.eye(NUM_PARAMS)])   # (P + 1, P)

    def residuals(p, weight):
        return _residuals(p, joints, roots, xy, weight, size, camera)

    def robust(p):
        """The Huber cost and the IRLS weights of the 2D residuals at p."""
        r = residuals(p, base)
        e = np.linalg.norm(r[..., :2 * NUM_JOINTS].reshape(r.shape[:-1] + (NUM_JOINTS, 2)), axis=-1)
        cost = np.where(e < HUBER, e ** 2, 2 * HUBER * e - HUBER ** 2).sum(-1) + (r[..., 2 * NUM_JOINTS:] ** 2).sum(-1)
        return cost, base * np.sqrt(np.minimum(1.0, HUBER / np.maximum(e, 1e-12)))

    cost, weight = robust(params)
    for _ in range(iterations):
        trial = params[:, None] + steps[None]                                          # (N, P + 1, P)
        rr = _residuals(trial, joints[:, None], roots[:, None], xy[:, None], weight[:, None], size[:, None], camera)
        jac = np.swapaxes((rr[:, 1:] - rr[:, :1]) / _EPS, 1, 2)                        # (N, R, P)
        h = np.swapaxes(jac, 1, 2) @ jac + DAMPING * np.eye(NUM_PARAMS)
        delta = np.linalg.solve(h, np.einsum("nrp,nr->np", jac, rr[:, 0])[..., None])[..., 0]
        for alpha in (1.0, 0.5, 0.25):  # a step is taken only where it lowers the cost
            new_cost, new_weight = robust(params - alpha * delta)
            better = new_cost < cost
            params = np.where(better[:, None], params - alpha * delta, params)
            cost, weight = np.where(better, new_cost, cost), np.where(better[:, None], new_weight, weight)
            delta = np.where(better[:, None], 0.0, delta)
    prox, dist = vertex_bones(nearest_joints)
    moved = pose_vertices(np.asarray(vertices, np.float64), joints, params, prox, dist)
    return moved.astype(np.float32), roots + params[:, :3]


def reprojection_px(joints_cam: np.ndarray, camera: Camera, xy: np.ndarray, score: np.ndarray) -> np.ndarray:
    """(N,) mean pixel distance of the projected joints to the present 2D joints (a check for tests and benches)."""
    present = score >= MIN_JOINT_SCORE
    d = np.linalg.norm(project_points(joints_cam, camera) - xy, axis=-1)
    return np.where(present, d, 0).sum(1) / np.maximum(present.sum(1), 1)


# --- placement: each person's root (and with it the size on screen) solved against the seen 2D joints ------------

PLACE_ITERATIONS = 8
PLACE_MIN_SCORE = 0.3  # joints this sure are "seen" for the placement (the benchmark's and the preview's threshold)
PLACE_PRIOR_DEPTH = 1.0  # weight of log(z / z_network)^2 against the 2D residuals (units of the person's 2D size)
PLACE_PRIOR_SCALE = 0.05  # weight of log(body scale)^2; the screen-size correction splits between depth and scale
PLACE_MAX_LOG = 0.7  # |log| of the depth and of the scale change at most (a factor of 2)
PLACE_HUBER = 0.05
PLACE_TOL = 1e-9  # the iterations stop once no person's cost falls by more than this share of it


def _place_project(params, rel, z0, camera: Camera):
    """The people's joints in the camera for params (N, 4) = [x, y, log depth factor, log scale]: the projections
    (N, J, 2) px and what their derivatives need: the camera-frame joints (N, J, 3), the clamped depth z (N, J),
    whether the clamp held it (N, J), the scale (N,) and the root depth (N,)."""
    scale, zr = np.exp(params[:, 3]), z0 * np.exp(params[:, 2])
    cam = scale[:, None, None] * rel
    cam[..., 0] += params[:, :1]
    cam[..., 1] += params[:, 1:2]
    cam[..., 2] += zr[:, None]
    clamped = cam[..., 2] < 1e-3
    z = np.maximum(cam[..., 2], 1e-3)
    proj = np.empty(cam.shape[:-1] + (2,))
    proj[..., 0] = camera.fx * cam[..., 0] / z + camera.cx
    proj[..., 1] = camera.fy * cam[..., 1] / z + camera.cy
    return proj, cam, z, clamped, scale, zr


def _place_jacobian(p, rel, camera: Camera) -> np.ndarray:
    """(N, J, 2, 4) derivatives of the projections over the params, from _place_project's output p."""
    proj, cam, z, clamped, scale, zr = p[:6]
    f = np.array([camera.fx, camera.fy])
    dz = np.where(clamped, 0.0, 1.0)[..., None]                     # the clamped depth moves with nothing
    xy_over_z = cam[..., :2] / z[..., None]                          # (N, J, 2)
    jac = np.zeros(proj.shape + (4,))
    jac[..., 0, 0] = camera.fx / z
    jac[..., 1, 1] = camera.fy / z
    jac[..., 2] = -f * xy_over_z * dz * (zr[:, None, None] / z[..., None])
    jac[..., 3] = f * scale[:, None, None] * (rel[..., :2] - xy_over_z * dz * rel[..., 2:3]) / z[..., None]
    return jac


def _pick(mask: np.ndarray, new: tuple, old: tuple) -> tuple:
    """Per person (mask (N,) bool) the arrays of `new`, else those of `old` (tuples of arrays, person first)."""
    return tuple(np.where(mask.reshape((-1,) + (1,) * (x.ndim - 1)), x, y) for x, y in zip(new, old))


def place(joints_rel: np.ndarray, roots: np.ndarray, xy: np.ndarray, score: np.ndarray, camera: Camera,
          iterations: int = PLACE_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Each person's root and body scale solved against its seen 2D joints: (N, 3) roots m and (N,) scales.

    Unknowns per person: the root's x, y (metres), log of its depth over the network's (roots[:, 2]) and the log of a
    uniform scale of the root-relative body (joints_rel (N, J, 3) m). The two logs change the size on screen alike;
    their priors (PLACE_PRIOR_DEPTH, PLACE_PRIOR_SCALE) split the correction between them and hold the depth near
    the network's, which keeps the order between people; each is clipped to +-PLACE_MAX_LOG. Residuals: the seen
    joints' (score >= PLACE_MIN_SCORE) reprojection in units of the person's 2D size (the diagonal of their extent),
    weighted by sqrt(score), Huber beyond PLACE_HUBER (IRLS). A person with fewer than 3 seen joints keeps its
    roots row and scale 1. Gauss-Newton with the Jacobian in closed form, all people at once (each step's
    projection is the next one's linearisation point); at most `iterations` steps, fewer once no one's cost falls by
    more than PLACE_TOL of it."""
    n = len(roots)
    if n == 0 or iterations <= 0:
        return np.asarray(roots, np.float64), np.ones(n)
    rel, roots = np.asarray(joints_rel, np.float64), np.asarray(roots, np.float64)
    seen = score >= PLACE_MIN_SCORE
    uv = np.where(seen[..., None], np.asarray(xy, np.float64), 0.0)
    base = np.sqrt(np.where(seen, np.clip(score, 0, 1), 0.0))
    pts = np.where(seen[..., None], uv, np.nan)
    ok = seen.sum(1) >= 3
    pts[~ok] = 0.0
    size = np.maximum(np.linalg.norm(np.nanmax(pts, 1) - np.nanmin(pts, 1), axis=-1), 1.0)
    base_px = base / size[:, None]                                   # (N, J) a pixel's weight in the cost
    prior_w = np.sqrt([PLACE_PRIOR_DEPTH, PLACE_PRIOR_SCALE])
    z0 = np.maximum(roots[:, 2], 1e-2)
    params = np.zeros((n, 4))
    params[:, :2] = roots[:, :2]

    def robust(p):
        """The Huber cost at params p, the IRLS weights, and the projection (the next step's linearisation)."""
        pr = _place_project(p, rel, z0, camera)
        d = pr[0] - uv                                               # (N, J, 2) px
        e = np.sqrt((d ** 2).sum(-1)) * base_px
        cost = np.where(e < PLACE_HUBER, e ** 2, 2 * PLACE_HUBER * e - PLACE_HUBER ** 2).sum(-1)
        cost = cost + ((prior_w * p[:, 2:]) ** 2).sum(-1)
        return cost, base * np.sqrt(np.minimum(1.0, PLACE_HUBER / np.maximum(e, 1e-12))), pr + (d,)

    cost, weight, at = robust(params)
    for _ in range(iterations):
        before = cost
        w = (weight / size[:, None])[..., None]                      # (N, J, 1)
        jac = (_place_jacobian(at, rel, camera) * w[..., None]).reshape(n, -1, 4)   # (N, 2 J, 4)
        res = (at[-1] * w).reshape(n, -1)
        h = np.einsum("nri,nrj->nij", jac, jac) + 1e-6 * np.eye(4)
        g = np.einsum("nri,nr->ni", jac, res)
        h[:, 2, 2] += prior_w[0] ** 2                                # the priors' rows: sqrt(w) x log
        h[:, 3, 3] += prior_w[1] ** 2
        g[:, 2:] += prior_w ** 2 * params[:, 2:]
        delta = np.linalg.solve(h, g[..., None])[..., 0]
        moved = False
        for alpha in (1.0, 0.5, 0.25):  # a step is taken only where it lowers the cost
            cand = params - alpha * delta
            cand[:, 2:] = np.clip(cand[:, 2:], -PLACE_MAX_LOG, PLACE_MAX_LOG)
            new_cost, new_weight, new_at = robust(cand)
            better = (new_cost < cost) & ok
            params = np.where(better[:, None], cand, params)
            cost, weight = np.where(better, new_cost, cost), np.where(better[:, None], new_weight, weight)
            at = new_at if better.all() else _pick(better, new_at, at)
            # no smaller step for whoever took this one, nor for whoever sits at its minimum already (the step
            # changes its cost by rounding alone)
            delta = np.where((better | (np.abs(new_cost - before) <= PLACE_TOL * before))[:, None], 0.0, delta)
            moved |= bool(better.any())
            if not delta[ok].any():  # everyone who can move took a step
                break
        if not moved or ((before - cost) <= PLACE_TOL * before).all():  # converged (Gauss-Newton: in 3-5 steps)
            break
    out = np.concatenate([params[:, :2], (z0 * np.exp(params[:, 2]))[:, None]], -1)
    return np.where(ok[:, None], out, roots), np.where(ok, np.exp(params[:, 3]), 1.0)


# --- hidden legs of a seated body ---------------------------------------------------------------------------------

SIT_KNEE_REACH = 0.8  # a standing body's knees lie about this many torso lengths below its hips (image y)


def legs_hidden_in_frame(xy: np.ndarray, score: np.ndarray, height: int) -> np.ndarray:
    """(N,) bool: people whose hips and shoulders were seen (score >= PLACE_MIN_SCORE), upright, but neither knee,
    where standing knees would lie inside the image (SIT_KNEE_REACH torso lengths below the hips, above the bottom
    edge): legs hidden behind something in the frame, as a body seated at a table or a desk is."""
    seen = score >= PLACE_MIN_SCORE
    hips, shoulders = [_J["left_hip"], _J["right_hip"]], [_J["left_shoulder"], _J["right_shoulder"]]
    knees = [_J["left_knee"], _J["right_knee"]]
    out = np.zeros(len(xy), bool)
    for n in range(len(xy)):
        if not (seen[n, hips].any() and seen[n, shoulders].any()) or seen[n, knees].any():
            continue
        hip_y = xy[n, hips, 1][seen[n, hips]].mean()
        torso = hip_y - xy[n, shoulders, 1][seen[n, shoulders]].mean()
        out[n] = torso > 0 and hip_y + SIT_KNEE_REACH * torso < 0.98 * height
    return out


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors turning directions a onto b (N, 3)."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arctan2(s, (a * b).sum(-1, keepdims=True))
    return axis / np.maximum(s, 1e-12) * angle


def sit(vertices: np.ndarray, joints: np.ndarray, seated: np.ndarray, nearest_joints: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray]:
    """The legs of the seated people (seated (N,) bool) turned to sit: each thigh forward, square to the body's up
    (neck over pelvis), each shin straight down. vertices (N, Vc, 3) / joints (N, J, 3) root-relative m, camera
    frame -> the same, posed (the others unchanged). Forward: the body's facing, cross(left hip - right hip, up)."""
    seated = np.asarray(seated, bool)
    if not seated.any():
        return vertices, joints
    j = np.asarray(joints, np.float64)
    up = j[:, _J["neck"]] - j[:, ROOT]
    up /= np.maximum(np.linalg.norm(up, axis=-1, keepdims=True), 1e-12)
    fwd = np.cross(j[:, _J["left_hip"]] - j[:, _J["right_hip"]], up)
    fwd -= (fwd * up).sum(-1, keepdims=True) * up
    params = np.zeros((len(j), NUM_PARAMS))
    seg = {s: k for k, s in enumerate(SEGMENTS)}
    for s in ("left", "right"):
        hip, knee, ankle = _J[f"{s}_hip"], _J[f"{s}_knee"], _J[f"{s}_ankle"]
        thigh, shin = seg[(hip, (knee, ankle))], seg[(knee, (ankle,))]
        w1 = _turn(j[:, knee] - j[:, hip], fwd)
        params[:, 3 + 3 * thigh: 6 + 3 * thigh] = w1
        w2 = _turn(np.einsum("nij,nj->ni", rodrigues(w1), j[:, ankle] - j[:, knee]), -up)
        params[:, 3 + 3 * shin: 6 + 3 * shin] = w2
    prox, dist = vertex_bones(nearest_joints)
    vertices = np.asarray(vertices)
    out_v, out_j = vertices.copy(), j.copy()
    motion = _transforms(j[seated], params[seated])
    out_v[seated] = pose_vertices(vertices[seated].astype(np.float64), j[seated], params[seated], prox, dist, motion)
    out_j[seated] = posed_joints(j[seated], params[seated], motion)
    return out_v, out_j
