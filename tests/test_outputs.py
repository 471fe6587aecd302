import os
import stat

import pytest

from mugcli.errors import MugError
from mugcli.outputs import (
    MAX_NAME_BYTES,
    TMP_PREFIX,
    assign_folders,
    folder_parts,
    remove_leftovers,
    write_atomic,
    write_result_folder,
)


def test_folder_names_are_safe_and_bounded():
    assert folder_parts("a/b/photo.jpg") == ("a", "b", "photo")
    assert folder_parts("../../etc/passwd.png") == ("etc", "passwd")
    assert folder_parts("C:\\x\\y.jpg") == ("C_", "x", "y")
    assert folder_parts(".hidden.jpg") == ("_.hidden",)
    assert folder_parts("a\x00b.jpg") == ("a_b",)
    long = folder_parts("x" * 300 + ".jpg")[0]
    assert len(long.encode()) <= MAX_NAME_BYTES and long != folder_parts("x" * 301 + ".jpg")[0]
    for bad in (".", "/", "\\", "..", ""):
        with pytest.raises(MugError, match="no output folder"):
            folder_parts(bad)


def test_two_inputs_never_share_a_folder():
    f = assign_folders(["a.jpg", "a.png", "b.jpg", "c.jpg", "c/d.jpg", "E.jpg", "e.png"])
    assert f["a.jpg"] == ("a.jpg",) and f["a.png"] == ("a.png",)  # same stem: the extension stays
    assert f["b.jpg"] == ("b",)
    assert f["c.jpg"] == ("c.jpg",) and f["c/d.jpg"] == ("c", "d")  # a folder never holds another image's folder
    assert f["E.jpg"] == ("E.jpg",) and f["e.png"] == ("e.png",)  # case-insensitive file systems
    assert assign_folders(["x/a.jpg", "x/a.jpg/b.jpg"]) == {"x/a.jpg": ("x", "a"), "x/a.jpg/b.jpg": ("x", "a.jpg", "b")}
    clash = assign_folders(["x/a.jpg", "x/a.png", "x/a.jpg/b.jpg"])  # only possible in a poses file
    assert clash["x/a.png"] == ("x", "a.png") and clash["x/a.jpg/b.jpg"] == ("x", "a.jpg", "b")
    assert isinstance(clash["x/a.jpg"], MugError)


def test_atomic_writes_leave_no_temporaries(tmp_path):
    write_atomic(tmp_path / "a" / "x.bin", b"123")
    assert (tmp_path / "a" / "x.bin").read_bytes() == b"123"
    write_result_folder(tmp_path, ("d",), {"result.json": b"1"})
    write_result_folder(tmp_path, ("d",), {"result.json": b"2", "two.txt": b"2"})  # replaces the folder
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["result.json", "two.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "d"]


def test_result_folders_have_normal_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        d = write_result_folder(tmp_path, ("p",), {"result.json": b"{}"})
    finally:
        os.umask(old)
    assert stat.S_IMODE(d.stat().st_mode) == 0o755 and stat.S_IMODE((d / "result.json").stat().st_mode) == 0o644


def test_nothing_is_written_through_a_symlink_or_over_a_file(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "a").symlink_to(victim)
    with pytest.raises(MugError, match="symbolic link"):
        write_result_folder(out, ("a", "b"), {"result.json": b"{}"})
    (out / "f").write_text("mine")
    with pytest.raises(MugError, match="file stands|not a result folder"):
        write_result_folder(out, ("f", "x"), {"result.json": b"{}"})
    (out / "g").mkdir()
    (out / "g" / "notes.txt").write_text("mine")
    with pytest.raises(MugError, match="not a result folder"):
        write_result_folder(out, ("g",), {"result.json": b"{}"})
    assert list(victim.iterdir()) == [] and (out / "f").read_text() == "mine"


def test_leftovers_of_a_killed_run_are_removed(tmp_path):
    (tmp_path / "ok").mkdir()
    (tmp_path / "ok" / "result.json").write_text("{}")
    (tmp_path / f"{TMP_PREFIX}abc.tmp").mkdir()
    (tmp_path / f"{TMP_PREFIX}abc.tmp" / "person_00.obj").write_text("v 1")
    (tmp_path / "ok" / f"{TMP_PREFIX}x.tmp").write_text("half")
    assert remove_leftovers(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["ok", "result.json"]
