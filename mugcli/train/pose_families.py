"""Procedural pose families on Anny's rig: sitting, crouching, kneeling, bending, reaching, lying, arm gestures, gait.

Each family draws its parameters uniformly within ranges chosen inside human joint limits (degrees in the code)
and builds the body from the pelvis out: pelvis tilt, spine and neck bends as rotations; legs and arms as bone
directions in the pelvis / chest frame (or as a hand target reached by two-bone IK), turned into rotations by the
same direction solver that retargets mocap (train/bvh.py). Feet can be kept flat on the ground.

Angles: `flex` swings a limb forward from hanging straight down (90 = horizontal forward, 180 = straight up); `abd`
swings it outward; a knee/elbow bends by `knee`/`elbow` degrees. Pelvis pitch > 0 leans the body forward, so a thigh
at local flex f points at f - pitch in the world. Directions are written (fwd, out, up) with out = away from the
midline on the limb's own side.
"""
from __future__ import annotations

import numpy as np

from .bvh import (
    AnnyRig,
    bone_heads,
    fill_world_deltas,
    leg_bend,
    rotvec_to_matrix,
    solve_limb,
    swing_rotation,
    world_to_local,
)

_SIDES = ((1.0, "L", "l"), (-1.0, "R", "r"))


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _v(s, fwd, out, up):
    """(n, 3) direction in Anny axes from body-frame components; s = +1 left side, -1 right side."""
    return _unit(np.stack(np.broadcast_arrays(s * np.asarray(out, float), -np.asarray(fwd, float),
                                              np.asarray(up, float)), -1).astype(float))


def _off(s, fwd, out, up):
    """(n, 3) offset in metres from body-frame components (not normalised)."""
    return np.stack(np.broadcast_arrays(s * np.asarray(out, float), -np.asarray(fwd, float), np.asarray(up, float)),
                    -1).astype(float)


def _limb_dir(s, flex, abd):
    f, a = np.radians(flex), np.radians(abd)
    return _v(s, np.sin(f) * np.cos(a), np.sin(a), -np.cos(f) * np.cos(a))


def _bend(u, angle, hint):
    """Direction at `angle` degrees from u, towards hint (made perpendicular to u)."""
    b = _unit(hint - np.sum(hint * u, -1, keepdims=True) * u)
    a = np.radians(angle)[..., None]
    return np.cos(a) * u + np.sin(a) * b


def _apply(R, v):
    return np.einsum("...ij,...j->...i", R, v)


def _rot(x=0.0, y=0.0, z=0.0, n=1):
    """Rotation from a rotation vector given in degrees per axis (broadcast to n)."""
    rv = np.stack(np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(z, float),
                                      np.zeros(n)), -1)[..., :3]
    return rotvec_to_matrix(np.radians(rv))


class _U:
    """Uniform draws for one batch: u(lo, hi) -> (n,) ; pick(p) -> (n,) bool with probability p."""

    def __init__(self, rng: np.random.Generator, n: int):
        self.rng, self.n = rng, n

    def __call__(self, lo, hi):
        return self.rng.uniform(lo, hi, self.n)

    def pick(self, p=0.5):
        return self.rng.random(self.n) < p


def _torso(rig, n, root, spine=(0.0, 0.0, 0.0), neck=(0.0, 0.0, 0.0), head=(0.0, 0.0, 0.0)):
    """Solved world deltas of pelvis, spine (bend spread over 5 bones), neck and head; spine/neck/head are
    (flex fwd, lateral, twist) degrees."""
    sv = {"root": root}
    spine_rv = np.stack(np.broadcast_arrays(*[np.asarray(a, float) for a in spine], np.zeros(n)), -1)[:, :3]
    for k, name in enumerate(("spine05", "spine04", "spine03", "spine02", "spine01"), 1):
        sv[name] = root @ rotvec_to_matrix(np.radians(spine_rv) * k / 5)
    chest = sv["spine01"]
    sv["neck01"] = chest @ _rot(*neck, n=n)
    sv["head"] = sv["neck01"] @ _rot(*head, n=n)
    for _, S, _ in _SIDES:
        sv["clavicle." + S] = chest
    return sv


def _ref(rig: AnnyRig):
    return rig.keypoints()


def _leg(rig, sv, s, flex, abd, knee, rot=0.0, ankle=0.0, shin=None, flat=False):
    """Thigh at (flex, abd) in the pelvis frame, knee bent by `knee` towards the back (turned inward by `rot`
    degrees of hip rotation), or towards the given local `shin` direction; ankle plantar flexion in degrees,
    or a foot kept flat on the ground."""
    side = "l" if s > 0 else "r"
    S = side.upper()
    ref = _ref(rig)
    G_root = sv["root"]
    t = _limb_dir(s, flex, abd)
    f = np.radians(flex)
    back = _v(s, -np.cos(f), 0.0, -np.sin(f))
    back = _unit(back - np.sum(back * t, -1, keepdims=True) * t)
    back = _apply(rotvec_to_matrix(t * np.radians(-s * np.asarray(rot, float))[..., None]), back)
    d_shin = _bend(t, np.asarray(knee, float), back) if shin is None else shin
    knee_fwd = -_unit(d_shin - np.sum(d_shin * t, -1, keepdims=True) * t) if shin is not None else -back
    G_th, G_sh = solve_limb(G_root, ref["knee_" + side] - ref["hip_" + side],
                            ref["ankle_" + side] - ref["knee_" + side], _apply(G_root, t), _apply(G_root, d_shin),
                            leg_bend(ref, side), _apply(G_root, knee_fwd), 0.3)
    sv["upperleg01." + S], sv["lowerleg01." + S] = G_th, G_sh
    foot = _apply(G_sh, ref["toe_" + side][0] - ref["ankle_" + side][0])
    r = _unit(ref["toe_" + side][0] - ref["ankle_" + side][0])
    horiz = _unit(foot * np.array([1.0, 1.0, 0.0]) + 1e-6 * np.array([0.0, -1.0, 0.0]))
    flat_foot = swing_rotation(foot, horiz * np.hypot(r[0], r[1]) + np.array([0.0, 0.0, r[2]])) @ G_sh
    flat = np.broadcast_to(np.asarray(flat, bool), (len(G_sh),))
    sv["foot." + S] = np.where(flat[:, None, None], flat_foot, G_sh @ _rot(ankle, n=len(G_sh)))


def _arm(rig, sv, s, u, f, world=False, wrist=None, hand_dir=None):
    """Upper arm along u, forearm along f (chest-frame directions, or world ones); wrist: (x, y, z) degrees,
    or hand_dir: a world direction for the hand."""
    side = "l" if s > 0 else "r"
    S = side.upper()
    ref = _ref(rig)
    chest = sv["spine01"]
    if not world:
        u, f = _apply(chest, u), _apply(chest, f)
    G_ua, G_fa = solve_limb(sv["clavicle." + S], ref["elbow_" + side] - ref["shoulder_" + side],
                            ref["wrist_" + side] - ref["elbow_" + side], u, f,
                            _unit(ref["wrist_" + side] - ref["elbow_" + side]), _unit(f), np.sin(np.radians(25)))
    sv["upperarm01." + S], sv["lowerarm01." + S] = G_ua, G_fa
    if hand_dir is not None:
        sv["wrist." + S] = swing_rotation(_apply(G_fa, ref["hand_" + side][0] - ref["wrist_" + side][0]),
                                          hand_dir) @ G_fa
    else:
        sv["wrist." + S] = G_fa @ _rot(*(wrist if wrist is not None else (0.0, 0.0, 0.0)), n=len(G_fa))


def _heads(rig, sv):
    n = len(sv["root"])
    return bone_heads(rig, fill_world_deltas(rig, sv, n))


def _arm_to(rig, sv, s, target, pole, **kw):
    """Two-bone IK: wrist at the world `target` point (n, 3) metres, elbow towards the world `pole` direction."""
    side = "l" if s > 0 else "r"
    ref = _ref(rig)
    l1 = np.linalg.norm(ref["elbow_" + side] - ref["shoulder_" + side])
    l2 = np.linalg.norm(ref["wrist_" + side] - ref["elbow_" + side])
    S = _heads(rig, sv)[:, rig.index("upperarm01." + side.upper())]
    d = target - S
    dist = np.clip(np.linalg.norm(d, axis=-1), abs(l1 - l2) + 1e-3, l1 + l2 - 1e-3)
    nrm = _unit(d)
    a = (l1 ** 2 - l2 ** 2 + dist ** 2) / (2 * dist)
    h = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    m = _unit(pole - np.sum(pole * nrm, -1, keepdims=True) * nrm)
    E = S + a[:, None] * nrm + h[:, None] * m
    W = S + dist[:, None] * nrm
    _arm(rig, sv, s, E - S, W - E, world=True, **kw)


def _point(rig, sv, bone, offset, frame="root"):
    """World point: the posed head of `bone` plus offset (n, 3) given in the posed `frame` bone's axes."""
    return _heads(rig, sv)[:, rig.index(bone)] + _apply(sv[frame], offset)


def _relaxed_arms(rig, sv, u: _U, sides=(1.0, -1.0)):
    for s in sides:
        ua = _limb_dir(s, u(-15, 25), u(5, 25))
        _arm(rig, sv, s, ua, _bend(ua, u(5, 45), _v(s, 1.0, -0.3, 0.0)), wrist=(u(-10, 20), u(-10, 10), 0.0))


def _free_arms(rig, sv, u: _U, sides=(1.0, -1.0)):
    """Arms anywhere in a broad comfortable range (gesturing)."""
    for s in sides:
        ua = _limb_dir(s, u(-20, 110), u(0, 70))
        hint = _v(s, u(0.2, 1.0), u(-0.8, 0.3), u(-0.3, 1.0))
        _arm(rig, sv, s, ua, _bend(ua, u(5, 130), hint), wrist=(u(-30, 30), u(-20, 20), 0.0))


def _stand_legs(rig, sv, u: _U, bend=(0, 15)):
    for s in (1.0, -1.0):
        _leg(rig, sv, s, u(-8, 12), u(0, 10), u(*bend), rot=u(-10, 15), flat=True)


def _pitch(n, pitch, roll=0.0):
    return _rot(pitch, roll, 0.0, n=n)


ARM = ("upperarm01.", "lowerarm01.", "wrist.")
LEG = ("upperleg01.", "lowerleg01.", "foot.")


def _either(sv, S, bones, mask, first, second):
    """Per sample: the bones as `first()` sets them where mask, else as `second()` sets them."""
    first()
    a = {b: sv[b + S].copy() for b in bones}
    second()
    for b in bones:
        sv[b + S] = np.where(mask[:, None, None], a[b], sv[b + S])


# ---- families: (rng, n, rig) -> solved world deltas ----
def _stand(rng, n, rig):
    u = _U(rng, n)
    sv = _torso(rig, n, _pitch(n, u(-5, 8), u(-4, 4)), (u(-5, 15), u(-8, 8), u(-15, 15)),
                (u(-10, 20), u(-10, 10), u(-30, 30)), (u(-15, 15), u(-10, 10), u(-20, 20)))
    _stand_legs(rig, sv, u)
    _free_arms(rig, sv, u)
    return sv


def _sit_chair(rng, n, rig):
    u = _U(rng, n)
    pitch = u(-15, 15)
    sv = _torso(rig, n, _pitch(n, pitch), (u(-5, 30), u(-8, 8), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    for s in (1.0, -1.0):
        world = u(70, 100)
        _leg(rig, sv, s, world + pitch, u(0, 20), world - u(-25, 15), rot=u(-10, 20), flat=u.pick(0.7),
             ankle=u(-10, 30))
    on_thighs = u.pick(0.4)
    for s, S, _ in _SIDES:
        knee = _heads(rig, sv)[:, rig.index("lowerleg01." + S)]
        target = knee + _apply(sv["upperleg01." + S], _v(s, 0, 0, 1) * u(0.08, 0.22)[:, None]) + [0, 0, 0.06]
        _either(sv, S, ARM, on_thighs, lambda s=s, t=target: _arm_to(rig, sv, s, t, _v(s, 0.0, 1.0, -0.5)),
                lambda s=s: _free_arms(rig, sv, u, sides=(s,)))
    return sv


def _sit_floor(rng, n, rig):
    u = _U(rng, n)
    pitch = u(-30, 5)
    sv = _torso(rig, n, _pitch(n, pitch), (u(0, 35), u(-8, 8), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    for s in (1.0, -1.0):
        knees_up = u.pick(0.5)
        world = np.where(knees_up, u(100, 140), u(80, 95))
        _leg(rig, sv, s, world + pitch, u(3, 25), np.where(knees_up, u(95, 145), u(0, 35)), rot=u(-15, 20),
             ankle=u(-10, 40))
    behind = u.pick(0.5)
    for s, S, _ in _SIDES:
        hip = _heads(rig, sv)[:, rig.index("upperleg01." + S)]
        knee = _heads(rig, sv)[:, rig.index("lowerleg01." + S)]
        floor = hip + np.stack([s * u(0.12, 0.25), u(0.15, 0.3), u(-0.1, -0.04)], -1)
        on_knee = knee + np.stack([0 * knee[:, 0], u(-0.1, 0.05), u(-0.05, 0.05)], -1)
        _either(sv, S, ARM, behind,
                lambda s=s, t=floor: _arm_to(rig, sv, s, t, _v(s, -1.0, 0.3, 0.0), wrist=(u(-60, -30), 0, 0)),
                lambda s=s, t=on_knee: _arm_to(rig, sv, s, t, _v(s, 0, 1, -0.3)))
    return sv


def _cross_legged(rng, n, rig):
    u = _U(rng, n)
    pitch = u(-10, 20)
    sv = _torso(rig, n, _pitch(n, pitch), (u(0, 30), u(-6, 6), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    left_front = u.pick(0.5)
    for s in (1.0, -1.0):
        front = left_front if s > 0 else ~left_front
        shin = _v(s, np.where(front, u(0.35, 0.55), u(0.1, 0.3)), -1.0, np.where(front, u(-0.35, -0.2), u(-0.1, 0.1)))
        _leg(rig, sv, s, u(65, 90) + pitch, u(35, 55), 0, shin=shin, ankle=u(0, 30))
    for s, S, _ in _SIDES:
        knee = _heads(rig, sv)[:, rig.index("lowerleg01." + S)]
        _arm_to(rig, sv, s, knee + np.stack([-s * u(0.05, 0.25), u(-0.12, 0.0), u(0.0, 0.08)], -1), _v(s, 0, 1, -0.2))
    return sv


def _crouch(rng, n, rig):
    u = _U(rng, n)
    pitch = u(10, 45)
    sv = _torso(rig, n, _pitch(n, pitch), (u(5, 35), u(-6, 6), u(-10, 10)), (u(-30, 10), 0, u(-20, 20)))
    deep = u(0.4, 1.0)
    for s in (1.0, -1.0):
        _leg(rig, sv, s, 40 + 80 * deep + u(-8, 8) + pitch, u(10, 35), 50 + 95 * deep + u(-5, 5), rot=u(-10, 15),
             flat=True)
    on_knees = u.pick(0.4)
    for s, S, _ in _SIDES:
        knee = _heads(rig, sv)[:, rig.index("lowerleg01." + S)]
        t = knee + np.stack([0 * knee[:, 0], u(-0.12, -0.02), u(0.0, 0.1)], -1)
        _either(sv, S, ARM, on_knees, lambda s=s, t=t: _arm_to(rig, sv, s, t, _v(s, 0, 1, 0)),
                lambda s=s: _free_arms(rig, sv, u, sides=(s,)))
    return sv


def _kneel(rng, n, rig, one: bool):
    u = _U(rng, n)
    pitch = u(-10, 15)
    sv = _torso(rig, n, _pitch(n, pitch), (u(-5, 25), u(-6, 6), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    on_heels = u.pick(0.0 if one else 0.4)
    kneeling_left = u.pick(0.5)
    for s, S, _ in _SIDES:
        world = np.where(on_heels, u(45, 75), u(-10, 20))

        def kneel(s=s, world=world):
            _leg(rig, sv, s, world + pitch, u(3, 15), np.where(on_heels, u(140, 155), world + u(80, 95)),
                 ankle=u(30, 60))

        def plant(s=s):
            w2 = u(70, 100)
            _leg(rig, sv, s, w2 + pitch, u(3, 20), w2 + u(-20, 10), flat=True)

        mask = (kneeling_left if s > 0 else ~kneeling_left) if one else np.ones(n, bool)
        _either(sv, S, LEG, mask, kneel, plant)
    _free_arms(rig, sv, u)
    return sv


def _bend_forward(rng, n, rig):
    u = _U(rng, n)
    pitch = u(30, 95)
    sv = _torso(rig, n, _pitch(n, pitch), (u(0, 40), u(-8, 8), u(-15, 15)), (u(-40, 10), 0, u(-20, 20)))
    for s in (1.0, -1.0):
        _leg(rig, sv, s, pitch + u(-8, 8), u(0, 15), u(0, 30), flat=True)
    on_knees = u.pick(0.3)
    for s, S, _ in _SIDES:
        down = _v(s, u(-0.2, 0.8), u(-0.2, 0.3), -1.0)
        knee = _heads(rig, sv)[:, rig.index("lowerleg01." + S)]
        t = knee + np.stack([0 * knee[:, 0], u(-0.1, 0.0), u(0.0, 0.12)], -1)
        _either(sv, S, ARM, on_knees, lambda s=s, t=t: _arm_to(rig, sv, s, t, _v(s, 0, 1, 0)),
                lambda s=s, d=down: _arm(rig, sv, s, d, _bend(d, u(0, 40), _v(s, 1, -0.3, 0)), world=True))
    return sv


_REACH = {"up": ((140, 180), (-10, 30)), "forward": ((60, 115), (-15, 30)), "side": ((-10, 40), (65, 110))}


def _reach(rng, n, rig, where: str):
    u = _U(rng, n)
    sv = _torso(rig, n, _pitch(n, u(-8, 8), u(-5, 5)), (u(-15, 10), u(-12, 12), u(-20, 20)),
                (u(-30, 10), 0, u(-20, 20)))
    tiptoe = u.pick(0.3 if where == "up" else 0.1)
    for s in (1.0, -1.0):
        _leg(rig, sv, s, u(-8, 10), u(0, 12), u(0, 15), ankle=np.where(tiptoe, u(25, 40), u(-5, 5)))
    flex, abd = _REACH[where]
    reaching_left = u.pick(0.5)
    both = u.pick(0.5)
    for s, S, _ in _SIDES:
        ua = _limb_dir(s, u(*flex), u(*abd))
        mask = both | (reaching_left if s > 0 else ~reaching_left)
        _either(sv, S, ARM, mask,
                lambda s=s, ua=ua: _arm(rig, sv, s, ua, _bend(ua, u(0, 20), _v(s, 0.3, -0.3, 1.0)),
                                        wrist=(u(-20, 20), u(-20, 20), 0)),
                lambda s=s: _relaxed_arms(rig, sv, u, sides=(s,)))
    return sv


def _lie(rng, n, rig, on: str):
    u = _U(rng, n)
    if on == "back":
        root = _rot(-90 + u(-10, 10), u(-10, 10), 0, n=n)
    elif on == "front":
        root = _rot(90 + u(-10, 5), u(-10, 10), 0, n=n)
    else:
        root = _rot(u(-10, 20), np.where(u.pick(0.5), 90, -90) + u(-10, 10), 0, n=n)
    curl = u(0, 35) if on == "side" else u(-10, 10)
    sv = _torso(rig, n, root, (curl, u(-8, 8), u(-15, 15)), (u(-20, 30), u(-20, 20), u(-40, 40)))
    for s in (1.0, -1.0):
        if on == "side":
            _leg(rig, sv, s, u(10, 95), u(0, 15), u(20, 110), ankle=u(0, 30))
        elif on == "back":
            up = u.pick(0.4)
            _leg(rig, sv, s, np.where(up, u(40, 80), u(-5, 10)), u(0, 20), np.where(up, u(60, 110), u(0, 10)),
                 ankle=u(0, 35))
        else:
            _leg(rig, sv, s, u(-10, 5), u(0, 20), np.where(u.pick(0.3), u(30, 100), u(0, 15)), ankle=u(20, 50))
    side_abd = 30 if on == "side" else 80
    for s in (1.0, -1.0):
        kind = rng.integers(3, size=n)               # along the body, overhead, in front
        flex = np.select([kind == 0, kind == 1], [u(-10, 30), u(140, 180)], u(40, 110))
        abd = np.select([kind == 0, kind == 1], [u(5, 25), u(0, 40)], u(0, side_abd))
        ua = _limb_dir(s, flex, abd)
        _arm(rig, sv, s, ua, _bend(ua, u(0, 120), _v(s, 0.5, -0.5, 0.5)))
    return sv


def _standing(rng, n, rig, u):
    sv = _torso(rig, n, _pitch(n, u(-6, 8), u(-4, 4)), (u(-5, 12), u(-6, 6), u(-15, 15)),
                (u(-10, 20), u(-10, 10), u(-35, 35)))
    _stand_legs(rig, sv, u)
    return sv


def _arms_crossed(rng, n, rig):
    u = _U(rng, n)
    sv = _standing(rng, n, rig, u)
    left_top = u.pick(0.5)
    for s in (1.0, -1.0):
        top = left_top if s > 0 else ~left_top
        off = np.stack([-s * u(0.1, 0.16), -np.where(top, u(0.2, 0.25), u(0.15, 0.19)),
                        np.where(top, u(-0.1, -0.05), u(-0.15, -0.1))], -1)
        _arm_to(rig, sv, s, _point(rig, sv, "spine01", off, "spine01"), _v(s, -0.3, 0.5, -1.0))
    return sv


def _hands_on_hips(rng, n, rig):
    u = _U(rng, n)
    sv = _standing(rng, n, rig, u)
    which = rng.integers(3, size=n)                   # 0 both hands, 1 left only, 2 right only
    for s, S, _ in _SIDES:
        hip = _point(rig, sv, "upperleg01." + S, _off(s, u(-0.02, 0.05), u(0.03, 0.07), u(0.06, 0.14)))
        _either(sv, S, ARM, (which == 0) | (which == (1 if s > 0 else 2)),
                lambda s=s, t=hip: _arm_to(rig, sv, s, t, _v(s, -0.6, 1.0, 0.0),
                                           hand_dir=_apply(sv["root"], _v(s, 0.3, -0.3, -1.0))),
                lambda s=s: _relaxed_arms(rig, sv, u, sides=(s,)))
    return sv


def _gesture(rng, n, rig, kind: str):
    """One arm waving, pointing or holding a phone to the ear; the other relaxed."""
    u = _U(rng, n)
    sv = _standing(rng, n, rig, u)
    active_left = u.pick(0.5)
    for s, S, _ in _SIDES:
        def act(s=s):
            if kind == "wave":
                ua = _limb_dir(s, u(0, 60), u(60, 120))
                _arm(rig, sv, s, ua, _bend(ua, u(40, 110), _v(s, 0.3, 0.0, 1.0)), wrist=(0, u(-30, 30), u(-20, 20)))
            elif kind == "point":
                ua = _limb_dir(s, u(50, 120), u(-10, 70))
                _arm(rig, sv, s, ua, _bend(ua, u(0, 15), _v(s, 0, -0.3, 1.0)))
            else:
                ear = _point(rig, sv, "head", _off(s, u(0.02, 0.07), u(0.07, 0.1), u(-0.06, -0.02)), "head")
                _arm_to(rig, sv, s, ear, _v(s, 0.4, 0.5, -1.0), hand_dir=_apply(sv["head"], _v(s, 0.2, -0.2, 1.0)))

        _either(sv, S, ARM, active_left if s > 0 else ~active_left, act,
                lambda s=s: _relaxed_arms(rig, sv, u, sides=(s,)))
    return sv


def _gait(rng, n, rig, run: bool):
    u = _U(rng, n)
    lean = u(5, 18) if run else u(-3, 6)
    phase = u(0, 2 * np.pi)
    sv = _torso(rig, n, _pitch(n, lean), (u(0, 10), u(-4, 4), 10 * np.sin(phase)), (u(-15, 10), 0, u(-15, 15)))
    amp, knee_amp = (u(30, 50), u(60, 110)) if run else (u(15, 30), u(30, 60))
    for s, ph in ((1.0, phase), (-1.0, phase + np.pi)):
        flex = amp * np.sin(ph) + (10 if run else 0)
        knee = 5 + knee_amp * np.clip(np.cos(ph - 0.5), 0, None) ** 1.5 + (20 if run else 0) * u.pick(0.5)
        _leg(rig, sv, s, flex + lean, u(0, 8), knee, rot=u(-5, 10), ankle=u(-15, 25))
        ua = _limb_dir(s, -(u(20, 50) if run else u(8, 25)) * np.sin(ph), u(5, 15))
        _arm(rig, sv, s, ua, _bend(ua, u(70, 100) if run else u(5, 35), _v(s, 1.0, -0.3, 0.2)))
    return sv


def _all_fours(rng, n, rig):
    u = _U(rng, n)
    pitch = u(75, 100)
    sv = _torso(rig, n, _pitch(n, pitch), (u(-15, 15), u(-6, 6), u(-10, 10)), (u(-45, -10), 0, u(-20, 20)),
                (u(-30, 0), 0, u(-20, 20)))
    for s in (1.0, -1.0):
        world = u(-15, 15)
        _leg(rig, sv, s, world + pitch, u(3, 15), world + u(80, 100), ankle=u(20, 60))
    for s in (1.0, -1.0):
        down = _v(s, u(-0.2, 0.3), u(-0.1, 0.3), -1.0)
        _arm(rig, sv, s, down, _bend(down, u(0, 20), _v(s, 1, 0, 0)), world=True,
             hand_dir=_v(s, 1.0, 0.0, u(-0.4, 0.0)))
    return sv


def _hands_head(rng, n, rig):
    u = _U(rng, n)
    sv = _standing(rng, n, rig, u)
    for s in (1.0, -1.0):
        target = _point(rig, sv, "head", _off(s, u(-0.12, 0.02), u(0.02, 0.08), u(0.04, 0.12)), "head")
        _arm_to(rig, sv, s, target, _v(s, u(-0.3, 0.5), 1.0, 0.3))
    return sv


FAMILIES = {
    "stand": _stand,
    "sit-chair": _sit_chair,
    "sit-floor": _sit_floor,
    "sit-cross-legged": _cross_legged,
    "crouch": _crouch,
    "kneel-one": lambda rng, n, rig: _kneel(rng, n, rig, one=True),
    "kneel-two": lambda rng, n, rig: _kneel(rng, n, rig, one=False),
    "bend-forward": _bend_forward,
    "reach-up": lambda rng, n, rig: _reach(rng, n, rig, "up"),
    "reach-forward": lambda rng, n, rig: _reach(rng, n, rig, "forward"),
    "reach-side": lambda rng, n, rig: _reach(rng, n, rig, "side"),
    "lie-back": lambda rng, n, rig: _lie(rng, n, rig, "back"),
    "lie-side": lambda rng, n, rig: _lie(rng, n, rig, "side"),
    "lie-front": lambda rng, n, rig: _lie(rng, n, rig, "front"),
    "arms-crossed": _arms_crossed,
    "hands-on-hips": _hands_on_hips,
    "hands-on-head": _hands_head,
    "wave": lambda rng, n, rig: _gesture(rng, n, rig, "wave"),
    "point": lambda rng, n, rig: _gesture(rng, n, rig, "point"),
    "phone": lambda rng, n, rig: _gesture(rng, n, rig, "phone"),
    "walk": lambda rng, n, rig: _gait(rng, n, rig, run=False),
    "run": lambda rng, n, rig: _gait(rng, n, rig, run=True),
    "all-fours": _all_fours,
}


def sample_family(name: str, rng: np.random.Generator, n: int, rig: AnnyRig) -> np.ndarray:
    """n poses of one family as local-ref rotations (n, 104, 3, 3) float64 (root without heading)."""
    from .poses import remove_heading
    sv = FAMILIES[name](rng, n, rig)
    return remove_heading(world_to_local(rig, fill_world_deltas(rig, sv, n)))
