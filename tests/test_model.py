import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mugcli.graph.features import build_scene_graph  # noqa: E402
from mugcli.model import DIRECT_DEPTH_BIAS, SCALED_DEPTH_BIAS, MugConfig, MugNet, count_parameters, export_onnx  # noqa: E402
from mugcli.runtime import MugNet as OnnxMugNet  # noqa: E402


def randomise_heads(net):
    """The output heads start at zero; give them random weights so comparisons see real values."""
    for head in (net.depth_out, net.joints_out, net.mesh_out.lin):
        torch.nn.init.normal_(head.weight, std=0.05)
    return net


@pytest.fixture(scope="module")
def net(assets):
    torch.manual_seed(0)
    return randomise_heads(MugNet.from_assets(assets)).eval()


def run(net, g):
    with torch.no_grad():
        return net(*(torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)))


def test_fresh_network_predicts_zero_offsets(assets):
    g = random_graph(np.random.default_rng(2), 2, assets)
    d, j, v = run(MugNet.from_assets(assets, MugConfig(depth_head="direct")), g)
    assert float(v.abs().max()) == 0.0 and np.allclose(d.numpy(), DIRECT_DEPTH_BIAS)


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
    np.testing.assert_allclose(d, [np.exp(SCALED_DEPTH_BIAS) / spread, 2 * np.exp(SCALED_DEPTH_BIAS) / spread],
                               rtol=1e-5)


def random_graph(rng, n, assets):
    xy = rng.uniform(0, 1000, (n, 19, 2)).astype(np.float32)
    score = rng.uniform(0, 1, (n, 19)).astype(np.float32)
    return build_scene_graph(xy, score, 1280, 960, assets)


def test_parameter_count(net):
    assert 1.8e6 < count_parameters(net) < 2.6e6  # the paper: about 2.3 M


def test_sparse_and_dense_operators_agree(net, assets):
    g = random_graph(np.random.default_rng(1), 3, assets)
    args = [torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)]
    with torch.no_grad():
        dense = net(*args)
        net.use_sparse_mesh(True)
        sparse = net(args[0], args[1], args[2].to_sparse())
        net.use_sparse_mesh(False)
    for a, b in zip(dense, sparse):
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-5)


def test_torch_and_onnx_agree_for_1_2_and_7_people(net, assets, tmp_path):
    from mugcli.body import DEFAULT_ASSETS
    from mugcli.runtime import file_sha256

    path = tmp_path / "mug.onnx"
    export_onnx(net, path, trained=False, step=0, assets_sha256=file_sha256(DEFAULT_ASSETS))
    onnx_net = OnnxMugNet(path, DEFAULT_ASSETS)
    assert not onnx_net.trained
    rng = np.random.default_rng(0)
    for n in (1, 2, 7):
        g = random_graph(rng, n, assets)
        out = onnx_net(g)
        with torch.no_grad():
            ref = net(*(torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)))
        assert out.vertices.shape == (n, 431, 3) and out.joints.shape == (n, 19, 3) and out.depth_measure.shape == (n,)
        for a, b in zip((out.depth_measure, out.joints, out.vertices), ref):
            assert np.abs(b.numpy()).max() > 1e-3  # real values, not the zero-initialised heads
            np.testing.assert_allclose(a, b.numpy(), atol=2e-4, rtol=1e-3)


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
    np.testing.assert_allclose(a[2][0].numpy(), b[2][0].numpy(), atol=1e-5)
    # with root-to-root edges, person 1 changes person 0's result
    g2r = build_scene_graph(xy, np.ones((2, 19), np.float32), 1000, 1000, assets, inter="root")
    with torch.no_grad():
        c = net(*(torch.as_tensor(x) for x in (g2r.joint_features, g2r.mesh_features, g2r.joint_laplacian)))
    assert np.abs(c[2][0].numpy() - b[2][0].numpy()).max() > 1e-4
