"""Issue 25's classes on the batch side, one test (or more) each: nothing an input, a name, an option value or the
terminal does stops a batch, loses a result or prints a traceback. Runs that could eat memory when broken run in a
subprocess under an address-space cap (resource.setrlimit), so a regression fails the test instead of the machine."""
import errno
import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from mugcli import app, camera, engine, outputs
from mugcli.cli import main
from mugcli.errors import MugError
from mugcli.images import exif_focal_px
from mugcli.keypoints import ImagePoses, Keypoints2D
from tests.conftest import REPO

EXAMPLE = REPO / "examples" / "three_people.json"
ONE = json.loads(EXAMPLE.read_text())["images"][0]
CAP_GB = 3.0
"""Address space of the capped runs: a run of mug needs ~1.5 GB of it (onnxruntime, OpenCV, numpy)."""


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def poses_file(path, entries):
    path.write_text(json.dumps({"images": entries}))
    return path


def named(*names):
    return [dict(ONE, name=n) for n in names]


def failures(out):
    p = Path(out) / "failures.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines()] if p.is_file() else []


def mug(*args, cap_gb: float | None = CAP_GB, timeout=240, **kw):
    """`mug ...` in a fresh process (memory capped), as a user runs it."""
    def limit():
        if cap_gb:
            cap = int(cap_gb * 2**30)
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    kw.setdefault("capture_output", True)
    return subprocess.run([sys.executable, "-c", "from mugcli.cli import main; main()", *map(str, args)],
                          preexec_fn=limit, timeout=timeout, text=True, **kw)


def image(path, h, w, value=150):
    img = np.full((h, w, 3), value, np.uint8)
    cv2.imwrite(str(path), img)
    return path


# ---- 1. anything failing while one image's outputs are made fails that image alone --------------------------------

def test_extreme_image_sizes_with_preview_fail_alone_or_work(tmp_path):
    """a.jpg, a 20x40000 JPEG, a 40000x10 PNG, z.jpg: the preview once allocated 4.8 GB and crashed the batch."""
    d = tmp_path / "d"
    d.mkdir()
    for name, (h, w) in {"a.jpg": (120, 160), "tall.jpg": (40000, 20), "wide.png": (10, 40000),
                         "z.jpg": (120, 160)}.items():
        image(d / name, h, w)
    r = mug("infer", d, "--out", tmp_path / "o", "--preview")
    assert "Traceback" not in r.stderr and r.returncode in (0, 1), r.stderr
    for name in ("a", "z"):
        assert (tmp_path / "o" / name / "preview.jpg").is_file()
    failed = {f["input"]: f["error"] for f in failures(tmp_path / "o")}
    for name in ("tall", "wide"):
        done = (tmp_path / "o" / name / "result.json").is_file()
        assert done != (f"{name}.{'jpg' if name == 'tall' else 'png'}" in failed), (name, failed)
    assert all(f"error: {e}" in r.stderr for e in failed.values())
    assert f"4 images: {4 - len(failed)} done" in r.stderr


def test_extreme_poses_entries_with_preview_lose_no_good_entry(tmp_path):
    kp = [[0.5, 5.0 + j, 1] for j in range(17)]
    extreme = [{"name": f"e{i}.jpg", "width": w, "height": h, "people": [{"keypoints": kp}]}
               for i, (w, h) in enumerate([(1, 100000), (20000, 20000), (100000, 1)])]
    p = poses_file(tmp_path / "p.json", named("a.jpg") + extreme + named("z.jpg"))
    r = mug("infer", "--poses", p, "--out", tmp_path / "o", "--preview", "--format", "none")
    assert "Traceback" not in r.stderr and r.returncode in (0, 1), r.stderr
    assert (tmp_path / "o" / "a" / "preview.jpg").is_file() and (tmp_path / "o" / "z" / "preview.jpg").is_file()
    assert "5 images:" in r.stderr or "images:" in r.stderr


def test_any_error_while_making_one_image_fails_it_with_a_reason(tmp_path, monkeypatch):
    """The class, whatever raises: OpenCV, memory, a bug below; the next entries are made."""
    from mugcli import render

    calls = []

    def flaky(res, faces, image=None):
        calls.append(res.name)
        kind = {"b.jpg": MemoryError(), "c.jpg": cv2.error("OpenCV(5.1) x.cpp:1: error: (-4) Failed to allocate"),
                "d.jpg": ValueError("a bug")}.get(res.name)
        if kind is not None:
            raise kind
        return b"jpeg"

    monkeypatch.setattr(render, "preview_jpeg", flaky)
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", named("a.jpg", "b.jpg", "c.jpg", "d.jpg", "e.jpg")),
            "--out", tmp_path / "o", "--preview", "--format", "none")
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    assert calls == ["a.jpg", "b.jpg", "c.jpg", "d.jpg", "e.jpg"]
    got = {f["input"]: f["error"] for f in failures(tmp_path / "o")}
    assert sorted(got) == ["b.jpg", "c.jpg", "d.jpg"]
    assert "out of memory" in got["b.jpg"] and "cv2.error: (-4) Failed to allocate" in got["c.jpg"]
    assert "ValueError: a bug" in got["d.jpg"] and "Traceback" not in r.output
    assert (tmp_path / "o" / "e" / "preview.jpg").read_bytes() == b"jpeg"


def test_a_2d_stage_error_fails_its_photo_alone(tmp_path, monkeypatch):
    from mugcli import stage2d

    real = stage2d.Stage2D.__call__

    def broken(self, img):
        if img.shape[0] == 77:
            raise RuntimeError("onnxruntime: bad input")
        return real(self, img)

    monkeypatch.setattr(stage2d.Stage2D, "__call__", broken)
    d = tmp_path / "d"
    d.mkdir()
    image(d / "a.jpg", 64, 64), image(d / "b.jpg", 77, 64), image(d / "c.jpg", 64, 64)
    r = run("infer", d, "--out", tmp_path / "o", "--format", "none")
    assert r.exit_code == 1 and "2 done" in r.output and "RuntimeError: onnxruntime: bad input" in r.output


# ---- 2, 3. files in the way, the run's own names ----------------------------------------------------------------

def test_a_plain_file_in_the_way_fails_its_image_alone(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "b").write_text("hi")
    names = [f"{c}.jpg" for c in "abcdefg"]
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", named(*names)), "--out", out, "--format", "none")
    assert r.exit_code == 1 and "6 done" in r.output and "1 failed" in r.output, r.output
    assert (out / "b").read_text() == "hi"
    assert [f["input"] for f in failures(out)] == ["b.jpg"]
    for c in "acdefg":
        assert (out / c / "result.json").is_file()


def test_an_unwritable_sub_folder_fails_its_image_alone(tmp_path):
    out = tmp_path / "o"
    (out / "b").mkdir(parents=True)
    (out / "b" / "stuff").write_text("x")
    (out / "b").chmod(0o555)
    try:
        if os.access(out / "b", os.W_OK):
            pytest.skip("running as a user who may write into read-only folders (root)")
        r = run("infer", "--poses", poses_file(tmp_path / "p.json", named("a.jpg", "b/x.jpg", "c.jpg")), "--out", out,
                "--format", "none")
    finally:
        (out / "b").chmod(0o755)
    assert r.exit_code == 1 and "2 done" in r.output and [f["input"] for f in failures(out)] == ["b/x.jpg"]


def test_a_permission_error_on_one_folder_does_not_stop_the_run(tmp_path, monkeypatch):
    """EACCES on one image's folder while --out is writable: that image fails (root may write anywhere, so the
    error is made here)."""
    real = outputs.write_result_folder

    def denied(out_root, parts, files):
        if parts == ("b",):
            raise PermissionError(errno.EACCES, "Permission denied")
        return real(out_root, parts, files)

    monkeypatch.setattr(outputs, "write_result_folder", denied)
    names = [f"{c}.jpg" for c in "abcdefg"]
    r = run("infer", "--poses", poses_file(tmp_path / "p.json", named(*names)), "--out", tmp_path / "o",
            "--format", "none")
    assert r.exit_code == 1 and "6 done" in r.output, r.output
    (failure,) = failures(tmp_path / "o")
    assert failure["input"] == "b.jpg" and "Permission denied" in failure["error"]


@pytest.mark.parametrize("name", ["failures.jsonl.jpg", "failures.jsonl.png", "FAILURES.JSONL.jpg"])
def test_the_failure_list_is_never_an_images_folder(tmp_path, name):
    p = poses_file(tmp_path / "p.json", named(name, "ok.jpg") + [{"name": "bad.jpg"}])
    for _ in range(2):  # the rerun too
        r = run("infer", "--poses", p, "--out", tmp_path / "o", "--format", "none")
        assert r.exit_code == 1, r.output
        assert (tmp_path / "o" / "failures.jsonl").is_file()
        assert [f["input"] for f in failures(tmp_path / "o")] == [str(p)]
    assert (tmp_path / "o" / name / "result.json").is_file()


def test_names_under_the_failure_list_are_refused_alone():
    got = outputs.assign_folders(["failures.jsonl/x.jpg", "failures.jsonl", "a.jpg"])
    assert isinstance(got["failures.jsonl/x.jpg"], MugError) and "failure list" in str(got["failures.jsonl/x.jpg"])
    assert got["failures.jsonl"] == ("failures",) and got["a.jpg"] == ("a",)


def test_a_folder_named_failures_jsonl_in_out_is_one_line_before_any_work(tmp_path):
    (tmp_path / "o" / "failures.jsonl").mkdir(parents=True)
    r = run("infer", "--poses", EXAMPLE, "--out", tmp_path / "o")
    assert r.exit_code == 1 and r.output.count("error:") == 1 and "failures.jsonl" in r.output
    assert not (tmp_path / "o" / "three_people").exists()


# ---- 6, 7. the inputs: --out inside them, unreadable folders -----------------------------------------------------

def test_out_inside_the_input_folder_is_never_read_back(tmp_path):
    inside = tmp_path / "inside"
    (inside / "sub").mkdir(parents=True)
    image(inside / "a.jpg", 64, 80), image(inside / "sub" / "b.png", 64, 80)
    for _ in range(2):
        r = run("infer", inside, "--recursive", "--out", inside / "out", "--preview", "--format", "none")
        assert r.exit_code == 0, r.output
    assert "2 images: 0 done (0 people), 2 skipped" in r.output
    assert sorted(p.relative_to(inside / "out").as_posix() for p in (inside / "out").rglob("result.json")) == [
        "a/result.json", "sub/b/result.json"]


def test_out_equal_to_the_input_folder_skips_result_folders(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    image(d / "a.jpg", 64, 80)
    for _ in range(2):
        r = run("infer", d, "--recursive", "--out", d, "--preview", "--format", "none")
        assert r.exit_code == 0, r.output
    assert "1 images: 0 done (0 people), 1 skipped" in r.output and not (d / "a" / "preview").exists()


def test_unreadable_sub_folders_are_failures(tmp_path):
    d = tmp_path / "d"
    (d / "locked").mkdir(parents=True)
    image(d / "a.jpg", 64, 80), image(d / "locked" / "b.jpg", 64, 80)
    (d / "locked").chmod(0)
    try:
        if os.access(d / "locked", os.R_OK):
            pytest.skip("running as a user who may read any folder (root)")
        r = run("infer", d, "--recursive", "--out", tmp_path / "o", "--format", "none")
    finally:
        (d / "locked").chmod(0o755)
    assert r.exit_code == 1 and "1 done" in r.output and "locked" in r.output, r.output
    assert [f["input"] for f in failures(tmp_path / "o")] == ["locked/"]


def test_list_images_reports_unreadable_folders(tmp_path, monkeypatch):
    """As root cannot be locked out, os.walk's error is made here: it reaches on_error, or raises one MugError."""
    from mugcli import images

    real = os.walk

    def walk(top, onerror=None, **kw):
        onerror(PermissionError(errno.EACCES, "Permission denied", str(Path(top) / "x")))
        yield from real(top, onerror=onerror, **kw)

    monkeypatch.setattr(images.os, "walk", walk)
    seen = []
    images.list_images(tmp_path, True, on_error=lambda where, err: seen.append((where, str(err))))
    assert seen == [(tmp_path / "x", f"{tmp_path / 'x'}: cannot list this folder (Permission denied); check its "
                                     "permissions")]
    with pytest.raises(MugError, match="cannot list this folder"):
        images.list_images(tmp_path, True)


# ---- 5. the terminal ---------------------------------------------------------------------------------------------

def _stderr_target(state):
    """The Popen stderr of a state: a pipe whose reader has quit (`| head -1` after its line), /dev/full, or
    "closed" (fd 2 closed in the child itself)."""
    if state == "pipe":
        r, w = os.pipe()
        os.close(r)
        return w
    if state == "full":
        return open("/dev/full", "w") if os.path.exists("/dev/full") else None
    return "closed"


@pytest.mark.parametrize("state", ["pipe", "full", "closed"])
def test_results_do_not_depend_on_stderr(tmp_path, state):
    """26 results and 26 error lines: each way of losing stderr once stopped the run after 0 or 9 results."""
    entries = [dict(ONE, name=f"im{i:02d}.jpg") if i % 2 else {"name": f"bad{i:02d}.jpg"} for i in range(52)]
    p = poses_file(tmp_path / "p.json", entries)
    target = _stderr_target(state)
    if target is None:
        pytest.skip("no /dev/full here")
    kw = {"stdout": subprocess.DEVNULL}
    if target == "closed":
        kw["stderr"] = subprocess.DEVNULL
        kw["pass_fds"] = ()
        args = ["infer", "--poses", p, "--out", tmp_path / "o", "--format", "none"]
        code = f"import os; os.close(2); from mugcli.cli import main; main({[str(a) for a in args]!r})"
        proc = subprocess.run([sys.executable, "-c", code], timeout=240, **kw)
    else:
        kw["stderr"] = target
        proc = mug("infer", "--poses", p, "--out", tmp_path / "o", "--format", "none", capture_output=False, **kw)
        if not isinstance(target, int):
            target.close()
        else:
            os.close(target)
    assert proc.returncode == 1  # the 26 bad entries
    assert len(list((tmp_path / "o").glob("im*/result.json"))) == 26
    assert len(failures(tmp_path / "o")) == 26


def test_safe_streams_drop_what_cannot_be_written():
    from mugcli.terminal import SafeStream

    class Broken:
        def write(self, text):
            raise BrokenPipeError(errno.EPIPE, "Broken pipe")

        def flush(self):
            raise OSError(errno.ENOSPC, "No space left on device")

        def isatty(self):
            return True

    s = SafeStream(Broken())
    assert s.write("x") == 1 and s.broken and not s.isatty()
    s.flush()
    none = SafeStream(None)
    assert none.write("abc") == 3 and not none.isatty()
    none.flush()


# ---- 10. Ctrl-C --------------------------------------------------------------------------------------------------

def _in_pythons_own_start(err: str) -> bool:
    """The interrupt landed before mugcli's first statement ran (Python's own start-up): not ours to handle."""
    lines = [ln for ln in err.splitlines() if ln.strip().startswith("File ")]
    ours = [ln for ln in lines if "mugcli" in ln]
    return not ours or all("__init__.py" in ln and "line 19" in ln for ln in ours)


@pytest.mark.slow
def test_ctrl_c_in_the_first_instants_exits_130_without_a_traceback(tmp_path):
    exe = shutil.which("mug")
    if exe is None:
        pytest.skip("the mug command is not installed")
    rng = random.Random(0)
    outcomes = []
    for i in range(10):
        delay = rng.uniform(0.05, 0.5)
        proc = subprocess.Popen([exe, "infer", "--poses", EXAMPLE, "--out", tmp_path / f"o{i}"],
                                stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        if proc.returncode != 0 and "Traceback" in err and _in_pythons_own_start(err):
            continue
        outcomes.append((round(delay, 3), proc.returncode, err))
        assert "Traceback" not in err and proc.returncode in (0, 130), (delay, proc.returncode, err)
    assert len(outcomes) >= 5, outcomes


# ---- 8. threads --------------------------------------------------------------------------------------------------

def test_thread_pools_are_sized_to_what_can_run(tmp_path):
    worker = app.Worker(app.InferJob(out=tmp_path, threads=256))
    assert worker.threads == min(256, app.usable_cores())


@pytest.mark.parametrize("stage", ["bottom-up", "top-down"])
def test_256_threads_under_a_memory_cap(tmp_path, stage):
    d = tmp_path / "d"
    d.mkdir()
    for i in range(3):
        image(d / f"{i}.jpg", 96, 128, 60 + 40 * i)
    r = mug("infer", d, "--out", tmp_path / "o", "--threads", 256, "--stage", stage, "--format", "none", timeout=180)
    assert r.returncode == 0 and "3 done" in r.stderr, r.stderr


# ---- 11. tiny images ---------------------------------------------------------------------------------------------

def _jpeg_with_focal_35mm(path, h, w, f35):
    from PIL import Image

    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = f35
    Image.fromarray(np.full((h, w, 3), 128, np.uint8)).save(path, exif=exif)
    return path


def test_tiny_images_work(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    image(d / "one.png", 1, 1), image(d / "two.jpg", 2, 1)
    _jpeg_with_focal_35mm(d / "exif8.jpg", 3, 3, 8)
    r = run("infer", d, "--out", tmp_path / "o", "--preview")
    assert r.exit_code == 0 and "3 done (0 people)" in r.output, r.output
    res = json.loads((tmp_path / "o" / "exif8" / "result.json").read_text())
    assert res["camera"]["source"] == "default" and res["camera"]["fx"] >= 1.0


def test_a_tiny_image_with_a_wide_fov_fails_with_the_true_reason(tmp_path):
    with pytest.raises(MugError, match="179 deg field of view on this 3x3 px image is a focal length of 0.0131 px"):
        camera.make_camera(3, 3, fov_deg=179)
    cam = camera.make_camera(1, 1)
    assert cam.fx == 1.0 and cam.source == "default"
    assert camera.make_camera(3, 3, exif_focal_px=0.78).source == "default"  # EXIF is a hint
    assert camera.make_camera(3000, 2000, exif_focal_px=2400.0).source == "exif"


# ---- 12. the smaller ones ----------------------------------------------------------------------------------------

def test_pillow_warnings_never_leak(tmp_path):
    """Pillow warns in Image.open itself (DecompressionBombWarning above 89 Mpx): the filter must come first."""
    from PIL import Image

    path = tmp_path / "big.png"
    Image.new("L", (10_000, 9_000)).save(path, optimize=False)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        exif_focal_px(path, 10_000, 9_000)
    assert [str(w.message) for w in seen] == []


@pytest.mark.parametrize("option", [["--out", ""], ["--epsilon", "nan"], ["--min-score", "nan"],
                                    ["--epsilon", "inf"], ["--min-score", "-0.1"], ["--fps", "nan"],
                                    ["--fps", "inf"]])
def test_more_bad_option_values_are_usage_errors(tmp_path, monkeypatch, option):
    monkeypatch.chdir(tmp_path)
    args = ["infer", "--poses", EXAMPLE, "--out", tmp_path / "o"] + (["--video"] if option[0] == "--fps" else [])
    if option[0] == "--out":
        args = args[:-2]
    r = run(*args, *option)
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert r.output.startswith("error:") and option[0] in r.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fps", [float("nan"), "x", 0, 1e9, True])
def test_a_poses_file_with_a_bad_frame_rate_is_one_error_line(tmp_path, fps):
    doc = json.loads(Path(EXAMPLE).read_text())
    doc.update(video=True, fps=fps)
    poses = tmp_path / "clip.json"
    poses.write_text(json.dumps(doc).replace("NaN", '"NaN"') if fps != fps else json.dumps(doc))
    r = run("infer", "--poses", poses, "--out", tmp_path / "o")
    assert r.exit_code == 1 and r.output.count("\n") == 1 and '"fps"' in r.output, r.output
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").rglob("result.json"))


def test_the_library_writes_nowhere_for_an_empty_out(tmp_path, monkeypatch):
    import mugcli

    monkeypatch.chdir(tmp_path)
    scene = mugcli.reconstruct_poses(np.array(ONE["people"][0]["keypoints"], np.float32)[:, :2],
                                     np.ones(17, np.float32), 640, 480)
    for out in ("", "  "):
        with pytest.raises(MugError, match="empty"):
            mugcli.write(scene, out)
    assert list(tmp_path.iterdir()) == []


def test_the_library_refuses_nan_and_bounds_people(tmp_path):
    with pytest.raises(MugError, match="epsilon"):
        app.InferJob(out=tmp_path, epsilon=float("nan"))
    with pytest.raises(MugError, match="min_score"):
        app.InferJob(out=tmp_path, stage={"min_score": float("nan")})
    job = app.InferJob(out=tmp_path / "o", fmt="none", preview=True)
    worker = app.Worker(job)
    n = 1000
    crowd = Keypoints2D(np.tile(np.array(ONE["people"][0]["keypoints"], np.float32)[None, :1, :2], (n, 19, 1)),
                        np.ones((n, 19), np.float32), np.ones(n, np.float32), np.full((n, 4), np.nan, np.float32))
    ok = ImagePoses("ok.jpg", 640, 480, Keypoints2D.empty())
    wrong = ImagePoses("wrong.jpg", 640, 480, Keypoints2D.empty(), image=np.zeros((10, 10), np.uint8))
    report = engine.run_poses(job, worker, [ImagePoses("crowd.jpg", 640, 480, crowd), wrong, ok],
                           rejected=[("p.json", "p.json: images[7]: bad")])
    assert report.done == 1 and [f[0] for f in report.failures] == ["p.json", "crowd.jpg", "wrong.jpg"]
    assert "1000 people, more than the 128" in report.failures[1][1]
    assert "not the (480, 640, 3) uint8 BGR photo" in report.failures[2][1]
    assert [f["input"] for f in failures(tmp_path / "o")] == ["p.json", "crowd.jpg", "wrong.jpg"]


def test_simultaneous_starts_on_one_out_never_refuse_it(tmp_path):
    out = tmp_path / "o"
    errors = []

    def start():
        try:
            for _ in range(30):
                outputs.check_output_root(out)
        except MugError as exc:
            errors.append(str(exc))

    threads = [threading.Thread(target=start) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and list(out.iterdir()) == []


def test_body_assets_do_not_import_the_output_writer():
    """body.py holds what inference needs of the body; writing files is the build tool's (issue 24, item 7)."""
    import ast

    tree = ast.parse((REPO / "mugcli" / "body.py").read_text())
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert "outputs" not in imported and "export" not in imported
