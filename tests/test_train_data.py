"""Training scenes as photos show people (issue 19): frame cuts, occlusion runs, the fitted detector errors.
Fast: bodies are the assets' templates (no Anny), a few hundred seeded scenes."""
import dataclasses

import numpy as np
import pytest

from mugcli.body import DEFAULT_ASSETS, load_body_assets
from mugcli.train import data as D
from mugcli.train.config import PHOTO_SCENE, SceneConfig, TrainConfig


@pytest.fixture(scope="module")
def assets():
    return load_body_assets(DEFAULT_ASSETS)


@pytest.fixture(scope="module")
def pool(assets):
    return D.BodyPool(assets.template_vertices.copy(), assets.template_joints.copy())


def rates(scenes) -> dict:
    """Shares of people cut by the image border (a COCO joint outside it), with no face joint present, and with
    neither knee nor ankle present; the people's count."""
    cut, face, legs, n = 0, 0, 0, 0
    for s in scenes:
        xy, cam, present = s.xy_true[:, :17], s.camera, s.graph.present
        out = ((xy < 0) | (xy >= [cam.width, cam.height])).any((1, 2))
        cut += int(out.sum())
        face += int((~present[:, :5]).all(1).sum())
        legs += int((~present[:, [13, 14, 15, 16]]).all(1).sum())
        n += len(xy)
    return {"cut": cut / n, "face missing": face / n, "legs missing": legs / n, "people": n}


def scenes(cfg, pool, assets, count=300, noise=True):
    return D.make_scenes(np.random.default_rng(19), cfg, pool, assets, count, noise=noise, full=False)


def test_photo_scenes_cut_and_hide_people_as_photos_do(pool, assets):
    heldout = rates(scenes(SceneConfig(), pool, assets))
    photo = rates(scenes(D.photo_scene(SceneConfig()), pool, assets))
    # the shared photos: 13 of 23 boxed people touch a border; face joints missing in ~15 % of people
    assert 0.45 <= photo["cut"] <= 0.70 and photo["cut"] > heldout["cut"] + 0.05, (heldout, photo)
    assert 0.12 <= photo["face missing"] <= 0.25 and heldout["face missing"] < 0.08, (heldout, photo)
    assert photo["legs missing"] > heldout["legs missing"], (heldout, photo)


def test_cuts_go_through_the_body_not_only_past_it(pool, assets):
    cfg = dataclasses.replace(SceneConfig(), cut_frac=1.0)
    rng = np.random.default_rng(3)
    cam, _, _ = D.sample_camera(rng, cfg)
    xy = np.array([[[cam.width / 2, cam.height * (0.2 + 0.6 * k / 18)] for k in range(19)]])
    shoulders = xy[0, [5, 6], 1].mean()
    ankles = xy[0, [15, 16], 1].mean()
    for seed in range(20):
        new = D.cut_frame(np.random.default_rng(seed), cam, xy)
        assert new.fx == cam.fx and new.width <= cam.width and new.height <= cam.height
        if new.height < cam.height:  # a bottom cut: between the chest and the knees
            assert shoulders < new.height < ankles


def test_fitted_scores_follow_the_error_and_v1_is_unchanged():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 800, (6, 17, 2))
    size = np.full(6, 300.0)
    errs, scores = [], []
    for _ in range(200):
        nxy, sc = D.simulate_detector(rng, xy, size, model="fitted")
        e = np.linalg.norm(nxy - xy, axis=-1) / 300.0
        keep = sc >= 0.1  # the misses' scores do not follow the error
        errs.append(e[keep])
        scores.append(sc[keep])
    e, sc = np.concatenate(errs), np.concatenate(scores)
    assert np.corrcoef(np.log(e), sc)[0, 1] < -0.5
    assert sc[e < 0.05].mean() > sc[e > 0.1].mean() + 0.25  # real 2D stage: 0.61 against 0.22
    assert 0.022 < np.median(e) < 0.038  # real: 0.030
    # v1 (the held-out set, mug eval): the same draws as before the fitted model existed
    a = D.simulate_detector(np.random.default_rng(4), xy, size)
    b = D.simulate_detector(np.random.default_rng(4), xy, size, model="v1")
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    with pytest.raises(ValueError):
        D.simulate_detector(rng, xy, size, model="v3")


def test_training_uses_photo_scenes_and_the_heldout_defaults_stay(pool, assets):
    cfg = TrainConfig()
    assert cfg.scene_style == "photo" and cfg.scene.noise_model == "v1" and cfg.scene.cut_frac == 0.0
    assert cfg.scene.fov_deg == (35.0, 85.0)  # mug eval's held-out set is built from these defaults
    assert D.photo_scene(cfg.scene).fov_deg == PHOTO_SCENE["fov_deg"] == (20.0, 85.0)
    out = D.training_scenes(np.random.default_rng(1), cfg, pool, assets, 4, full=False)
    assert len(out) == 4


def test_centre_exact_scenes_drop_the_detector_errors_and_keep_the_scene(pool, assets):
    """--centre-exact: a mocap-style (centre) scene drawn exact has the 2D of the same scene without noise; the
    3D scene and the other scenes' draws are the same as without the option."""
    centred = D.BodyPool(pool.coarse, pool.joints, centres=pool.joints[:, 5:17] + np.float32(0.01))
    base = SceneConfig(centre_frac=1.0)
    exact = scenes(dataclasses.replace(base, centre_exact=1.0), centred, assets, 6)
    noisy = scenes(base, centred, assets, 6)
    clean = scenes(base, centred, assets, 6, noise=False)
    for e, n, c in zip(exact, noisy, clean, strict=True):
        np.testing.assert_array_equal(e.root_cam, c.root_cam)
        np.testing.assert_array_equal(e.graph.joint_features, c.graph.joint_features)
        assert not np.array_equal(n.graph.joint_features, c.graph.joint_features)
        assert (e.graph.joint_features[..., -1] == 1).all()  # feature (i): told it is given joint centres
    cfg = TrainConfig(centre_exact=0.5)
    assert D.training_scenes(np.random.default_rng(1), cfg, centred, assets, 2, full=False)
