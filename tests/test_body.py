import numpy as np
import trimesh

from mugcli.joints import JOINT_INDEX, ROOT


def test_assets_shapes(assets):
    assert assets.num_vertices == 13718 and assets.faces.shape == (27420, 3)
    assert assets.num_coarse == 431 and assets.coarse_faces.shape == (858, 3)
    assert assets.template_vertices.shape == (11, 431, 3) and assets.template_joints.shape == (11, 19, 3)
    np.testing.assert_allclose(assets.upsample_weights.sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(assets.regressor.sum(1), 1.0, atol=1e-5)


def test_coarse_mesh_is_a_watertight_subset(assets):
    np.testing.assert_array_equal(assets.rest_vertices[assets.coarse_index], assets.template_vertices[0])
    assert trimesh.Trimesh(assets.template_vertices[0], assets.coarse_faces, process=False).is_watertight


def test_upsampling_reconstructs_the_rest_body(assets):
    full = assets.upsample(assets.template_vertices[0])
    err = np.linalg.norm(full - assets.rest_vertices, axis=1)
    assert np.median(err) < 0.004 and np.percentile(err, 95) < 0.015  # metres


def test_templates_stand_upright_facing_the_camera(assets):
    t = assets.template_joints[0]
    assert t[JOINT_INDEX["neck"], 1] < t[ROOT, 1] < t[JOINT_INDEX["left_ankle"], 1]  # y down
    assert t[JOINT_INDEX["left_shoulder"], 0] > t[JOINT_INDEX["right_shoulder"], 0]  # subject's left on image right
    assert t[JOINT_INDEX["nose"], 2] < t[JOINT_INDEX["neck"], 2]  # nose toward the camera (-z)
    height = assets.rest_vertices[:, 1].max() - assets.rest_vertices[:, 1].min()
    assert 1.5 < height < 1.9


def test_upsample_is_the_weighted_sum_of_its_three_coarse_vertices(assets):
    """full[v] = sum_k w[v, k] coarse[idx[v, k]], for any leading axes and float32 / float64 (the same sums)."""
    rng = np.random.default_rng(3)
    for lead in ((), (4,), (2, 3)):
        for dtype in (np.float32, np.float64):
            coarse = rng.normal(size=lead + (assets.num_coarse, 3)).astype(dtype)
            want = np.einsum("...vkd,vk->...vd", coarse[..., assets.upsample_indices, :], assets.upsample_weights)
            got = assets.upsample(coarse)
            assert got.shape == lead + (assets.num_vertices, 3) and got.dtype == dtype
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
