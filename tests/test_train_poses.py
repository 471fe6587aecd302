"""Pose source for training: BVH reader, retargeting onto Anny, mirroring, pose bank sampling."""
import os
from pathlib import Path

import numpy as np
import pytest

from mugcli.errors import MugError
from mugcli.train.bvh import bvh_forward_kinematics, parse_bvh

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
if (ROOT.parent / "cache" / "anny").is_dir():
    os.environ.setdefault("ANNY_CACHE_DIR", str(ROOT.parent / "cache" / "anny"))

TINY_BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT knee
  {
    OFFSET 0 -2 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -3 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 90 0 0 0 90 0
0 0 0 0 0 0 0 0 0
"""


def test_parse_bvh_known_forward_kinematics():
    bvh = parse_bvh(TINY_BVH)
    assert bvh.names == ("hips", "knee", "knee_end")
    assert bvh.frame_time == 0.5 and bvh.motion.shape == (2, 9)
    pos = bvh_forward_kinematics(bvh)
    # frame 0: root at (1, 2, 3) turned 90 deg about Z; the knee bends 90 deg about X
    # knee = root + Rz90 (0, -2, 0) = (3, 2, 3); end = knee + Rz90 Rx90 (0, -3, 0) = knee + (0, 0, -3)
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [3, 2, 3], [3, 2, 0]], atol=1e-9)
    np.testing.assert_allclose(pos[1], [[0, 0, 0], [0, -2, 0], [0, -5, 0]], atol=1e-9)


def test_parse_bvh_rejects_truncated_motion():
    with pytest.raises(MugError, match="expected 2 frames x 9 channels"):
        parse_bvh(TINY_BVH.rsplit("\n", 2)[0], "tiny.bvh")
    with pytest.raises(MugError, match="not a readable BVH"):
        parse_bvh("HIERARCHY\nROOT a\n{\n  OFFSET 0 zero 0\n}\nMOTION\nFrames: 1\nFrame Time: 1\n", "bad.bvh")


# ---- tests that need Anny ----
@pytest.fixture(scope="module")
def rig():
    pytest.importorskip("torch")
    pytest.importorskip("anny")
    from mugcli.train.poses import load_rig
    return load_rig()


def _synthetic_bvh(rig, G, scale=1.0):
    """A BVH of Anny's own skeleton (reference pose as rest, Y up, facing +Z) whose frames have world deltas G."""
    from scipy.spatial.transform import Rotation
    C = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])      # BVH axes -> Anny axes
    q, par, labels = rig.ref_heads, rig.parents, rig.labels
    local = np.swapaxes(G[:, par], -1, -2) @ G
    local[:, 0] = G[:, 0]
    rot = Rotation.from_matrix(np.swapaxes(C.T @ local @ C, 0, 1).reshape(-1, 3, 3))
    euler, orders = [], []
    for j in range(len(labels)):            # per joint, the intrinsic order whose middle angle avoids gimbal lock
        r = rot[j * len(G):(j + 1) * len(G)]
        order = min(("ZXY", "ZYX", "XYZ", "YZX"), key=lambda o: np.abs(r.as_euler(o, degrees=True)[:, 1]).max())
        euler.append(r.as_euler(order, degrees=True))
        orders.append(order)
    euler = np.stack(euler, 1)
    lines = ["HIERARCHY"]

    def emit(i, depth):
        ind = "  " * depth
        off = C.T @ (q[i] - (q[par[i]] if i else 0)) * scale
        lines.extend([f"{ind}{'ROOT' if i == 0 else 'JOINT'} {labels[i]}", ind + "{",
                      f"{ind}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}",
                      f"{ind}  CHANNELS {'6 Xposition Yposition Zposition ' if i == 0 else '3 '}"
                      + " ".join(a + "rotation" for a in orders[i])])
        for j in np.flatnonzero(par == i):
            emit(j, depth + 1)
        lines.append(ind + "}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {len(G)}", "Frame Time: 0.0333333"]
    for f in range(len(G)):
        lines.append(" ".join(f"{v:.6f}" for v in [0.0, 0.9 * scale, 0.0] + euler[f].ravel().tolist()))
    return "\n".join(lines) + "\n"


def _limb_directions(rig, D):
    from mugcli.train.bvh import bone_heads, local_to_world
    H = bone_heads(rig, local_to_world(rig, D))
    pairs = [(a + s, b + s) for s in (".L", ".R") for a, b in
             (("upperarm01", "lowerarm01"), ("lowerarm01", "wrist"), ("upperleg01", "lowerleg01"),
              ("lowerleg01", "foot"), ("foot", "toe3-1"))] + [("spine05", "neck01"), ("neck01", "head")]
    v = np.stack([H[:, rig.index(b)] - H[:, rig.index(a)] for a, b in pairs], 1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_retarget_of_anny_skeleton_reproduces_bone_directions(rig, tmp_path):
    from mugcli.train.bvh import local_to_world
    from mugcli.train.poses import retarget_bvh, sample_family
    rng = np.random.default_rng(0)
    D = np.concatenate([sample_family(f, rng, 2, rig) for f in ("sit-chair", "crouch", "wave", "lie-side")])
    G = local_to_world(rig, D)
    for scale in (1.0, 39.37):                            # metres, and inches: no unit is assumed
        path = tmp_path / f"anny_{scale}.bvh"
        path.write_text(_synthetic_bvh(rig, G, scale))
        D2, kind = retarget_bvh(path, rig)
        assert kind == "makehuman" and D2.shape == D.shape
        a, b = _limb_directions(rig, D2), _limb_directions(rig, D)
        # heading is not part of a bank pose (the scene sampler draws it): align each frame about +Z first
        yaw = np.arctan2(np.sum(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], 1), np.sum(a[..., 0] * b[..., 0]
                                                                                       + a[..., 1] * b[..., 1], 1))
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        a = np.stack([c * a[..., 0] - s * a[..., 1], s * a[..., 0] + c * a[..., 1], a[..., 2]], -1)
        cos = np.sum(a * b, -1)
        np.testing.assert_array_less(np.degrees(np.arccos(np.clip(cos, -1, 1))), 3.0)


def test_mirror_is_an_involution_and_mirrors_joints(rig):
    from mugcli.train.bvh import bone_heads, local_to_world
    from mugcli.train.poses import mirror_poses, sample_family
    D = sample_family("wave", np.random.default_rng(1), 3, rig)
    M = mirror_poses(D, rig)
    np.testing.assert_allclose(mirror_poses(M, rig), D, atol=1e-12)
    H, Hm = bone_heads(rig, local_to_world(rig, D)), bone_heads(rig, local_to_world(rig, M))
    i, j = rig.index("wrist.L"), rig.index("wrist.R")
    np.testing.assert_allclose(Hm[:, j], H[:, i] * [-1, 1, 1], atol=2e-3)   # the rig is symmetric to ~1 mm


def test_remove_heading_keeps_tilt_only(rig):
    from mugcli.train.bvh import rotvec_to_matrix
    from mugcli.train.poses import remove_heading
    D = np.tile(np.eye(3), (2, len(rig.labels), 1, 1))
    tilt = rotvec_to_matrix(np.array([-np.pi / 2, 0, 0]))        # lying on the back
    D[0, 0] = rotvec_to_matrix(np.array([0, 0, 1.2])) @ tilt
    D[1, 0] = rotvec_to_matrix(np.array([0, 0, -2.5]))
    out = remove_heading(D)
    np.testing.assert_allclose(out[0, 0], tilt, atol=1e-9)
    np.testing.assert_allclose(out[1, 0], np.eye(3), atol=1e-9)


def _tiny_bank(rig):
    from mugcli.train.poses import sample_family
    rng = np.random.default_rng(2)
    names = ["sit-chair", "lie-back", "walk", "mocap-x", "makehuman"]
    rots = np.concatenate([sample_family(f if i < 3 else "stand", rng, 4, rig) for i, f in enumerate(names)])
    return {"rotations": rots.astype(np.float32), "family": np.repeat(names, 4), "bone_labels": np.array(rig.labels)}


def test_sample_poses_is_deterministic_and_valid(rig, tmp_path):
    from mugcli.train.poses import load_pose_bank, sample_poses, save_pose_bank
    save_pose_bank(_tiny_bank(rig), tmp_path / "bank.npz")
    bank = load_pose_bank(tmp_path / "bank.npz")
    a = sample_poses(bank, np.random.default_rng(7), 50, rig)
    b = sample_poses(bank, np.random.default_rng(7), 50, rig)
    c = sample_poses(bank, np.random.default_rng(8), 50, rig)
    assert a.shape == (50, len(rig.labels), 3, 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_allclose(a @ np.swapaxes(a, -1, -2), np.broadcast_to(np.eye(3), a.shape), atol=1e-5)
    # the root never turns about the vertical: its rotation keeps quaternion z = 0, i.e. R[1,0] == R[0,1]
    np.testing.assert_allclose(a[:, 0, 1, 0], a[:, 0, 0, 1], atol=1e-5)


def test_swap_arm_takes_one_arm_and_arm_mix_off_draws_the_same_poses(rig, tmp_path):
    """swap_arm: the side's arm bones (and only those) from the other pose; sample_poses with arm_mix 0 is the
    sampler as before (no extra draws), with arm_mix 1 other poses, still valid rotations."""
    from mugcli.train.poses import ARM_PREFIXES, sample_poses, swap_arm
    rng = np.random.default_rng(3)
    a, b = (rng.normal(size=(2, len(rig.labels), 3, 3)) for _ in range(2))
    out = swap_arm(a, b, rig, ".L")
    arm = [i for i, n in enumerate(rig.labels) if n.startswith(ARM_PREFIXES) and n.endswith(".L")]
    assert {rig.labels[i] for i in arm} >= {"clavicle.L", "upperarm01.L", "lowerarm01.L", "wrist.L"}
    rest = [i for i in range(len(rig.labels)) if i not in arm]
    np.testing.assert_array_equal(out[:, arm], b[:, arm])
    np.testing.assert_array_equal(out[:, rest], a[:, rest])
    bank = _tiny_bank(rig)
    plain = sample_poses(bank, np.random.default_rng(7), 30, rig)
    np.testing.assert_array_equal(sample_poses(bank, np.random.default_rng(7), 30, rig, arm_mix=0.0), plain)
    mixed = sample_poses(bank, np.random.default_rng(7), 30, rig, arm_mix=1.0)
    assert not np.array_equal(mixed, plain)
    np.testing.assert_allclose(mixed @ np.swapaxes(mixed, -1, -2), np.broadcast_to(np.eye(3), mixed.shape), atol=1e-5)


def test_load_pose_bank_error_names_the_file(tmp_path):
    from mugcli.train.poses import load_pose_bank
    path = tmp_path / "nope.npz"
    with pytest.raises(MugError, match="nope.npz: not a pose bank"):
        load_pose_bank(path)


@pytest.mark.skipif(not SHARED.is_dir(), reason="needs ../shared/data")
def test_retarget_shared_cmu_files(rig):
    from mugcli.train.poses import retarget_bvh
    for rel in ("mocap/cmu-daz/02/02_01.bvh", "mocap/cmu-iclone/001/001_01.bvh", "mocap/makehuman-poses/sit01.bvh"):
        D, kind = retarget_bvh(SHARED / rel, rig)
        assert np.isfinite(D).all() and D.shape[1:] == (len(rig.labels), 3, 3)
        np.testing.assert_allclose(D[:, 0, 1, 0], D[:, 0, 0, 1], atol=1e-9)


def test_perturb_is_bounded_and_never_hyperextends(rig):
    from mugcli.train.bvh import matrix_to_rotvec
    from mugcli.train.poses import PERTURB_RAD, _perturb_table, perturb
    D = np.tile(np.eye(3), (300, len(rig.labels), 1, 1))      # reference pose: straight-ish knees
    out = perturb(D, rig, np.random.default_rng(3), scale=2.0)
    bones, radius, hinge, straight = _perturb_table(rig)
    for i, r, axis, limit in zip(bones, radius, hinge, straight, strict=True):
        rv = matrix_to_rotvec(out[:, i])
        assert np.linalg.norm(rv, axis=-1).max() <= 2.0 * r + 1e-9, rig.labels[i]
        if axis is not None:                                  # hinge only, and not past straight
            np.testing.assert_allclose(np.cross(rv, axis), 0.0, atol=1e-9)
            assert (rv @ axis).min() >= limit
    untouched = [i for i, n in enumerate(rig.labels) if not n.startswith(tuple(PERTURB_RAD))]
    np.testing.assert_array_equal(out[:, untouched], D[:, untouched])
    np.testing.assert_allclose(matrix_to_rotvec(out[:, 0])[:, 2], 0.0, atol=1e-12)   # the root only tilts


def test_self_penetration_flags_an_arm_through_the_chest(rig):
    from mugcli.train import pose_build as pb
    from mugcli.train.bvh import fill_world_deltas, world_to_local
    n = 2
    rest = np.tile(np.eye(3), (n, len(rig.labels), 1, 1))
    assert (pb.self_penetration_m(rig, rest) < 0).all()           # the reference A-pose touches nothing
    sv = pb.torso(rig, n, np.tile(np.eye(3), (n, 1, 1)))
    inside = pb.point(rig, sv, "spine02", np.zeros((n, 3)), "spine02")   # the wrist on the spine axis
    pb.arm_to(rig, sv, 1.0, inside, pb.vec(1.0, 0.0, 1.0, -1.0))
    D = world_to_local(rig, fill_world_deltas(rig, sv, n))
    assert (pb.self_penetration_m(rig, D) > 0.08).all()


def test_build_pose_bank_from_a_folder(rig, tmp_path):
    from mugcli.train.bvh import local_to_world
    from mugcli.train.poses import build_pose_bank, sample_family
    D = sample_family("walk", np.random.default_rng(4), 2, rig)
    G = local_to_world(rig, D[[0, 0, 0, 1, 1]])                     # 5 frames, 2 distinct
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "walk.bvh").write_text(_synthetic_bvh(rig, G))
    (tmp_path / "broken.bvh").write_text("HIERARCHY\nROOT x\n{\n")     # skipped with a warning
    bank = build_pose_bank(tmp_path, np.random.default_rng(0), 3, families=("sit-chair",))
    assert bank["rotations"].shape == (5, len(rig.labels), 3, 3) and bank["rotations"].dtype == np.float32
    assert bank["family"].tolist() == ["makehuman"] * 2 + ["sit-chair"] * 3
    with pytest.raises(MugError, match="no .bvh files"):
        build_pose_bank(tmp_path / "sub" / "none", np.random.default_rng(0), 0)


def test_every_family_keeps_its_arm_twist_on_the_arm_axis(rig):
    """Splitting the upper-arm twist with its twist bone must not move elbows or wrists (one variant's bones never
    mix with another's)."""
    from mugcli.train.bvh import bone_heads, local_to_world
    from mugcli.train.pose_families import FAMILIES
    from mugcli.train.poses import sample_family
    rng = np.random.default_rng(5)
    for name in FAMILIES:
        D = sample_family(name, rng, 6, rig)
        merged = D.copy()
        for S in "LR":
            a, b = rig.index("upperarm01." + S), rig.index("upperarm02." + S)
            merged[:, a], merged[:, b] = D[:, a] @ D[:, b], np.eye(3)
        H, Hm = bone_heads(rig, local_to_world(rig, D)), bone_heads(rig, local_to_world(rig, merged))
        for bone in ("lowerarm01.L", "wrist.L", "lowerarm01.R", "wrist.R"):
            err = np.linalg.norm(H[:, rig.index(bone)] - Hm[:, rig.index(bone)], axis=-1)
            assert err.max() < 0.002, (name, bone, err.max())


def test_the_sports_and_table_families_make_their_poses(rig):
    """tackle: the trunk far forward; sprint: one thigh swung well forward, the other back; sit-table: thighs level,
    hands in front of the chest at about elbow height (Anny axes: z up, -y forward)."""
    from mugcli.train.bvh import bone_heads, local_to_world
    from mugcli.train.poses import sample_family

    def heads(name):
        H = bone_heads(rig, local_to_world(rig, sample_family(name, np.random.default_rng(3), 40, rig)))
        return {b: H[:, rig.index(b)] for b in ("root", "neck01", "upperleg01.L", "lowerleg01.L", "upperleg01.R",
                                                 "lowerleg01.R", "wrist.L", "wrist.R", "lowerarm01.L", "spine01")}

    def thigh_deg(h, S):  # forward swing of a thigh from hanging straight down
        v = h["lowerleg01." + S] - h["upperleg01." + S]
        return np.degrees(np.arctan2(-v[:, 1], -v[:, 2]))

    t = heads("tackle")
    trunk = t["neck01"] - t["root"]
    assert np.median(np.degrees(np.arctan2(-trunk[:, 1], trunk[:, 2]))) > 35
    s = heads("sprint")
    swing = np.abs(thigh_deg(s, "L") - thigh_deg(s, "R"))
    assert np.median(swing) > 50
    w = heads("walk")
    assert np.median(np.abs(thigh_deg(w, "L") - thigh_deg(w, "R"))) < np.median(swing)
    st = heads("sit-table")
    assert np.median(np.minimum(thigh_deg(st, "L"), thigh_deg(st, "R"))) > 55
    ahead = -(st["wrist.L"][:, 1] - st["spine01"][:, 1])
    assert np.median(ahead) > 0.15 and np.median(np.abs(st["wrist.L"][:, 2] - st["lowerarm01.L"][:, 2])) < 0.15
