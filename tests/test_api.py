"""The public API as the README shows it, and the CLI's promises about itself."""
import re
from dataclasses import replace

import click
import cv2
import numpy as np
import pytest

from mugcli import app
from mugcli.cli import main
from tests.conftest import REPO, SHARED_DATA

EXAMPLE = REPO / "examples" / "three_people.json"


def _readme_library_example() -> str:
    text = (REPO / "README.md").read_text()
    section = text[text.index("## Library"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.mark.slow
def test_the_readme_library_example_runs(tmp_path, monkeypatch):
    photo = SHARED_DATA / "images" / "mhp" / "10084.jpg"
    if not photo.is_file():
        photo = tmp_path / "photo.jpg"
        cv2.imwrite(str(photo), np.full((240, 320, 3), 120, np.uint8))
    monkeypatch.chdir(tmp_path)
    code = _readme_library_example().replace('"photo.jpg"', repr(str(photo)))
    xy = np.array([[[320, 100], [328, 92], [312, 92], [338, 96], [302, 96], [350, 140], [290, 140], [362, 200],
                    [278, 200], [368, 255], [272, 255], [340, 260], [300, 260], [342, 350], [298, 350], [344, 440],
                    [296, 440]]], np.float32)
    ns = {"xy": xy, "score": np.ones((1, 17), np.float32), "print": lambda *a: None}
    exec(compile(code, "README.md", "exec"), ns)  # noqa: S102 - the README's own example
    folder = tmp_path / "meshes" / photo.stem
    assert (folder / "result.json").is_file()
    assert len(ns["scene"].people) == 1 and ns["scene"].people[0].vertices.shape == (13718, 3)


def test_every_option_of_every_command_has_help():
    def walk(cmd, path):
        for p in cmd.params:
            if isinstance(p, click.Option):
                assert p.help, f"{path} {p.opts[0]} has no help text"
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(main, "mug")


@pytest.mark.slow
def test_the_threaded_folder_engine_writes_what_a_plain_loop_writes(tmp_path):
    """run_poses reads ahead and writes behind in threads; its files are byte for byte those of one image after the
    other through Worker.process."""
    from mugcli.outputs import assign_folders
    from mugcli.poses import load_poses

    (one,) = load_poses(EXAMPLE)
    entries = [replace(one, name=f"im{i}.jpg") for i in range(5)]
    for fmt in ("obj", "glb"):
        job = app.InferJob(out=tmp_path / f"threads_{fmt}", fmt=fmt)
        worker = app.Worker(job)
        report = app.run_poses(job, worker, entries)
        assert report.done == len(entries) and not report.failures
        plain = app.InferJob(out=tmp_path / f"plain_{fmt}", fmt=fmt)
        (tmp_path / f"plain_{fmt}").mkdir()
        w2 = app.Worker(plain)
        folders = assign_folders([e.name for e in entries])
        for e in entries:
            assert w2.process(e, e.name, folders[e.name]).status == "done"
        a = sorted(p.relative_to(job.out) for p in job.out.rglob("*") if p.is_file())
        b = sorted(p.relative_to(plain.out) for p in plain.out.rglob("*") if p.is_file())
        assert a == b and len(a) == len(entries) * 5
        for rel in a:
            assert (job.out / rel).read_bytes() == (plain.out / rel).read_bytes(), rel


def test_decoder_warnings_do_not_leak_onto_stderr(tmp_path, capfd):
    from mugcli.images import read_image

    ok, buf = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    data = bytearray(buf.tobytes())
    data[len(data) // 2:len(data) // 2 + 8] = b"\0" * 8  # corrupt scan data: libjpeg warns, still decodes
    (tmp_path / "c.jpg").write_bytes(bytes(data))
    read_image(tmp_path / "c.jpg")
    assert "Corrupt JPEG" not in capfd.readouterr().err
