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
