"""A few CPU training steps on a handful of scenes: the loop runs, checkpoints, resumes, and learns."""
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("anny")

from mugcli.constants import MIN_JOINT_SCORE  # noqa: E402
from mugcli.errors import MugError  # noqa: E402
from mugcli.joints import ROOT  # noqa: E402
from mugcli.runtime import MugSession  # noqa: E402
from mugcli.train import data as D  # noqa: E402
from mugcli.train.checkpoint import load_model  # noqa: E402
from mugcli.train.config import TrainConfig  # noqa: E402
from mugcli.train.loop import main  # noqa: E402


def assert_same_output(actual, desired):
    """Outputs of two float32 computations of one function in different summation orders (zero weights for extra
    inputs, another CPU's vector width or thread count): equal to 1e-4 relative and to 1e-5 of the output's largest
    magnitude. Measured differences: below 1e-6 of the largest magnitude."""
    actual, desired = (x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x) for x in (actual, desired))
    np.testing.assert_allclose(actual, desired, rtol=1e-4, atol=1e-5 * float(np.abs(desired).max()))


@pytest.fixture(scope="module")
def maker(assets):
    return D.BodyMaker(assets, D.rest_pose_sampler)


def test_scene_is_deterministic_and_consistent(maker, assets):
    cfg = D.SceneConfig(noise=False)
    pool = maker.make(np.random.default_rng(0), 32)
    a = D.make_scenes(np.random.default_rng(5), cfg, pool, assets, 3)
    b = D.make_scenes(np.random.default_rng(5), cfg, pool, assets, 3)
    for s, t in zip(a, b):
        np.testing.assert_array_equal(s.graph.joint_features, t.graph.joint_features)
    s = a[0]
    # clean 2D input is the projection of root + root-relative joints (pelvis/neck as 2D midpoints)
    from mugcli.camera import depth_to_measure, project_points

    proj = project_points(s.joints + s.root_cam[:, None], s.camera)
    np.testing.assert_allclose(s.graph.xy_px[:, :17][s.graph.present[:, :17]], proj[:, :17][s.graph.present[:, :17]],
                               atol=1e-2)
    np.testing.assert_allclose(s.depth_measure, depth_to_measure(s.root_cam[:, 2], s.camera.long_edge, s.camera.focal),
                               rtol=1e-5)
    assert (s.root_cam[:, 2] > 1.0).all()
    np.testing.assert_allclose(s.joints[:, ROOT], 0.0, atol=1e-6)  # root-relative


def test_noise_keeps_the_3d_scene(maker, assets):
    pool = maker.make(np.random.default_rng(0), 32)
    seed = next(k for k in range(100) if D.make_scene(np.random.default_rng(k), D.SceneConfig(), pool, assets, 3))
    clean = D.make_scene(np.random.default_rng(seed), D.SceneConfig(), pool, assets, 3, noise=False)
    noisy = D.make_scene(np.random.default_rng(seed), D.SceneConfig(), pool, assets, 3, noise=True)
    np.testing.assert_array_equal(clean.xy_true, noisy.xy_true)
    assert not np.allclose(clean.graph.xy_px, noisy.graph.xy_px)


def test_simulated_detector_errors_by_kind():
    """Each kind of error alone changes what it should; the draws are the same whichever kinds are made."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 500, (6, 17, 2))
    size = np.full(6, 300.0)

    def sim(errors):
        return D.simulate_detector(np.random.default_rng(1), xy, size, errors)

    none_xy, none_score = sim(frozenset())
    np.testing.assert_array_equal(none_xy, xy)
    assert none_score.min() >= 0.45
    miss_xy, miss_score = sim(frozenset({"misses"}))
    np.testing.assert_array_equal(miss_xy, xy)
    absent = miss_score < MIN_JOINT_SCORE
    assert absent.any() and (absent | (miss_score == none_score)).all()
    jit_xy, _ = sim(frozenset({"jitter"}))
    assert 0.004 * 300 / 2 < np.abs(jit_xy - xy).mean() < 0.03 * 300  # jitter scaled to the person's size
    all_xy, all_score = sim(D.DETECTOR_ERRORS)
    again = D.simulate_detector(np.random.default_rng(1), xy, size)
    np.testing.assert_array_equal(all_xy, again[0])
    level1 = D.simulate_detector(np.random.default_rng(1), xy, size, level=1.0)
    np.testing.assert_array_equal(all_xy, level1[0])  # the held-out set's errors are those of the default


def test_detector_error_level_scales_the_errors():
    """Level 2 (what the real 2D stage is like, benchmarks/noise_model.py) doubles the median jitter and makes more
    outliers than level 1."""
    xy = np.random.default_rng(0).uniform(0, 500, (400, 17, 2))
    size = np.full(400, 300.0)
    err = {}
    for level in (1.0, 2.0):
        out, _ = D.simulate_detector(np.random.default_rng(3), xy, size, frozenset({"jitter", "outliers"}), level)
        err[level] = np.linalg.norm(out - xy, axis=-1) / 300.0
    assert 1.7 < np.median(err[2.0]) / np.median(err[1.0]) < 2.3
    assert np.mean(err[2.0] > 0.1) > 1.5 * np.mean(err[1.0] > 0.1)


@pytest.mark.slow  # a training run (tens of seconds)
def test_three_steps_learn_and_resume(tmp_path):
    # the held-out style of scenes (photo-style cuts and occlusions make six steps too few to show the depth fall;
    # tests/test_train_data.py checks those scenes)
    cfg = dict(out=tmp_path / "run", max_steps=12, batch_scenes=3, pool_size=48, eval_every=3, eval_scenes=6,
               ckpt_every=3, warmup_steps=1, refresh_every=2, refresh_count=8, hidden=32, lr=1e-3,
               scene_style="heldout")
    main(TrainConfig(**cfg))
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    held = [r["heldout"] for r in log if "heldout" in r]
    # The held-out mesh, total and depth errors go down (the normal term starts at 0 by design); twelve steps of three
    # scenes are few, so the depth need only be lower at one of the later evaluations (steps 3 to 12; with the
    # joint-kind input six steps were too few: 0.320 -> 0.353 -> 0.357, then 0.283 at step 9)
    assert held[-1]["mesh"] < 0.9 * held[0]["mesh"] and held[-1]["total"] < held[0]["total"]
    assert min(h["depth"] for h in held[1:]) < held[0]["depth"]
    assert torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)["step"] == 12
    cfg["max_steps"] = 14
    out = main(TrainConfig(**cfg))  # resumes at step 12
    assert out["step"] == 14


@pytest.mark.slow  # a training run (tens of seconds)
def test_export_cli_writes_a_trained_onnx_and_weights(tmp_path):
    from click.testing import CliRunner

    from mugcli.cli import main as cli

    main(TrainConfig(out=tmp_path / "run", max_steps=2, batch_scenes=2, pool_size=16, eval_every=100, eval_scenes=2,
                     warmup_steps=1, hidden=16))
    r = CliRunner().invoke(cli, ["export", str(tmp_path / "run" / "ckpt.pt"), "--out", str(tmp_path / "m.onnx")])
    assert r.exit_code == 0, r.output
    net = MugSession(tmp_path / "m.onnx")
    assert net.trained and net.step == 2
    weights = torch.load(tmp_path / "m.pt", weights_only=False)
    assert "optimizer" not in weights and weights["step"] == 2
    assert weights["model"]["joints_out.weight"].dtype == torch.float16  # parameters halved, buffers exact
    assert weights["model"]["mesh_laplacian"].dtype == torch.float32
    from mugcli.body import load_body_assets

    model, _ = load_model(tmp_path / "m.pt", load_body_assets())
    full = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)["model"]["joints_out.weight"]
    assert model.joints_out.weight.dtype == torch.float32
    torch.testing.assert_close(model.joints_out.weight, full, atol=1e-3, rtol=1e-3)
    # several checkpoints: their weights averaged (a model soup), the step the largest, the sources in the metadata
    ck = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    ck["model"]["joints_out.weight"] = ck["model"]["joints_out.weight"] + 1.0
    ck["step"] = 9
    torch.save(ck, tmp_path / "other.pt")
    r = CliRunner().invoke(cli, ["export", str(tmp_path / "run" / "ckpt.pt"), str(tmp_path / "other.pt"), "--out",
                                 str(tmp_path / "soup.onnx")])
    assert r.exit_code == 0, r.output
    soup, saved = load_model(tmp_path / "soup.pt", load_body_assets())
    torch.testing.assert_close(soup.joints_out.weight, full + 0.5, atol=1e-3, rtol=1e-3)
    assert saved["step"] == 9 and MugSession(tmp_path / "soup.onnx").step == 9
    assert saved["averaged"] == [str(tmp_path / "run" / "ckpt.pt"), str(tmp_path / "other.pt")]
    import onnx

    meta = {p.key: p.value for p in onnx.load(tmp_path / "soup.onnx").metadata_props}
    assert meta["mug.averaged_from"] == "run/ckpt.pt,tmp_path_name/other.pt".replace("tmp_path_name", tmp_path.name)
    ck["model_config"]["hidden"] = 8  # another architecture: refused
    torch.save(ck, tmp_path / "narrow.pt")
    r = CliRunner().invoke(cli, ["export", str(tmp_path / "run" / "ckpt.pt"), str(tmp_path / "narrow.pt"), "--out",
                                 str(tmp_path / "bad.onnx")])
    assert r.exit_code != 0 and not (tmp_path / "bad.onnx").exists()


@pytest.mark.slow  # a training run (tens of seconds)
def test_export_drops_a_zeroed_pose_gcn_mirrors_and_halves_the_weights(tmp_path, assets):
    """`mug export` of a network whose GCN pose heads are zero: no GCN pose branches and no mesh input in the
    ONNX file, mirror averaging on, large weights stored as float16; the file computes the exported .pt's network."""
    import onnx

    from mugcli.train.export import export_checkpoint

    main(TrainConfig(out=tmp_path / "run", max_steps=2, batch_scenes=2, pool_size=16, eval_every=100, eval_scenes=2,
                     warmup_steps=1, hidden=16))
    ck = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)
    model, _ = load_model(tmp_path / "run" / "ckpt.pt", assets)
    model.reset_pose_heads()
    ck["model"] = model.state_dict()
    ck["base_steps"] = 5  # as if from --init of a 5-step network
    torch.save(ck, tmp_path / "zeroed.pt")
    with pytest.raises(MugError, match="must be different files"):  # the weights would replace the checkpoint
        export_checkpoint(tmp_path / "zeroed.pt", tmp_path / "zeroed.onnx")
    assert export_checkpoint(tmp_path / "zeroed.pt", tmp_path / "m.onnx", weights="float16") == tmp_path / "m.pt"
    assert MugSession(tmp_path / "m.onnx").step == 7  # all the steps the weights had
    m = onnx.load(tmp_path / "m.onnx")
    assert [i.name for i in m.graph.input] == ["joint_features", "joint_laplacian", "scene_id"]
    assert any(i.data_type == onnx.TensorProto.FLOAT16 for i in m.graph.initializer)
    small, saved = load_model(tmp_path / "m.pt", assets)
    assert not small.cfg.pose_gcn and small.cfg.mirror_average
    assert any(k.startswith("mesh1.") for k in ck["model"]) and not any(k.startswith("mesh1.") for k in saved["model"])
    rng = np.random.default_rng(0)
    xy = rng.uniform(100, 900, (3, 19, 2)).astype(np.float32)
    from mugcli.graph.features import build_scene_graph

    g = build_scene_graph(xy, np.ones((3, 19), np.float32), 1000, 800, assets)
    out = MugSession(tmp_path / "m.onnx")(g)
    with torch.no_grad():
        ref = small.eval()(*(torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)))
    for a, b in zip((out.depth_measure, out.joints, out.vertices), ref):
        np.testing.assert_allclose(a, b.numpy(), atol=2e-3 * float(b.abs().max()), rtol=1e-2)


@pytest.mark.slow  # a training run (tens of seconds)
def test_init_converts_an_old_direct_depth_head(tmp_path, assets):
    """A checkpoint from before the scaled head (no depth_head in its config) loads as "direct"; --init into
    a scaled run keeps every weight but the head's last layer."""
    from mugcli.model import SCALED_DEPTH_BIAS
    from mugcli.train.surgery import convert_depth_head

    main(TrainConfig(out=tmp_path / "old", max_steps=2, batch_scenes=2, pool_size=16, eval_every=100, eval_scenes=2,
                     warmup_steps=1, hidden=16, depth_head="direct", depth_space="measure"))
    ck = torch.load(tmp_path / "old" / "ckpt.pt", weights_only=False)
    del ck["model_config"]["depth_head"], ck["model_config"]["person_width"]  # as saved before those existed
    # ... and before the present flag: 75 node features (drop the last input column of each Chebyshev term)
    dim, k = ck["model_config"]["feature_dim"], ck["model_config"]["cheb_k"]
    ck["model_config"]["feature_dim"] = dim - 1
    ck["model"] = {n: v for n, v in ck["model"].items() if not n.startswith("person.")}
    for b in ("joint1", "mesh1"):
        w = ck["model"][f"{b}.conv1.lin.weight"]
        ck["model"][f"{b}.conv1.lin.weight"] = w.reshape(w.shape[0], k, dim)[..., :-1].reshape(w.shape[0], -1)
        ck["model"][f"{b}.skip.weight"] = ck["model"][f"{b}.skip.weight"][:, :-1]
    torch.save(ck, tmp_path / "old.pt")
    model, _ = load_model(tmp_path / "old.pt", assets)
    assert model.cfg.depth_head == "direct" and model.person is None and model.cfg.feature_dim == dim
    before = {k: v.clone() for k, v in model.state_dict().items()}
    model = convert_depth_head(model, "scaled")
    after = model.state_dict()
    assert model.cfg.depth_head == "scaled" and float(after["depth_out.bias"]) == pytest.approx(SCALED_DEPTH_BIAS)
    assert all(torch.equal(before[k], after[k]) for k in before if not k.startswith("depth_out."))
    out = main(TrainConfig(out=tmp_path / "new", init=tmp_path / "old.pt", max_steps=2, batch_scenes=2, pool_size=16,
                           eval_every=100, eval_scenes=2, warmup_steps=1, person_width=64))
    assert np.isfinite(out["heldout"]["depth"])
    new, _ = load_model(tmp_path / "new" / "ckpt.pt", assets)
    assert new.cfg.person_width == 64 and new.person is not None  # --init added a person lifter


@pytest.mark.slow  # a training run (tens of seconds)
def test_init_converts_a_frame_lifter_to_ray_inputs(tmp_path, assets):
    """--init of a network whose lifter reads the frame form into a ray run (surgery.convert_lifter_input): the first
    layers of the lifter and of the scene depth module are mapped so that ray inputs made from frame inputs as the
    mapping assumes (ray x, y = k * frame mean, log spread + log k, any ray z) give exactly the old layer's output;
    the run then trains the ray form; there is no way back."""
    from mugcli.train.surgery import TYPICAL_TAN_HALF_FOV, _ray_input_layer, convert_lifter_input

    cfg = dict(max_steps=2, batch_scenes=2, pool_size=16, eval_every=100, eval_scenes=2, warmup_steps=1, hidden=16,
               person_width=64, scene_width=16)
    main(TrainConfig(out=tmp_path / "frame", lifter_input="frame", **cfg))
    old, _ = load_model(tmp_path / "frame" / "ckpt.pt", assets)
    assert old.cfg.lifter_input == "frame" and old.person.form == "frame"
    j, k = 19, TYPICAL_TAN_HALF_FOV
    rng = torch.Generator().manual_seed(0)
    frame_in = torch.randn(5, 3 * j + 3, generator=rng)
    ray_in = torch.cat([frame_in[:, :2 * j], k * frame_in[:, 2 * j:2 * j + 2], torch.rand(5, 1, generator=rng),
                        frame_in[:, 2 * j + 2:2 * j + 3] + np.log(k), frame_in[:, 2 * j + 3:]], 1)
    with torch.no_grad():
        for layer, extra in ((old.person.inp[0], None), (old.scene.inp, torch.randn(5, 1, generator=rng))):
            a = frame_in if extra is None else torch.cat([frame_in, extra], 1)
            b = ray_in if extra is None else torch.cat([ray_in, extra], 1)
            new = _ray_input_layer(layer, j)
            assert new.in_features == layer.in_features + 1
            assert_same_output(new(b), layer(a))
    out = main(TrainConfig(out=tmp_path / "ray", init=tmp_path / "frame" / "ckpt.pt", lifter_input="ray", **cfg))
    assert np.isfinite(out["heldout"]["mesh"])
    ray, _ = load_model(tmp_path / "ray" / "ckpt.pt", assets)
    assert ray.cfg.lifter_input == "ray" and ray.person.form == "ray"
    assert ray.person.inp[0].in_features == 3 * j + 4 and ray.scene.inp.in_features == 3 * j + 5
    with pytest.raises(ValueError, match="cannot go back"):
        convert_lifter_input(ray, "frame")


def test_ray_to_ray_border_conversion_computes_the_same(assets):
    """surgery.convert_lifter_input ray -> ray_border: zero weights for the border channels (features.py (h)) in the
    lifter's and the scene depth module's first layers: the whole network's outputs are unchanged, mirror averaging
    included; frame -> ray_border goes through ray; ray_border -> ray refuses."""
    from dataclasses import replace

    from mugcli.graph.features import build_scene_graph
    from mugcli.model import MugConfig, MugNet
    from mugcli.train.surgery import convert_lifter_input

    torch.manual_seed(2)
    net = MugNet.from_assets(assets, MugConfig(pose_gcn=False, lifter_input="ray", scene_width=16, scene_layers=1,
                                               mirror_average=True)).eval()
    for p in list(net.person.parameters()) + list(net.scene.parameters()):
        p.data += 0.02 * torch.randn_like(p)
    rng = np.random.default_rng(4)
    xy = rng.uniform(0, 700, (3, 19, 2)).astype(np.float32)  # near and beyond the 640 x 480 image's edges
    g = build_scene_graph(xy, rng.uniform(0.2, 1, (3, 19)).astype(np.float32), 640, 480, assets)
    args = [torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)]
    with torch.no_grad():
        ref = net(*args)
        convert_lifter_input(net, "ray_border")
        assert net.cfg.lifter_input == "ray_border" and net.person.form == "ray_border"
        assert net.person.inp[0].in_features == 7 * 19 + 4 and net.scene.inp.in_features == 7 * 19 + 5
        for a, b in zip(net(*args), ref):
            assert_same_output(a, b)
        net.person.inp[0].weight[:, 3 * 19 + 4:] += 0.5 * torch.randn(1024, 4 * 19)  # the border columns are read
        assert float((net(*args)[1] - ref[1]).abs().max()) > 1e-4
    with pytest.raises(ValueError, match="cannot go back"):
        convert_lifter_input(net, "ray")
    torch.manual_seed(2)
    frame = MugNet.from_assets(assets, MugConfig(pose_gcn=False, lifter_input="frame", scene_width=16,
                                                 scene_layers=1))
    frame.cfg = replace(frame.cfg, mirror_average=True)
    convert_lifter_input(frame, "ray_border")
    assert frame.person.inp[0].in_features == 7 * 19 + 4 and tuple(frame.mirror_input_sign.shape) == (10,)


@pytest.mark.parametrize("old, new, flag", [("ray_border", "ray_border_centre", "centre"),
                                             ("ray_border_centre", "ray_border_centre_exact", "exact")])
def test_lifter_input_conversion_computes_the_same(assets, old, new, flag):
    """surgery.convert_lifter_input ray_border -> ray_border_centre (the joint kind, features.py (i)) and on to
    ray_border_centre_exact (whether the 2D is exact, (j)): a zero column for the new input in the lifter's and the
    scene depth module's first layers: the same outputs with the flag set or not, mirror averaging included; once
    that column is trained, the flag changes the pose."""
    from mugcli.graph.features import build_scene_graph
    from mugcli.model import MugConfig, MugNet, PersonLifter
    from mugcli.train.surgery import convert_lifter_input

    torch.manual_seed(3)
    net = MugNet.from_assets(assets, MugConfig(pose_gcn=False, lifter_input=old, scene_width=16,
                                               scene_layers=1, mirror_average=True)).eval()
    for p in list(net.person.parameters()) + list(net.scene.parameters()):
        p.data += 0.02 * torch.randn_like(p)
    rng = np.random.default_rng(5)
    xy = rng.uniform(0, 600, (3, 19, 2)).astype(np.float32)
    score = rng.uniform(0.2, 1, (3, 19)).astype(np.float32)
    graphs = [build_scene_graph(xy, score, 640, 480, assets, **{"centre": flag == "exact", flag: on}) for on in (0, 1)]
    args = [[torch.as_tensor(a) for a in (g.joint_features, g.mesh_features, g.joint_laplacian)] for g in graphs]
    width = PersonLifter.input_dim(19, old) + 1
    with torch.no_grad():
        ref = net(*args[0])
        convert_lifter_input(net, new)
        assert net.person.inp[0].in_features == width and net.scene.inp.in_features == width + 1
        assert tuple(net.mirror_input_sign.shape) == (11 if flag == "centre" else 12,)
        for a in args:
            for x, y in zip(net(*a), ref):
                assert_same_output(x, y)
        net.person.inp[0].weight[:, -1] += 0.5 * torch.randn(1024)  # the new input's column is read
        assert float((net(*args[1])[1] - net(*args[0])[1]).abs().max()) > 1e-4


@pytest.mark.slow  # a training run (tens of seconds)
def test_person_lifter_pretraining_learns_and_finishes(tmp_path, assets):
    """person.py: the lifter alone gets better on the held-out people, then the run goes on from it."""
    out = main(TrainConfig(out=tmp_path / "run", max_steps=1, batch_scenes=2, pool_size=32, eval_every=100,
                           eval_scenes=4, warmup_steps=1, hidden=16, person_width=128, person_minutes=5,
                           stage_steps=15, person_buffer=600, person_batch=64))
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    held = [r["person_heldout"]["mesh"] for r in log if "person_heldout" in r]
    assert len(held) >= 2 and held[-1] < 0.8 * held[0]
    person = torch.load(tmp_path / "run" / "person.pt", weights_only=False)
    assert person["done"] and person["step"] == 15  # the step budget, not the machine's speed, ended the stage
    # the run's checkpoint counts the lifter's steps as training (mug export then marks the network trained)
    assert torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)["base_steps"] == person["step"] > 0
    model, _ = load_model(tmp_path / "run" / "ckpt.pt", assets)
    assert out["step"] == 1 and model.cfg.person_width == 128


@pytest.mark.slow  # a training run (tens of seconds)
def test_scene_depth_stage_learns_and_finishes(tmp_path, assets):
    """depth.py: the scene depth module alone gets better on the held-out people's depth, the rest frozen."""
    out = main(TrainConfig(out=tmp_path / "run", max_steps=0, pool_size=32, eval_scenes=8, hidden=16,
                           person_width=64, scene_width=32, depth_minutes=5, stage_steps=60, depth_buffer=80,
                           depth_batch=16, depth_lr=3e-3, warmup_steps=1))
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    held = [r["depth_heldout"] for r in log if "depth_heldout" in r]
    assert len(held) >= 2 and held[-1]["scene"]["log_l1"] < 0.9 * held[0]["scene"]["log_l1"]
    assert held[-1]["gcn"] == held[0]["gcn"]  # the rest of the network stayed as it was
    depth = torch.load(tmp_path / "run" / "depth.pt", weights_only=False)
    assert depth["step"] == 60  # the step budget ended the stage
    assert depth["done"] and torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)["base_steps"] == depth["step"]
    model, _ = load_model(tmp_path / "run" / "ckpt.pt", assets)
    assert out["step"] == 0 and model.cfg.scene_width == 32 and model.scene is not None


def test_eval_of_a_network_that_returns_the_truth(maker, assets):
    """mug eval's synthetic measures on an oracle network (true depth measure and coarse mesh, clean 2D): the root
    lands on the true one, every pair is ordered right, the orientation error is zero, and the only joint error
    is the regressor's on the coarse mesh (a few mm)."""
    from mugcli.runtime import NetOutput
    from mugcli.train.evaluate import evaluate_synthetic, format_report

    pool = maker.make(np.random.default_rng(1), 24, keep_full=True)
    scenes = D.make_scenes(np.random.default_rng(2), D.SceneConfig(noise=False), pool, assets, 6)
    truth = {id(s.graph): s for s in scenes}

    def oracle(graph):
        s = truth[id(graph)]
        return NetOutput(s.depth_measure, s.joints, s.vertices)

    r = evaluate_synthetic(oracle, scenes, assets)
    a = r["all"]
    assert a["persons"] == sum(s.graph.num_people for s in scenes)
    assert r.get("small_bodies", {}).get("persons", 0) + r["other_bodies"]["persons"] == a["persons"]
    roots = np.concatenate([s.root_cam for s in scenes])
    off = np.degrees(np.arccos(roots[:, 2] / np.linalg.norm(roots, axis=1)))  # the root ray's angle off the axis
    assert r.get("near_axis", {}).get("persons", 0) == (off < 10).sum() > 0
    assert r.get("off_axis", {}).get("persons", 0) == (off >= 20).sum()
    whole = sum(int(s.graph.present.all(axis=1).sum()) for s in scenes)
    assert r.get("none_missing", {}).get("persons", 0) == whole and 0 < whole < a["persons"]
    # mug eval places each person on its 2D joints as mug infer does (align.place): the true body, its joints the
    # regressor's on the coarse mesh, moves by a few hundredths of a per cent
    assert a["root_depth_err_pct"] < 0.05 and r["depth_order_pct"] == 100.0 and a["orient_median_deg"] < 1.0
    assert a["mpjpe_mm"] < 15.0 and a["pa_mpjpe_mm"] < 15.0 and a["mpvpe_mm"] < 30.0  # regressor, upsampling error
    report = {"model": "oracle", "trained": True, "step": 0, "scenes": 6, "synthetic_clean": r, "synthetic_noisy": r}
    assert "| clean | all |" in format_report(report)


def test_pool_refresh_replaces_that_many_bodies(maker):
    pool = maker.make(np.random.default_rng(0), 16)
    before = pool.coarse.copy()
    pool.refresh(maker, np.random.default_rng(1), 5)
    changed = np.any(pool.coarse != before, axis=(1, 2))
    assert changed.sum() == 5
    np.testing.assert_array_equal(pool.floor, pool.coarse[..., 1].max(1))
    pool.refresh(maker, np.random.default_rng(2), 100)  # more than the pool holds: all of them
    assert np.all(np.any(pool.coarse != before, axis=(1, 2)))


def test_bf16_autocast_only_where_the_hardware_has_it(tmp_path):
    from mugcli.train.loop import bf16_fast

    (tmp_path / "amx").write_text("flags\t\t: fpu sse avx512f amx_bf16 amx_tile\n")
    (tmp_path / "plain").write_text("flags\t\t: fpu sse avx512f avx512_vnni\n")
    assert bf16_fast("cpu", tmp_path / "amx") and not bf16_fast("cpu", tmp_path / "plain")
    assert not bf16_fast("cpu", tmp_path / "missing")


def test_without_torch_train_export_and_eval_say_how_to_install_it(tmp_path, monkeypatch):
    """`mug train`, `mug export`, `mug eval` without torch: a one-line MugError naming the install command."""
    import sys

    from mugcli.train import evaluate, require_torch
    from mugcli.train.export import export_checkpoint

    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    with pytest.raises(MugError, match=r"^training needs torch: pip install torch==2\.13\.0 && pip install "):
        require_torch("training")
    with pytest.raises(MugError, match="^training needs torch"):
        main(TrainConfig(out=tmp_path / "run"))
    with pytest.raises(MugError, match="^exporting needs torch"):
        export_checkpoint(tmp_path / "ckpt.pt", tmp_path / "m.onnx")
    with pytest.raises(MugError, match="^mug eval needs torch"):
        evaluate.run(tmp_path / "m.onnx", 2, tmp_path)
    assert not (tmp_path / "m.onnx").exists() and not (tmp_path / "m.pt").exists()


def test_exported_weights_never_go_into_the_package(tmp_path):
    from mugcli.models import MODELS_DIR, MUG_ONNX
    from mugcli.train.export import default_weights_path

    assert default_weights_path(MUG_ONNX) == Path("checkpoints/mug.pt")
    assert default_weights_path(MODELS_DIR / "other.onnx") == Path("checkpoints/other.pt")
    assert default_weights_path(tmp_path / "net" / "my.onnx") == tmp_path / "net" / "my.pt"


def test_bad_checkpoints_and_init_paths_are_one_line_errors(tmp_path, assets):
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(MugError, match="junk.pt: cannot read checkpoint") as err:
        load_model(tmp_path / "junk.pt", assets)
    assert "\n" not in str(err.value)
    torch.save({"weights": {}}, tmp_path / "other.pt")
    with pytest.raises(MugError, match="other.pt: not a mugcli checkpoint"):
        load_model(tmp_path / "other.pt", assets)
    with pytest.raises(MugError, match="--init .*missing.pt: no such file"):
        main(TrainConfig(out=tmp_path / "run", init=tmp_path / "missing.pt"))
