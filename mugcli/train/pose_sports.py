"""Procedural sports and gait pose families on Anny's rig: walking, running and sprinting strides, lunges, kicks,
tackles. Conventions as in train/pose_families.py (which lists every family in FAMILIES) and train/pose_build.py.
"""
from __future__ import annotations

import numpy as np

from . import pose_build as pb

_GAIT = {"walk": ((-3, 6), (15, 30), (30, 60)), "run": ((5, 18), (30, 50), (60, 110)),
         "sprint": ((12, 35), (45, 70), (90, 135))}  # lean, hip amplitude, knee amplitude (degrees)


def gait(rng, n, rig, kind: str):
    """Walking, running and sprinting strides; a sprint leans further and lifts the knee higher."""
    u = pb.Uniform(rng, n)
    run = kind != "walk"
    lean_range, amp_range, knee_range = _GAIT[kind]
    lean = u(*lean_range)
    phase = u(0, 2 * np.pi)
    sv = pb.torso(rig, n, pb.pitch_roll(n, lean), (u(0, 10), u(-4, 4), 10 * np.sin(phase)), (u(-15, 10), 0, u(-15, 15)))
    amp, knee_amp = u(*amp_range), u(*knee_range)
    for s, ph in ((1.0, phase), (-1.0, phase + np.pi)):
        flex = amp * np.sin(ph) + (10 if run else 0)
        knee = 5 + knee_amp * np.clip(np.cos(ph - 0.5), 0, None) ** 1.5 + (20 if run else 0) * u.pick(0.5)
        pb.leg(rig, sv, s, flex + lean, u(0, 8), knee, rot=u(-5, 10), ankle=u(-15, 25))
        ua = pb.limb_dir(s, -(u(20, 50) if run else u(8, 25)) * np.sin(ph), u(5, 15))
        pb.arm(rig, sv, s, ua, pb.bend_dir(ua, u(70, 100) if run else u(5, 35), pb.vec(s, 1.0, -0.3, 0.2)))
    return sv


def lunge(rng, n, rig):
    """One foot far forward with the knee bent, the other leg stretched back (lunges, stretching, sports)."""
    u = pb.Uniform(rng, n)
    lean = u(-10, 30)
    sv = pb.torso(rig, n, pb.pitch_roll(n, lean), (u(-10, 20), u(-8, 8), u(-25, 25)), (u(-20, 10), 0, u(-20, 20)))
    left_front = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        front = u(60, 100)
        pb.either(sv, S, pb.LEG, left_front if s > 0 else ~left_front,
                lambda s=s, f=front: pb.leg(rig, sv, s, f + lean, u(0, 15), f - u(-10, 20), flat=True),
                lambda s=s: pb.leg(rig, sv, s, -u(20, 45) + lean, u(0, 15), u(0, 90), ankle=u(-30, 10)))
    pb.free_arms(rig, sv, u)
    return sv


def kick(rng, n, rig):
    """Standing on one leg, the other kicking forward or sideways, or pulled up (kicks, dance, balance)."""
    u = pb.Uniform(rng, n)
    lean = u(-20, 15)
    sv = pb.torso(rig, n, pb.pitch_roll(n, lean, u(-15, 15)), (u(-10, 20), u(-10, 10), u(-20, 20)), (u(-20, 10), 0, 0))
    left_up = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        pb.either(sv, S, pb.LEG, left_up if s > 0 else ~left_up,
                lambda s=s: pb.leg(rig, sv, s, u(30, 110), u(0, 60), u(0, 120), rot=u(-20, 30), ankle=u(-10, 40)),
                lambda s=s: pb.leg(rig, sv, s, lean + u(-5, 10), u(0, 10), u(0, 25), flat=True))
    for s in (1.0, -1.0):
        ua = pb.limb_dir(s, u(-30, 90), u(20, 90))
        pb.arm(rig, sv, s, ua, pb.bend_dir(ua, u(0, 100), pb.vec(s, 1.0, -0.3, 0.5)))
    return sv


def tackle(rng, n, rig):
    """Driving low and forward (tackles, scrums, pushing, sprint starts): the trunk far forward, one leg planted in
    front, the other pushing off behind, arms reaching forward or wrapping; the head up, looking ahead."""
    u = pb.Uniform(rng, n)
    lean = u(30, 75)
    sv = pb.torso(rig, n, pb.pitch_roll(n, lean, u(-10, 10)), (u(0, 25), u(-10, 10), u(-25, 25)),
                  (u(-45, -5), 0, u(-20, 20)))
    left_front = u.pick(0.5)
    for s, S, _ in pb.SIDES:
        front = u(30, 85)
        pb.either(sv, S, pb.LEG, left_front if s > 0 else ~left_front,
                  lambda s=s, f=front: pb.leg(rig, sv, s, f + lean, u(0, 20), f + u(-10, 40), rot=u(-10, 20),
                                              flat=u.pick(0.6)),
                  lambda s=s: pb.leg(rig, sv, s, -u(5, 45) + lean, u(0, 15), u(5, 70), ankle=u(-35, 5)))
    wrap = u.pick(0.5)
    for s in (1.0, -1.0):
        ua = pb.limb_dir(s, np.where(wrap, u(60, 110), u(20, 130)), np.where(wrap, u(10, 40), u(0, 60)))
        pb.arm(rig, sv, s, ua, pb.bend_dir(ua, np.where(wrap, u(50, 110), u(0, 80)), pb.vec(s, 1.0, -0.7, 0.0)))
    return sv
