"""Procedural pose families on Anny's rig: sitting, crouching, kneeling, bending, reaching, lying, arm gestures, gait,
sports (lunges, kicks, tackles, sprints).

Each family draws its parameters uniformly within ranges chosen inside human joint limits and builds the body with
train/pose_build.py (angles in degrees, conventions there). FAMILIES maps a family name to its generator:
(rng, n, rig) -> solved world deltas; train/poses.py sample_family turns them into local-ref rotations for the bank.
"""
from __future__ import annotations

import numpy as np

from . import pose_build as pb
from .pose_sports import gait, kick, lunge, tackle


# ---- families: (rng, n, rig) -> solved world deltas ----
def _stand(rng, n, rig):
    u = pb.Uniform(rng, n)
    sv = pb.torso(rig, n, pb.pitch_roll(n, u(-5, 8), u(-4, 4)), (u(-5, 15), u(-8, 8), u(-15, 15)),
                (u(-10, 20), u(-10, 10), u(-30, 30)), (u(-15, 15), u(-10, 10), u(-20, 20)))
    pb.stand_legs(rig, sv, u)
    pb.free_arms(rig, sv, u)
    return sv


def _sit_chair(rng, n, rig):
    u = pb.Uniform(rng, n)
    pitch = u(-15, 15)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(-5, 30), u(-8, 8), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    for s in (1.0, -1.0):
        world = u(70, 100)
        pb.leg(rig, sv, s, world + pitch, u(0, 20), world - u(-25, 15), rot=u(-10, 20), flat=u.pick(0.7),
             ankle=u(-10, 30))
    on_thighs = u.pick(0.4)
    for s, S, _ in pb.SIDES:
        knee = pb.heads_of(rig, sv)[:, rig.index("lowerleg01." + S)]
        target = knee + pb.apply(sv["upperleg01." + S], pb.vec(s, 0, 0, 1) * u(0.08, 0.22)[:, None]) + [0, 0, 0.1]
        pb.either(sv, S, pb.ARM, on_thighs, lambda s=s, t=target: pb.arm_to(rig, sv, s, t, pb.vec(s, 0.0, 1.0, -0.5)),
                lambda s=s: pb.free_arms(rig, sv, u, sides=(s,)))
    return sv


def _sit_floor(rng, n, rig):
    u = pb.Uniform(rng, n)
    pitch = u(-40, 5)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(0, 35), u(-8, 8), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    for s in (1.0, -1.0):
        knees_up = u.pick(0.5)
        world = np.where(knees_up, u(100, 140), u(80, 95))
        pb.leg(rig, sv, s, world + pitch, u(3, 25), np.where(knees_up, u(95, 145), u(0, 35)), rot=u(-15, 20),
             ankle=u(-10, 40))
    behind = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        hip = pb.heads_of(rig, sv)[:, rig.index("upperleg01." + S)]
        knee = pb.heads_of(rig, sv)[:, rig.index("lowerleg01." + S)]
        floor = hip + np.stack([s * u(0.12, 0.25), u(0.15, 0.3), u(-0.1, -0.04)], -1)
        on_knee = knee + np.stack([0 * knee[:, 0], -u(0.06, 0.1), u(0.04, 0.08)], -1)
        pb.either(sv, S, pb.ARM, behind,
                lambda s=s, t=floor: pb.arm_to(rig, sv, s, t, pb.vec(s, -1.0, 0.3, 0.0), wrist=(u(-60, -30), 0, 0)),
                lambda s=s, t=on_knee: pb.arm_to(rig, sv, s, t, pb.vec(s, 0, 1, -0.3)))
    return sv


def _cross_legged(rng, n, rig):
    u = pb.Uniform(rng, n)
    pitch = u(-10, 20)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(0, 30), u(-6, 6), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    left_front = u.pick(0.5)
    for s in (1.0, -1.0):
        front = left_front if s > 0 else ~left_front
        shin = pb.vec(s, np.where(front, u(0.35, 0.55), u(0.1, 0.3)), -1.0,
                      np.where(front, u(-0.35, -0.2), u(-0.1, 0.1)))
        pb.leg(rig, sv, s, u(65, 90) + pitch, u(35, 55), 0, shin=shin, ankle=u(0, 30))
    for s, S, _ in pb.SIDES:
        knee = pb.heads_of(rig, sv)[:, rig.index("lowerleg01." + S)]
        lap = knee + np.stack([-s * u(0.05, 0.25), u(-0.12, 0.0), u(0.08, 0.12)], -1)
        pb.arm_to(rig, sv, s, lap, pb.vec(s, 0, 1, -0.2))
    return sv


def _crouch(rng, n, rig):
    u = pb.Uniform(rng, n)
    pitch = u(10, 45)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(5, 35), u(-6, 6), u(-10, 10)), (u(-30, 10), 0, u(-20, 20)))
    deep = u(0.4, 1.0)
    for s in (1.0, -1.0):
        pb.leg(rig, sv, s, 40 + 80 * deep + u(-8, 8) + pitch, u(10, 35), 50 + 95 * deep + u(-5, 5), rot=u(-10, 15),
             flat=True)
    on_knees = u.pick(0.4)
    for s, S, _ in pb.SIDES:
        knee = pb.heads_of(rig, sv)[:, rig.index("lowerleg01." + S)]
        t = knee + np.stack([0 * knee[:, 0], -u(0.08, 0.12), u(0.03, 0.08)], -1)
        pb.either(sv, S, pb.ARM, on_knees, lambda s=s, t=t: pb.arm_to(rig, sv, s, t, pb.vec(s, 0, 1, 0)),
                lambda s=s: pb.free_arms(rig, sv, u, sides=(s,)))
    return sv


def _kneel(rng, n, rig, one: bool):
    u = pb.Uniform(rng, n)
    pitch = u(-10, 15)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(-5, 25), u(-6, 6), u(-15, 15)), (u(-10, 25), 0, u(-30, 30)))
    on_heels = u.pick(0.0 if one else 0.4)
    kneeling_left = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        world = np.where(on_heels, u(45, 75), u(-10, 20))

        def kneel(s=s, world=world):
            pb.leg(rig, sv, s, world + pitch, u(3, 15), np.where(on_heels, u(140, 155), world + u(80, 95)),
                 ankle=u(30, 60))

        def plant(s=s):
            w2 = u(70, 100)
            pb.leg(rig, sv, s, w2 + pitch, u(3, 20), w2 + u(-20, 10), flat=True)

        mask = (kneeling_left if s > 0 else ~kneeling_left) if one else np.ones(n, bool)
        pb.either(sv, S, pb.LEG, mask, kneel, plant)
    pb.free_arms(rig, sv, u)
    return sv


def _bend_forward(rng, n, rig):
    u = pb.Uniform(rng, n)
    pitch = u(30, 95)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(0, 40), u(-8, 8), u(-15, 15)), (u(-40, 10), 0, u(-20, 20)))
    for s in (1.0, -1.0):
        pb.leg(rig, sv, s, pitch + u(-8, 8), u(0, 15), u(0, 30), flat=True)
    on_knees = u.pick(0.3)
    for s, S, _ in pb.SIDES:
        down = pb.vec(s, u(-0.2, 0.8), u(-0.2, 0.3), -1.0)
        knee = pb.heads_of(rig, sv)[:, rig.index("lowerleg01." + S)]
        t = knee + np.stack([0 * knee[:, 0], -u(0.08, 0.12), u(0.0, 0.1)], -1)
        pb.either(sv, S, pb.ARM, on_knees, lambda s=s, t=t: pb.arm_to(rig, sv, s, t, pb.vec(s, 0, 1, 0)),
                lambda s=s, d=down: pb.arm(rig, sv, s, d, pb.bend_dir(d, u(0, 40), pb.vec(s, 1, -0.3, 0)), world=True))
    return sv


_REACH = {"up": ((140, 180), (-10, 30), 20), "forward": ((35, 115), (-15, 30), 60), "side": ((-10, 40), (65, 110), 25)}


def _reach(rng, n, rig, where: str):
    u = pb.Uniform(rng, n)
    sv = pb.torso(rig, n, pb.pitch_roll(n, u(-8, 8), u(-5, 5)), (u(-15, 10), u(-12, 12), u(-20, 20)),
                (u(-30, 10), 0, u(-20, 20)))
    tiptoe = u.pick(0.3 if where == "up" else 0.1)
    for s in (1.0, -1.0):
        pb.leg(rig, sv, s, u(-8, 10), u(0, 12), u(0, 15), ankle=np.where(tiptoe, u(25, 40), u(-5, 5)))
    flex, abd, elbow = _REACH[where]
    reaching_left = u.pick(0.5)
    both = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        ua = pb.limb_dir(s, u(*flex), u(*abd))
        mask = both | (reaching_left if s > 0 else ~reaching_left)
        pb.either(sv, S, pb.ARM, mask,
                lambda s=s, ua=ua: pb.arm(rig, sv, s, ua, pb.bend_dir(ua, u(0, elbow), pb.vec(s, 0.3, -0.3, 1.0)),
                                        wrist=(u(-20, 20), u(-20, 20), 0)),
                lambda s=s: pb.relaxed_arms(rig, sv, u, sides=(s,)))
    return sv


def _lie(rng, n, rig, on: str):
    """Lying on the back, front or a side. Limbs never push into the floor: flexing goes towards the sky on the
    back and away from the floor on the front; on a side, only the upper limbs lift outwards."""
    u = pb.Uniform(rng, n)
    left_down = u.pick(0.5)
    if on == "back":
        root = pb.rot_deg(-90 + u(-10, 10), u(-10, 10), 0, n=n)
    elif on == "front":
        root = pb.rot_deg(90 + u(-10, 5), u(-10, 10), 0, n=n)
    else:                                                   # +90 about Y puts the left side down
        root = pb.rot_deg(u(-10, 20), np.where(left_down, 90, -90) + u(-10, 10), 0, n=n)
    sphinx = u.pick(0.35) if on == "front" else np.zeros(n, bool)   # prone, propped on the forearms
    curl = u(0, 35) if on == "side" else np.where(sphinx, u(-35, -15), u(-10, 10))
    sv = pb.torso(rig, n, root, (curl, u(-8, 8), u(-15, 15)),
                  (np.where(sphinx, u(-40, -10), u(-20, 30)), u(-20, 20), u(-40, 40)))
    for s, S, _ in pb.SIDES:
        lower = left_down if s > 0 else ~left_down          # the side on the floor (lying on a side)
        if on == "side":
            pb.leg(rig, sv, s, u(10, 95), np.where(lower, u(0, 5), u(0, 25)), u(20, 110), ankle=u(0, 30))
        elif on == "back":
            kind = rng.integers(3, size=n)          # flat, knee up, raised straight
            pb.leg(rig, sv, s, np.select([kind == 0, kind == 1], [u(0, 10), u(40, 80)], u(30, 95)), u(0, 20),
                   np.select([kind == 0, kind == 1], [u(0, 10), u(60, 110)], u(0, 20)), ankle=u(0, 35))
        else:
            pb.leg(rig, sv, s, u(-10, 3), u(0, 20), np.where(u.pick(0.3), u(30, 100), u(0, 15)), ankle=u(20, 50))
        # arms: along the body, overhead, or in front (up to the sky on the back, forward on a side)
        kind = rng.integers(2 if on == "front" else 3, size=n)
        if on == "front":
            flex = np.where(kind == 0, u(-25, 3), u(170, 195))
        else:
            flex = np.select([kind == 0, kind == 1], [u(0, 30), u(140, 180)], u(40, 110))
        abd = np.select([kind == 0, kind == 1], [u(5, 25), u(0, 40)], u(0, 80))
        if on == "side":
            abd = np.where(lower, u(0, 5), np.minimum(abd, 40))
        ua = pb.limb_dir(s, flex, abd)
        elbows = pb.vec(s, 1.0, u(0.1, 0.3), u(0.2, 0.5))           # sphinx: upper arm to the floor,
        forearm = pb.vec(s, u(0.0, 0.2), u(-0.3, 0.0), 1.0)         # forearm along it towards the head
        hint = pb.vec(s, np.where(on == "front", -0.5, 0.5), -0.5, 0.5)
        pb.either(sv, S, pb.ARM, sphinx, lambda s=s, a=elbows, f=forearm: pb.arm(rig, sv, s, a, f),
                  lambda s=s, a=ua, h=hint: pb.arm(rig, sv, s, a, pb.bend_dir(a, u(0, 120), h)))
    return sv


def _arms_crossed(rng, n, rig):
    """Arms folded: forearms stacked in front of the chest, each hand wrapped around the other upper arm."""
    u = pb.Uniform(rng, n)
    sv = pb.standing(rng, n, rig, u)
    left_top = u.pick(0.5)
    for s in (1.0, -1.0):
        top = left_top if s > 0 else ~left_top
        off = np.stack([-s * u(0.02, 0.09), -np.where(top, u(0.24, 0.29), u(0.18, 0.21)),
                        np.where(top, u(-0.05, -0.01), u(-0.14, -0.1))], -1)
        wrap = pb.apply(sv["spine01"], pb.vec(s, u(-0.8, -0.3), -1.0, u(-0.3, 0.2)))
        pb.arm_to(rig, sv, s, pb.point(rig, sv, "spine01", off, "spine01"), pb.vec(s, -0.3, 0.5, -1.0), hand_dir=wrap)
    return sv


def _hands_together(rng, n, rig):
    """Hands clasped or touching in front of the body, from belly to face height."""
    u = pb.Uniform(rng, n)
    sv = pb.standing(rng, n, rig, u)
    centre = np.stack([u(-0.05, 0.05), -u(0.15, 0.35), u(-0.4, 0.15)], -1)
    for s in (1.0, -1.0):
        t = pb.point(rig, sv, "spine01", centre + pb.offset_m(s, 0.0, u(0.02, 0.05), u(-0.02, 0.02)), "spine01")
        pb.arm_to(rig, sv, s, t, pb.vec(s, u(-0.5, 0.2), 1.0, -1.0),
                hand_dir=pb.apply(sv["spine01"], pb.vec(s, u(0.2, 1.0), -1.0, u(-0.5, 0.8))))
    return sv


def _recline(rng, n, rig):
    """Half lying on the floor, propped on the elbows or on straight arms; legs extended, bent or raised. The lean
    back is what lets the elbows (upper arm ~0.25 m) or the hands (arm ~0.5 m) reach the floor."""
    u = pb.Uniform(rng, n)
    on_elbows = u.pick(0.5)
    pitch = -np.where(on_elbows, u(62, 80), u(30, 60))
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch, u(-10, 10)),
                  (np.where(on_elbows, u(0, 15), u(0, 30)), u(-8, 8), u(-15, 15)),
                (u(0, 40), 0, u(-30, 30)))
    for s in (1.0, -1.0):
        kind = rng.integers(3, size=n)              # extended, knee up, raised straight
        world = np.select([kind == 0, kind == 1], [u(80, 95), u(110, 150)], u(100, 150))
        knee = np.select([kind == 0, kind == 1], [u(0, 20), world - u(0, 40)], u(0, 25))   # shin not below level
        pb.leg(rig, sv, s, world + pitch, u(0, 20), knee, rot=u(-10, 20), ankle=u(-10, 40))
    for s, S, _ in pb.SIDES:
        upper = pb.vec(s, -u(0.1, 0.6), u(0.0, 0.4), -1.0)
        fore = pb.vec(s, u(0.5, 1.0), u(-0.2, 0.4), u(-0.15, 0.05))
        back = pb.vec(s, -u(0.4, 0.9), u(0.1, 0.4), -1.0)
        pb.either(sv, S, pb.ARM, on_elbows,
                lambda s=s, a=upper, b=fore: pb.arm(rig, sv, s, a, b, world=True),
                lambda s=s, a=back: pb.arm(rig, sv, s, a, pb.bend_dir(a, u(0, 15), pb.vec(s, 1.0, 0.0, 0.0)),
                                           world=True,
                                         hand_dir=pb.vec(s, -1.0, u(0.0, 0.8), -0.2)))
    return sv


def _hands_on_hips(rng, n, rig):
    u = pb.Uniform(rng, n)
    sv = pb.standing(rng, n, rig, u)
    which = rng.integers(3, size=n)                   # 0 both hands, 1 left only, 2 right only
    for s, S, _ in pb.SIDES:
        hip = pb.point(rig, sv, "upperleg01." + S, pb.offset_m(s, u(-0.02, 0.05), u(0.03, 0.07), u(0.06, 0.14)))
        pb.either(sv, S, pb.ARM, (which == 0) | (which == (1 if s > 0 else 2)),
                lambda s=s, t=hip: pb.arm_to(rig, sv, s, t, pb.vec(s, -0.6, 1.0, 0.0),
                                           hand_dir=pb.apply(sv["root"], pb.vec(s, 0.3, -0.3, -1.0))),
                lambda s=s: pb.relaxed_arms(rig, sv, u, sides=(s,)))
    return sv


def _gesture(rng, n, rig, kind: str):
    """One arm waving, pointing or holding a phone to the ear; the other relaxed."""
    u = pb.Uniform(rng, n)
    sv = pb.standing(rng, n, rig, u)
    active_left = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        def act(s=s):
            if kind == "wave":
                ua = pb.limb_dir(s, u(0, 60), u(60, 120))
                pb.arm(rig, sv, s, ua, pb.bend_dir(ua, u(40, 110), pb.vec(s, 0.3, 0.0, 1.0)),
                       wrist=(0, u(-30, 30), u(-20, 20)))
            elif kind == "point":
                ua = pb.limb_dir(s, u(50, 120), u(-10, 70))
                pb.arm(rig, sv, s, ua, pb.bend_dir(ua, u(0, 15), pb.vec(s, 0, -0.3, 1.0)))
            else:
                ear = pb.point(rig, sv, "head", pb.offset_m(s, u(0.03, 0.08), u(0.1, 0.13), u(-0.1, -0.05)), "head")
                pb.arm_to(rig, sv, s, ear, pb.vec(s, 0.4, 0.5, -1.0),
                          hand_dir=pb.apply(sv["head"], pb.vec(s, 0.2, -0.2, 1.0)))

        pb.either(sv, S, pb.ARM, active_left if s > 0 else ~active_left, act,
                lambda s=s: pb.relaxed_arms(rig, sv, u, sides=(s,)))
    return sv


def _touch_body(rng, n, rig):
    """Self-touch: each hand on the chest, belly, chin, the other shoulder or the hip, or gesturing freely."""
    u = pb.Uniform(rng, n)
    sv = pb.torso(rig, n, pb.pitch_roll(n, u(-12, 10), u(-5, 5)), (u(-10, 15), u(-10, 10), u(-30, 30)),
                  (u(-15, 20), u(-10, 10), u(-35, 35)))
    pb.stand_legs(rig, sv, u)
    for s, S, _ in pb.SIDES:
        other = "upperarm01." + ("R" if s > 0 else "L")
        spots = [pb.point(rig, sv, "spine01", pb.offset_m(s, u(0.17, 0.21), u(-0.06, 0.1), u(0.0, 0.1)), "spine01"),
                 pb.point(rig, sv, "spine03", pb.offset_m(s, u(0.16, 0.2), u(-0.06, 0.1), u(-0.05, 0.08)),
                          "spine03"),
                 pb.point(rig, sv, "head", pb.offset_m(s, u(0.11, 0.15), u(-0.02, 0.05), u(-0.06, 0.0)), "head"),
                 pb.point(rig, sv, other, pb.offset_m(s, u(0.04, 0.08), u(0.0, 0.03), u(0.03, 0.07)), "spine01"),
                 pb.point(rig, sv, "upperleg01." + S, pb.offset_m(s, u(0.0, 0.06), u(0.05, 0.09), u(-0.04, 0.06)))]
        which = rng.integers(len(spots) + 1, size=n)          # the last choice: free gesturing
        target = np.stack(spots)[np.minimum(which, len(spots) - 1), np.arange(n)]
        # elbow forward and out for the front of the body, back and out for the hip
        pole = np.where((which == 4)[:, None], pb.vec(s, -0.4, 0.8, -0.5), pb.vec(s, u(0.3, 0.8), u(0.4, 0.8), -1.0))
        inward = pb.apply(sv["spine01"], pb.vec(s, u(0.0, 0.3), -1.0, u(-0.3, 0.6)))
        pb.either(sv, S, pb.ARM, which < len(spots),
                  lambda s=s, t=target, h=inward, p=pole: pb.arm_to(rig, sv, s, t, p, hand_dir=h),
                  lambda s=s: pb.free_arms(rig, sv, u, sides=(s,)))
    return sv


def _sit_table(rng, n, rig):
    """Sitting at a table or desk: the legs as on a chair, the forearms forward on the table top (writing, eating,
    typing), now and then one hand at the face."""
    u = pb.Uniform(rng, n)
    pitch = u(-10, 25)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(0, 30), u(-8, 8), u(-15, 15)), (u(-10, 35), 0, u(-30, 30)))
    for s in (1.0, -1.0):
        world = u(70, 100)
        pb.leg(rig, sv, s, world + pitch, u(0, 25), world - u(-25, 20), rot=u(-10, 20), flat=u.pick(0.7),
               ankle=u(-10, 30))
    chin = u.pick(0.2)
    chin_left = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        ua = pb.limb_dir(s, u(5, 50), u(5, 35))
        target = pb.point(rig, sv, "head", pb.offset_m(s, u(0.06, 0.1), -u(0.0, 0.05), -u(0.08, 0.12)), "head")
        pb.either(sv, S, pb.ARM, chin & (chin_left if s > 0 else ~chin_left),
                  lambda s=s, t=target: pb.arm_to(rig, sv, s, t, pb.vec(s, 0.3, 1.0, -1.0)),
                  lambda s=s, ua=ua: pb.arm(rig, sv, s, ua, pb.bend_dir(ua, u(60, 110), pb.vec(s, 1.0, -0.6, 0.1)),
                                            wrist=(u(-30, 10), u(-15, 15), 0)))
    return sv


def _all_fours(rng, n, rig):
    u = pb.Uniform(rng, n)
    pitch = u(75, 100)
    sv = pb.torso(rig, n, pb.pitch_roll(n, pitch), (u(-15, 15), u(-6, 6), u(-10, 10)), (u(-45, -10), 0, u(-20, 20)),
                (u(-30, 0), 0, u(-20, 20)))
    for s in (1.0, -1.0):
        world = u(-15, 15)
        pb.leg(rig, sv, s, world + pitch, u(3, 15), world + u(80, 100), ankle=u(20, 60))
    for s in (1.0, -1.0):
        down = pb.vec(s, u(-0.2, 0.3), u(-0.1, 0.3), -1.0)
        pb.arm(rig, sv, s, down, pb.bend_dir(down, u(0, 20), pb.vec(s, 1, 0, 0)), world=True,
             hand_dir=pb.vec(s, 1.0, 0.0, u(-0.4, 0.0)))
    return sv


def _hands_head(rng, n, rig):
    u = pb.Uniform(rng, n)
    sv = pb.standing(rng, n, rig, u)
    for s in (1.0, -1.0):
        target = pb.point(rig, sv, "head", pb.offset_m(s, -u(0.09, 0.15), u(0.03, 0.08), u(0.06, 0.15)), "head")
        pb.arm_to(rig, sv, s, target, pb.vec(s, u(-0.3, 0.5), 1.0, 0.3))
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
    "recline": _recline,
    "arms-crossed": _arms_crossed,
    "hands-together": _hands_together,
    "touch-body": _touch_body,
    "hands-on-hips": _hands_on_hips,
    "hands-on-head": _hands_head,
    "wave": lambda rng, n, rig: _gesture(rng, n, rig, "wave"),
    "point": lambda rng, n, rig: _gesture(rng, n, rig, "point"),
    "phone": lambda rng, n, rig: _gesture(rng, n, rig, "phone"),
    "walk": lambda rng, n, rig: gait(rng, n, rig, "walk"),
    "run": lambda rng, n, rig: gait(rng, n, rig, "run"),
    "sprint": lambda rng, n, rig: gait(rng, n, rig, "sprint"),
    "tackle": tackle,
    "sit-table": _sit_table,
    "lunge": lunge,
    "kick": kick,
    "all-fours": _all_fours,
}
