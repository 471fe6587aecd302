import io

import numpy as np
import pytest
import trimesh

from mugcli.export import EXPORTERS, export_scene, write_atomic, write_directory_atomic

TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float64) * 0.5 + [0.1, -0.2, 3.0]
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_round_trip(fmt):
    data = EXPORTERS[fmt](TET_V, TET_F)
    mesh = trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh", process=False)
    np.testing.assert_allclose(mesh.vertices, TET_V, atol=1e-6)
    np.testing.assert_array_equal(mesh.faces, TET_F)


@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_scene_holds_everyone(fmt):
    data = export_scene([("person_00", TET_V, TET_F), ("person_01", TET_V + 1, TET_F)], fmt)
    scene = trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh", process=False)
    assert len(scene.vertices) == 8 and len(scene.faces) == 8
    np.testing.assert_allclose(np.sort(scene.vertices[:, 2]), np.sort(np.r_[TET_V[:, 2], TET_V[:, 2] + 1]), atol=1e-6)


def test_obj_text_is_exact():
    text = EXPORTERS["obj"](np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]), np.array([[0, 1, 2]]))
    lines = [ln for ln in text.decode().splitlines() if ln and not ln.startswith("#")]
    assert lines == ["v 0.00000000 0.00000000 1.00000000", "v 1.00000000 0.00000000 1.00000000",
                     "v 0.00000000 1.00000000 1.00000000", "f 1 2 3"]


def test_atomic_writes_leave_no_temporaries(tmp_path):
    write_atomic(tmp_path / "a" / "x.bin", b"123")
    assert (tmp_path / "a" / "x.bin").read_bytes() == b"123"
    write_directory_atomic(tmp_path / "d", {"one.txt": b"1"})
    write_directory_atomic(tmp_path / "d", {"two.txt": b"2"})  # replaces the folder
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["two.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "d"]
