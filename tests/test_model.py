import numpy as np
import pytest

torch = pytest.importorskip("torch")

import mugcli.model as M  # noqa: E402
from mugcli.body import DEFAULT_ASSETS  # noqa: E402
from mugcli.errors import MugError  # noqa: E402
from mugcli.graph.features import FEATURE_DIM, OLD_FEATURE_DIMS, PERSON_CHANNELS, build_scene_graph  # noqa: E402
from mugcli.joints import NUM_JOINTS  # noqa: E402
from mugcli.model import MugConfig, MugNet, count_parameters  # noqa: E402
from mugcli.models import file_sha256  # noqa: E402
from mugcli.runtime import MugSession  # noqa: E402
from mugcli.train.export import export_onnx  # noqa: E402
from mugcli.train.surgery import add_lifter_blocks, drop_pose_gcn, widen_features  # noqa: E402


def assert_same_output(actual, desired):
    """Outputs of two float32 computations of one function in different summation orders (zero weights for extra
    inputs, another batch, sparse kernels, another CPU's vector width or thread count): equal to 1e-4 relative and
    to 1e-5 of the output's largest magnitude. Measured differences: below 1e-6 of the largest magnitude."""
    actual, desired = (x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x) for x in (actual, desired))
    np.testing.assert_allclose(actual, desired, rtol=1e-4, atol=1e-5 * float(np.abs(desired).max()))


def randomise_heads(net):
    """The output heads start at zero; give them random weights so comparisons see real values."""
    for head in (net.depth_out, net.joints_out, net.mesh_out.lin):
        torch.nn.init.normal_(head.weight, std=0.05)
    if net.scene is not None:
        torch.nn.init.normal_(net.scene.out.weight, std=0.05)
    return net


@pytest.fixture(scope="module")
def net(assets):
    torch.manual_seed(0)
    return randomise_heads(MugNet.from_assets(assets, MugConfig(scene_width=32, scene_layers=2))).eval()


def run(net, g):
    with torch.no_grad():
        return net(*(torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)))


def test_fresh_network_predicts_zero_offsets(assets):
    g = random_graph(np.random.default_rng(2), 2, assets)
    d, j, v = run(MugNet.from_assets(assets, MugConfig(depth_head="direct", person_width=0)), g)
    assert float(v.abs().max()) == 0.0 and np.allclose(d.numpy(), M.DIRECT_DEPTH_BIAS)


def test_with_zeroed_pose_heads_the_output_is_the_person_lifters(net, assets):
    g = random_graph(np.random.default_rng(4), 3, assets)
    torch.manual_seed(1)
    fresh = MugNet.from_assets(assets).eval()
    fresh.reset_pose_heads()
    _, j, v = run(fresh, g)
    jf = fresh.lifter_channels(torch.as_tensor(g.joint_features)).clone()
    with torch.no_grad():
        j0, v0 = fresh.person(jf)
    assert float(v0.abs().max()) > 0
    assert_same_output(j, j0)
    assert_same_output(v, v0)
    # the lifter reads the present flags (channel 5 of the ray forms'): marking a joint absent changes its output
    jf[0, 7, 5] = 0.0
    with torch.no_grad():
        assert not torch.allclose(fresh.person(jf)[1][0], v0[0])


@pytest.mark.parametrize("mirror", [False, True])
def test_the_ray_lifter_turns_with_the_person(assets, mirror):
    """The ray lifter sees a person panned about the camera's vertical axis (28°, to the image's edge) as before:
    with the ray direction's input weights at zero (the only input that differs) its pose is the first one turned
    by the pan, exactly, mirror averaging or not. The frame lifter's is not."""
    from mugcli.camera import Camera

    cam = Camera(900.0, 900.0, 640.0, 360.0, 1280, 720, "intrinsics")
    body = assets.template_joints[0].astype(np.float64) + [0.2, 0.3, 6.0]
    a = np.deg2rad(28.0)
    pan = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    pts = np.stack([body, body @ pan.T])
    xy = np.stack([900 * pts[..., 0] / pts[..., 2] + 640, 900 * pts[..., 1] / pts[..., 2] + 360], -1)
    g = build_scene_graph(xy.astype(np.float32), np.ones((2, 19), np.float32), 1280, 720, assets, camera=cam)
    for form in ("ray", "frame"):
        torch.manual_seed(5)
        net = MugNet.from_assets(assets, MugConfig(pose_gcn=False, lifter_input=form, mirror_average=mirror)).eval()
        for p in net.person.parameters():
            p.data += 0.02 * torch.randn_like(p)  # not the fresh init's near-zero output
        if form == "ray":
            ray = slice(2 * NUM_JOINTS, 2 * NUM_JOINTS + 3)  # the ray direction's columns (PersonLifter.inputs)
            net.person.inp[0].weight.data[:, ray] = 0.0
        _, j, v = run(net, g)
        p = torch.as_tensor(pan.T, dtype=torch.float32)
        assert float(j.abs().max()) > 0.1
        if form == "ray":  # to float32 rounding: 1e-5 of the pose's size (measured: < 1e-6 of it)
            assert_same_output(j[1], j[0] @ p)
            assert_same_output(v[1], v[0] @ p)
        else:
            assert float((j[1] - j[0] @ p).abs().max()) > 1e-3


def test_ray_axes_match_the_features_rotations():
    from mugcli.camera import Camera
    from mugcli.graph.features import ray_rotations

    cam = Camera(1000.0, 800.0, 500.0, 400.0, 1000, 800, "intrinsics")
    r = ray_rotations(np.array([[500.0, 400.0], [0.0, 0.0], [990.0, 120.0], [30.0, 790.0]]), cam)
    np.testing.assert_allclose(M.ray_axes(torch.as_tensor(r[:, 2])).numpy(), r, atol=1e-6)


def test_deepened_person_lifter_computes_the_same_then_learns(assets):
    """surgery.add_lifter_blocks: the appended blocks add almost nothing, and they get gradients (they can learn)."""
    from mugcli.model import PersonLifter

    torch.manual_seed(2)
    lifter = PersonLifter(19, assets.num_coarse, 64, 2).eval()
    x = torch.as_tensor(random_graph(np.random.default_rng(5), 3, assets).joint_features[..., list(PERSON_CHANNELS)])
    with torch.no_grad():
        j0, v0 = lifter(x)
    add_lifter_blocks(lifter, 4)
    assert len(lifter.blocks) == 4
    j1, v1 = lifter(x)
    assert float((v1 - v0).abs().max()) < 1e-3 * float(v0.abs().max())
    assert float((j1 - j0).abs().max()) < 1e-3 * float(j0.abs().max())
    v1.square().sum().backward()
    for k in (2, 3):
        assert float(lifter.blocks[k][0].weight.grad.abs().max()) > 0
        assert float(lifter.blocks[k][4].weight.grad.abs().max()) > 0


@pytest.mark.parametrize("old_dim", OLD_FEATURE_DIMS)
def test_widened_features_compute_the_same(assets, old_dim):
    """A network made for 75 or 76 features (before the present flag, before the ray channels) widened to today's
    gives the same outputs, whatever the new channels hold."""
    torch.manual_seed(2)
    old = randomise_heads(MugNet.from_assets(assets, MugConfig(feature_dim=old_dim, person_width=0))).eval()
    new = MugNet.from_assets(assets, MugConfig(person_width=0)).eval()
    new.load_state_dict(widen_features(old.state_dict(), old_dim, FEATURE_DIM, old.cfg.cheb_k))
    g = random_graph(np.random.default_rng(5), 2, assets)
    jf, mf = g.joint_features.copy(), g.mesh_features.copy()
    jf[..., old_dim:], mf[..., old_dim:] = 7.0, -3.0
    with torch.no_grad():
        a = old(torch.as_tensor(jf[..., :old_dim]), torch.as_tensor(mf[..., :old_dim]),
                torch.as_tensor(g.joint_laplacian))
        b = new(torch.as_tensor(jf), torch.as_tensor(mf), torch.as_tensor(g.joint_laplacian))
    for x, y in zip(a, b):
        assert_same_output(y, x)


def test_scaled_depth_head_is_inverse_to_the_persons_2d_size(assets):
    """A fresh scaled head gives D~ = exp(bias) / s, s the RMS spread of the joints in the [-1, 1] frame:
    the same pose half as big in the image (twice as far) gets twice the depth measure."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(300, 700, (1, 19, 2)).astype(np.float32)
    centre = xy.mean(1, keepdims=True)
    both = np.concatenate([xy, centre + 0.5 * (xy - centre)])  # (2, 19, 2)
    g = build_scene_graph(both, np.ones((2, 19), np.float32), 1000, 1000, assets)
    d = run(MugNet.from_assets(assets), g)[0].numpy()
    frame = xy[0] / 500.0  # 1000 x 1000 image: frame = pixels; [-1, 1] units are pixels / 500
    spread = np.sqrt(((frame - frame.mean(0)) ** 2).mean())
    np.testing.assert_allclose(d, [np.exp(M.SCALED_DEPTH_BIAS) / spread, 2 * np.exp(M.SCALED_DEPTH_BIAS) / spread],
                               rtol=1e-5)


def random_graph(rng, n, assets):
    xy = rng.uniform(0, 1000, (n, 19, 2)).astype(np.float32)
    score = rng.uniform(0, 1, (n, 19)).astype(np.float32)
    return build_scene_graph(xy, score, 1280, 960, assets)


def test_parameter_count(net, assets):
    gcn = count_parameters(MugNet.from_assets(assets, MugConfig(person_width=0)))
    assert 1.8e6 < gcn < 2.6e6  # the paper: about 2.3 M
    w, j, vc = 1024, 19, assets.num_coarse  # the ray_border_centre_exact lifter's inputs: 7J + 6 (PersonLifter.inputs)
    lifter = (7 * j + 6) * w + 3 * w + 4 * (w * w + 3 * w) + (w + 1) * 3 * (j + vc)
    d = 32  # the fixture's scene depth module, 2 layers
    layer = 4 * d + (3 * d * d + 3 * d) + (d * d + d) + (2 * d * d + 2 * d) + (2 * d * d + d)
    scene = (7 * j + 7) * d + d + w * d + d + 2 * layer + 2 * d + d + 1
    assert count_parameters(net) == gcn + lifter + scene


def test_sparse_and_dense_operators_agree(net, assets):
    g = random_graph(np.random.default_rng(1), 3, assets)
    args = [torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)]
    with torch.no_grad():
        dense = net(*args)
        net.use_sparse_mesh(True)
        sparse = net(args[0], args[1], args[2].to_sparse())
        net.use_sparse_mesh(False)
    for a, b in zip(dense, sparse):
        assert_same_output(b, a)


def test_torch_and_onnx_agree_for_1_2_and_7_people(net, assets, tmp_path):
    path = tmp_path / "mug.onnx"
    export_onnx(net, path, trained=False, step=0, assets_sha256=file_sha256(DEFAULT_ASSETS))
    onnx_net = MugSession(path, DEFAULT_ASSETS)
    assert not onnx_net.trained
    rng = np.random.default_rng(0)
    for n in (1, 2, 7):
        g = random_graph(rng, n, assets)
        out = onnx_net(g)
        with torch.no_grad():
            ref = net(*(torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)))
        assert out.vertices.shape == (n, assets.num_coarse, 3) and out.joints.shape == (n, NUM_JOINTS, 3)
        assert out.depth_measure.shape == (n,)
        for a, b, least in zip((out.depth_measure, out.joints, out.vertices), ref, (1e-4, 1e-3, 1e-3)):
            assert np.abs(b.numpy()).max() > least  # real values, not the zero-initialised heads
            np.testing.assert_allclose(a, b.numpy(), atol=2e-4, rtol=1e-3)


def test_one_call_for_several_images_gives_each_image_its_own_output(net, assets, tmp_path):
    """MugSession.run_many: several images' people in one call (block-diagonal joint graph, scene_id keeping the
    scene depth module's attention within each image) = each image run alone, to float rounding; an empty image and
    a group split at BATCH_PEOPLE on the way."""
    from mugcli import runtime

    path = tmp_path / "mug.onnx"
    export_onnx(net, path, trained=False, step=0, assets_sha256=file_sha256(DEFAULT_ASSETS))
    onnx_net = MugSession(path, DEFAULT_ASSETS)
    assert onnx_net.batches and "scene_id" in onnx_net.inputs
    rng = np.random.default_rng(2)
    graphs = [random_graph(rng, n, assets) for n in (3, 1, 0, 4, 2, 5)]
    alone = [onnx_net(g) for g in graphs]
    for cap in (32, 6):  # 6: the groups (3, 1), (4, 2), (5)
        old = runtime.BATCH_PEOPLE
        runtime.BATCH_PEOPLE = cap
        try:
            together = onnx_net.run_many(graphs)
        finally:
            runtime.BATCH_PEOPLE = old
        for g, a, b in zip(graphs, alone, together):
            assert b.vertices.shape == (g.num_people, assets.num_coarse, 3)
            for x, y in zip((a.depth_measure, a.joints, a.vertices), (b.depth_measure, b.joints, b.vertices)):
                np.testing.assert_allclose(y, x, atol=1e-5, rtol=1e-4)
    # the scene module does read the other people of its image: the same person in another scene differs
    two = onnx_net.run_many([graphs[0], graphs[3]])
    mixed = onnx_net._run(np.concatenate([graphs[0].joint_features, graphs[3].joint_features]),
                          np.concatenate([graphs[0].mesh_features, graphs[3].mesh_features]),
                          np.pad(graphs[0].joint_laplacian, (0, len(graphs[3].joint_laplacian))),
                          np.zeros(7, np.int64))
    assert np.abs(mixed.depth_measure[:3] - two[0].depth_measure).max() > 1e-6


def test_people_do_not_leak_without_inter_edges(assets):
    torch.manual_seed(0)
    net = randomise_heads(MugNet.from_assets(assets, MugConfig(hidden=32))).eval()
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 1000, (2, 19, 2)).astype(np.float32)
    g2 = build_scene_graph(xy, np.ones((2, 19), np.float32), 1000, 1000, assets, inter="none")
    g1 = build_scene_graph(xy[:1], np.ones((1, 19), np.float32), 1000, 1000, assets, inter="none")
    with torch.no_grad():
        a = net(*(torch.as_tensor(x) for x in (g2.joint_features, g2.mesh_features, g2.joint_laplacian)))
        b = net(*(torch.as_tensor(x) for x in (g1.joint_features, g1.mesh_features, g1.joint_laplacian)))
    assert np.abs(a[2][0].numpy()).max() > 1e-3
    assert_same_output(a[2][0], b[2][0])
    # with root-to-root edges, person 1 changes person 0's result
    g2r = build_scene_graph(xy, np.ones((2, 19), np.float32), 1000, 1000, assets, inter="root")
    with torch.no_grad():
        c = net(*(torch.as_tensor(x) for x in (g2r.joint_features, g2r.mesh_features, g2r.joint_laplacian)))
    assert np.abs(c[2][0].numpy() - b[2][0].numpy()).max() > 1e-4


@pytest.mark.parametrize("old_dim", OLD_FEATURE_DIMS)
def test_a_network_from_before_new_features_is_refused_as_onnx_and_reexported_from_its_checkpoint(assets, tmp_path,
                                                                                                 old_dim):
    """An ONNX network with fewer node features (made before features.py's (e), or (f) and (g), or (h)) is refused at
    load with a one-line MugError, but one from just before (i) (85 features) runs on the first 85 (runtime.py);
    `mug export` of its checkpoint widens it (zero weights for the new channels) and the new file computes what the
    old network did from the old channels."""
    from dataclasses import asdict

    from mugcli.graph.features import CENTRE_CHANNEL, EXACT_CHANNEL
    from mugcli.joints import JOINT_NAMES
    from mugcli.train.export import export_checkpoint

    torch.manual_seed(3)
    old = randomise_heads(MugNet.from_assets(assets, MugConfig(feature_dim=old_dim, person_width=0))).eval()
    export_onnx(old, tmp_path / "old.onnx", trained=True, step=1, assets_sha256="")
    if old_dim not in (CENTRE_CHANNEL, EXACT_CHANNEL):
        with pytest.raises(MugError, match="not a MUG network for this mugcli") as err:
            MugSession(tmp_path / "old.onnx")
        assert "\n" not in str(err.value)
    torch.save({"model": old.state_dict(), "model_config": asdict(old.cfg), "joint_names": list(JOINT_NAMES),
                "step": 1}, tmp_path / "old.pt")
    assert export_checkpoint(tmp_path / "old.pt", tmp_path / "new.onnx", weights_out=tmp_path / "w" / "new.pt") \
        == tmp_path / "w" / "new.pt"
    assert (tmp_path / "w" / "new.pt").is_file() and not (tmp_path / "new.pt").exists()
    g = random_graph(np.random.default_rng(6), 2, assets)
    out = MugSession(tmp_path / "new.onnx")(g)
    with torch.no_grad():
        ref = old(torch.as_tensor(g.joint_features[..., :old_dim]), torch.as_tensor(g.mesh_features[..., :old_dim]),
                  torch.as_tensor(g.joint_laplacian))
    outs = [out] + ([MugSession(tmp_path / "old.onnx")(g)] if old_dim in (CENTRE_CHANNEL, EXACT_CHANNEL) else [])
    for o in outs:
        for a, b in zip((o.depth_measure, o.joints, o.vertices), ref):  # float16 weights in the new file
            assert np.abs(b.numpy()).max() > 1e-3
            np.testing.assert_allclose(a, b.numpy(), atol=2e-3 * float(b.abs().max()), rtol=1e-2)


def _stack(graphs):
    """Graphs of several scenes as one training batch: features stacked, joint operators block-diagonal."""
    lap = torch.block_diag(*(torch.as_tensor(g.joint_laplacian) for g in graphs))
    jf = torch.as_tensor(np.concatenate([g.joint_features for g in graphs]))
    mf = torch.as_tensor(np.concatenate([g.mesh_features for g in graphs]))
    sid = torch.as_tensor(np.concatenate([np.full(g.num_people, k) for k, g in enumerate(graphs)]))
    return jf, mf, lap, sid


def test_scene_depth_reads_only_its_scene_and_starts_at_zero(assets):
    """The scene depth module (model.py SceneDepth): a fresh one adds nothing; once trained (random head here)
    a person's depth depends on the other people of its scene, and, given scene_id, on no one else's."""
    torch.manual_seed(3)
    cfg = MugConfig(hidden=32, person_width=64, scene_width=32, scene_layers=2)
    net = randomise_heads(MugNet.from_assets(assets, cfg)).eval()
    torch.nn.init.zeros_(net.scene.out.weight)  # as a fresh module
    rng = np.random.default_rng(6)
    a, b = random_graph(rng, 2, assets), random_graph(rng, 3, assets)
    with torch.no_grad():
        d0 = run(net, a)[0]
        plain = MugNet.from_assets(assets, MugConfig(hidden=32, person_width=64)).eval()
        plain.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("scene.")})
        torch.testing.assert_close(run(plain, a)[0], d0)  # zero correction at first
        torch.nn.init.normal_(net.scene.out.weight, std=0.5)
        alone = run(net, a)[0]
        assert not torch.allclose(alone, d0, rtol=1e-3)
        batch = net(*_stack([a, b]))[0]
        assert_same_output(batch[:2], alone)
        b2 = random_graph(rng, 3, assets)
        assert_same_output(net(*_stack([a, b2]))[0][:2], alone)
        # without scene_id everyone is one scene: the other people change a person's depth
        jf, mf, lap, _ = _stack([a, b])
        assert not torch.allclose(net(jf, mf, lap)[0][:2], alone, rtol=1e-4)


def test_scene_depth_alone_mode_sees_no_one_else(assets):
    """scene_mode "self" (the ablation): a person's depth is the same with or without the others."""
    torch.manual_seed(4)
    cfg = MugConfig(hidden=32, person_width=64, scene_width=32, scene_layers=2, scene_mode="self")
    net = randomise_heads(MugNet.from_assets(assets, cfg)).eval()
    torch.nn.init.normal_(net.scene.out.weight, std=0.5)
    rng = np.random.default_rng(7)
    a, b = random_graph(rng, 2, assets), random_graph(rng, 3, assets)
    jf, mf, lap, _ = _stack([a, b])
    with torch.no_grad():
        assert_same_output(net(jf, mf, lap)[0][:2], run(net, a)[0])


def _flip_xy(g, width, flip):
    xy, score = g
    xy = xy[:, list(flip)].copy()
    xy[..., 0] = width - xy[..., 0]
    return xy, score[:, list(flip)]


def test_coarse_mirror_map_mirrors_the_symmetric_rest_body(assets):
    idx, w = assets.coarse_mirror()
    rest = assets.rest_vertices[assets.coarse_index]
    mirrored = (rest[idx] * w[..., None]).sum(1)  # where each vertex's mirror image lies, from the coarse body
    err = np.linalg.norm(mirrored - rest * [-1, 1, 1], axis=1)
    assert np.median(err) < 1e-4 and err.mean() < 3e-3  # exact where the coarse mesh is symmetric, ~2 mm on average
    assert np.allclose(w.sum(1), 1.0, atol=1e-5)


def test_without_the_pose_gcn_the_outputs_are_the_same_and_onnx_has_no_mesh_input(assets, tmp_path):
    torch.manual_seed(3)
    full = randomise_heads(MugNet.from_assets(assets, MugConfig(scene_width=32, scene_layers=2))).eval()
    g = random_graph(np.random.default_rng(5), 3, assets)
    with pytest.raises(ValueError, match="not zero"):
        drop_pose_gcn(full)
    full.reset_pose_heads()
    ref = run(full, g)
    small = drop_pose_gcn(full)
    assert not small.cfg.pose_gcn and small.mesh_blocks is None
    for a, b in zip(run(small, g), ref):
        assert_same_output(a, b)
    path = tmp_path / "small.onnx"
    export_onnx(small, path, trained=False, step=0, assets_sha256=file_sha256(DEFAULT_ASSETS))
    onnx_net = MugSession(path, DEFAULT_ASSETS)
    assert onnx_net.inputs == ["joint_features", "joint_laplacian", "scene_id"] and onnx_net.batches
    out = onnx_net(g)
    for a, b in zip((out.depth_measure, out.joints, out.vertices), ref):
        np.testing.assert_allclose(a, b.numpy(), atol=2e-4, rtol=1e-3)


def test_int8_export_quantises_the_matrix_products_and_computes_nearly_the_same(assets, tmp_path):
    """`mug export --weights int8` (the default): the person lifter's blocks in 8 bits (onnxruntime's dynamic
    quantisation), a smaller file that MugSession runs, its outputs those of the float32 network to the quantisation's
    error; the metadata says how the weights are stored."""
    import onnx

    torch.manual_seed(3)
    net = drop_pose_gcn(MugNet.from_assets(assets, MugConfig(scene_width=32, scene_layers=2)).eval())
    g = random_graph(np.random.default_rng(5), 3, assets)
    paths = {w: tmp_path / f"{w}.onnx" for w in ("float32", "int8")}
    for w, path in paths.items():
        export_onnx(net, path, trained=False, step=0, assets_sha256=file_sha256(DEFAULT_ASSETS), weights=w)
    m = onnx.load(paths["int8"])
    ops = {n.op_type for n in m.graph.node}
    # each product's input quantised per person (export.row_scales), not with one scale for the call
    assert "MatMulInteger" in ops and "DynamicQuantizeLinear" not in ops and "MatMulIntegerToFloat" not in ops
    inits = {i.name: i for i in m.graph.initializer}
    quantised = [n for n in m.graph.node if n.op_type == "MatMulInteger"]
    # the lifter's residual blocks (2 products each; twice that with the mirror pass), nothing else (INT8_NODES)
    assert len(quantised) == 2 * net.cfg.person_blocks and all(n.name.startswith("/blocks.") for n in quantised)
    weights = [onnx.numpy_helper.to_array(inits[n.input[1]]) for n in quantised]
    assert all(w.dtype == np.uint8 and w.shape == (1024, 1024) for w in weights)  # uint8 x uint8: exact on any CPU
    meta = {p.key: p.value for p in m.metadata_props}
    assert meta["mug.weights"] == "int8" and meta["mug.activation_scale"] == "row"
    assert paths["int8"].stat().st_size < 0.5 * paths["float32"].stat().st_size
    ref, out = MugSession(paths["float32"], DEFAULT_ASSETS)(g), MugSession(paths["int8"], DEFAULT_ASSETS)(g)
    for k in ("depth_measure", "joints", "vertices"):
        a, b = getattr(out, k), getattr(ref, k)
        assert np.abs(a - b).max() < 0.05 * np.abs(b).max(), k
    assert not np.array_equal(out.vertices, ref.vertices)  # quantised: not the float32 numbers
    # per person: a person's result does not depend on who else is in the call, so images may share calls
    int8 = MugSession(paths["int8"], DEFAULT_ASSETS)
    graphs = [random_graph(np.random.default_rng(s), k, assets) for s, k in ((7, 1), (8, 4), (9, 2))]
    assert int8.batches
    old = onnx.load(paths["int8"])  # an int8 network from before row_scales: its images run one call each
    kept = [p for p in old.metadata_props if p.key != "mug.activation_scale"]
    del old.metadata_props[:]
    old.metadata_props.extend(kept)
    onnx.save(old, tmp_path / "old_int8.onnx")
    assert not MugSession(tmp_path / "old_int8.onnx", DEFAULT_ASSETS).batches
    for a, b in zip(int8.run_many(graphs), [int8(x) for x in graphs]):
        for k in ("depth_measure", "joints", "vertices"):
            np.testing.assert_allclose(getattr(a, k), getattr(b, k), atol=1e-5, rtol=1e-4)
    with pytest.raises(MugError, match="weights"):
        export_onnx(net, tmp_path / "x.onnx", trained=False, step=0, assets_sha256="", weights="int4")
    # the paper's network has no person lifter: its weights stay float16, and the file says so
    paper = MugNet.from_assets(assets, MugConfig(person_width=0, scene_width=0)).eval()
    export_onnx(paper, tmp_path / "paper.onnx", trained=False, step=0, assets_sha256="", weights="int8")
    m = onnx.load(tmp_path / "paper.onnx")
    assert {p.key: p.value for p in m.metadata_props}["mug.weights"] == "float16"
    assert not any(n.op_type == "MatMulInteger" for n in m.graph.node)


def test_mirror_averaged_pose_is_mirror_symmetric(assets, tmp_path):
    """With mirror_average, the pose lifted from the mirror image is the mirror of the pose: exact for the joints
    (a permutation), to the coarse mirror map's error (~2 mm) for the vertices. Without it, a random lifter is not."""
    from dataclasses import replace

    from mugcli.joints import FLIP_INDEX

    torch.manual_seed(4)
    net = MugNet.from_assets(assets, MugConfig(pose_gcn=False)).eval()
    rng = np.random.default_rng(6)
    xy = rng.uniform(200, 1000, (2, 19, 2)).astype(np.float32)
    score = rng.uniform(0.5, 1, (2, 19)).astype(np.float32)
    g = build_scene_graph(xy, score, 1280, 1280, assets)
    fx, fs = _flip_xy((xy, score), 1280, FLIP_INDEX)
    gm = build_scene_graph(fx, fs, 1280, 1280, assets)

    def asymmetry(model):
        """Largest difference between the pose and its mirror image's mirrored back, over the pose's size."""
        _, j, v = run(model, g)
        _, jm, vm = run(model, gm)
        jb, vb = model.mirror_pose(jm, vm)  # the mirror image's pose, mirrored back
        return (float((j - jb).abs().max() / j.abs().max()),
                float((v - vb)[:, exact].abs().max() / v[:, exact].abs().max()))

    w, k = net.mirror_weight.max(1)
    single = w > 1 - 1e-6  # vertices whose mirror image is one vertex ...
    exact = single & single[net.mirror_index[torch.arange(len(k)), k]]  # ... whose mirror image is one vertex
    assert 200 < int(exact.sum()) < assets.num_coarse
    j_plain, v_plain = asymmetry(net)
    net.cfg = replace(net.cfg, mirror_average=True)
    j_avg, v_avg = asymmetry(net)
    assert j_plain > 1e-3 and v_plain > 1e-3
    assert j_avg < 1e-5 and v_avg < 1e-5  # float32 rounding (measured: < 1e-6)
    path = tmp_path / "mirror.onnx"
    export_onnx(net, path, trained=False, step=0, assets_sha256=file_sha256(DEFAULT_ASSETS))
    out, ref = MugSession(path, DEFAULT_ASSETS)(g), run(net, g)
    for a, b in zip((out.depth_measure, out.joints, out.vertices), ref):
        np.testing.assert_allclose(a, b.numpy(), atol=2e-4, rtol=1e-3)
