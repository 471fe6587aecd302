"""Issue 17's reproducers on the batch side: every one a test. No result lost, no batch stopped by one bad input,
nothing half-written, disk faults stop the run with one line and a summary, leftovers of a killed run removed."""
import errno
import json
import os
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from mugcli import export, outputs
from mugcli.cli import main
from tests.conftest import REPO

EXAMPLE = REPO / "examples" / "three_people.json"
ONE = json.loads(EXAMPLE.read_text())["images"][0]


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def poses_file(path, names, entry=ONE):
    path.write_text(json.dumps({"images": [dict(entry, name=n) for n in names]}))
    return path


def errors(r):
    return [ln for ln in r.output.splitlines() if ln.startswith("error:")]


def test_names_that_share_a_stem_or_nest_all_come_out(tmp_path):
    """[a/b.jpg, a.jpg] once left only a/ (a.jpg's folder replaced the one holding b); a.jpg + a.png gave one folder."""
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", ["a/b.jpg", "a.jpg", "c.jpg", "c.png"]),
            "--out", tmp_path / "o", "--format", "none")
    assert r.exit_code == 0, r.output
    for folder in ("a/b", "a.jpg", "c.jpg", "c.png"):
        assert (tmp_path / "o" / folder / "result.json").is_file(), folder
    r = run("infer", "--poses", tmp_path / "p.json", "--out", tmp_path / "o", "--format", "none", "--overwrite")
    assert r.exit_code == 0 and (tmp_path / "o" / "a" / "b" / "result.json").is_file()  # --overwrite keeps b


def test_a_folder_with_a_jpg_a_png_and_a_subfolder(tmp_path):
    photos = tmp_path / "photos"
    (photos / "a").mkdir(parents=True)
    blank = np.full((64, 80, 3), 128, np.uint8)
    for name in ("a.jpg", "a.png", "a/b.jpg"):
        cv2.imwrite(str(photos / name), blank)
    r = run("infer", photos, "--recursive", "--out", tmp_path / "o", "--format", "none")
    assert r.exit_code == 0, r.output
    assert "3 done" in r.output
    for folder in ("a.jpg", "a.png", "a/b"):
        assert (tmp_path / "o" / folder / "result.json").is_file()


@pytest.mark.parametrize("bad", [".", "/", "\\", "a\x00b", "x" * 300 + ".jpg", "", 7])
def test_a_bad_name_fails_alone(tmp_path, bad):
    doc = {"images": [dict(ONE, name=bad), dict(ONE, name="good.jpg")]}
    (tmp_path / "p.json").write_text(json.dumps(doc))
    r = run("infer", "--poses", tmp_path / "p.json", "--out", tmp_path / "o", "--format", "none")
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert (tmp_path / "o" / "good" / "result.json").is_file()
    if isinstance(bad, str) and bad.startswith("xxx"):  # a long name is shortened, not refused
        assert r.exit_code == 0
        (folder,) = [p for p in (tmp_path / "o").iterdir() if p.name.startswith("xxx")]
        assert len(folder.name) <= outputs.MAX_NAME_BYTES
    elif bad == "a\x00b":
        assert r.exit_code == 0 and (tmp_path / "o" / "a_b" / "result.json").is_file()
    else:
        assert r.exit_code == 1 and len(errors(r)) == 1
        assert [json.loads(x)["input"] for x in (tmp_path / "o" / "failures.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("fmt", export.FORMATS)
def test_an_image_with_nobody_writes_the_same_files_in_every_format(tmp_path, fmt):
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", ["empty.jpg"], dict(ONE, people=[])), "--out",
            tmp_path / "o", "--format", fmt)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "o" / "empty").iterdir()) == ["result.json"]


@pytest.mark.parametrize("option", [["--focal", "inf"], ["--focal", "nan"], ["--focal", "1e-300"], ["--fov", "0"],
                                    ["--threads", "1000000"], ["--max-people", "100000"], ["--format", "stl"]])
def test_bad_option_values_are_usage_errors(tmp_path, option):
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "o", *option)
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert r.output.startswith("error:") and option[0] in r.output and "--help" in r.output
    assert not (tmp_path / "o").exists()


def test_result_json_is_standard_and_meshes_finite_for_an_extreme_but_valid_camera(tmp_path):
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "o", "--focal", "1e6")
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "o" / "three_people" / "result.json").read_text(),
                     parse_constant=lambda c: pytest.fail(f"{c} in result.json"))
    assert all(np.isfinite(p["root_cam"]).all() for p in res["people"])
    text = (tmp_path / "o" / "three_people" / "person_00.obj").read_text()
    assert "nan" not in text and "inf" not in text


def test_out_is_a_file_or_read_only(tmp_path):
    (tmp_path / "f").write_text("x")
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "f")
    assert r.exit_code == 1 and errors(r) and "is a file" in r.output and "Traceback" not in r.output
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user who may write into read-only folders (root)")
        r = run("infer", "--poses", EXAMPLE, "--out", ro)
        assert r.exit_code == 1 and "cannot write" in r.output
    finally:
        ro.chmod(0o755)


def test_a_full_disk_stops_the_run_with_one_line_and_keeps_earlier_results(tmp_path, monkeypatch):
    real = outputs.write_result_folder
    calls = []

    def filling(out_root, parts, files):
        calls.append(parts)
        if len(calls) > 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(out_root, parts, files)

    monkeypatch.setattr(outputs, "write_result_folder", filling)
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", [f"im{i:02d}.jpg" for i in range(15)]), "--out",
            tmp_path / "o", "--format", "none")
    assert r.exit_code == 1 and "No space left" in r.output and "3 done" in r.output, r.output
    assert "Traceback" not in r.output and len([ln for ln in errors(r) if "space" in ln]) == 1
    done = sorted(p.name for p in (tmp_path / "o").iterdir() if (p / "result.json").is_file())
    assert done == ["im00", "im01", "im02"]
    assert not [p for p in (tmp_path / "o").rglob(f"{outputs.TMP_PREFIX}*")]
    monkeypatch.setattr(outputs, "write_result_folder", real)
    r = run("infer", "--poses", tmp_path / "p.json", "--out", tmp_path / "o", "--format", "none")
    assert r.exit_code == 0 and "3 skipped" in r.output and "12 done" in r.output


def test_save_poses_to_an_unwritable_place_is_checked_before_any_work(tmp_path):
    (tmp_path / "blocker").write_text("a file, not a folder")
    photo = tmp_path / "p.png"
    cv2.imwrite(str(photo), np.full((40, 40, 3), 100, np.uint8))
    r = run("infer", photo, "--out", tmp_path / "o", "--save-poses", tmp_path / "blocker" / "poses.json")
    assert r.exit_code == 1 and "--save-poses" in r.output and len(errors(r)) == 1
    assert not (tmp_path / "o" / "p").exists()


def test_nothing_is_written_through_a_symlink_in_out(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "a").symlink_to(victim)
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", ["a/b.jpg", "c.jpg"]), "--out", tmp_path / "o",
            "--format", "none")
    assert r.exit_code == 1 and "symbolic link" in r.output
    assert list(victim.iterdir()) == [] and (tmp_path / "o" / "c" / "result.json").is_file()


def test_a_file_where_an_output_folder_goes_is_refused_not_moved(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "c").write_text("mine")
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", ["c.jpg"]), "--out", tmp_path / "o")
    assert r.exit_code == 1 and (tmp_path / "o" / "c").read_text() == "mine"
    assert not list((tmp_path / "o").glob(".*old*"))


def test_a_users_corrupt_model_is_one_line(tmp_path):
    bad = tmp_path / "mug.onnx"
    bad.write_bytes(os.urandom(5000))
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "o", "--model", bad)
    assert r.exit_code == 1 and len(errors(r)) == 1 and "cannot load ONNX model" in r.output


def _mug(*args):
    return [sys.executable, "-c", "from mugcli.cli import main; main()", *map(str, args)]


@pytest.mark.slow
def test_kill_9_mid_run_then_resume_gives_the_same_results(tmp_path):
    names = [f"im{i:03d}.jpg" for i in range(40)]
    poses = poses_file(tmp_path / "p.json", names)
    proc = subprocess.Popen(_mug("infer", "--poses", poses, "--out", tmp_path / "o"), stderr=subprocess.DEVNULL)
    t0 = time.time()
    while time.time() - t0 < 60 and len(list((tmp_path / "o").glob("*/result.json"))) < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(list((tmp_path / "o").glob("*/result.json"))) < len(names)
    r = subprocess.run(_mug("infer", "--poses", poses, "--out", tmp_path / "o"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert not list((tmp_path / "o").rglob(f"{outputs.TMP_PREFIX}*"))
    clean = subprocess.run(_mug("infer", "--poses", poses, "--out", tmp_path / "clean"), capture_output=True)
    assert clean.returncode == 0
    for n in names:
        for f in ("result.json", "person_01.obj", "scene.obj"):
            a, b = (tmp_path / d / n[:-4] / f for d in ("o", "clean"))
            assert a.read_bytes() == b.read_bytes(), (n, f)


@pytest.mark.slow
def test_ctrl_c_keeps_finished_work_and_exits_130(tmp_path):
    poses = poses_file(tmp_path / "p.json", [f"im{i:03d}.jpg" for i in range(2000)])  # ~35 a second on a free CPU
    # SIGINT as a terminal sends it; a shell's background job starts with SIGINT ignored, so restore the default
    proc = subprocess.Popen(_mug("infer", "--poses", poses, "--out", tmp_path / "o", "--format", "none"),
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.time()
    while time.time() - t0 < 60 and len(list((tmp_path / "o").glob("*/result.json"))) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "resume" in err
    done = len(list((tmp_path / "o").glob("*/result.json")))
    r = subprocess.run(_mug("infer", "--poses", poses, "--out", tmp_path / "o", "--format", "none"),
                       capture_output=True, text=True)
    assert r.returncode == 0 and f"{done} skipped" in r.stderr
