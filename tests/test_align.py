"""The alignment step (mugcli/align.py): a known bend of the arm and leg, seen in 2D, is pulled back onto; the mesh
follows its joints; a body that already fits does not move; absent joints do not count."""
import numpy as np
import pytest

from mugcli import align as A
from mugcli.camera import Camera, project_points
from mugcli.joints import JOINT_INDEX, NUM_JOINTS

CAM = Camera(1000.0, 1000.0, 640.0, 360.0, 1280, 720, "focal")


def body(assets):
    verts = assets.template_vertices[:1].astype(np.float64)             # (1, Vc, 3) root-relative, camera axes
    joints = np.einsum("jv,nvd->njd", assets.regressor_coarse, verts)
    return verts, joints, np.array([[0.2, 0.1, 4.0]])


def bent(joints):
    """Known parameters: the left forearm 30 degrees, the right thigh 20 degrees, the root 5 cm to the side."""
    p = np.zeros((1, A.NUM_PARAMS))
    p[0, :3] = [0.05, 0.0, 0.0]
    seg = {s: k for k, s in enumerate(A.SEGMENTS)}
    fore = seg[(JOINT_INDEX["left_elbow"], (JOINT_INDEX["left_wrist"],))]
    thigh = seg[(JOINT_INDEX["right_hip"], (JOINT_INDEX["right_knee"], JOINT_INDEX["right_ankle"]))]
    p[0, 3 + 3 * fore: 6 + 3 * fore] = np.radians([0, 0, 30])
    p[0, 3 + 3 * thigh: 6 + 3 * thigh] = np.radians([20, 0, 0])
    return A.posed_joints(joints, p)


def test_a_bent_arm_and_leg_seen_in_2d_are_pulled_onto(assets):
    verts, joints, root = body(assets)
    target = project_points(bent(joints) + root[:, None], CAM)
    score = np.ones((1, NUM_JOINTS), np.float32)
    before = A.reprojection_px(joints + root[:, None], CAM, target, score)[0]
    v2, r2 = A.align(verts, joints, root, target, score, CAM, assets.nearest_joints, iterations=10)
    j2 = np.einsum("jv,nvd->njd", assets.regressor_coarse, v2.astype(np.float64)) + r2[:, None]
    after = A.reprojection_px(j2, CAM, target, score)[0]
    assert before > 8.0 and after < 0.25 * before
    wrist = JOINT_INDEX["left_wrist"]
    assert np.linalg.norm(project_points(j2, CAM)[0, wrist] - target[0, wrist]) < 0.5 * np.linalg.norm(
        project_points(joints + root[:, None], CAM)[0, wrist] - target[0, wrist])


def test_the_mesh_follows_its_joints(assets):
    verts, joints, _ = body(assets)
    p = np.random.default_rng(0).normal(0, 0.2, (1, A.NUM_PARAMS))
    p[0, :3] = 0
    prox, dist = A.vertex_bones(assets.nearest_joints)
    moved = A.pose_vertices(verts, joints, p, prox, dist)
    regressed = np.einsum("jv,nvd->njd", assets.regressor_coarse, moved)
    limbs = [JOINT_INDEX[f"{s}_{j}"] for s in ("left", "right") for j in ("elbow", "wrist", "knee", "ankle")]
    np.testing.assert_allclose(regressed[0, limbs], A.posed_joints(joints, p)[0, limbs], atol=0.02)
    # rigid parts: the left forearm's vertices past the blend near the elbow keep their distances to each other
    e, w = JOINT_INDEX["left_elbow"], JOINT_INDEX["left_wrist"]
    axis = joints[0, w] - joints[0, e]
    s = (verts[0] - joints[0, e]) @ axis / (axis @ axis)
    fore = np.flatnonzero((prox == e) & (dist == w) & (s > A.BLEND))
    assert len(fore) >= 5

    def gaps(v):
        return np.linalg.norm(v[0, fore, None] - v[0, None, fore], axis=-1)
    np.testing.assert_allclose(gaps(moved), gaps(verts), atol=1e-9)
    assert np.abs(moved[0, fore] - verts[0, fore]).max() > 0.01  # and it did move


def test_a_body_that_fits_stays_and_absent_joints_do_not_count(assets):
    verts, joints, root = body(assets)
    xy = project_points(joints + root[:, None], CAM)
    score = np.ones((1, NUM_JOINTS), np.float32)
    xy[0, JOINT_INDEX["left_wrist"]] = [5000.0, -3000.0]   # garbage where the joint is absent
    score[0, JOINT_INDEX["left_wrist"]] = 0.0
    v2, r2 = A.align(verts, joints, root, xy, score, CAM, assets.nearest_joints, iterations=5)
    np.testing.assert_allclose(v2, verts, atol=2e-4)
    np.testing.assert_allclose(r2, root, atol=2e-4)
    v0, r0 = A.align(verts, joints, root, xy, score, CAM, assets.nearest_joints, iterations=0)
    assert v0 is verts and r0 is root


@pytest.mark.parametrize("steps", [0, 5])
def test_reconstructor_with_alignment(two_people, steps):
    from mugcli.camera import make_camera
    from mugcli.keypoints import Keypoints2D
    from mugcli.pipeline import Reconstructor

    xy, score = two_people
    kp = Keypoints2D(xy, score, np.ones(2, np.float32), np.full((2, 4), np.nan, np.float32))
    cam = make_camera(1000, 600)
    res = Reconstructor(align_steps=steps).reconstruct("t", kp, cam)
    err = A.reprojection_px(np.stack([p.joints for p in res.people]), cam, xy, score)
    assert res.align_steps == steps and np.isfinite(err).all()
    if steps:
        base = Reconstructor().reconstruct("t", kp, cam)
        assert err.mean() < A.reprojection_px(np.stack([p.joints for p in base.people]), cam, xy, score).mean()


# --- placement (align.place) ------------------------------------------------------------------------------------

def test_place_fits_a_shifted_and_larger_body_and_holds_the_depth(assets):
    _, joints, root = body(assets)
    truth = joints * 1.25 + np.array([[0.1, -0.05, 4.0]])          # 25 % larger on screen, 10 cm right, 5 cm up
    target = project_points(truth, CAM)
    score = np.ones((1, NUM_JOINTS), np.float32)
    before = A.reprojection_px(joints + root[:, None], CAM, target, score)[0]
    roots, scale = A.place(joints, root, target, score, CAM)
    after = A.reprojection_px(joints * scale[:, None, None] + roots[:, None], CAM, target, score)[0]
    assert before > 20.0 and after < 1.0
    # the size change mostly goes to the body's scale: the depth keeps near the network's (the prior)
    size_log = np.log(scale[0] * root[0, 2] / roots[0, 2])
    assert abs(size_log - np.log(1.25)) < 0.03 and abs(np.log(roots[0, 2] / root[0, 2])) < 0.3 * size_log


def test_place_on_a_body_cut_at_the_waist_fits_what_was_seen(assets):
    _, joints, root = body(assets)
    truth = joints * 1.1 + np.array([[-0.2, 0.1, 4.0]])
    target = project_points(truth, CAM)
    score = np.ones((1, NUM_JOINTS), np.float32)
    legs = [JOINT_INDEX[f"{s}_{j}"] for s in ("left", "right") for j in ("hip", "knee", "ankle")] + [A.ROOT]
    score[0, legs] = 0.0
    target[0, legs] = 0.0  # where a missing joint's guess lies must not matter
    roots, scale = A.place(joints, root, target, score, CAM)
    after = A.reprojection_px(joints * scale[:, None, None] + roots[:, None], CAM, target, score)[0]
    assert after < 1.0


def test_place_keeps_a_person_with_too_few_seen_joints_and_the_order_between_people(assets):
    _, joints, root = body(assets)
    joints2 = np.concatenate([joints, joints])
    roots0 = np.array([[0.0, 0.0, 4.0], [1.0, 0.0, 4.4]])
    target = project_points(joints2 * 0.9 + roots0[:, None], CAM)  # both 10 % smaller on screen
    score = np.ones((2, NUM_JOINTS), np.float32)
    score[1, 2:] = 0.2  # below PLACE_MIN_SCORE: the second person keeps its place
    roots, scale = A.place(joints2, roots0, target, score, CAM)
    assert np.array_equal(roots[1], roots0[1]) and scale[1] == 1.0
    assert roots[0, 2] < roots[1, 2] and scale[0] < 0.95


def test_reconstructor_places_by_default(two_people):
    from mugcli.camera import make_camera
    from mugcli.keypoints import Keypoints2D
    from mugcli.pipeline import Reconstructor

    xy, score = two_people
    kp = Keypoints2D(xy, score, np.ones(2, np.float32), np.full((2, 4), np.nan, np.float32))
    cam = make_camera(1000, 600)
    rec = Reconstructor()
    placed = rec.reconstruct("t", kp, cam)
    rec.place = False
    network = rec.reconstruct("t", kp, cam)
    err = [A.reprojection_px(np.stack([p.joints for p in r.people]), cam, xy, score) for r in (placed, network)]
    assert placed.placed and not network.placed and (err[0] <= err[1] + 1e-6).all() and err[0].mean() < 3.0
    assert placed.people[0].seen.all() and placed.found == 2
    from mugcli.stage2d import StagePeople  # what the 2D stage left out is counted

    counted = rec.reconstruct("t", StagePeople(kp.xy, kp.score, kp.person_score, kp.box_xyxy, 1, 2), cam)
    assert (counted.duplicates, counted.over_max, counted.found) == (1, 2, 5)


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0)))


def test_sit_turns_the_thighs_forward_and_the_shins_down(assets):
    verts, joints, _ = body(assets)
    v2, j2 = A.sit(np.concatenate([verts, verts]), np.concatenate([joints, joints]), np.array([True, False]),
                   assets.nearest_joints)
    J = JOINT_INDEX
    down = j2[0, J["pelvis"]] - j2[0, J["neck"]]
    for s in ("left", "right"):
        assert abs(_angle(j2[0, J[f"{s}_knee"]] - j2[0, J[f"{s}_hip"]], down) - 90) < 3
        assert _angle(j2[0, J[f"{s}_ankle"]] - j2[0, J[f"{s}_knee"]], down) < 3
    np.testing.assert_allclose(j2[0, :J["left_hip"]], joints[0, :J["left_hip"]], atol=1e-9)  # the upper body stays
    np.testing.assert_array_equal(v2[1], verts[0])  # not seated: unchanged
    # the mesh follows: the regressor on the posed vertices gives the posed knees
    knees = np.einsum("jv,vd->jd", assets.regressor_coarse, v2[0].astype(np.float64))[[J["left_knee"], J["right_knee"]]]
    assert np.abs(knees - j2[0, [J["left_knee"], J["right_knee"]]]).max() < 0.05


def test_legs_hidden_inside_the_frame_sit_and_legs_cut_by_it_do_not():
    from mugcli.joints import coco17_to_19

    xy17 = np.array([[320, 100], [328, 92], [312, 92], [338, 96], [302, 96], [350, 140], [290, 140], [362, 200],
                     [278, 200], [368, 255], [272, 255], [340, 260], [300, 260], [342, 350], [298, 350], [344, 440],
                     [296, 440]], np.float32)
    score17 = np.ones(17, np.float32)
    score17[13:] = 0.0  # no knees, no ankles
    xy, score = coco17_to_19(xy17[None], score17[None])
    assert A.legs_hidden_in_frame(xy, score, 600)[0]        # knees would be at ~356 px, inside a 600 px image
    assert not A.legs_hidden_in_frame(xy, score, 300)[0]    # the frame ends near the hips: cut, not hidden
    score[0, 13] = 1.0
    assert not A.legs_hidden_in_frame(xy, score, 600)[0]    # a knee seen: the network's legs


def test_vertex_bones_pick_the_bone_between_the_two_nearest_joints(assets):
    bones = {**{(p, d): (p, d) for p, d in A.BONES}, **{(d, p): (p, d) for p, d in A.BONES}}
    prox, dist = A.vertex_bones(assets.nearest_joints)
    for v, (j1, j2) in enumerate(assets.nearest_joints.tolist()):
        assert (prox[v], dist[v]) == bones.get((j1, j2), (j1, j1))
    assert (prox != dist).sum() > 100  # most of the limbs' vertices blend along a bone


def test_place_stops_once_converged_where_more_steps_would_not_move_it(assets):
    _, joints, root = body(assets)
    joints = np.concatenate([joints, joints * 0.9])
    root = np.array([[0.2, 0.1, 4.0], [-0.5, 0.0, 6.0]])
    truth = joints * np.array([1.2, 1.1])[:, None, None] + np.array([[[0.1, -0.05, 4.0]], [[-0.4, 0.1, 6.5]]])
    target, score = project_points(truth, CAM), np.ones((2, NUM_JOINTS), np.float32)
    roots, scale = A.place(joints, root, target, score, CAM)
    more_roots, more_scale = A.place(joints, root, target, score, CAM, iterations=60)
    np.testing.assert_allclose(roots, more_roots, atol=1e-6)
    np.testing.assert_allclose(scale, more_scale, rtol=1e-6)


def test_sit_of_some_people_is_each_seated_one_alone(assets):
    verts, joints, _ = body(assets)
    vv, jj = np.concatenate([verts, verts * 0.9, verts]), np.concatenate([joints, joints * 0.9, joints])
    v3, j3 = A.sit(vv, jj, np.array([False, True, True]), assets.nearest_joints)
    v1, j1 = A.sit(vv[1:2], jj[1:2], np.array([True]), assets.nearest_joints)
    np.testing.assert_array_equal(v3[1], v1[0])
    np.testing.assert_array_equal(j3[1], j1[0])
    np.testing.assert_array_equal(v3[0], vv[0])
    np.testing.assert_array_equal(j3[0], jj[0])


def test_the_placements_jacobian_is_the_projections_derivative():
    """align._place_jacobian (closed form) against central differences of align._place_project, for random people
    and parameters, with one joint behind the camera's clamp (its depth derivative zero there)."""
    rng = np.random.default_rng(5)
    rel = rng.normal(0, 0.4, (3, NUM_JOINTS, 3))
    z0 = np.array([3.0, 6.0, 0.35])
    rel[2, 4, 2] = -0.5  # a joint behind the camera: the clamp at 1e-3 m holds its depth
    params = np.column_stack([rng.normal(0, 0.5, (3, 2)), [0.1, -0.2, 0.0], [0.05, 0.0, -0.1]])
    jac = A._place_jacobian(A._place_project(params, rel, z0, CAM), rel, CAM)
    assert jac.shape == (3, NUM_JOINTS, 2, 4) and A._place_project(params, rel, z0, CAM)[3][2, 4]
    h = 1e-6
    for k in range(4):
        dp = np.zeros(4)
        dp[k] = h
        up, down = (A._place_project(params + s * dp, rel, z0, CAM)[0] for s in (1, -1))
        num = (up - down) / (2 * h)
        np.testing.assert_allclose(jac[..., k], num, rtol=1e-5, atol=1e-3)
