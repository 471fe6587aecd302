import io
import json

import numpy as np
import pytest
import trimesh

from mugcli.errors import MugError
from mugcli.export import EXPORTERS, export_obj, export_scene, json_bytes, mesh_files

TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float64) * 0.5 + [0.1, -0.2, 3.0]
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_round_trip(fmt):
    data = EXPORTERS[fmt](TET_V, TET_F)
    mesh = trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh", process=False)
    np.testing.assert_allclose(mesh.vertices, TET_V, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(mesh.faces, TET_F)


@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_scene_holds_everyone(fmt):
    data = export_scene([("person_00", TET_V, TET_F), ("person_01", TET_V + 1, TET_F)], fmt)
    scene = trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh", process=False)
    assert len(scene.vertices) == 8 and len(scene.faces) == 8
    np.testing.assert_allclose(np.sort(scene.vertices[:, 2]), np.sort(np.r_[TET_V[:, 2], TET_V[:, 2] + 1]),
                               rtol=1e-6, atol=1e-7)


def test_obj_text_is_exact():
    text = export_obj(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [-0.0, 1.0, -1234.5]]), np.array([[0, 1, 2]]))
    assert text.decode().splitlines() == ["v 0.00000000 0.00000000 1.00000000", "v 1.00000000 0.00000000 1.00000000",
                                          "v -0.00000000 1.00000000 -1234.50000000", "f 1 2 3"]


def test_obj_numbers_are_those_of_printf():
    """The vectorised writer prints every float32 coordinate as "%.8f" does (and as trimesh's OBJ export did):
    ties to even, the sign of -0.0 and of tiny negatives, numbers of up to 5 integer digits."""
    rng = np.random.default_rng(0)
    v = (rng.normal(0, 3, (5000, 3))).astype(np.float32)
    v[:4] = [[2 ** -9, -2 ** -9, -0.0], [-1e-9, 5e-9, 12345.5], [0.999999995, -9999.999, 7.0], [1e-12, -1e-12, 0.5]]
    f = rng.integers(0, 5000, (100, 3))
    expect = "".join("v %.8f %.8f %.8f\n" % tuple(row) for row in v.astype(np.float64))
    expect += "".join("f %d %d %d\n" % tuple(row) for row in f + 1)
    assert export_obj(v, f).decode() == expect


def test_writers_refuse_non_finite_meshes():
    bad = TET_V.copy()
    bad[1, 2] = np.nan
    for fmt in EXPORTERS:
        with pytest.raises(MugError, match="NaN"):
            EXPORTERS[fmt](bad, TET_F)


def test_mesh_files_per_format():
    verts, joints, roots = [TET_V, TET_V + 1], [TET_V[:2], TET_V[:2] + 1], [TET_V[0], TET_V[0] + 1]
    assert sorted(mesh_files("obj", verts, TET_F, joints, roots)) == ["person_00.obj", "person_01.obj", "scene.obj"]
    assert mesh_files("none", verts, TET_F, joints, roots) == {}
    for fmt in ("obj", "ply", "glb", "npz", "none"):  # nobody in the image: no mesh files in any format
        assert mesh_files(fmt, [], TET_F, [], []) == {}
    npz = np.load(io.BytesIO(mesh_files("npz", verts, TET_F, joints, roots)["people.npz"]))
    assert npz["vertices"].shape == (2, 4, 3) and npz["faces"].shape == (4, 3) and npz["roots"].shape == (2, 3)
    np.testing.assert_allclose(npz["vertices"][1], TET_V + 1, rtol=1e-6)
    # the scene OBJ is the people's lines with shifted face numbers
    files = mesh_files("obj", verts, TET_F, joints, roots)
    scene = trimesh.load(io.BytesIO(bytes(files["scene.obj"])), file_type="obj", process=False)
    np.testing.assert_array_equal(scene.faces, np.r_[TET_F, TET_F + 4])


def test_json_is_standard():
    assert json_bytes({"a": 1.5}) == b'{\n "a": 1.5\n}\n'
    doc = {"joints": [[0.1, -2.0, 3e-7], [1, 2, 3]], "names": ["\u00e9", "b"], "people": [{"id": 0, "xy": [1.5, 2]}],
           "empty": [], "none": {}, 3: None, "nested": [[1, [2, [3]]], {"k": (1, 2)}]}
    text = json_bytes(doc).decode("ascii")
    assert json.loads(text) == json.loads(json.dumps(doc))  # what json writes, read back
    lines = text.splitlines()
    # a list without an object in it is one line; objects (and lists holding them) open one line a member
    assert ' "joints": [[0.1, -2.0, 3e-07], [1, 2, 3]],' in lines and '   "xy": [1.5, 2]' in lines
    assert ' "names": ["\\u00e9", "b"],' in lines and ' "3": null,' in lines and ' "empty": [],' in lines
    assert lines[-1] == "}" and text.endswith("}\n")
    with pytest.raises(MugError, match="not finite"):
        json_bytes({"a": float("inf")})


def test_glb_is_a_valid_gltf_with_a_named_node_per_person():
    import json as js
    import struct

    data = export_scene([("person_00", TET_V, TET_F), ("person_01", TET_V + 1, TET_F)], "glb")
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data)) and length % 4 == 0
    jlen, jtype = struct.unpack_from("<I4s", data, 12)
    doc = js.loads(data[20:20 + jlen])
    assert jtype == b"JSON" and [n["name"] for n in doc["nodes"]] == ["person_00", "person_01"]
    pos = doc["accessors"][doc["meshes"][1]["primitives"][0]["attributes"]["POSITION"]]
    np.testing.assert_allclose(pos["min"], (TET_V + 1).min(0), rtol=1e-6)
    np.testing.assert_allclose(pos["max"], (TET_V + 1).max(0), rtol=1e-6)
    scene = trimesh.load(io.BytesIO(data), file_type="glb")
    assert sorted(scene.geometry) == ["person_00", "person_01"]
    np.testing.assert_allclose(scene.geometry["person_01"].vertices, TET_V + 1, rtol=1e-6)


def test_glb_indices_are_16_bit_where_they_fit_and_32_bit_past_them():
    """Anny's 13,718 vertices take unsigned 16-bit indices (a third of the file less); a mesh of more than 65,535
    vertices takes 32-bit ones; both read back as the same triangles, and the Khronos validator finds nothing."""
    import json as js
    import struct

    from tests.rig_helpers import validate_glb

    big_v = np.random.default_rng(0).standard_normal((70_000, 3)).astype(np.float32)
    big_f = np.array([[0, 1, 69_999], [2, 3, 4]])
    for v, f, ctype in ((TET_V, TET_F, 5123), (big_v, big_f, 5125)):
        data = export_scene([("person_00", v, f)], "glb")
        jlen = struct.unpack_from("<I", data, 12)[0]
        doc = js.loads(data[20:20 + jlen])
        acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]
        assert acc["componentType"] == ctype and acc["count"] == f.size
        assert doc["bufferViews"][acc["bufferView"]]["byteLength"] == f.size * (2 if ctype == 5123 else 4)
        mesh = trimesh.load(io.BytesIO(data), file_type="glb", process=False).geometry["person_00"]
        np.testing.assert_array_equal(mesh.faces, f)
        np.testing.assert_allclose(mesh.vertices, v, rtol=1e-6)
        if ctype == 5123:  # the big one has unused vertices: the validator warns of those, rightly
            report = validate_glb(data)
            assert report is None or (report["errors"], report["warnings"]) == (0, 0), report


def test_result_json_says_what_was_seen_and_who_was_left_out():
    from mugcli.camera import make_camera
    from mugcli.export import result_to_json
    from mugcli.joints import NUM_JOINTS
    from mugcli.pipeline import PersonMesh, SceneResult

    score = np.full(NUM_JOINTS, 0.9, np.float32)
    score[[13, 15]] = [0.2, 0.0]  # a knee guessed, an ankle missing
    p = PersonMesh(TET_V, np.zeros((NUM_JOINTS, 3), np.float32), np.array([0.0, 0.0, 3.0]), 1.0,
                   np.zeros((NUM_JOINTS, 2), np.float32), score, 0.8, np.full(4, np.nan, np.float32), 1.05,
                   score >= 0.3)
    res = SceneResult("x", make_camera(100, 100), [p], 2, True, 1, duplicates=1, over_max=3, placed=True)
    js = result_to_json(res, None)
    seen = js["people"][0]["joints_seen"]
    assert seen[13] is False and seen[15] is False and sum(seen) == NUM_JOINTS - 2
    assert js["people"][0]["body_scale"] == 1.05 and js["model"]["placed"] is True
    assert js["people_found"] == 7 and js["left_out"] == {"too_few_joints": 2, "duplicates": 1, "over_max_people": 3}


def test_files_made_as_written_equal_the_whole_writers(tmp_path):
    """mesh_files makes each file a person at a time (FileParts): the same bytes as the one-pass writers, pickled
    (worker processes) and written (outputs.write_result_folder) as they are."""
    import pickle

    from mugcli.export import FileParts, export_ply
    from mugcli.outputs import write_result_folder

    rng = np.random.default_rng(3)
    verts = [TET_V + rng.normal(size=(4, 3)) for _ in range(3)]
    joints, roots = [v[:2] for v in verts], [v[0] for v in verts]
    for fmt in ("obj", "ply", "glb"):
        files = mesh_files(fmt, verts, TET_F, joints, roots)
        assert all(isinstance(f, FileParts) for f in files.values())
        for i, v in enumerate(verts):
            assert bytes(files[f"person_{i:02d}.{fmt}"]) == EXPORTERS[fmt](v, TET_F)
        scene = bytes(files[f"scene.{fmt}"])
        assert scene == bytes(pickle.loads(pickle.dumps(files[f"scene.{fmt}"])))
        if fmt == "ply":  # one PLY of everyone: the concatenated vertices, face numbers shifted
            assert scene == export_ply(np.concatenate(verts), np.concatenate([TET_F + 4 * i for i in range(3)]))
        else:
            mesh = trimesh.load(io.BytesIO(scene), file_type=fmt, process=False, force="mesh")
            np.testing.assert_allclose(np.sort(mesh.vertices, 0), np.sort(np.concatenate(verts), 0), rtol=1e-5,
                                       atol=1e-6)
            assert len(mesh.faces) == 3 * len(TET_F)
        folder = write_result_folder(tmp_path / fmt, ("img",), files)
        assert (folder / f"scene.{fmt}").read_bytes() == scene


def test_nan_mesh_refused_before_any_file_is_made():
    bad = TET_V.copy()
    bad[0, 0] = np.nan
    for fmt in ("obj", "ply", "glb", "npz"):
        with pytest.raises(MugError, match="NaN"):
            mesh_files(fmt, [TET_V, bad], TET_F, [TET_V[:2]] * 2, [TET_V[0]] * 2)


def test_bounds_are_the_column_min_and_max():
    from mugcli.export import bounds

    rng = np.random.default_rng(3)
    for shape in ((13718, 3), (5, 4), (1, 3)):
        v = rng.normal(0, 100, shape).astype(np.float32)
        lo, hi = bounds(v)
        assert lo == v.min(0).tolist() and hi == v.max(0).tolist()
