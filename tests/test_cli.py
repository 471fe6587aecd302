import json

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from mugcli.camera import make_camera, project_points
from mugcli.cli import main
from mugcli.joints import JOINT_NAMES, ROOT
from tests.conftest import REPO

EXAMPLE = REPO / "examples" / "three_people.json"


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_infer_poses_writes_everything(tmp_path):
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path)
    assert r.exit_code == 0, r.output
    folder = tmp_path / "three_people"
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["person_00.obj", "person_01.obj", "person_02.obj", "result.json", "scene.obj"]
    res = json.loads((folder / "result.json").read_text())
    assert res["joints"] == list(JOINT_NAMES) and res["axes"] == "opencv" and res["units"] == "m"
    assert res["camera"]["source"] == "intrinsics"
    src = json.loads(EXAMPLE.read_text())["images"][0]
    cam = make_camera(src["width"], src["height"], intrinsics=src["intrinsics"])
    for person in res["people"]:
        mesh = trimesh.load(folder / person["mesh"], process=False)
        assert mesh.vertices.shape == (13718, 3) and mesh.faces.shape == (27420, 3)
        # the root projects near the pelvis pixel (placed against all seen joints: align.place), in front of the camera
        root = np.array(person["root_cam"])
        assert root[2] > 0
        np.testing.assert_allclose(project_points(root, cam), person["keypoints_2d"][ROOT][:2],
                                   atol=0.01 * max(cam.width, cam.height))
        assert len(person["joints_3d_cam"]) == 19


def _untrained_copy(path):
    """The shipped network with its metadata saying untrained (mug.trained "0"): what `mug export` writes for
    initial weights."""
    import onnx

    from mugcli.runtime import DEFAULT_MODEL

    model = onnx.load(str(DEFAULT_MODEL))
    (entry,) = [p for p in model.metadata_props if p.key == "mug.trained"]
    assert entry.value == "1"  # the shipped one is trained
    entry.value = "0"
    onnx.save(model, str(path))
    return path


def test_untrained_model_is_announced(tmp_path):
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "shipped")
    assert r.exit_code == 0 and "UNTRAINED" not in r.output
    model = _untrained_copy(tmp_path / "untrained.onnx")
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "untrained", "--model", model)
    assert r.exit_code == 0, r.output
    result = json.loads((tmp_path / "untrained" / "three_people" / "result.json").read_text())
    assert result["model"]["trained"] is False
    (line,) = [ln for ln in r.output.splitlines() if "UNTRAINED" in ln]
    assert line.startswith("warning:") and str(model) in line


@pytest.mark.slow  # the 2D stage on a photo, in this process and in two worker processes
@pytest.mark.parametrize("processes", ["1", "2"])
def test_untrained_model_is_announced_once_for_photos(tmp_path, processes):
    from tests.conftest import REPO

    model = _untrained_copy(tmp_path / "untrained.onnx")
    photos = tmp_path / "photos"
    photos.mkdir()
    for k in range(2):
        (photos / f"p{k}.jpg").write_bytes((REPO / "examples" / "camera.jpg").read_bytes())
    r = run("infer", photos, "--out", tmp_path / "out", "--model", model, "--processes", processes)
    assert r.exit_code == 0, r.output
    (line,) = [ln for ln in r.output.splitlines() if "UNTRAINED" in ln]
    assert line.startswith("warning:") and str(model) in line


@pytest.mark.parametrize("fmt", ["ply", "glb"])
def test_formats_and_axes(tmp_path, fmt):
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path, "--format", fmt, "--axes", "opengl")
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "three_people" / "result.json").read_text())
    assert res["axes"] == "opengl" and all(p["root_cam"][2] < 0 for p in res["people"])  # opengl looks down -z
    assert (tmp_path / "three_people" / f"scene.{fmt}").is_file()


def test_second_run_skips_done_images(tmp_path):
    assert run("infer", "--poses", EXAMPLE, "--out", tmp_path).exit_code == 0
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path)
    assert r.exit_code == 0 and "1 skipped" in r.output


def test_bad_poses_file_one_line_and_exit_1(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{oops")
    r = run("infer", "--poses", bad, "--out", tmp_path / "out")
    assert r.exit_code == 1
    assert r.output.strip().startswith("error:") and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_bad_image_entry_does_not_stop_the_others(tmp_path):
    doc = json.loads(EXAMPLE.read_text())
    broken = dict(doc["images"][0], name="broken.jpg", people=[{"keypoints": [[0, 0, 1]] * 3}])
    doc["images"].append(broken)
    p = tmp_path / "poses.json"
    p.write_text(json.dumps(doc))
    r = run("infer", "--poses", p, "--out", tmp_path / "out")
    assert r.exit_code == 1
    assert "broken" in r.output and "1 done" in r.output
    assert (tmp_path / "out" / "three_people" / "result.json").is_file()
    assert not (tmp_path / "out" / "broken").exists()


def test_zero_people_is_a_result(tmp_path):
    p = tmp_path / "poses.json"
    p.write_text(json.dumps({"images": [{"name": "empty.png", "width": 64, "height": 48, "people": []}]}))
    r = run("infer", "--poses", p, "--out", tmp_path / "out", "--focal", 900)
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "out" / "empty" / "result.json").read_text())
    assert res["people"] == [] and res["camera"]["fx"] == 900


def test_usage_errors_exit_2(tmp_path):
    assert run("infer", "--out", tmp_path).exit_code == 2
    assert run("infer", "--poses", EXAMPLE, "--out", tmp_path, "--format", "stl").exit_code == 2


def test_intrinsics_file(tmp_path):
    k = tmp_path / "K.json"
    k.write_text(json.dumps({"fx": 1000, "fy": 1000, "cx": 10, "cy": 20}))
    p = tmp_path / "poses.json"
    doc = json.loads(EXAMPLE.read_text())
    del doc["images"][0]["intrinsics"]
    p.write_text(json.dumps(doc))
    assert run("infer", "--poses", p, "--out", tmp_path / "o", "--intrinsics", k).exit_code == 0
    cam = json.loads((tmp_path / "o" / "three_people" / "result.json").read_text())["camera"]
    assert (cam["fx"], cam["cx"], cam["cy"], cam["source"]) == (1000, 10, 20, "intrinsics")
    k.write_text("[1, 2]")
    r = run("infer", "--poses", p, "--out", tmp_path / "o2", "--intrinsics", k)
    assert r.exit_code == 1 and "intrinsics" in r.output


def test_folder_of_images_goes_on_past_bad_files(tmp_path):
    import cv2

    photos = tmp_path / "photos"
    (photos / "sub").mkdir(parents=True)
    blank = np.full((120, 160, 3), 200, np.uint8)
    cv2.circle(blank, (80, 60), 20, (0, 0, 255), -1)
    cv2.imwrite(str(photos / "blank.png"), blank)  # a real image with nobody in it
    cv2.imwrite(str(photos / "sub" / "deep.jpg"), blank)
    (photos / "empty.png").write_bytes(b"")
    (photos / "notes.jpg").write_text("not an image")
    good = (photos / "blank.png").read_bytes()
    (photos / "cut.png").write_bytes(good[: len(good) // 2])
    (photos / "readme.txt").write_text("ignored: not an image suffix")
    r = run("infer", photos, "--out", tmp_path / "out", "--save-poses", tmp_path / "poses.json")
    assert r.exit_code == 1
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 3 and all(n in r.output for n in ("empty.png", "notes.jpg", "cut.png"))
    assert "Traceback" not in r.output
    res = json.loads((tmp_path / "out" / "blank" / "result.json").read_text())
    assert res["people"] == [] and res["image"]["width"] == 160
    assert not (tmp_path / "out" / "sub").exists()  # not recursive
    saved = json.loads((tmp_path / "poses.json").read_text())
    assert [i["name"] for i in saved["images"]] == ["blank.png"]
    r = run("infer", photos, "--out", tmp_path / "out", "--recursive")
    assert (tmp_path / "out" / "sub" / "deep" / "result.json").is_file() and "1 skipped" in r.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["blank", "failures.jsonl", "sub"]  # no temporaries
    failures = [json.loads(line) for line in (tmp_path / "out" / "failures.jsonl").read_text().splitlines()]
    assert sorted(f["input"] for f in failures) == ["cut.png", "empty.png", "notes.jpg"]


SHARED_PHOTO = REPO.parent / "shared" / "data" / "images" / "mhp" / "10084.jpg"


def test_image_stages_and_their_options(tmp_path):
    import cv2

    photo = tmp_path / "blank.png"
    cv2.imwrite(str(photo), np.full((120, 160, 3), 200, np.uint8))
    for stage in ("bottom-up", "top-down"):
        r = run("infer", photo, "--out", tmp_path / stage, "--stage", stage)
        assert r.exit_code == 0, r.output
        assert json.loads((tmp_path / stage / "blank" / "result.json").read_text())["people"] == []
    r = run("infer", photo, "--out", tmp_path / "mine", "--stage", "bottom-up", "--pose-model", tmp_path / "mine.onnx")
    assert r.exit_code == 1 and "need --stage top-down" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "mine" / "blank").exists()
    r = run("infer", photo, "--out", tmp_path / "mine", "--pose-model", tmp_path / "mine.onnx")  # top-down implied
    assert r.exit_code == 1 and "mine.onnx" in r.output and "Traceback" not in r.output
    assert run("infer", photo, "--out", tmp_path / "x", "--stage", "sideways").exit_code == 2


@pytest.mark.slow
@pytest.mark.skipif(not SHARED_PHOTO.is_file(), reason="../shared/data/images is absent")
def test_both_stages_reconstruct_the_people_of_a_real_photo(tmp_path):
    for stage in ("bottom-up", "top-down"):
        r = run("infer", SHARED_PHOTO, "--out", tmp_path / stage, "--stage", stage)
        assert r.exit_code == 0, r.output
        res = json.loads((tmp_path / stage / "10084" / "result.json").read_text())
        assert len(res["people"]) == 2, stage
        for person in res["people"]:
            assert len(person["bbox"]) == 4 and 0 < person["score"] <= 1
            assert 1.0 < person["root_cam"][2] < 30.0
            mesh = trimesh.load(tmp_path / stage / "10084" / person["mesh"], process=False)
            assert mesh.vertices.shape == (13718, 3)


def test_a_photos_exif_focal_length_sets_its_camera(tmp_path):
    """EXIF FocalLengthIn35mmFilm gives the camera when the user gives none (source "exif"), --save-poses keeps it
    as the image's intrinsics (a poses-mode re-run uses the same camera), and --focal overrides it."""
    from tests.test_images import _jpeg_with_focal

    photos = tmp_path / "photos"
    photos.mkdir()
    _jpeg_with_focal(photos / "phone.jpg", 26, 320, 240)
    f = 26 * 400 / np.hypot(36, 24)
    assert run("infer", photos, "--out", tmp_path / "a", "--save-poses", tmp_path / "p.json").exit_code == 0
    cam = json.loads((tmp_path / "a" / "phone" / "result.json").read_text())["camera"]
    assert cam["source"] == "exif" and cam["fx"] == pytest.approx(f) and (cam["cx"], cam["cy"]) == (160, 120)
    saved = json.loads((tmp_path / "p.json").read_text())["images"][0]["intrinsics"]
    assert saved["fx"] == pytest.approx(f, abs=0.01) and (saved["cx"], saved["cy"]) == (160, 120)
    assert run("infer", photos, "--out", tmp_path / "b", "--focal", "700").exit_code == 0
    cam = json.loads((tmp_path / "b" / "phone" / "result.json").read_text())["camera"]
    assert (cam["source"], cam["fx"]) == ("focal", 700)


def test_train_rejects_unknown_loss_terms():
    r = run("train", "--loss-weights", "bogus=1")
    assert r.exit_code == 2 and "not a loss term" in r.output
    r = run("train", "--loss-weights", "edge=abc")
    assert r.exit_code == 2 and "term=number" in r.output


def test_inference_needs_neither_torch_nor_anny(tmp_path):
    import subprocess
    import sys

    code = ("import sys; sys.modules['torch'] = None; sys.modules['anny'] = None\n"
            "from mugcli.cli import main\n"
            f"main(['infer', '--poses', {str(EXAMPLE)!r}, '--out', {str(tmp_path)!r}])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "three_people" / "result.json").is_file()


def test_the_mug_command_exits_at_once_with_its_files_and_summary(tmp_path):
    """`mug` (cli.entry) leaves a finished local run by os._exit (cli._finish): the exit code, every file and the
    summary on stderr are there, as with the interpreter's own exit (cli.main); a failed input still exits 1."""
    import subprocess
    import sys

    outs = {}
    for how in ("entry", "main"):
        code = f"import sys; from mugcli.cli import {how}; sys.argv[0] = 'mug'; {how}()"
        r = subprocess.run([sys.executable, "-c", code, "infer", "--poses", str(EXAMPLE), "--out", str(tmp_path / how),
                            "--format", "glb"], capture_output=True, text=True, cwd=REPO)
        assert r.returncode == 0, r.stderr
        assert "1 images: 1 done" in r.stderr, r.stderr
        outs[how] = {p.name: p.read_bytes() for p in (tmp_path / how / "three_people").iterdir()}
    assert outs["entry"] == outs["main"] and "result.json" in outs["entry"]
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    r = subprocess.run([sys.executable, "-m", "mugcli.cli", "infer", "--poses", str(bad), "--out", str(tmp_path / "b")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 1 and r.stderr.startswith("error: ") and len(r.stderr.splitlines()) == 1, r.stderr


def test_exact_2d_reaches_the_network(tmp_path):
    """--exact-2d: a network that reads feature (j) lifts the same poses otherwise (and says so in nothing else);
    one that does not read it gives the same files."""
    from mugcli.runtime import DEFAULT_MODEL, MugSession

    for args in ([], ["--exact-2d"]):
        r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / str(len(args)), "--format", "none", *args)
        assert r.exit_code == 0, r.output
    a, b = (json.loads((tmp_path / k / "three_people" / "result.json").read_text()) for k in ("0", "1"))
    ja, jb = (np.array([p["joints_3d_cam"] for p in x["people"]]) for x in (a, b))
    if MugSession(DEFAULT_MODEL).reads_exact:
        assert 1e-4 < np.abs(ja - jb).max() < 0.3  # moved, not thrown
    else:
        np.testing.assert_array_equal(ja, jb)


def test_poses_preview_uses_the_photo_beside_the_poses_file(tmp_path):
    """--poses --preview: the photo each entry names, beside the poses file and of its size, is under the meshes; a
    missing photo, one of another size, or a name leading outside the folder gives the grey background."""
    import cv2

    (tmp_path / "in").mkdir()
    poses = tmp_path / "in" / "three_people.json"
    poses.write_text(EXAMPLE.read_text())
    photo = np.zeros((720, 1280, 3), np.uint8)
    photo[:, :, 2] = 255  # pure red: the grey background has none of it
    cv2.imwrite(str(tmp_path / "in" / "three_people.jpg"), photo)

    def corner_red(out):
        r = run("infer", "--poses", poses, "--out", out, "--preview", "--format", "none")
        assert r.exit_code == 0, r.output
        pic = cv2.imread(str(out / "three_people" / "preview.jpg"))
        return pic[:20, :20].mean(axis=(0, 1))  # (B, G, R) of the photo side's top-left corner, no one there

    b, g, r = corner_red(tmp_path / "a")
    assert r > 200 and b < 60 and g < 60
    cv2.imwrite(str(tmp_path / "in" / "three_people.jpg"), photo[:360])  # another size: not this entry's photo
    b, g, r = corner_red(tmp_path / "b")
    assert abs(r - g) < 20 and abs(r - b) < 20
    cv2.imwrite(str(tmp_path / "outside.jpg"), photo)  # named through "..": not read
    data = json.loads(EXAMPLE.read_text())
    data["images"][0]["name"] = "../outside.jpg"
    poses.write_text(json.dumps(data))
    r = run("infer", "--poses", poses, "--out", tmp_path / "c", "--preview", "--format", "none")
    assert r.exit_code == 0, r.output
    (preview,) = (tmp_path / "c").rglob("preview.jpg")
    b, g, r = cv2.imread(str(preview))[:20, :20].mean(axis=(0, 1))
    assert abs(r - g) < 20 and abs(r - b) < 20


def test_version():
    import mugcli

    r = run("--version")
    assert r.exit_code == 0 and r.output == f"mug {mugcli.__version__}\n"


def test_usage_errors_are_one_line_with_one_stop(tmp_path):
    r = run("infer", EXAMPLE)
    assert r.exit_code == 2
    assert r.output == "error: Missing option '--out'; see `mug infer --help`\n"


@pytest.mark.parametrize("args", [
    ["--save-poses", "p.json", "--engine", "ray"],  # Ray writes no poses file
    ["--layout", "coco17"], ["--coco-images", "c.json"], ["--exact-2d"],  # poses options without --poses
    ["--address", "auto"], ["--workers", "2"], ["--batch-size", "4"],  # Ray options with the local engine
    ["--detector-kind", "yolox"],  # a kind of no --detector-model
])
def test_ignored_option_combinations_are_usage_errors(tmp_path, args):
    photo = REPO / "examples" / "astronaut.jpg"
    r = run("infer", photo, "--out", tmp_path / "out", *args)
    assert r.exit_code == 2, r.output
    (line,) = r.output.splitlines()
    assert line.startswith(f"error: {args[0]} ") and "Traceback" not in r.output
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args", [["--recursive"], ["--save-poses", "p.json"], ["--stage", "top-down"],
                                  ["--min-score", "0.5"], ["--max-people", "5"], ["--no-tiles"],
                                  ["--detector-model", "d.onnx"], ["--pose-model", "p.onnx"]])
def test_image_options_with_poses_are_usage_errors(tmp_path, args):
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "out", *args)
    assert r.exit_code == 2, r.output
    (line,) = r.output.splitlines()
    assert line.startswith(f"error: {args[0]} is for images") and not (tmp_path / "out").exists()


def test_the_summary_says_obj_and_ply_are_in_opencv_axes(tmp_path):
    for fmt, axes, noted in (("obj", [], True), ("ply", [], True), ("obj", ["--axes", "opengl"], False),
                             ("glb", [], False)):
        r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / f"{fmt}{len(axes)}", "--format", fmt, *axes)
        assert r.exit_code == 0, r.output
        (summary,) = [ln for ln in r.output.splitlines() if ln.startswith("1 images:")]
        assert ("upside down" in summary and "--axes opengl" in summary) == noted, (fmt, axes, summary)
    (fmt_option,) = [p for p in main.commands["infer"].params if p.name == "fmt"]
    assert "upside down" in fmt_option.help  # and where the files are chosen


@pytest.mark.parametrize("args, says", [
    (["--depth-head", "bogus"], "'bogus' is not one of 'scaled', 'direct'"),
    (["--lifter-input", "x"], "'x' is not one of 'frame', 'ray', 'ray_border'"),
    (["--depth-space", "metres"], "'metres' is not one of 'log', 'measure'"),
    (["--scene-style", "nope"], "'nope' is not one of 'photo', 'heldout'"),
    (["--lr", "-1"], "--lr"), (["--batch-scenes", "0"], "--batch-scenes"), (["--noise-frac", "2"], "--noise-frac"),
    (["--device", "tpu"], "device = 'tpu'"),
])
def test_train_refuses_bad_values_in_one_line(tmp_path, args, says):
    r = run("train", "--out", tmp_path / "run", *args)
    assert r.exit_code == 2, r.output
    (line,) = r.output.splitlines()
    assert line.startswith("error: ") and says in line and "Traceback" not in r.output
    assert not (tmp_path / "run").exists()


def test_train_config_refuses_bad_values():
    from mugcli.errors import MugError
    from mugcli.train.config import TrainConfig

    for kw in ({"depth_head": "bogus"}, {"lifter_input": "x"}, {"depth_space": "metres"}, {"scene_style": "nope"},
               {"scene_mode": "crowd"}, {"lr": float("nan")}, {"hidden": 0}, {"lr_drop_at": 1.5}, {"threads": -1},
               {"max_steps": True}, {"weights": {"bogus": 1.0}}, {"weights": {"edge": -1.0}}, {"device": "tpu"}):
        with pytest.raises(MugError, match="train setting"):
            TrainConfig(**kw)
    TrainConfig(depth_head="direct", lifter_input="frame", device="cuda:1", hidden=16)  # good values pass


def test_train_choices_are_the_models():
    pytest.importorskip("torch")
    from mugcli import model
    from mugcli.train import config

    assert config.DEPTH_HEADS == model.DEPTH_HEADS and config.LIFTER_INPUTS == model.LIFTER_INPUTS
    assert config.SCENE_MODES == model.SCENE_MODES


def test_detector_kinds_are_one_list():
    from mugcli import constants, detect

    assert detect.KINDS == constants.DETECTOR_KINDS
    kind = [p for p in main.commands["infer"].params if p.name == "detector_kind"][0]
    assert tuple(kind.type.choices) == constants.DETECTOR_KINDS


def test_a_detector_model_needs_its_kind(tmp_path):
    """--detector-model: its kind from --detector-kind or its metadata, never guessed; --detector-kind reaches the
    Detector through Stage2D."""
    import cv2

    from tests.test_detect import constant_model

    photo = tmp_path / "blank.png"
    cv2.imwrite(str(photo), np.full((120, 160, 3), 200, np.uint8))
    det = constant_model(tmp_path / "y.onnx", [1, 3, 64, 64], {"output": np.zeros((1, 84, 6), np.float32)})
    r = run("infer", photo, "--out", tmp_path / "a", "--detector-model", det)
    assert r.exit_code == 1 and "which kind of detector" in r.output and "Traceback" not in r.output
    r = run("infer", photo, "--out", tmp_path / "b", "--detector-model", det, "--detector-kind", "ssd-raw")
    assert r.exit_code == 1 and "not a ssd-raw detector" in r.output
    r = run("infer", photo, "--out", tmp_path / "c", "--detector-model", det, "--detector-kind", "yolox")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "c" / "blank" / "result.json").read_text())["people"] == []
