"""mug eval's row helpers (train/eval_rows.py) on hand-made cases with known values."""
import numpy as np
import pytest

from mugcli.camera import Camera, project_points
from mugcli.joints import JOINT_INDEX, NUM_JOINTS
from mugcli.train import eval_rows as R

CAM = Camera(1500.0, 1500.0, 640.0, 360.0, 1280, 720, "intrinsics")


def standing_person() -> np.ndarray:
    """(1, J, 3) m: 19 joints on a vertical line 0.5 m right of the axis, 2 m away, y from -0.8 to 0.8 m: its
    projections span 1500 * 1.6 / 2 = 1200 px in y."""
    p = np.zeros((1, NUM_JOINTS, 3))
    p[0, :, 0], p[0, :, 1], p[0, :, 2] = 0.5, np.linspace(-0.8, 0.8, NUM_JOINTS), 2.0
    return p


def test_height_is_the_y_extent():
    xy = np.array([[[10.0, 100.0], [50.0, 400.0], [30.0, 250.0]], [[0.0, 5.0], [0.0, np.nan], [0.0, 25.0]]])
    np.testing.assert_allclose(R.height_px(xy), [300.0, 20.0], atol=1e-12)
    np.testing.assert_allclose(R.height_px(project_points(standing_person(), CAM)), [1200.0], atol=1e-9)


def test_exact_projection_has_zero_reprojection_error():
    joints = standing_person()
    xy = project_points(joints, CAM)
    err = R.reprojection_error_pct(joints, CAM, xy, np.ones((1, NUM_JOINTS)), R.height_px(xy))
    np.testing.assert_allclose(err, [0.0], atol=1e-9)


def test_a_joint_shifted_by_a_tenth_of_the_height():
    """Person 0: one of 19 joints 120 px (10 % of 1200 px) off: 10 / 19 %. Person 1: only two joints given, one of
    them 10 % off: 5 %. Person 2: the shifted joint's score is below MIN_JOINT_SCORE, so it is left out: 0 %.
    Person 3: no joint given: NaN, left out of the mean and median."""
    joints = np.repeat(standing_person(), 4, axis=0)
    xy = project_points(joints, CAM)
    xy[:, JOINT_INDEX["left_wrist"], 0] += 120.0
    score = np.ones((4, NUM_JOINTS))
    score[1] = 0.0
    score[1, [JOINT_INDEX["left_wrist"], JOINT_INDEX["nose"]]] = 0.9
    score[2, JOINT_INDEX["left_wrist"]] = 0.05
    score[3] = 0.0
    err = R.reprojection_error_pct(joints, CAM, xy, score, np.full(4, 1200.0))
    np.testing.assert_allclose(err[:3], [10.0 / 19, 5.0, 0.0], atol=1e-9)
    assert np.isnan(err[3])
    s = R.mean_median(err)
    np.testing.assert_allclose([s["mean"], s["median"]], [(10.0 / 19 + 5.0) / 3, 10.0 / 19], atol=1e-9)


def test_drop_face_zeroes_the_five_face_joints_only():
    score = np.linspace(0.2, 1.0, 2 * NUM_JOINTS).reshape(2, NUM_JOINTS)
    out = R.drop_face(score)
    face = [JOINT_INDEX[n] for n in ("nose", "left_eye", "right_eye", "left_ear", "right_ear")]
    rest = [j for j in range(NUM_JOINTS) if j not in face]
    assert (out[:, face] == 0).all()
    np.testing.assert_array_equal(out[:, rest], score[:, rest])
    assert score[0, 0] == 0.2  # the input is not changed


def test_remove_face_keeps_the_other_joints_of_the_scene(assets, two_people):
    pytest.importorskip("torch")
    from mugcli.graph.features import build_scene_graph
    from mugcli.train import data as D

    xy, score = two_people
    cam = Camera(800.0, 800.0, 400.0, 300.0, 800, 600, "synthetic")
    graph = build_scene_graph(xy, score, cam.width, cam.height, assets, camera=cam)
    n = len(xy)
    scene = D.Scene(graph, cam, np.zeros((n, assets.num_coarse, 3), np.float32), np.zeros((n, NUM_JOINTS, 3)),
                    np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 6.0]]), np.ones(n), xy)
    out = R.remove_face(scene, assets, D.SceneConfig(), "standardised")
    face = list(R.FACE)
    rest = [j for j in range(NUM_JOINTS) if j not in face]
    assert out.graph.num_people == 2 and not out.graph.present[:, face].any() and out.graph.present[:, rest].all()
    np.testing.assert_array_equal(out.graph.xy_px[:, rest], graph.xy_px[:, rest])
    np.testing.assert_array_equal(out.root_cam, scene.root_cam)
    np.testing.assert_array_equal(out.xy_true, scene.xy_true)


def test_h36m_layout_route_equals_the_direct_mapping_where_both_have_the_joint():
    part = np.stack([np.arange(17) * 10.0 + 3.0, np.arange(17) * 7.0 + 100.0, np.ones(17)], axis=1)  # (17, 3)
    xy_d, s_d = R.h36m_direct_19(part)
    xy_l, s_l = R.h36m_layout_19(part)
    both = (s_d[0] > 0) & (s_l[0] > 0)
    names = {n for n, j in JOINT_INDEX.items() if both[j]}
    assert names == {n for n in R.H36M_TO_OURS if n is not None} - {"nose"}
    np.testing.assert_allclose(xy_l[:, both], xy_d[:, both], atol=1e-4)
    np.testing.assert_allclose(s_l[:, both], s_d[:, both], atol=0)
    nose = JOINT_INDEX["nose"]
    assert s_d[0, nose] == 1.0 and s_l[0, nose] == 0.0  # the direct route takes H36M's neck/nose joint as the nose
    np.testing.assert_allclose(xy_d[0, nose], part[9, :2])


def test_legs_cut_by_the_bottom_border():
    xy = np.zeros((3, NUM_JOINTS, 2))
    xy[..., 1] = 300.0
    knees, ankles = list(R.KNEES), list(R.ANKLES)
    xy[0][ankles, 1] = 800.0  # 720-px image: ankles below, knees in
    xy[1][knees + ankles, 1] = 750.0
    xy[2][ankles, 1] = [800.0, 700.0]  # one ankle still in the image
    np.testing.assert_array_equal(R.legs_cut(xy, CAM), [R.CUT_KNEES, R.CUT_WAIST, R.CUT_NONE])


def test_cut_rows_and_crop_bottom():
    xy = np.zeros((1, NUM_JOINTS, 2))
    xy[..., 1] = np.linspace(100.0, 400.0, NUM_JOINTS)  # the body above the hips
    xy[0, list(R.HIPS), 1] = 450.0
    xy[0, list(R.KNEES), 1] = 550.0
    xy[0, list(R.ANKLES), 1] = 650.0
    score = np.ones((1, NUM_JOINTS))
    rows = R.cut_rows(xy, score)
    assert rows == {"cut_knees": 600, "cut_waist": 500}
    cam, s = R.crop_bottom(CAM, xy, score, rows["cut_waist"])
    assert (cam.width, cam.height, cam.fx, cam.cx, cam.cy) == (1280, 500, 1500.0, 640.0, 360.0)
    assert (s[0, list(R.KNEES + R.ANKLES)] == 0).all() and s.sum() == NUM_JOINTS - 4
    sitting = xy.copy()
    sitting[0, list(R.ANKLES), 1] = 420.0  # feet above the hips: no border cuts only the legs
    assert R.cut_rows(sitting, score) == {}


def test_oracle_network_reprojects_onto_its_2d(assets):
    """evaluate_synthetic on a network returning the truth (clean 2D): where the pelvis is given, the root lands on the
    true one and the output joints reproject onto the 2D input to well under 1 % of the height (the regressor on the
    coarse mesh); the group rows split the people as legs_cut and the pelvis say; format_report shows them."""
    pytest.importorskip("torch")
    from mugcli.runtime import NetOutput
    from mugcli.train import data as D
    from mugcli.train.evaluate import evaluate_synthetic, format_report

    pool = D.BodyMaker(assets, D.rest_pose_sampler).make(np.random.default_rng(1), 24)
    scenes = D.make_scenes(np.random.default_rng(2), D.SceneConfig(noise=False), pool, assets, 6)
    truth = {id(s.graph): s for s in scenes}

    def oracle(graph):
        s = truth[id(graph)]
        return NetOutput(s.depth_measure, s.joints, s.vertices)

    r = evaluate_synthetic(oracle, scenes, assets)
    given = r["root_given"]
    assert given["reproj_pct_mean"] < 1.0 and given["reproj_true_pct_mean"] < 1.0
    assert given["persons"] + r.get("root_absent", {}).get("persons", 0) == r["all"]["persons"]
    cut = np.concatenate([R.legs_cut(s.xy_true, s.camera) for s in scenes])
    assert r.get("cut_knees", {}).get("persons", 0) == (cut == R.CUT_KNEES).sum()
    assert r.get("cut_waist", {}).get("persons", 0) == (cut == R.CUT_WAIST).sum()
    assert r["straight"]["persons"] == r["all"]["persons"] and not r["hip_flexed"]  # rest poses: nothing bent
    report = {"model": "oracle", "trained": True, "step": 0, "scenes": 6, "synthetic_clean": r, "synthetic_noisy": r,
              "synthetic_clean_no_face": r}
    text = format_report(report)
    assert "| clean | pelvis given |" in text and "| clean | face joints removed (all) |" in text
