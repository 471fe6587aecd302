import numpy as np

from mugcli.camera import Camera, make_camera
from mugcli.graph import edges
from mugcli.graph import features as F
from mugcli.graph.features import FEATURE_DIM, build_scene_graph, fill_missing, to_frame
from mugcli.joints import JOINT_INDEX, NUM_JOINTS, ROOT, SKELETON_EDGES


def test_letterbox_frame():
    # 2000 x 1000 image: scale 0.5, centred vertically (offset 250 px)
    np.testing.assert_allclose(to_frame(np.array([[0, 0], [2000, 1000]]), 2000, 1000), [[0, 250], [1000, 750]])


def test_features_shape_and_values(two_people, assets):
    xy, score = two_people
    g = build_scene_graph(xy, score, 1280, 720, assets)
    assert g.joint_features.shape == (2, NUM_JOINTS, FEATURE_DIM) and FEATURE_DIM == 87
    assert g.mesh_features.shape == (2, assets.num_coarse, FEATURE_DIM)
    # (a) frame coordinates in [-1, 1]: pelvis of person 0 at (320, 260) px -> frame (250, 343.75)
    s = 1000 / 1280
    expect = (np.array([320, 260]) * s + [0, (1000 - 720 * s) / 2]) / 500 - 1
    np.testing.assert_allclose(g.joint_features[0, ROOT, :2], expect, atol=1e-6)
    # (c) the standardised pose is scale and translation invariant: person 1 is person 0 scaled and moved
    np.testing.assert_allclose(g.joint_features[0, :, 40:42], g.joint_features[1, :, 40:42], atol=1e-5)
    # (d) template joints are the same for everyone; the default body's pelvis is at the origin
    np.testing.assert_allclose(g.joint_features[0, ROOT, 42:45], 0.0, atol=1e-6)
    # mesh nodes carry their nearest joint's (a) features
    near = assets.nearest_joints[:, 0]
    np.testing.assert_allclose(g.mesh_features[1, :, :2], g.joint_features[1, near, :2])
    # (e) the present flag: everyone is fully present here; a joint under MIN_JOINT_SCORE is not
    e = F.PRESENT_CHANNEL
    assert (g.joint_features[..., e] == 1).all()
    low = score.copy()
    low[0, 5] = 0.0
    g = build_scene_graph(xy, low, 1280, 720, assets)
    assert g.joint_features[0, 5, e] == 0 and g.joint_features[..., e].sum() == 2 * NUM_JOINTS - 1
    np.testing.assert_array_equal(g.mesh_features[0, :, e:], g.joint_features[0][near, e:])
    # joint features only (the person lifter's training data): the same joint features, no mesh or edges
    lite = build_scene_graph(xy, low, 1280, 720, assets, full=False)
    np.testing.assert_array_equal(lite.joint_features, g.joint_features)
    assert lite.mesh_features.shape == (2, 0, FEATURE_DIM) and len(lite.inter_edges) == 0


def _project(points, cam):
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return np.stack([cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy], -1)


def test_ray_features_see_a_panned_person_alike(assets):
    """(f) and (g): a person turned about the camera's vertical axis (a pan, here 28°, to the image's edge) is seen
    by its virtual camera exactly as before; its root ray (g) turns with it; (f) of a person on the optical axis
    is its plain normalised image coordinates."""
    cam = Camera(900.0, 900.0, 640.0, 360.0, 1280, 720, "intrinsics")
    body = assets.template_joints[0].astype(np.float64) + [0.0, 0.0, 6.0]  # root on the optical axis, 6 m
    a = np.deg2rad(28.0)
    pan = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    xy = np.stack([_project(body, cam), _project(body @ pan.T, cam)]).astype(np.float32)
    g = build_scene_graph(xy, np.ones((2, NUM_JOINTS), np.float32), 1280, 720, assets, camera=cam)
    uv, ray = g.joint_features[..., list(F.RAY_CHANNELS[:2])], g.joint_features[..., list(F.RAY_CHANNELS[2:5])]
    np.testing.assert_allclose(uv[0], uv[1], atol=2e-6)
    np.testing.assert_allclose(uv[0], (body[:, :2] / body[:, 2:]).astype(np.float32), atol=2e-6)
    np.testing.assert_allclose(ray[0], np.broadcast_to([0.0, 0.0, 1.0], ray[0].shape), atol=1e-6)
    np.testing.assert_allclose(ray[1, 0], pan[:, 2], atol=1e-6)  # the pan turned the optical axis to pan @ z
    assert abs(g.joint_features[1, ROOT, 0] - g.joint_features[0, ROOT, 0]) > 0.5  # (a) moved far in the frame
    # the default camera (no intrinsics given): 60 degrees across the long side, at the image centre
    g0 = build_scene_graph(xy, np.ones((2, NUM_JOINTS), np.float32), 1280, 720, assets)
    r = F.ray_rotations(xy[:, ROOT], make_camera(1280, 720))
    np.testing.assert_allclose(g0.joint_features[:, 0, list(F.RAY_CHANNELS[2:5])], r[:, 2], atol=1e-6)


def test_border_features_values_and_mirror(assets):
    """(h): exp(-distance / 2D spread) to each image edge, as (left - right, left + right, top, bottom); a joint on or
    beyond an edge reads 1 there; the mirror image swaps left and right, i.e. flips the first channel only."""
    xy = np.array([[[0.0, 100.0], [50.0, 300.0], [700.0, 350.0]]])  # one "person" of 3 joints, 800 x 400 image
    b = F.border_features(xy, 800, 400, np.array([50.0]))
    near = np.exp(-np.array([[0.0, 800, 100, 300], [50, 750, 300, 100], [700, 100, 350, 50]]) / 50.0)
    expect = np.stack([near[:, 0] - near[:, 1], near[:, 0] + near[:, 1], near[:, 2], near[:, 3]], -1)
    np.testing.assert_allclose(b[0], expect, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(b[0, 0, :2], [1.0, 1.0], atol=1e-6)  # on the left edge, far from the right
    outside = F.border_features(np.array([[[-30.0, 420.0]]]), 800, 400, np.array([50.0]))
    np.testing.assert_allclose(outside[0, 0], [1.0, 1.0, np.exp(-420 / 50), 1.0], atol=1e-6)  # beyond left, bottom
    mirrored = F.border_features(xy * [-1, 1] + [800, 0], 800, 400, np.array([50.0]))
    np.testing.assert_allclose(mirrored, b * [-1, 1, 1, 1], atol=1e-7)
    # in the graph: the person's spread is that of (c), and mesh nodes carry their nearest joint's (h)
    rng = np.random.default_rng(3)
    pose = (rng.uniform(100, 500, (1, NUM_JOINTS, 2))).astype(np.float32)
    g = build_scene_graph(pose, np.ones((1, NUM_JOINTS), np.float32), 640, 480, assets)
    c = pose - pose.mean(1, keepdims=True)
    spread = np.sqrt((c ** 2).mean())
    h = list(F.BORDER_CHANNELS)
    np.testing.assert_allclose(g.joint_features[..., h], F.border_features(pose, 640, 480, [spread]), atol=1e-6)
    np.testing.assert_array_equal(g.mesh_features[0][:, h], g.joint_features[0][assets.nearest_joints[:, 0]][:, h])


def test_ray_rotations_are_rotations_onto_the_ray():
    cam = Camera(1000.0, 800.0, 500.0, 400.0, 1000, 800, "intrinsics")
    xy = np.array([[500.0, 400.0], [0.0, 0.0], [990.0, 120.0], [30.0, 790.0]])
    r = F.ray_rotations(xy, cam)
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    rays = np.stack([(xy[:, 0] - 500) / 1000, (xy[:, 1] - 400) / 800, np.ones(4)], 1)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, rays / np.linalg.norm(rays, axis=1, keepdims=True)),
                               np.broadcast_to([0.0, 0.0, 1.0], (4, 3)), atol=1e-12)
    np.testing.assert_allclose(r[:, 0, 1], 0.0, atol=1e-12)  # the virtual x axis stays level
    np.testing.assert_allclose(r[0], np.eye(3), atol=1e-12)  # at the principal point: the camera itself


def test_inter_human_edges_root_pairs_and_epsilon():
    xy = np.zeros((3, NUM_JOINTS, 2), np.float32)
    xy[1] = 100  # person 1: every joint 141 px from every joint of person 0 (< 200)
    xy[2] = 900  # person 2: far from both
    present = np.ones((3, NUM_JOINTS), bool)
    full = edges.inter_human_edges(xy, present, 200.0, "full")
    roots = edges.inter_human_edges(xy, present, 200.0, "root")
    assert {tuple(e) for e in roots} == {(ROOT, NUM_JOINTS + ROOT), (ROOT, 2 * NUM_JOINTS + ROOT),
                                         (NUM_JOINTS + ROOT, 2 * NUM_JOINTS + ROOT)}
    # every joint of person 0 is within epsilon of every joint of person 1, none of person 2
    assert len(full) == NUM_JOINTS * NUM_JOINTS + 2
    assert len(edges.inter_human_edges(xy, present, 200.0, "none")) == 0
    present[1, 3] = False  # an absent joint makes no epsilon edges
    assert len(edges.inter_human_edges(xy, present, 200.0, "full")) == NUM_JOINTS * (NUM_JOINTS - 1) + 2


def test_inter_human_edges_are_every_close_pair_of_seen_joints_in_order():
    """Against the plain definition (every pair of joints of different people, both seen, closer than epsilon, plus
    every pair of roots, row-major), on random scenes: crowds, far apart, ties on integer pixels, nobody seen."""
    rng = np.random.default_rng(3)
    for trial in range(60):
        n = int(rng.integers(0, 9))
        spread = float(rng.choice([40.0, 300.0, 1000.0]))
        xy = rng.uniform(0, spread, (n, NUM_JOINTS, 2)) + rng.uniform(0, 1000 - spread, (n, 1, 2))
        if trial % 3 == 0:
            xy = np.round(xy)
        present = rng.random((n, NUM_JOINTS)) < rng.choice([0.0, 0.6, 1.0])
        eps = float(rng.choice([0.0, 25.0, 60.0, 3000.0]))
        flat, ok = xy.reshape(-1, 2), present.reshape(-1)
        person = np.repeat(np.arange(n), NUM_JOINTS)
        d = np.linalg.norm(flat[:, None] - flat[None], axis=-1)
        pairs = (d < eps) & ok[:, None] & ok[None] & (person[:, None] < person[None])
        pa, pb = np.triu_indices(n, k=1)
        pairs[pa * NUM_JOINTS + ROOT, pb * NUM_JOINTS + ROOT] = True
        got = edges.inter_human_edges(xy, present, eps, "full")
        assert got.dtype == np.int64 and got.shape[1:] == (2,)
        np.testing.assert_array_equal(got, np.argwhere(pairs))


def test_scaled_laplacian_of_a_path():
    a = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], np.float32)
    lap = edges.scaled_laplacian(a)
    np.testing.assert_allclose(lap[0, 1], -1 / np.sqrt(2), rtol=1e-6)
    assert lap[0, 0] == 0 and lap[0, 2] == 0
    assert np.linalg.eigvalsh(lap).min() >= -1 - 1e-6  # spectrum of L - I lies in [-1, 1]


def test_scene_laplacian_is_the_whole_operator_to_the_bit(assets):
    """edges.scene_laplacian, made a person's block at a time: the scaled Laplacian of the whole scene adjacency,
    the same float32 bits, with missing joints, epsilon edges and one person alone."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 12):
        xy = (rng.uniform(100, 900, (n, 1, 2)) + rng.normal(0, 40, (n, NUM_JOINTS, 2))).astype(np.float32)
        score = (rng.uniform(0, 1, (n, NUM_JOINTS)) > 0.15).astype(np.float32)
        g = build_scene_graph(xy, score, 1000, 800, assets)
        whole = edges.scaled_laplacian(edges.scene_joint_adjacency(n, g.inter_edges))
        np.testing.assert_array_equal(g.joint_laplacian, whole)
        assert g.joint_laplacian.shape == (n * NUM_JOINTS,) * 2 and (g.joint_laplacian == g.joint_laplacian.T).all()
        if n > 1:
            assert len(g.inter_edges) >= n * (n - 1) // 2  # at least the root-root edges


def test_scene_adjacency_blocks(two_people, assets):
    xy, score = two_people
    g = build_scene_graph(xy, score, 1280, 720, assets, inter="none")
    block = g.joint_laplacian[:NUM_JOINTS, NUM_JOINTS:]
    assert not block.any()
    assert (g.joint_laplacian[:NUM_JOINTS, :NUM_JOINTS] != 0).sum() == 2 * len(SKELETON_EDGES)


def test_missing_joints_filled_from_ancestors():
    xy = np.arange(NUM_JOINTS * 2, dtype=np.float32).reshape(1, NUM_JOINTS, 2)
    present = np.ones((1, NUM_JOINTS), bool)
    lw, le, ls = JOINT_INDEX["left_wrist"], JOINT_INDEX["left_elbow"], JOINT_INDEX["left_shoulder"]
    present[0, [lw, le]] = False
    out = fill_missing(xy, present)
    np.testing.assert_array_equal(out[0, lw], xy[0, ls])
    np.testing.assert_array_equal(out[0, le], xy[0, ls])
    present[0, ROOT] = False  # the root has no ancestor: mean of the present joints
    out = fill_missing(xy, present)
    np.testing.assert_allclose(out[0, ROOT], xy[0][present[0]].mean(0))


def test_mesh_graph_constants(assets):
    a = edges.mesh_adjacency(assets.coarse_faces, assets.num_coarse)
    assert (a == a.T).all() and a.sum(1).min() >= 3  # closed mesh: every vertex has >= 3 neighbours
    m = edges.joint_to_mesh(assets.nearest_joints)
    np.testing.assert_allclose(m.sum(1), 1.0)


def test_whole_pose_forms(two_people, assets):
    xy, score = two_people
    ours = build_scene_graph(xy, score, 1280, 720, assets)
    paper = build_scene_graph(xy, score, 1280, 720, assets, whole_pose="frame")
    # standardised (b): every node carries the person's whole (c) pose, scale invariant across the two people
    np.testing.assert_allclose(ours.joint_features[0, 5, 2:40], ours.joint_features[0, :, 40:42].reshape(-1), atol=1e-6)
    np.testing.assert_allclose(ours.mesh_features[1, 7, 2:40], ours.mesh_features[0, 7, 2:40], atol=1e-5)
    # the paper's (b): the whole pose in the 1000-px frame, i.e. every joint's (a)
    np.testing.assert_allclose(paper.joint_features[0, 5, 2:40], paper.joint_features[0, :, :2].reshape(-1), atol=1e-6)
    np.testing.assert_array_equal(ours.joint_features[..., 40:], paper.joint_features[..., 40:])


def test_mesh_features_left_out_change_nothing_else(assets):
    """mesh=False (a network without the GCN pose branches): no mesh features, the same joint features and graph."""
    rng = np.random.default_rng(4)
    xy = rng.uniform(0, 600, (3, 19, 2)).astype(np.float32)
    score = rng.uniform(0.0, 1.0, (3, 19)).astype(np.float32)
    full, lean = (build_scene_graph(xy, score, 640, 480, assets, mesh=m) for m in (True, False))
    assert full.mesh_features.shape == (3, assets.num_coarse, FEATURE_DIM)
    assert lean.mesh_features.shape == (3, 0, FEATURE_DIM)
    np.testing.assert_array_equal(lean.joint_features, full.joint_features)
    np.testing.assert_array_equal(lean.joint_laplacian, full.joint_laplacian)
    np.testing.assert_array_equal(lean.inter_edges, full.inter_edges)
