"""Building blocks for procedural poses on Anny's rig (train/pose_families.py), and a self-overlap check for any pose.

A pose under construction is a dict `sv`: Anny bone name -> (n, 3, 3) world delta (train/bvh.py conventions); bones
left out follow their parent. Helpers set the torso from rotations, legs and arms from bone directions (or a hand
target by two-bone IK) through the mocap direction solver, and keep feet flat on the ground.

Angles are degrees. `flex` swings a limb forward from hanging straight down (90 = horizontal forward, 180 = straight
up); `abd` swings it outward; a knee/elbow bends by `knee`/`elbow` degrees. Pelvis pitch > 0 leans the body forward,
so a thigh at local flex f points at f - pitch in the world. Directions are written (fwd, out, up) with out = away
from the midline on the limb's own side; s = +1 for the left side, -1 for the right.
"""
from __future__ import annotations

import numpy as np

from .bvh import (
    AnnyRig,
    bone_heads,
    fill_world_deltas,
    leg_bend,
    local_to_world,
    rotvec_to_matrix,
    solve_limb,
    swing_rotation,
)

SIDES = ((1.0, "L", "l"), (-1.0, "R", "r"))


def unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def vec(s, fwd, out, up):
    """(n, 3) direction in Anny axes from body-frame components; s = +1 left side, -1 right side."""
    return unit(np.stack(np.broadcast_arrays(s * np.asarray(out, float), -np.asarray(fwd, float),
                                              np.asarray(up, float)), -1).astype(float))


def offset_m(s, fwd, out, up):
    """(n, 3) offset in metres from body-frame components (not normalised)."""
    return np.stack(np.broadcast_arrays(s * np.asarray(out, float), -np.asarray(fwd, float), np.asarray(up, float)),
                    -1).astype(float)


def limb_dir(s, flex, abd):
    f, a = np.radians(flex), np.radians(abd)
    return vec(s, np.sin(f) * np.cos(a), np.sin(a), -np.cos(f) * np.cos(a))


def bend_dir(u, angle, hint):
    """Direction at `angle` degrees from u, towards hint (made perpendicular to u)."""
    b = unit(hint - np.sum(hint * u, -1, keepdims=True) * u)
    a = np.radians(angle)[..., None]
    return np.cos(a) * u + np.sin(a) * b


def apply(R, v):
    return np.einsum("...ij,...j->...i", R, v)


def rot_deg(x=0.0, y=0.0, z=0.0, n=1):
    """Rotation from a rotation vector given in degrees per axis (broadcast to n)."""
    rv = np.stack(np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(z, float),
                                      np.zeros(n)), -1)[..., :3]
    return rotvec_to_matrix(np.radians(rv))


class Uniform:
    """Uniform draws for one batch: u(lo, hi) -> (n,) ; pick(p) -> (n,) bool with probability p."""

    def __init__(self, rng: np.random.Generator, n: int):
        self.rng, self.n = rng, n

    def __call__(self, lo, hi):
        return self.rng.uniform(lo, hi, self.n)

    def pick(self, p=0.5):
        return self.rng.random(self.n) < p


def torso(rig, n, root, spine=(0.0, 0.0, 0.0), neck=(0.0, 0.0, 0.0), head=(0.0, 0.0, 0.0)):
    """Solved world deltas of pelvis, spine (bend spread over 5 bones), neck and head; spine/neck/head are
    (flex fwd, lateral, twist) degrees."""
    sv = {"root": root}
    spine_rv = np.stack(np.broadcast_arrays(*[np.asarray(a, float) for a in spine], np.zeros(n)), -1)[:, :3]
    for k, name in enumerate(("spine05", "spine04", "spine03", "spine02", "spine01"), 1):
        sv[name] = root @ rotvec_to_matrix(np.radians(spine_rv) * k / 5)
    chest = sv["spine01"]
    sv["neck01"] = chest @ rot_deg(*neck, n=n)
    sv["head"] = sv["neck01"] @ rot_deg(*head, n=n)
    for _, S, _ in SIDES:
        sv["clavicle." + S] = chest
    return sv


def ref_keypoints(rig: AnnyRig):
    return rig.keypoints()


def leg(rig, sv, s, flex, abd, knee, rot=0.0, ankle=0.0, shin=None, flat=False):
    """Thigh at (flex, abd) in the pelvis frame, knee bent by `knee` towards the back (turned inward by `rot`
    degrees of hip rotation), or towards the given local `shin` direction; ankle plantar flexion in degrees,
    or a foot kept flat on the ground."""
    side = "l" if s > 0 else "r"
    S = side.upper()
    ref = ref_keypoints(rig)
    G_root = sv["root"]
    t = limb_dir(s, flex, abd)
    f = np.radians(flex)
    back = vec(s, -np.cos(f), 0.0, -np.sin(f))
    back = unit(back - np.sum(back * t, -1, keepdims=True) * t)
    back = apply(rotvec_to_matrix(t * np.radians(-s * np.asarray(rot, float))[..., None]), back)
    d_shin = bend_dir(t, np.asarray(knee, float), back) if shin is None else shin
    knee_fwd = -unit(d_shin - np.sum(d_shin * t, -1, keepdims=True) * t) if shin is not None else -back
    _, G_th, G_sh = solve_limb(G_root, ref["knee_" + side] - ref["hip_" + side],
                            ref["ankle_" + side] - ref["knee_" + side], apply(G_root, t), apply(G_root, d_shin),
                            leg_bend(ref, side), apply(G_root, knee_fwd), 0.3)
    sv["upperleg01." + S], sv["lowerleg01." + S] = G_th, G_sh
    foot = apply(G_sh, ref["toe_" + side][0] - ref["ankle_" + side][0])
    r = unit(ref["toe_" + side][0] - ref["ankle_" + side][0])
    horiz = unit(foot * np.array([1.0, 1.0, 0.0]) + 1e-6 * np.array([0.0, -1.0, 0.0]))
    flat_foot = swing_rotation(foot, horiz * np.hypot(r[0], r[1]) + np.array([0.0, 0.0, r[2]])) @ G_sh
    flat = np.broadcast_to(np.asarray(flat, bool), (len(G_sh),))
    sv["foot." + S] = np.where(flat[:, None, None], flat_foot, G_sh @ rot_deg(ankle, n=len(G_sh)))


def arm(rig, sv, s, u, f, world=False, wrist=None, hand_dir=None):
    """Upper arm along u, forearm along f (chest-frame directions, or world ones); wrist: (x, y, z) degrees,
    or hand_dir: a world direction for the hand."""
    side = "l" if s > 0 else "r"
    S = side.upper()
    ref = ref_keypoints(rig)
    chest = sv["spine01"]
    if not world:
        u, f = apply(chest, u), apply(chest, f)
    G_half, G_ua, G_fa = solve_limb(sv["clavicle." + S], ref["elbow_" + side] - ref["shoulder_" + side],
                            ref["wrist_" + side] - ref["elbow_" + side], u, f,
                            unit(ref["wrist_" + side] - ref["elbow_" + side]), unit(f), np.sin(np.radians(25)))
    sv["upperarm01." + S], sv["upperarm02." + S], sv["lowerarm01." + S] = G_half, G_ua, G_fa   # twist shared
    if hand_dir is not None:
        sv["wrist." + S] = swing_rotation(apply(G_fa, ref["hand_" + side][0] - ref["wrist_" + side][0]),
                                          hand_dir) @ G_fa
    else:
        sv["wrist." + S] = G_fa @ rot_deg(*(wrist if wrist is not None else (0.0, 0.0, 0.0)), n=len(G_fa))


def heads_of(rig, sv):
    n = len(sv["root"])
    return bone_heads(rig, fill_world_deltas(rig, sv, n))


def arm_to(rig, sv, s, target, pole, **kw):
    """Two-bone IK: wrist at the world `target` point (n, 3) metres, elbow towards the world `pole` direction."""
    side = "l" if s > 0 else "r"
    ref = ref_keypoints(rig)
    l1 = np.linalg.norm(ref["elbow_" + side] - ref["shoulder_" + side])
    l2 = np.linalg.norm(ref["wrist_" + side] - ref["elbow_" + side])
    S = heads_of(rig, sv)[:, rig.index("upperarm01." + side.upper())]
    d = target - S
    dist = np.clip(np.linalg.norm(d, axis=-1), abs(l1 - l2) + 1e-3, l1 + l2 - 1e-3)
    nrm = unit(d)
    a = (l1 ** 2 - l2 ** 2 + dist ** 2) / (2 * dist)
    h = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    m = unit(pole - np.sum(pole * nrm, -1, keepdims=True) * nrm)
    E = S + a[:, None] * nrm + h[:, None] * m
    W = S + dist[:, None] * nrm
    arm(rig, sv, s, E - S, W - E, world=True, **kw)


def point(rig, sv, bone, offset, frame="root"):
    """World point: the posed head of `bone` plus offset (n, 3) given in the posed `frame` bone's axes."""
    return heads_of(rig, sv)[:, rig.index(bone)] + apply(sv[frame], offset)


def relaxed_arms(rig, sv, u: Uniform, sides=(1.0, -1.0)):
    for s in sides:
        ua = limb_dir(s, u(-15, 25), u(5, 25))
        arm(rig, sv, s, ua, bend_dir(ua, u(5, 45), vec(s, 1.0, -0.3, 0.0)), wrist=(u(-10, 20), u(-10, 10), 0.0))


def free_arms(rig, sv, u: Uniform, sides=(1.0, -1.0)):
    """Arms anywhere in a broad comfortable range (gesturing)."""
    for s in sides:
        ua = limb_dir(s, u(-20, 110), u(0, 70))
        hint = vec(s, u(0.2, 1.0), u(-0.8, 0.3), u(-0.3, 1.0))
        arm(rig, sv, s, ua, bend_dir(ua, u(5, 130), hint), wrist=(u(-30, 30), u(-20, 20), 0.0))


def stand_legs(rig, sv, u: Uniform, bend=(0, 15)):
    for s in (1.0, -1.0):
        leg(rig, sv, s, u(-8, 12), u(0, 10), u(*bend), rot=u(-10, 15), flat=True)


def pitch_roll(n, pitch, roll=0.0):
    return rot_deg(pitch, roll, 0.0, n=n)


ARM = ("upperarm01.", "upperarm02.", "lowerarm01.", "wrist.")
LEG = ("upperleg01.", "lowerleg01.", "foot.")


def either(sv, S, bones, mask, first, second):
    """Per sample: the bones as `first()` sets them where mask, else as `second()` sets them."""
    first()
    a = {b: sv[b + S].copy() for b in bones}
    second()
    for b in bones:
        sv[b + S] = np.where(mask[:, None, None], a[b], sv[b + S])


def standing(rng, n, rig, u):
    sv = torso(rig, n, pitch_roll(n, u(-6, 8), u(-4, 4)), (u(-5, 12), u(-10, 10), u(-30, 30)),
                (u(-10, 20), u(-10, 10), u(-35, 35)))
    stand_legs(rig, sv, u)
    return sv


# Capsules approximating the default Anny body: (name, from, to, radius m, skipped start share); an end is a bone's
# head, or (bone, offset m in the reference pose's axes, turned with the bone).
CAPSULES = (
    # torso and skull centred on the default mesh (the spine bones run ~2.5 cm behind the torso's middle)
    ("torso", ("spine05", (0, -0.025, 0)), ("neck01", (0, -0.025, -0.06)), 0.10, 0.0),
    ("head", ("head", (0, -0.03, 0.07)), ("head", (0, 0.01, 0.07)), 0.085, 0.0),
    ("uarm.L", "upperarm01.L", "lowerarm01.L", 0.045, 0.35), ("uarm.R", "upperarm01.R", "lowerarm01.R", 0.045, 0.35),
    ("farm.L", "lowerarm01.L", "wrist.L", 0.035, 0.0), ("farm.R", "lowerarm01.R", "wrist.R", 0.035, 0.0),
    ("hand.L", "wrist.L", "finger3-1.L", 0.03, 0.0), ("hand.R", "wrist.R", "finger3-1.R", 0.03, 0.0),
    ("thigh.L", "upperleg01.L", "lowerleg01.L", 0.065, 0.3), ("thigh.R", "upperleg01.R", "lowerleg01.R", 0.065, 0.3),
    ("shin.L", "lowerleg01.L", "foot.L", 0.045, 0.0), ("shin.R", "lowerleg01.R", "foot.R", 0.045, 0.0),
    ("foot.L", "foot.L", "toe3-1.L", 0.035, 0.0), ("foot.R", "foot.R", "toe3-1.R", 0.035, 0.0))
_LIMB_PARTS = ("farm", "hand", "uarm")
CONTACT_PAIRS = tuple(
    [(f"{p}.{s}", o) for p in _LIMB_PARTS for s in "LR" for o in ("torso", "head", "thigh.L", "thigh.R")]
    + [(f"{p}.L", f"{q}.R") for p, q in (("farm", "farm"), ("farm", "hand"), ("hand", "farm"))]   # clasping is fine
    + [("thigh.L", "thigh.R"), ("shin.L", "shin.R"), ("foot.L", "foot.R"), ("shin.L", "thigh.R"), ("shin.R", "thigh.L"),
       ("foot.L", "shin.R"), ("foot.R", "shin.L"), ("shin.L", "torso"), ("shin.R", "torso")])
MAX_PENETRATION_M = 0.04          # deepest overlap a pose may have, unless its family says otherwise
MOCAP_MAX_PENETRATION_M = 0.06    # retargeted mocap frames deeper than this are dropped
# families whose bodies rest on themselves by design (folded arms, hands at the head, shins crossed)
CONTACT_ALLOWANCE_M = {"arms-crossed": 0.09, "hands-together": 0.06, "phone": 0.06, "hands-on-head": 0.06,
                       "sit-cross-legged": 0.08, "lie-side": 0.06, "touch-body": 0.06}


def _segment_distance(p1, q1, p2, q2):
    """Closest distance (n,) between segments p1-q1 and p2-q2, each (n, 3) (Ericson, Real-Time Collision Detection)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = np.sum(d1 * d1, -1), np.sum(d2 * d2, -1)
    b, c, f = np.sum(d1 * d2, -1), np.sum(d1 * r, -1), np.sum(d2 * r, -1)
    denom = np.maximum(a * e - b * b, 1e-12)
    s = np.clip((b * f - c * e) / denom, 0.0, 1.0)
    t = np.clip((b * s + f) / np.maximum(e, 1e-12), 0.0, 1.0)
    s = np.clip((b * t - c) / np.maximum(a, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p1 + d1 * s[:, None] - p2 - d2 * t[:, None], axis=-1)


def self_penetration_m(rig: AnnyRig, D: np.ndarray) -> np.ndarray:
    """Deepest overlap (n,) metres between non-neighbouring body parts (CAPSULES, CONTACT_PAIRS) of poses D
    (n, 104, 3, 3) on the default body; <= 0 where no parts overlap, a few cm for parts resting on each other."""
    G = local_to_world(rig, np.asarray(D, np.float64))
    H = bone_heads(rig, G)

    def end(spec):
        bone, offset = (spec, (0.0, 0.0, 0.0)) if isinstance(spec, str) else spec
        i = rig.index(bone)
        return H[:, i] + apply(G[:, i], np.asarray(offset, float))

    caps = {}
    for name, a, b, radius, skip in CAPSULES:
        pa, pb = end(a), end(b)
        caps[name] = (pa + skip * (pb - pa), pb, radius)
    depth = np.full(len(D), -np.inf)
    for x, y in CONTACT_PAIRS:
        (p1, q1, r1), (p2, q2, r2) = caps[x], caps[y]
        depth = np.maximum(depth, r1 + r2 - _segment_distance(p1, q1, p2, q2))
    return depth
