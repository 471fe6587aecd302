"""The public API as the README shows it, and the CLI's promises about itself."""
import re
from dataclasses import replace

import click
import cv2
import numpy as np
import pytest

import mugcli
from mugcli import app, engine
from mugcli.cli import main
from mugcli.errors import MugError
from tests.conftest import REPO

EXAMPLE = REPO / "examples" / "three_people.json"


def _readme_library_example() -> str:
    text = (REPO / "README.md").read_text()
    section = text[text.index("## Library"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.mark.slow
def test_the_readme_library_example_runs(tmp_path, monkeypatch):
    """The README's snippet as it stands: nothing injected, only its example paths made absolute (it runs from a
    clone's root) and its prints silenced."""
    monkeypatch.chdir(tmp_path)
    code = _readme_library_example().replace('"examples/', '"' + str(REPO / "examples") + "/")
    ns = {"print": lambda *a: None}
    exec(compile(code, "README.md", "exec"), ns)  # noqa: S102 - the README's own example
    assert (tmp_path / "meshes" / "astronaut" / "result.json").is_file()
    assert (tmp_path / "meshes" / "astronaut" / "scene.glb").is_file()
    assert len(ns["scene"].people) == 3 and ns["scene"].people[0].vertices.shape == (13718, 3)
    assert all(2.0 < p.root[2] < 20.0 for p in ns["scene"].people)


def test_every_option_of_every_command_has_help():
    def walk(cmd, path):
        for p in cmd.params:
            if isinstance(p, click.Option):
                assert p.help, f"{path} {p.opts[0]} has no help text"
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(main, "mug")


@pytest.mark.slow
def test_the_threaded_folder_engine_writes_what_a_plain_loop_writes(tmp_path, monkeypatch):
    """run_poses reads ahead and writes behind in threads; its files are byte for byte those of one image after the
    other through Worker.process (images one by one: made together, the last float bits differ: test_batching.py)."""
    monkeypatch.setattr(engine, "POSES_BATCH", 1)
    from mugcli.outputs import assign_folders
    from mugcli.poses import load_poses

    (one,) = load_poses(EXAMPLE)
    entries = [replace(one, name=f"im{i}.jpg") for i in range(5)]
    for fmt in ("obj", "glb"):
        job = app.InferJob(out=tmp_path / f"threads_{fmt}", fmt=fmt)
        worker = app.Worker(job)
        report = engine.run_poses(job, worker, entries)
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


XY = np.array([[[320, 100], [328, 92], [312, 92], [338, 96], [302, 96], [350, 140], [290, 140], [362, 200],
                [278, 200], [368, 255], [272, 255], [340, 260], [300, 260], [342, 350], [298, 350], [344, 440],
                [296, 440]]], np.float32)
SCORE = np.ones((1, 17), np.float32)


@pytest.mark.parametrize("kw, says", [
    (dict(intrinsics={}), "intrinsics must be an object with fx"),
    (dict(intrinsics={"fy": 1000}), "intrinsics must be an object with fx"),
    (dict(intrinsics={"fx": 1000, "fy": 0}), "intrinsics fy = 0 px is outside"),
    (dict(intrinsics={"fx": "a"}), "intrinsics fx must be a number"),
    (dict(intrinsics=[1000]), "intrinsics must be an object"),
    (dict(focal=0.5), "focal lengths must be"), (dict(focal="900"), "focal = '900'"), (dict(fov=500), "500 deg"),
    (dict(score=1.0), "score ()"), (dict(score=np.ones((1, 16))), "score (1, 16)"),
    (dict(xy=XY[..., :1]), "xy has shape (1, 17, 1)"), (dict(layout="coco18"), "layout 'coco18' is unknown"),
    (dict(width=0), "width: 0 px"), (dict(height="tall"), "height: must be a number"),
    (dict(xy=np.full_like(XY, np.nan)), "NaN or infinity"), (dict(xy=XY * 1e6), "far outside the 640x480 image"),
    (dict(xy=np.repeat(XY, 129, 0), score=np.ones((129, 17))), "129 people, more than the 128"),
    (dict(threads=-1), "threads = -1"),
])
def test_the_library_refuses_what_the_cli_refuses_with_one_line(kw, says):
    args = dict(xy=XY, score=SCORE, width=640, height=480)
    args.update(kw)
    with pytest.raises(MugError) as err:
        mugcli.reconstruct_poses(args.pop("xy"), args.pop("score"), **args)
    msg = str(err.value)
    assert says in msg and "\n" not in msg and "--" not in msg, msg


def test_the_library_takes_one_person_without_the_n_axis_and_numpy_numbers():
    one = mugcli.reconstruct_poses(XY[0], SCORE[0], np.int64(640), np.int32(480),
                                   intrinsics={"fx": np.float32(500), "cy": np.float64(240)})
    assert (one.camera.fx, one.camera.fy, one.camera.cx, one.camera.cy) == (500, 500, 320, 240)
    one = mugcli.reconstruct_poses(XY[0], SCORE[0], 640, 480)
    two = mugcli.reconstruct_poses(XY, SCORE, 640, 480)
    np.testing.assert_allclose(one.people[0].root, two.people[0].root, atol=1e-6)


def test_write_refuses_bad_arguments_naming_them(tmp_path):
    scene = mugcli.reconstruct_poses(XY, SCORE, 640, 480)
    for kw, says in ((dict(axes="x"), "axes = 'x'"), (dict(axes="blender"), "axes = 'blender'"),
                     (dict(fmt="stl"), "fmt = 'stl'"),
                     (dict(preview=True, image=np.zeros((10, 10, 3), np.uint8)), "(480, 640, 3) uint8"),
                     (dict(preview=True, image=np.zeros((480, 640), np.uint8)), "(480, 640, 3) uint8")):
        with pytest.raises(MugError, match=re.escape(says)):
            mugcli.write(scene, tmp_path / "out", **kw)
    (tmp_path / "file").write_text("x")
    with pytest.raises(MugError) as err:
        mugcli.write(scene, tmp_path / "file")
    assert "is a file" in str(err.value) and "--" not in str(err.value)
    assert not (tmp_path / "out").exists()


def test_no_module_or_doc_cites_files_outside_the_repo():
    """DESIGN.md is not in the repository: modules and docs cite docs/ or the module that states the fact."""
    cited = [str(p.relative_to(REPO)) for p in [*REPO.glob("mugcli/**/*.py"), *REPO.glob("mugcli/**/*.md"),
                                                *REPO.glob("docs/*.md"), *REPO.glob("tools/*.py"), REPO / "README.md"]
             if "DESIGN.md" in p.read_text()]
    assert cited == []
