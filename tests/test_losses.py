import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mugcli.metrics import depth_order_correct, pa_mpjpe, procrustes_align, rotation_error_deg  # noqa: E402
from mugcli.train.losses import edge_loss, mug_losses, normal_loss, relative_depth_loss  # noqa: E402

TRI = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])  # (1, 3, 3), normal +z
FACE = torch.tensor([[0, 1, 2]])


def test_edge_loss_of_a_scaled_triangle():
    # edges 1, 1, sqrt(2) doubled: mean difference (1 + 1 + sqrt 2) / 3
    np.testing.assert_allclose(float(edge_loss(2 * TRI, TRI, FACE)), (2 + np.sqrt(2)) / 3, rtol=1e-6)
    assert float(edge_loss(TRI, TRI, FACE)) == 0.0


def test_normal_loss_zero_in_plane_and_one_when_perpendicular():
    assert float(normal_loss(TRI + torch.tensor([0, 0, 5.0]), TRI, FACE)) < 1e-7
    tilted = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]])  # in the y-z plane
    # edges (0,1) along z -> |<e, z>| = 1, (1,2) at 45 deg -> 1/sqrt2, (2,0) along y -> 0
    np.testing.assert_allclose(float(normal_loss(tilted, TRI, FACE)), (1 + 1 / np.sqrt(2)) / 3, rtol=1e-6)


def test_relative_depth_only_within_a_scene():
    pred = torch.tensor([1.0, 2.0, 5.0])
    true = torch.tensor([1.0, 3.0, 0.0])
    # scene 0 holds people 0 and 1: |(1-2) - (1-3)| = 1 for both ordered pairs
    assert float(relative_depth_loss(pred, true, torch.tensor([0, 0, 1]))) == 1.0
    assert float(relative_depth_loss(pred, true, torch.tensor([0, 1, 2]))) == 0.0


def test_procrustes_removes_similarity():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(19, 3))
    c, s = np.cos(0.7), np.sin(0.7)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    y = 1.7 * x @ r.T + [1, 2, 3]
    np.testing.assert_allclose(procrustes_align(y, x), x, atol=1e-9)
    assert pa_mpjpe(y, x) < 1e-6
    np.testing.assert_allclose(rotation_error_deg(y, x), np.degrees(0.7), rtol=1e-9)
    np.testing.assert_allclose(rotation_error_deg(x, x), 0.0, atol=1e-4)


def test_depth_order_pairs():
    assert depth_order_correct(np.array([1.0, 2.0, 3.0]), np.array([1.0, 3.0, 2.0])) == (2, 3)


def test_depth_terms_in_log_space_are_relative_errors():
    """10 % too far for a near and a far person: the same log error; in measure space the far one dominates."""
    true = torch.tensor([0.01, 0.1])
    verts = torch.zeros(2, 3, 3)
    batch = {"vertices": verts, "joints": torch.zeros(2, 1, 3), "depth_measure": true,
             "scene_id": torch.tensor([0, 0])}
    out = (1.1 * true, torch.zeros(2, 1, 3), verts)
    reg = torch.ones(1, 3) / 3
    _, log_terms = mug_losses(out, batch, FACE, reg, depth_space="log")
    _, measure_terms = mug_losses(out, batch, FACE, reg, depth_space="measure")
    np.testing.assert_allclose(log_terms["depth"], np.log(1.1), rtol=1e-5)
    assert log_terms["rel_depth"] < 1e-6  # the same ratio for both: their log difference is right
    np.testing.assert_allclose(measure_terms["depth"], (0.001 + 0.01) / 2, rtol=1e-4)
    with pytest.raises(ValueError):
        mug_losses(out, batch, FACE, reg, depth_space="metres")
