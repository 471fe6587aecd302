"""rig.py (Anny's forward kinematics and the pose/shape fit) and rig_export.py (skinned GLB, BVH), read back by
independent code: our own glTF skinning of the file's nodes, bvhio and train/bvh.py; anny, the Khronos glTF
validator and Blender where they are installed (those tests skip otherwise)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from mugcli import rig as R
from mugcli import rig_export as X
from mugcli import rig_fit as F
from mugcli.body import load_body_assets
from mugcli.camera import Camera
from mugcli.joints import JOINT_NAMES
from tests.rig_helpers import blender_vertices, glb_skinned_vertices, read_glb, validate_glb

CAM_TO_GL = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def rig():
    return R.load_rig_assets()


@pytest.fixture(scope="module")
def body():
    return load_body_assets()


def person_params(rig, seed: int, depth: float = 4.0) -> R.BodyParams:
    """A body standing ~depth m in front of the camera, facing it, in a random pose of the fitted bones."""
    rng = np.random.default_rng(seed)
    rot = np.broadcast_to(np.eye(3), (rig.num_bones, 3, 3)).copy()
    fit = [b for b, n in enumerate(rig.bone_names) if b and not any(s in n for s in F.NOT_FITTED)]
    rot[fit] = R.rotvec_to_matrix(rng.normal(0, 0.25, (len(fit), 3)))
    to_cam = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # Anny's z up -> camera y down, facing the camera
    rot[0] = R.rotvec_to_matrix(rng.normal(0, 0.3, 3)) @ to_cam
    return R.BodyParams(rot, np.array([rng.normal(0, 0.5), rng.normal(0, 0.3), depth]), rng.normal(0, 0.8, 12))


def test_assets_are_anny_rig(rig):
    assert rig.num_bones == 104 and rig.bone_names[0] == "root" and rig.parents[0] == -1
    assert (rig.parents[1:] < np.arange(1, 104)).all()  # parents first
    np.testing.assert_allclose(rig.skin_weights.sum(1), 1.0, atol=1e-6)
    assert rig.skin_weights.shape == (13718, 4) and (np.diff(rig.skin_weights, axis=1) <= 1e-7).all()


def test_root_motion_moves_the_body_rigidly(rig):
    p = person_params(rig, 0)
    still = R.BodyParams(np.concatenate([np.eye(3)[None], p.rotations[1:]]), np.zeros(3), p.shape)
    moved = R.posed_vertices(rig, p)
    # to 1e-6 m: Anny's root reference orientation is the identity to float32 rounding
    np.testing.assert_allclose(moved, R.posed_vertices(rig, still) @ p.rotations[0].T + p.translation, atol=1e-6)


def test_rotvec_and_quaternion_round_trip():
    w = np.random.default_rng(1).normal(0, 1.2, (50, 3))
    w[0] = 0
    np.testing.assert_allclose(R.rotvec_to_matrix(R.matrix_to_rotvec(R.rotvec_to_matrix(w))), R.rotvec_to_matrix(w),
                               atol=1e-9)
    q = R.matrix_to_quat(R.rotvec_to_matrix(w))
    x, y, z, s = q.T  # the matrix of a unit quaternion
    m = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * s), 2 * (x * z + y * s),
                  2 * (x * y + z * s), 1 - 2 * (x * x + z * z), 2 * (y * z - x * s),
                  2 * (x * z - y * s), 2 * (y * z + x * s), 1 - 2 * (x * x + y * y)], 1).reshape(-1, 3, 3)
    np.testing.assert_allclose(m, R.rotvec_to_matrix(w), atol=1e-9)


def test_fit_recovers_a_body_of_the_model(rig, body):
    """A mesh the model itself makes: the fit finds it again (vertices within 2 mm, joints 1.5 mm)."""
    for seed in (2, 3):
        p = person_params(rig, seed)
        verts = R.posed_vertices(rig, p)
        joints = body.regressor_coarse @ verts[body.coarse_index]
        fit = F.fit_body(rig, body, verts, joints, iterations=10)
        np.testing.assert_allclose(fit.rotations @ np.swapaxes(fit.rotations, -1, -2), np.eye(3)[None].repeat(104, 0),
                                   atol=1e-9)  # rotations, not drifting down the chain
        assert fit.vertex_error_mm < 2.0 and fit.joint_error_mm < 1.5, (seed, fit.vertex_error_mm)
        assert np.abs(fit.shape - p.shape).max() < 0.3


def test_fit_with_fixed_shape_and_warm_start(rig, body):
    """Video use: one shape per track, each frame started from the previous one."""
    p = person_params(rig, 4)
    first = F.fit_body(rig, body, R.posed_vertices(rig, p), iterations=8)
    nxt = R.BodyParams(R.rotvec_to_matrix(R.matrix_to_rotvec(p.rotations) * 1.05), p.translation + 0.05, p.shape)
    fit = F.fit_body(rig, body, R.posed_vertices(rig, nxt), init=first, shape=first.shape, iterations=4)
    np.testing.assert_array_equal(fit.shape, first.shape)
    assert fit.vertex_error_mm < 5.0


def test_fit_track_three_frames(rig, body):
    """A video's person: one shape for the track, every frame's mesh found again."""
    p = person_params(rig, 17)
    frames = [R.BodyParams(R.rotvec_to_matrix(R.matrix_to_rotvec(p.rotations) * s), p.translation + [0.05 * k, 0, 0],
                           p.shape) for k, s in enumerate((1.0, 0.9, 0.8))]
    verts = np.stack([R.posed_vertices(rig, f) for f in frames])
    track = F.fit_track(rig, body, verts, name="walker")
    assert track.rotations.shape == (3, 104, 3, 3) and track.translations.shape == (3, 3) and track.shape.shape == (12,)
    assert track.errors[:, 0].max() < 3.0, track.errors
    np.testing.assert_allclose(R.posed_vertices(rig, track.frame(2)), verts[2], atol=0.02)


def test_fit_people_leaves_a_broken_mesh_alone(rig, body):
    from mugcli.pipeline import PersonMesh

    good = R.posed_vertices(rig, person_params(rig, 18)).astype(np.float32)
    bad = good.copy()
    bad[5] = np.nan
    people = [PersonMesh(v, body.regressor @ v, np.zeros(3), 0.0, np.zeros((19, 2)), np.ones(19), 1.0,
                         np.full(4, np.nan)) for v in (good, bad)]
    fitted = F.fit_people(people, body)
    assert fitted[0].body.vertex_error_mm < 5 and fitted[1].body is None


def test_body_model_json_round_trip(rig):
    p = person_params(rig, 5)
    entry = json.loads(json.dumps(p.to_json(rig)))
    assert entry["bones"] == list(rig.bone_names) and entry["anny_version"] == rig.anny_version
    q = R.params_from_json(entry)
    assert np.abs(R.posed_vertices(rig, q) - R.posed_vertices(rig, p)).max() < 2e-5
    np.testing.assert_allclose(entry["anny_blendshape_coeffs"], rig.beta_mean + p.shape @ rig.beta_basis, atol=1e-5)


@pytest.mark.slow
@pytest.mark.torch
def test_anny_posed_with_the_written_parameters_gives_the_mesh(rig, request):
    """The parameters as result.json writes them, given to the anny package: the same mesh (within the top-4 skin
    weights' difference: 1 mm mean)."""
    torch = pytest.importorskip("torch")
    anny = pytest.importorskip("anny")
    from anny.models.rigged_model import RiggedModelWithLinearBlendShapes

    assert anny.__version__ == rig.anny_version
    torch.set_grad_enabled(False)
    request.addfinalizer(lambda: torch.set_grad_enabled(True))  # not for the tests after this one
    model = anny.Anny().to(torch.float64)
    entry = json.loads(json.dumps(person_params(rig, 6).to_json(rig)))
    pose = torch.eye(4, dtype=torch.float64).repeat(1, 104, 1, 1)
    pose[0, :, :3, :3] = torch.as_tensor(R.rotvec_to_matrix(np.array(entry["rotations"])))
    pose[0, 0, :3, 3] = torch.as_tensor(entry["root_translation"])
    beta = torch.as_tensor(entry["anny_blendshape_coeffs"], dtype=torch.float64)[None]
    theirs = RiggedModelWithLinearBlendShapes.forward(model, pose, beta)["vertices"][0].numpy()
    ours = R.posed_vertices(rig, R.params_from_json(entry))
    d = np.linalg.norm(theirs - ours, axis=1) * 1000
    assert d.mean() < 1.0 and np.median(d) < 0.05, (d.mean(), np.median(d))


# --- GLB ----------------------------------------------------------------------------------------------------------

CAMERA = Camera(1000.0, 1000.0, 640.0, 360.0, 1280, 720, "focal")


def two_people(rig):
    return [person_params(rig, 7, 3.0), person_params(rig, 8, 5.0)]


def test_glb_skins_onto_the_given_mesh(rig, body):
    """Our own glTF skinning of the file (node TRS, inverse bind matrices, JOINTS_0/WEIGHTS_0) gives the predicted
    mesh in glTF axes: exactly with exact vertices, the model's mesh without."""
    params = two_people(rig)
    meshes = [R.posed_vertices(rig, p) + 0.004 * np.sin(np.arange(13718))[:, None] for p in params]
    tracks = [R.Track.of(f"person_{i:02d}", p) for i, p in enumerate(params)]
    doc, bins = read_glb(X.write_rigged_glb(rig, body.faces, tracks, CAMERA, meshes))
    assert [n["name"] for n in doc["nodes"] if "skin" in n] == ["person_00_mesh", "person_01_mesh"]
    assert doc["cameras"][0]["perspective"]["yfov"] == pytest.approx(2 * np.arctan(360 / 1000))
    assert doc["cameras"][0]["perspective"]["aspectRatio"] == pytest.approx(1280 / 720)
    for i, m in enumerate(meshes):
        skin = doc["skins"][i]
        assert [doc["nodes"][j]["name"] for j in skin["joints"]] == list(rig.bone_names)
        got = glb_skinned_vertices(doc, bins, i)
        assert np.abs(got - m @ CAM_TO_GL.T).max() < 1e-4  # float32 of the file
    doc, bins = read_glb(X.write_rigged_glb(rig, body.faces, tracks, CAMERA))
    assert np.abs(glb_skinned_vertices(doc, bins, 1) - R.posed_vertices(rig, params[1]) @ CAM_TO_GL.T).max() < 1e-4


def test_animated_glb_three_frames(rig, body):
    p = person_params(rig, 9)
    rots = np.stack([p.rotations, person_params(rig, 10).rotations, person_params(rig, 11).rotations])
    rots[:, 0] = p.rotations[0]
    track = R.Track("walker", rots, p.translation + np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0.1]]), p.shape)
    data = X.write_animated_glb(rig, body.faces, [track], fps=30.0, camera=CAMERA)
    doc, bins = read_glb(data)
    (anim,) = doc["animations"]
    assert len(anim["channels"]) == 105
    assert doc["accessors"][anim["samplers"][0]["input"]]["max"] == [pytest.approx(2 / 30)]
    for frame in range(3):
        got = glb_skinned_vertices(doc, bins, 0, frame=frame)
        want = X.posed_gltf_vertices(rig, track, frame)
        assert np.abs(got - want).max() < 1e-4, frame
    report = validate_glb(data)
    if report is not None:
        assert (report["errors"], report["warnings"]) == (0, 0), report


def test_glb_passes_the_khronos_validator(rig, body):
    params = two_people(rig)
    data = X.write_rigged_glb(rig, body.faces, [R.Track.of(f"p{i}", p) for i, p in enumerate(params)], CAMERA,
                              [R.posed_vertices(rig, p) for p in params])
    report = validate_glb(data)
    if report is None:
        pytest.skip("gltf-validator (npm) or node not installed")
    assert (report["errors"], report["warnings"]) == (0, 0), report


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("blender") is None, reason="blender not installed")
def test_blender_imports_one_armature_per_person(rig, body, tmp_path):
    params = two_people(rig)
    meshes = [R.posed_vertices(rig, p) for p in params]
    path = tmp_path / "rig.glb"
    path.write_bytes(X.write_rigged_glb(rig, body.faces, [R.Track.of(f"person_{i:02d}", p)
                                                          for i, p in enumerate(params)], CAMERA, meshes))
    res = blender_vertices(path, tmp_path)
    assert res["armatures"] == ["person_00", "person_01"] and res["cameras"] == ["camera"]
    assert set(res["bones"].values()) == {104}
    gl_to_blender = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    for i, m in enumerate(meshes):
        got = np.array(res["meshes"][f"person_{i:02d}_mesh"]["vertices"])
        d = np.linalg.norm(got - m @ CAM_TO_GL.T @ gl_to_blender.T, axis=1) * 1000
        assert res["meshes"][f"person_{i:02d}_mesh"]["armature"] == f"person_{i:02d}"
        assert d.max() < 5.0, d.max()


# --- BVH ----------------------------------------------------------------------------------------------------------

def test_euler_zxy_round_trip():
    rng = np.random.default_rng(12)
    Rm = R.rotvec_to_matrix(rng.normal(0, 1.0, (100, 3)))
    z, x, y = np.radians(X.euler_zxy(Rm)).T

    def axis(k, a):
        m = np.broadcast_to(np.eye(3), a.shape + (3, 3)).copy()
        i, j = [(1, 2), (2, 0), (0, 1)][k]
        m[:, i, i], m[:, i, j], m[:, j, i], m[:, j, j] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
        return m

    np.testing.assert_allclose(axis(2, z) @ axis(0, x) @ axis(1, y), Rm, atol=1e-9)


def _bvh_world(text: str, path, names):
    """Joint positions (F, J, 3) of a BVH text by train/bvh.py and, where installed, by bvhio."""
    from mugcli.train.bvh import bvh_forward_kinematics, parse_bvh

    ours = bvh_forward_kinematics(parse_bvh(text), names)
    try:
        import bvhio
    except ImportError:
        return ours, None
    path.write_text(text)
    root = bvhio.readAsHierarchy(str(path))
    frames = []
    for f in range(len(ours)):
        root.loadPose(f)
        frames.append([list(root.filter(n)[0].PositionWorld) for n in names])
    return ours, np.array(frames)


def test_bvh_skeleton_and_markers_read_back(rig, body, tmp_path):
    """The bones' heads where forward kinematics puts them, and the markers at the joints given (1 cm), by two
    readers."""
    p = person_params(rig, 13)
    track = R.Track.of("p", p)
    verts = R.posed_vertices(rig, p)
    joints = body.regressor_coarse @ verts[body.coarse_index] + 0.003  # result.json's joints_3d_cam, off the rig
    text = X.bvh_text(rig, track, 1 / 30, X.marker_offsets(rig, body, track, joints))
    names = list(rig.bone_names) + [f"mug_{n}" for n in JOINT_NAMES]
    (W_rot, W_t), _ = R.forward_kinematics(rig, R.rest_body(rig, p.shape), p.rotations, p.translation)
    want = np.concatenate([W_t, joints]) @ CAM_TO_GL.T
    for got in _bvh_world(text, tmp_path / "p.bvh", names):
        if got is not None:
            assert np.linalg.norm(got[0] - want, axis=1).max() < 1e-3


def test_bvh_three_frames(rig, tmp_path):
    p = person_params(rig, 14)
    rots = np.stack([p.rotations, person_params(rig, 15).rotations, person_params(rig, 16).rotations])
    trans = p.translation + np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0.05, 0]])
    track = R.Track("w", rots, trans, p.shape)
    text = X.bvh_text(rig, track, 1 / 25)
    assert "Frames: 3" in text and "Frame Time: 0.040000" in text
    (_, W_t), _ = R.forward_kinematics(rig, R.rest_body(rig, p.shape), rots, trans)
    for got in _bvh_world(text, tmp_path / "w.bvh", list(rig.bone_names)):
        if got is not None:
            assert np.abs(got - W_t @ CAM_TO_GL.T).max() < 1e-3


@pytest.mark.slow
def test_mug_infer_rig_writes_everything(tmp_path):
    from click.testing import CliRunner

    from mugcli.cli import main
    from tests.conftest import REPO

    r = CliRunner().invoke(main, ["infer", "--poses", str(REPO / "examples" / "three_people.json"), "--out",
                                  str(tmp_path), "--rig", "--format", "none"])
    assert r.exit_code == 0, r.output
    folder = tmp_path / "three_people"
    res = json.loads((folder / "result.json").read_text())
    assert sorted(f.name for f in folder.iterdir()) == ["person_00.bvh", "person_01.bvh", "person_02.bvh",
                                                        "result.json", "rig.glb"]
    for i, person in enumerate(res["people"]):
        bm = person["body_model"]
        assert len(bm["rotations"]) == 104 and len(bm["shape"]) == 12 and person["bvh"] == f"person_{i:02d}.bvh"
        assert bm["fit_vertex_error_mm"] < 20 and bm["fit_joint_error_mm"] < 15
        text = (folder / person["bvh"]).read_text()
        got, _ = _bvh_world(text, tmp_path / "x.bvh", [f"mug_{n}" for n in JOINT_NAMES])
        want = np.array(person["joints_3d_cam"]) @ CAM_TO_GL.T
        assert np.linalg.norm(got[0] - want, axis=1).max() < 0.01
    report = validate_glb((folder / "rig.glb").read_bytes())
    if report is not None:
        assert (report["errors"], report["warnings"]) == (0, 0), report


@pytest.mark.slow
def test_reconstruct_with_rig_carries_the_parameters(tmp_path):
    import mugcli
    from tests.conftest import SHARED_DATA

    photo = SHARED_DATA / "images" / "mhp" / "10084.jpg"
    if not photo.is_file():
        pytest.skip("shared photos absent")
    scene = mugcli.reconstruct(photo, rig=True)
    assert scene.people and all(isinstance(p.body, R.BodyParams) for p in scene.people)
    for p in scene.people:
        assert p.body.vertex_error_mm < 20 and p.body.joint_error_mm < 15
        assert np.linalg.norm(R.posed_vertices(R.load_rig_assets(), p.body) - p.vertices, axis=1).mean() < 0.02
    folder = mugcli.write(scene, tmp_path)
    assert (folder / "rig.glb").is_file() and (folder / "person_00.bvh").is_file()
    assert mugcli.reconstruct(photo).people[0].body is None  # without rig: no fit
