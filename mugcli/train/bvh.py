"""BVH motion files and their retargeting onto Anny's default rig by matching bone directions.

Conventions (owned here, used by train/poses.py):
- Anny axes: metres, +Z up, the subject faces -Y, the subject's left is +X.
- A rotation is a (..., 3, 3) matrix acting on column vectors.
- "World delta" G_c of an Anny bone: the rotation taking the bone from Anny's reference pose (identity pose
  parameters) to its posed orientation, in world axes. With pose_parameterization="local-ref" the pose parameter
  of bone c is D_c = G_parent^T G_c (the root's is G_root), so G_c = G_parent D_c, chained like SMPL.
- BVH files: Euler channels in degrees, applied intrinsically in the listed order; OFFSET plus any position
  channels give a joint's translation in its parent's frame. Units are the converter's own and never used:
  the retargeting reads only directions, so no scale is derived or assumed.

Retargeting: each source skeleton (CMU conversions with Daz, iClone CC_Base_*, ASF or MotionBuilder bone names;
MakeHuman/Anny names) is reduced to the same named keypoints (hips, knees, ankles, toes, collars, shoulders, elbows,
wrists, hands, spine, chest, neck, head, eyes). Limbs (upper/lower arms, hands, thighs, shins) take their direction
from the source in absolute terms (Anny's reference A-pose direction is turned onto the source bone); the twist of
the upper arm and thigh comes from the elbow/knee plane (and, for a straight knee, the foot). Pelvis, chest, head,
collars, neck and feet are matched relative to the source's own neutral pose (its rest pose, or frame 0 for files
that start in a T-pose; turned to face Anny's forward), since their bone geometry differs between skeletons while
their neutral orientation is the same (upright, forward).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..align import rodrigues
from ..errors import MugError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BvhMotion:
    """A parsed BVH file. names: J joint names (End Sites as '<parent>_end'); parents: (J,) int, -1 for the root;
    offsets: (J, 3) float64 file units, parent frame; channels: per joint, its channel names in file order;
    motion: (F, C) float64, degrees and file units; frame_time: seconds per frame."""

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    motion: np.ndarray
    frame_time: float


def parse_bvh(text: str, source: str = "<string>") -> BvhMotion:
    """Parse BVH text; raise MugError naming `source` if it is not a readable BVH."""
    toks = text.split()
    names, parents, offsets, channels, stack = [], [], [], [], []
    try:
        i = toks.index("HIERARCHY") + 1
        while toks[i] != "MOTION":
            t = toks[i]
            if t in ("ROOT", "JOINT", "End"):
                name = toks[i + 1] if t != "End" else names[stack[-1]] + "_end"
                names.append(name)
                parents.append(stack[-1] if stack else -1)
                offsets.append(np.zeros(3))
                channels.append(())
                i += 2
            elif t == "{":
                stack.append(len(names) - 1)
                i += 1
            elif t == "}":
                stack.pop()
                i += 1
            elif t == "OFFSET":
                offsets[-1] = np.array([float(v) for v in toks[i + 1:i + 4]])
                i += 4
            elif t == "CHANNELS":
                n = int(toks[i + 1])
                channels[-1] = tuple(toks[i + 2:i + 2 + n])
                i += 2 + n
            else:
                raise ValueError(f"unexpected token {t!r}")
        n_frames = int(toks[i + 2])
        frame_time = float(toks[i + 5])
        values = np.array(toks[i + 6:], dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise MugError(f"{source}: not a readable BVH file ({exc}); pass a BVH motion file") from exc
    n_ch = sum(len(c) for c in channels)
    if n_frames < 1 or values.size != n_frames * n_ch:
        raise MugError(f"{source}: BVH motion has {values.size} values, expected {n_frames} frames x {n_ch} channels")
    return BvhMotion(tuple(names), np.array(parents), np.array(offsets), tuple(channels),
                     values.reshape(n_frames, n_ch), frame_time)


def read_bvh(path: Path) -> BvhMotion:
    try:
        text = Path(path).read_text(errors="replace")
    except OSError as exc:
        raise MugError(f"{path}: cannot read BVH file ({exc.strerror})") from exc
    return parse_bvh(text, str(path))


def _axis_rot(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    m = {"X": [[o, z, z], [z, c, -s], [z, s, c]], "Y": [[c, z, s], [z, o, z], [-s, z, c]],
         "Z": [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return np.moveaxis(np.array(m), (0, 1), (-2, -1))


def bvh_forward_kinematics(bvh: BvhMotion, joints: list[str] | None = None, frames: np.ndarray | None = None):
    """World positions (F, J', 3) in file units and axes of `joints` (all if None) for the chosen frames.
    Joints are computed with their ancestors only."""
    motion = bvh.motion if frames is None else bvh.motion[frames]
    want = range(len(bvh.names)) if joints is None else [bvh.names.index(n) for n in joints]
    need = set()
    for j in want:
        while j >= 0 and j not in need:
            need.add(j)
            j = int(bvh.parents[j])
    starts = np.cumsum([0] + [len(c) for c in bvh.channels])
    rot, pos = {}, {}
    for j in sorted(need):                           # parents precede children in a BVH hierarchy
        R = np.broadcast_to(np.eye(3), (len(motion), 3, 3))
        t = np.broadcast_to(bvh.offsets[j], (len(motion), 3)).copy()
        for k, ch in enumerate(bvh.channels[j]):
            col = motion[:, starts[j] + k]
            if ch.endswith("rotation"):
                R = R @ _axis_rot(ch[0].upper(), col)
            else:
                t[:, "XYZ".index(ch[0].upper())] += col
        p = int(bvh.parents[j])
        if p < 0:
            rot[j], pos[j] = R, t
        else:
            rot[j] = rot[p] @ R
            pos[j] = pos[p] + np.einsum("fij,fj->fi", rot[p], t)
    return np.stack([pos[j] for j in want], 1)


# Canonical keypoints; PAIRED ones exist per side as <name>_l / <name>_r. SKELETONS name their source joints with
# {s} = l/r, {S} = L/R, {side} = left/right, {Side} = Left/Right.
PAIRED = ("hip", "knee", "ankle", "toe", "clav", "shoulder", "elbow", "wrist", "hand", "eye")  # eye: optional
CENTRAL = ("spine", "chest", "neck", "head", "head_top")  # head_top: only for skeletons without eyes
_ANNY_NAMES = {
    "hip": "upperleg01.{S}", "knee": "lowerleg01.{S}", "ankle": "foot.{S}", "toe": "toe3-1.{S}",
    "clav": "clavicle.{S}", "shoulder": "upperarm01.{S}", "elbow": "lowerarm01.{S}", "wrist": "wrist.{S}",
    "hand": "finger3-1.{S}", "eye": "eye.{S}", "spine": "spine04", "chest": "spine01", "neck": "neck01",
    "head": "head",
}
SKELETONS = {
    # name: (a bone that identifies it, neutral pose: "rest" = all channels zero, "frame0" = first frame, names)
    "cmu-daz": ("lShldr", "rest", {
        "hip": "{s}Thigh", "knee": "{s}Shin", "ankle": "{s}Foot", "toe": "{s}Foot_end", "clav": "{s}Collar",
        "shoulder": "{s}Shldr", "elbow": "{s}ForeArm", "wrist": "{s}Hand", "hand": "{s}Mid1", "eye": "{side}Eye",
        "spine": "abdomen", "chest": "chest", "neck": "neck", "head": "head"}),
    "cmu-iclone": ("CC_Base_L_Upperarm", "frame0", {
        "hip": "CC_Base_{S}_Thigh", "knee": "CC_Base_{S}_Calf", "ankle": "CC_Base_{S}_Foot",
        "toe": "CC_Base_{S}_ToeBase", "clav": "CC_Base_{S}_Clavicle", "shoulder": "CC_Base_{S}_Upperarm",
        "elbow": "CC_Base_{S}_Forearm", "wrist": "CC_Base_{S}_Hand", "hand": "CC_Base_{S}_Mid1",
        "eye": "CC_Base_{S}_Eye", "spine": "CC_Base_Waist", "chest": "CC_Base_Spine02",
        "neck": "CC_Base_NeckTwist01", "head": "CC_Base_Head"}),
    "makehuman": ("upperarm01.L", "rest", _ANNY_NAMES),
    # the original CMU ASF/AMC bone names (amc2bvh-style conversions), and CMU MotionBuilder-style ones
    "cmu-asf": ("lhumerus", "rest", {
        "hip": "{s}femur", "knee": "{s}tibia", "ankle": "{s}foot", "toe": "{s}toes", "clav": "{s}clavicle",
        "shoulder": "{s}humerus", "elbow": "{s}radius", "wrist": "{s}wrist", "hand": "{s}fingers",
        "spine": "upperback", "chest": "upperback", "neck": "lowerneck", "head": "head", "head_top": "head_end"}),
    "cmu-mb": ("LeftForeArm", "rest", {
        "hip": "{Side}UpLeg", "knee": "{Side}Leg", "ankle": "{Side}Foot", "toe": "{Side}ToeBase",
        "clav": "{Side}Shoulder", "shoulder": "{Side}Arm", "elbow": "{Side}ForeArm", "wrist": "{Side}Hand",
        "hand": "{Side}FingerBase", "spine": "Spine", "chest": "Spine1", "neck": "Neck", "head": "Head",
        "head_top": "Head_end"}),
}


def keypoint_names(template: dict[str, str]) -> dict[str, str]:
    """Expand a SKELETONS name template to canonical keypoint -> joint name ('hip_l', 'hip_r', 'neck', ...)."""
    out = {}
    for key, pattern in template.items():
        if key in PAIRED:
            for side, s, S, full in (("l", "l", "L", "left"), ("r", "r", "R", "right")):
                out[f"{key}_{side}"] = pattern.format(s=s, S=S, side=full, Side=full.capitalize())
        else:
            out[key] = pattern
    return out


def detect_skeleton(bvh: BvhMotion, source: str) -> str:
    for kind, (marker, _, _) in SKELETONS.items():
        if marker in bvh.names:
            return kind
    raise MugError(f"{source}: unknown skeleton (root {bvh.names[0]!r}); expected CMU bone names of the Daz "
                   "(lShldr), iClone (CC_Base_*), ASF (lhumerus) or MotionBuilder (LeftForeArm) conversions, or "
                   "MakeHuman's (upperarm01.L)")


def bvh_keypoints(bvh: BvhMotion, kind: str, frames: np.ndarray, source: str) -> tuple[dict, dict]:
    """Canonical keypoints of the chosen frames and of the neutral pose, in Anny axes (Z up), file units.
    Returns (keypoints, neutral): name -> (F, 3) and name -> (1, 3)."""
    _, neutral_kind, template = SKELETONS[kind]
    names = keypoint_names(template)
    missing = [n for n in names.values() if n not in bvh.names]
    if missing:
        raise MugError(f"{source}: {kind} skeleton lacks joints {missing}; pass a complete BVH skeleton")
    joints = list(names.values())
    pos = bvh_forward_kinematics(bvh, joints, frames)
    if neutral_kind == "frame0":
        rest = bvh_forward_kinematics(bvh, joints, np.array([0]))
    else:
        rest = bvh_forward_kinematics(BvhMotion(bvh.names, bvh.parents, bvh.offsets, bvh.channels,
                                                np.zeros((1, bvh.motion.shape[1])), bvh.frame_time), joints)
    # Up axis from the neutral pose (hips -> head), turned onto +Z by a proper rotation.
    up = rest[0, joints.index(names["head"])] - 0.5 * (rest[0, joints.index(names["hip_l"])]
                                                       + rest[0, joints.index(names["hip_r"])])
    axis = int(np.argmax(np.abs(up)))
    to_anny = swing_rotation(np.eye(3)[axis] * np.sign(up[axis]), np.array([0.0, 0.0, 1.0]))
    # The neutral pose must face Anny's forward (-Y): turn it about +Z so its hips' left-right axis is +X
    # (iClone files start in a T-pose facing wherever the actor stood).
    lat = rest[0, joints.index(names["hip_l"])] @ to_anny.T - rest[0, joints.index(names["hip_r"])] @ to_anny.T
    heading = np.arctan2(lat[1], lat[0])
    to_neutral = rotvec_to_matrix(np.array([0.0, 0.0, -heading])) @ to_anny
    kp = {k: pos[:, i] @ to_anny.T for i, k in enumerate(names)}
    neutral = {k: rest[:, i] @ to_neutral.T for i, k in enumerate(names)}
    return kp, neutral


# ---- rotation helpers (numpy, batched over leading axes) ----
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """Rodrigues: (..., 3) axis * angle (radians) -> (..., 3, 3) (align.rodrigues)."""
    return rodrigues(rv)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(shape + (3,))


def swing_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction u to direction v, (..., 3) -> (..., 3, 3)."""
    u, v = _unit(u), _unit(v)
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis, axis=-1), np.sum(u * v, -1)
    # opposite directions: half turn about any axis perpendicular to u
    alt = np.cross(u, np.where(np.abs(u[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    axis = np.where((s < 1e-9)[..., None] & (c < 0)[..., None], alt, axis)
    return rotvec_to_matrix(_unit(axis) * np.arctan2(s, c)[..., None])


def frame_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Orthonormal frame (columns e1 = a, e2 = b made orthogonal to a, e3 = e1 x e2), (..., 3) -> (..., 3, 3)."""
    e1 = _unit(a)
    e2 = _unit(b - np.sum(b * e1, -1, keepdims=True) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], -1)


def _apply(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", R, v)


def _twist_to(G: np.ndarray, axis: np.ndarray, have: np.ndarray, want: np.ndarray, weight: np.ndarray):
    """Turn G about `axis` so that `have` (already rotated) points like `want` around it, by weight * angle."""
    a = _unit(axis)
    h = have - np.sum(have * a, -1, keepdims=True) * a
    w = want - np.sum(want * a, -1, keepdims=True) * a
    phi = np.arctan2(np.sum(a * np.cross(h, w), -1), np.sum(h * w, -1))
    return rotvec_to_matrix(a * (weight * phi)[..., None]) @ G


# ---- the solver ----
@dataclass(frozen=True, eq=False)
class AnnyRig:
    """Anny's default rig. labels: 104 bone names; parents: (104,) int, -1 for the root (parents precede
    children); ref_heads: (104, 3) float64 metres, bone heads in the reference pose, root at the origin."""

    labels: tuple[str, ...]
    parents: np.ndarray
    ref_heads: np.ndarray

    def index(self, name: str) -> int:
        return self.labels.index(name)

    def keypoints(self) -> dict[str, np.ndarray]:
        """Canonical keypoints of the reference pose, name -> (1, 3) metres."""
        return {k: self.ref_heads[self.index(n)][None] for k, n in keypoint_names(_ANNY_NAMES).items()}


def solve_limb(G_parent, r_upper, r_lower, d_upper, d_lower, s_ref, s_src, s_scale):
    """Upper and lower limb world deltas: the upper bone turned from its reference direction r_upper onto d_upper
    (smallest turn from the parent's), then twisted so the bend-plane vector s_ref points like s_src, weighted by
    how well s_src is defined (|s_src perpendicular| / s_scale); the lower bone turned from there onto d_lower.
    Returns (upper with half of that twist, upper, lower): a twist bone along the upper limb can take the rest."""
    G0 = swing_rotation(_apply(G_parent, r_upper), d_upper) @ G_parent
    a = _unit(d_upper)
    s_perp = s_src - np.sum(s_src * a, -1, keepdims=True) * a
    weight = np.clip(np.linalg.norm(s_perp, axis=-1) / s_scale, 0.0, 1.0)
    G_up = _twist_to(G0, d_upper, _apply(G0, s_ref), s_src, weight)
    G_half = _twist_to(G0, d_upper, _apply(G0, s_ref), s_src, 0.5 * weight)
    G_low = swing_rotation(_apply(G_up, r_lower), d_lower) @ G_up
    return G_half, G_up, G_low


def leg_bend(kp, s):
    """Vector the knee bends away from: 3 x (knee forward, from the shin) + foot forward, both _|_ thigh."""
    thigh = _unit(kp["knee_" + s] - kp["hip_" + s])
    shin = _unit(kp["ankle_" + s] - kp["knee_" + s])
    foot = _unit(kp["toe_" + s] - kp["ankle_" + s])
    knee_fwd = -(shin - np.sum(shin * thigh, -1, keepdims=True) * thigh)
    return 3.0 * knee_fwd + (foot - np.sum(foot * thigh, -1, keepdims=True) * thigh)


def _arm_bend(kp, s):
    return kp["wrist_" + s] - kp["elbow_" + s]


def solve_world_deltas(rig: AnnyRig, kp: dict, neutral: dict) -> np.ndarray:
    """World deltas G (F, 104, 3, 3) of Anny's bones that reproduce the keypoints' bone directions.
    kp: canonical keypoint name -> (F, 3), any units, Anny axes; neutral: the same for the source's neutral pose.
    Bones not solved (twist bones, fingers, toes, face) keep their parent's rotation."""
    ref = rig.keypoints()
    n = len(kp["neck"])
    solved = {}

    def mid(d, a, b):
        return 0.5 * (d[a] + d[b])

    def torso_frame(d, lat, base, top):
        return frame_matrix(d[lat + "_l"] - d[lat + "_r"], d[top] - (mid(d, base + "_l", base + "_r")
                                                                     if base + "_l" in d else d[base]))

    pelvis = torso_frame(kp, "hip", "hip", "spine") @ np.swapaxes(torso_frame(neutral, "hip", "hip", "spine"), -1, -2)
    # chest left-right axis from the collar joints, or from the shoulders where the collars sit together (CMU ASF)
    width = np.linalg.norm(neutral["clav_l"] - neutral["clav_r"]) / np.linalg.norm(
        neutral["shoulder_l"] - neutral["shoulder_r"])
    lateral = "clav" if width > 0.3 else "shoulder"
    chest = torso_frame(kp, lateral, "chest", "neck") @ np.swapaxes(
        torso_frame(neutral, lateral, "chest", "neck"), -1, -2)
    solved["root"] = pelvis
    rel = matrix_to_rotvec(np.swapaxes(pelvis, -1, -2) @ chest)
    spine = ["spine05", "spine04", "spine03", "spine02", "spine01"]
    for k, name in enumerate(spine, 1):
        solved[name] = pelvis @ rotvec_to_matrix(rel * (k / len(spine)))

    def calibrated(G_parent, a, b):           # turn from the source's neutral direction, relative to the parent
        return swing_rotation(_apply(G_parent, neutral[b] - neutral[a]), kp[b] - kp[a]) @ G_parent

    solved["neck01"] = calibrated(chest, "neck", "head")
    if "eye_l" in kp:
        head_frame = frame_matrix(kp["eye_l"] - kp["eye_r"], mid(kp, "eye_l", "eye_r") - kp["head"])
        head_neutral = frame_matrix(neutral["eye_l"] - neutral["eye_r"],
                                    mid(neutral, "eye_l", "eye_r") - neutral["head"])
        solved["head"] = head_frame @ np.swapaxes(head_neutral, -1, -2)
    else:                                      # no eyes: the head bone's direction, twisting with the neck
        solved["head"] = calibrated(solved["neck01"], "head", "head_top")
    for s, S in (("l", "L"), ("r", "R")):
        clav = calibrated(chest, "clav_" + s, "shoulder_" + s)
        solved["clavicle." + S] = clav
        G_half, G_ua, G_fa = solve_limb(
            clav, ref["elbow_" + s] - ref["shoulder_" + s], ref["wrist_" + s] - ref["elbow_" + s],
            kp["elbow_" + s] - kp["shoulder_" + s], kp["wrist_" + s] - kp["elbow_" + s],
            _unit(_arm_bend(ref, s)), _unit(_arm_bend(kp, s)), np.sin(np.radians(25)))
        # the shoulder takes half the twist, the upper-arm twist bone (its head lies on the arm's axis) the rest
        solved["upperarm01." + S], solved["upperarm02." + S], solved["lowerarm01." + S] = G_half, G_ua, G_fa
        solved["wrist." + S] = swing_rotation(_apply(G_fa, ref["hand_" + s] - ref["wrist_" + s]),
                                              kp["hand_" + s] - kp["wrist_" + s]) @ G_fa
        _, G_th, G_sh = solve_limb(
            pelvis, ref["knee_" + s] - ref["hip_" + s], ref["ankle_" + s] - ref["knee_" + s],
            kp["knee_" + s] - kp["hip_" + s], kp["ankle_" + s] - kp["knee_" + s],
            leg_bend(ref, s), leg_bend(kp, s), 0.3)
        solved["upperleg01." + S], solved["lowerleg01." + S] = G_th, G_sh
        solved["foot." + S] = calibrated(G_sh, "ankle_" + s, "toe_" + s)
    return fill_world_deltas(rig, solved, n)


def fill_world_deltas(rig: AnnyRig, solved: dict, n: int) -> np.ndarray:
    """World deltas (n, 104, 3, 3) from the solved bones (name -> (n, 3, 3)); the others follow their parent."""
    G = np.zeros((n, len(rig.labels), 3, 3))
    for i, name in enumerate(rig.labels):
        G[:, i] = solved[name] if name in solved else (G[:, rig.parents[i]] if i else np.eye(3))
    return G


def world_to_local(rig: AnnyRig, G: np.ndarray) -> np.ndarray:
    """local-ref pose rotations D (..., 104, 3, 3) from world deltas G: D_c = G_parent^T G_c, D_root = G_root."""
    D = np.swapaxes(G[..., rig.parents, :, :], -1, -2) @ G
    D[..., 0, :, :] = G[..., 0, :, :]
    return D


def local_to_world(rig: AnnyRig, D: np.ndarray) -> np.ndarray:
    G = np.empty_like(D)
    G[..., 0, :, :] = D[..., 0, :, :]
    for i in range(1, len(rig.labels)):
        G[..., i, :, :] = G[..., rig.parents[i], :, :] @ D[..., i, :, :]
    return G


def bone_heads(rig: AnnyRig, G: np.ndarray) -> np.ndarray:
    """Posed bone heads (..., 104, 3) metres, root at the origin, from world deltas G."""
    q = rig.ref_heads
    out = np.zeros(G.shape[:-3] + (len(rig.labels), 3))
    for i in range(1, len(rig.labels)):
        p = rig.parents[i]
        out[..., i, :] = out[..., p, :] + _apply(G[..., p, :, :], q[i] - q[p])
    return out
