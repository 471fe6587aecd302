"""Each layout's own joints (issue 28): the joint-centre regressor, feature (i), the layout's joints in the result,
and MuPoTS-3D's rows of mug eval (skipped when ../shared is absent)."""
from pathlib import Path

import numpy as np
import pytest

from mugcli.body import load_body_assets, load_joint_centres
from mugcli.graph.features import CENTRE_CHANNEL, EXACT_CHANNEL, FEATURE_DIM, build_scene_graph
from mugcli.joints import CENTRE_LAYOUTS, CENTRE_NAMES, LAYOUTS, MPI17_NAMES, is_centre_layout, layout_to_19

MUPOTS = Path(__file__).resolve().parents[2] / "shared" / "data" / "real3d" / "mupots"


@pytest.fixture(scope="module")
def assets():
    return load_body_assets()


def test_mpi17_layout_maps_like_h36m17():
    """mpi17 is MuPoTS' order; its limbs go to our slots by name, its neck ("thorax") stands in for a missing one."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 500, (2, 17, 2)).astype(np.float32)
    score = np.ones((2, 17), np.float32)
    xy19, s19 = layout_to_19(xy, score, "mpi17")
    assert xy19[0, 9].tolist() == xy[0, MPI17_NAMES.index("left_wrist")].tolist()  # COCO 9: left wrist
    assert (s19[:, :5] == 0).all()  # no face
    score[0, MPI17_NAMES.index("left_shoulder")] = 0
    xy19, s19 = layout_to_19(xy, score, "mpi17")
    assert xy19[0, 18].tolist() == xy[0, MPI17_NAMES.index("thorax")].tolist()
    assert is_centre_layout("mpi17") and is_centre_layout("h36m17") and not is_centre_layout("coco17")
    assert not is_centre_layout(None)


def test_layout_regressors_rows_sum_to_one_and_sit_where_the_rig_has_them(assets):
    centres = load_joint_centres()
    assert centres.centre.shape == (len(CENTRE_NAMES), assets.num_vertices)
    for layout in LAYOUTS:
        reg = centres.layout_regressor(layout, assets)
        assert reg.shape == (len(LAYOUTS[layout]), assets.num_coarse)
        np.testing.assert_allclose(reg.sum(1), 1.0, atol=1e-4)
    rest = assets.rest_vertices[assets.coarse_index]  # default body, camera axes, root-relative
    j = {n: p for n, p in zip(MPI17_NAMES, centres.layout_regressor("mpi17", assets) @ rest)}
    hip_width = np.linalg.norm(j["left_hip"] - j["right_hip"])
    assert 0.17 < hip_width < 0.23  # Anny's rig: upperleg01 heads ~0.20 m apart (COCO's surface hips: ~0.20 too)
    assert j["head_top"][1] < j["head"][1] < j["thorax"][1] < j["spine"][1] < j["pelvis"][1]  # y points down
    np.testing.assert_allclose(j["pelvis"], 0.5 * (j["left_hip"] + j["right_hip"]), atol=0.01)
    ours = {n: p for n, p in zip(LAYOUTS["coco17"], centres.layout_regressor("coco17", assets) @ rest)}
    assert np.linalg.norm(ours["left_hip"] - j["left_hip"]) > 0.01  # surface and centre hips are other points


def test_joint_centres_follow_the_rig_of_a_posed_body(request):
    """The centre regressor on a posed, shaped Anny body lies near its bone heads (the fit of the tool)."""
    torch = pytest.importorskip("torch")
    anny = pytest.importorskip("anny")
    from scipy.spatial.transform import Rotation

    torch.set_grad_enabled(False)
    request.addfinalizer(lambda: torch.set_grad_enabled(True))  # not for the tests after this one
    model = anny.Anny().to(torch.float32)
    rng = np.random.default_rng(7)
    pose = np.tile(np.eye(4, dtype=np.float32), (2, model.bone_count, 1, 1))
    pose[:, 1:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.1, (2 * (model.bone_count - 1), 3))).as_matrix(
    ).reshape(2, -1, 3, 3)
    out = model(pose_parameters=torch.as_tensor(pose))
    v, heads = out["vertices"].numpy(), out["bone_poses"][..., :3, 3].numpy()
    reg = load_joint_centres().centre
    got = np.einsum("kv,bvd->bkd", reg, v)
    b = list(model.bone_labels)
    for name, bone in (("left_wrist", "wrist.L"), ("right_ankle", "foot.R"), ("left_shoulder", "upperarm01.L"),
                       ("right_knee", "lowerleg01.R"), ("left_hip", "upperleg01.L")):
        err = np.linalg.norm(got[:, CENTRE_NAMES.index(name)] - heads[:, b.index(bone)], axis=-1)
        assert err.max() < 0.035, (name, err)


def test_joint_kind_is_feature_i(assets):
    xy = np.random.default_rng(1).uniform(100, 400, (3, 19, 2)).astype(np.float32)
    score = np.ones((3, 19), np.float32)
    assert CENTRE_CHANNEL == FEATURE_DIM - 2
    plain = build_scene_graph(xy, score, 640, 480, assets)
    mixed = build_scene_graph(xy, score, 640, 480, assets, centre=np.array([True, False, True]))
    assert (plain.joint_features[..., CENTRE_CHANNEL] == 0).all()
    assert mixed.joint_features[:, :, CENTRE_CHANNEL].tolist() == [[1.0] * 19, [0.0] * 19, [1.0] * 19]
    assert (mixed.mesh_features[[0, 2], :, CENTRE_CHANNEL] == 1).all()
    np.testing.assert_array_equal(mixed.joint_features[..., :CENTRE_CHANNEL],
                                  plain.joint_features[..., :CENTRE_CHANNEL])


def test_exact_2d_is_feature_j(assets):
    """graph/features.py (j): 1 for every joint and mesh node of a person whose 2D is exact, else 0; nothing else
    changes; training scenes set it exactly when no detector errors were simulated (data.make_scene)."""
    xy = np.random.default_rng(2).uniform(100, 400, (3, 19, 2)).astype(np.float32)
    score = np.ones((3, 19), np.float32)
    assert EXACT_CHANNEL == FEATURE_DIM - 1
    plain = build_scene_graph(xy, score, 640, 480, assets)
    exact = build_scene_graph(xy, score, 640, 480, assets, exact=True)
    mixed = build_scene_graph(xy, score, 640, 480, assets, centre=True, exact=np.array([False, True, False]))
    assert (plain.joint_features[..., EXACT_CHANNEL] == 0).all()
    assert (exact.joint_features[..., EXACT_CHANNEL] == 1).all()
    assert (exact.mesh_features[..., EXACT_CHANNEL] == 1).all()
    assert mixed.joint_features[:, :, EXACT_CHANNEL].tolist() == [[0.0] * 19, [1.0] * 19, [0.0] * 19]
    assert (mixed.joint_features[..., CENTRE_CHANNEL] == 1).all()
    np.testing.assert_array_equal(exact.joint_features[..., :EXACT_CHANNEL], plain.joint_features[..., :EXACT_CHANNEL])
    np.testing.assert_array_equal(exact.mesh_features[..., :EXACT_CHANNEL], plain.mesh_features[..., :EXACT_CHANNEL])


def test_result_holds_the_input_layouts_joints():
    """reconstruct_poses in h36m17: each person's joints in that layout (the rig centres) next to our 19, and
    result.json names them; an older network (85 features, no feature (i)) still runs."""
    import mugcli
    from mugcli.export import result_to_json

    rng = np.random.default_rng(2)
    xy = np.stack([rng.uniform(300, 340, 17), rng.uniform(100, 400, 17)], -1)[None].astype(np.float32)
    res = mugcli.reconstruct_poses(xy, np.ones((1, 17), np.float32), 640, 480, layout="h36m17")
    p = res.people[0]
    assert res.layout == "h36m17" and p.layout_joints.shape == (17, 3)
    pelvis = p.layout_joints[LAYOUTS["h36m17"].index("pelvis")]
    assert np.linalg.norm(pelvis - p.joints[17]) < 0.05  # the rig's pelvis near our mid-hip
    doc = result_to_json(res, None)
    assert doc["layout"] == "h36m17" and doc["layout_joints"] == list(LAYOUTS["h36m17"])
    assert np.asarray(doc["people"][0]["joints_3d_layout"]).shape == (17, 3)
    coco = mugcli.reconstruct_poses(xy, np.ones((1, 17), np.float32), 640, 480, layout="coco17")
    np.testing.assert_allclose(coco.people[0].layout_joints, coco.people[0].joints[:17], atol=1e-5)
    assert set(CENTRE_LAYOUTS) <= set(LAYOUTS)


def test_mupots_rows_on_a_perfect_prediction():
    """eval_mupots._summary: predictions equal to the truth give 0 mm, PCK 100 %, all pairs ordered; bone lengths."""
    from mugcli.train.eval_mupots import LIMBS, _summary, bone_lengths

    rng = np.random.default_rng(3)
    gt = rng.normal(0, 300, (4, 12, 3)) + [0, 0, 4000]
    rows = [{"seq": 1, "occ": np.zeros(12, bool), "gt": g, "ours": g.copy(), "frame_key": (1, k // 2)}
            for k, g in enumerate(gt)]
    s = _summary(rows, "ours")
    assert s["pa_mpjpe_mm"] < 1e-6 and s["mpjpe_mm"] < 1e-6 and s["pck150_pct"] == 100.0
    assert s["depth_order_pct"] == 100.0 and s["pairs"] == 2
    gap = [abs(gt[2 * f, [6, 7], 2].mean() - gt[2 * f + 1, [6, 7], 2].mean()) for f in (0, 1)]  # mid-hips
    buckets = {k: v["pairs"] for k, v in s["depth_order_by_gap_mm"].items()}
    assert list(buckets) == ["0-250", "250-500", "500-inf"] and sum(buckets.values()) == 2
    assert all(v["order_pct"] == 100.0 for v in s["depth_order_by_gap_mm"].values() if v["pairs"])
    assert buckets["0-250"] == sum(g < 250 for g in gap)
    rows[0]["ours"] = rows[0]["ours"] + [0, 0, 400]  # 10 % farther, same pose
    s = _summary(rows, "ours")
    assert s["pa_mpjpe_mm"] < 1e-6 and abs(s["root_depth_err_pct"] - 100 * 0.25 * 400 / gt[0, [6, 7], 2].mean()) < 0.5
    j = np.zeros((1, 12, 3))
    j[0, LIMBS.index("left_hip")] = [0.1, 0, 0]
    j[0, LIMBS.index("left_knee")] = [0.1, 0.4, 0]
    j[0, LIMBS.index("right_knee")] = [0, 0.4, 0]
    b = bone_lengths(j)
    assert abs(b["thigh"][0] - 0.4) < 1e-9 and abs(b["hip width"][0] - 0.1) < 1e-9


def test_mupots_pose_classes_by_joint_angle():
    """eval_mupots.joint_angle: the smaller of the two sides' angles; a seated body counts as hip flexed."""
    from mugcli.train.eval_mupots import LIMBS, _summary, joint_angle

    at = {n: i for i, n in enumerate(LIMBS)}
    j = np.zeros((2, 12, 3))
    for side, x in (("left_", 0.1), ("right_", -0.1)):
        j[:, at[side + "shoulder"]] = [x, -0.5, 0]
        j[:, at[side + "elbow"]] = [x, -0.2, 0]
        j[:, at[side + "wrist"]] = [x, 0.05, 0]
        j[:, at[side + "hip"]] = [x, 0, 0]
        j[:, at[side + "knee"]] = [x, 0.45, 0]  # standing: 180 degrees at hip and knee
        j[:, at[side + "ankle"]] = [x, 0.9, 0]
    j[1, at["left_knee"]] = [0.1, 0, -0.45]  # seated on the left: thigh forward (90 degrees), shin down
    j[1, at["left_ankle"]] = [0.1, 0.45, -0.45]
    np.testing.assert_allclose(joint_angle(j, "shoulder", "hip", "knee"), [180, 90], atol=1e-6)
    np.testing.assert_allclose(joint_angle(j, "hip", "knee", "ankle"), [180, 90], atol=1e-6)
    rows = [{"seq": 1, "occ": np.zeros(12, bool), "gt": g + [0, 0, 4], "ours": g + [0, 0, 4], "frame_key": (1, 0)}
            for g in j]
    by = _summary(rows, "ours")["pa_by_pose_mm"]
    assert {k: v["persons"] for k, v in by.items()} == {"hip flexed": 1, "knee bent": 1, "neither": 1}
    # the seated left thigh points 450 mm toward the camera (-z): counted, right when predicted so, wrong when mirrored
    from mugcli.train.eval_mupots import depth_direction_pct

    right = depth_direction_pct(j * 1000, j * 1000)
    assert right["thigh"] == {"limbs": 1, "right_pct": 100.0} and right["upper arm"]["limbs"] == 0
    flipped = j * 1000 * [1, 1, -1]
    assert depth_direction_pct(flipped, j * 1000)["thigh"]["right_pct"] == 0.0
    assert depth_direction_pct(j * 1000, j * 1000, np.array([True, False]))["thigh"]["limbs"] == 0


@pytest.mark.skipif(not (MUPOTS / "mupots_odd_sequences.npz").is_file(), reason="../shared MuPoTS-3D absent")
def test_mupots_rows_of_the_shipped_network():
    from mugcli.runtime import MugSession
    from mugcli.train.eval_mupots import evaluate_mupots, format_mupots

    assets = load_body_assets()
    m = evaluate_mupots(MugSession(), MUPOTS, assets, every=400)
    assert m["persons"] > 20
    s = m["h36m17"]["centre"]
    assert 30 < s["pa_mpjpe_mm"] < 120 and 40 < s["pck150_pct"] <= 100 and s["pairs"] > 5
    assert set(s["per_joint_pa_mm"]) == set(LAYOUTS["coco17"][5:])
    assert 0 < abs(s["root_depth_bias_median_pct"]) <= s["root_depth_err_median_pct"] + 1e-9  # |median x| <= median |x|
    aligned = m["aligned"]["h36m17"]  # the same people with mug infer --align: nearer their 2D, so not farther in PA
    assert aligned["persons"] == s["persons"] and aligned["pa_mpjpe_mm"] < s["pa_mpjpe_mm"] + 5
    assert "MuPoTS-3D" in "\n".join(format_mupots(m)) and "--align 10" in "\n".join(format_mupots(m))
    assert evaluate_mupots(MugSession(), Path("/nonexistent"), assets) is None
