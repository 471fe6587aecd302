"""The local engine's worker processes (engine.py): the files of the one-process loop byte for byte, a bad image
failing alone, resume, and a worker that dies stopping the run with what was finished kept."""
import multiprocessing
import os
import signal
from pathlib import Path

import cv2
import pytest
from click.testing import CliRunner

from mugcli import app
from mugcli.cli import main
from mugcli.engine import auto_processes, run_images
from tests.conftest import REPO


def test_auto_processes_by_cores_and_images():
    assert auto_processes(1, 1000) == 1  # one core: no worker processes
    assert auto_processes(2, 99) == 1  # a short folder: their start-up would cost more than they save
    assert auto_processes(2, 100) == 2 and auto_processes(2, 1000) == 2
    assert auto_processes(16, 1000) == 4 and auto_processes(16, 150) == 3


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Eight photos (the examples, mirrored and scaled) and a file that is no image."""
    d = tmp_path_factory.mktemp("photos")
    for stem in ("astronaut", "camera"):
        img = cv2.imread(str(REPO / "examples" / f"{stem}.jpg"))
        for k, pic in enumerate((img, cv2.flip(img, 1), cv2.resize(img, None, fx=0.7, fy=0.7),
                                 cv2.flip(cv2.resize(img, None, fx=0.8, fy=0.8), 1))):
            cv2.imwrite(str(d / f"{stem}_{k}.jpg"), pic)
    (d / "notes.jpg").write_text("not a photo")
    return d


def _tree(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow  # the shipped models, in two worker processes and in this one
def test_worker_processes_write_the_one_process_files_byte_for_byte(folder, tmp_path):
    runs = {}
    for n in ("1", "2"):
        r = CliRunner().invoke(main, ["infer", str(folder), "--out", str(tmp_path / n), "--processes", n,
                                      "--threads", "1", "--format", "glb", "--preview"])
        assert r.exit_code == 1, r.output  # notes.jpg failed alone
        assert "8 done" in r.output and "notes.jpg" in r.output and "Traceback" not in r.output
        runs[n] = _tree(tmp_path / n)
    assert runs["1"].keys() == runs["2"].keys() and len(runs["1"]) == 8 * 4 + 1  # + failures.jsonl
    for name, data in runs["1"].items():
        assert runs["2"][name] == data, name
    r = CliRunner().invoke(main, ["infer", str(folder), "--out", str(tmp_path / "2"), "--processes", "2"])
    assert "8 skipped" in r.output  # resumes


@pytest.mark.slow
def test_a_worker_that_dies_stops_the_run_and_keeps_what_is_finished(folder, tmp_path):
    job = app.InferJob(out=tmp_path / "out", threads=1)
    seen = []

    def on_record(rec):
        seen.append(rec)
        if len(seen) == 1:  # kill every worker process once the first image is in
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGKILL)

    report = run_images(job, lambda: pytest.fail("no model in this process"), [folder], on_record=on_record,
                            processes=2)
    assert report.stopped and "worker process died" in report.stopped and "resume" in report.stopped
    done = [rec.name for rec in seen if rec.status == "done"]
    assert done and all((tmp_path / "out" / n.rsplit(".", 1)[0] / "result.json").is_file() for n in done)
    assert not list((tmp_path / "out").glob(".*tmp*"))
    again = run_images(app.InferJob(out=tmp_path / "out", threads=1), lambda: pytest.fail("pool expected"),
                           [folder], processes=2)
    assert again.done + again.skipped == 8 and not again.stopped


@pytest.mark.slow
def test_ctrl_c_to_the_process_group_stops_cleanly_and_resumes(folder, tmp_path):
    """A terminal's Ctrl-C reaches every process of the group: the workers ignore it, the parent keeps what is
    finished, prints one line and exits 130; the rerun completes."""
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mugcli.cli", "infer", str(folder), "--out", str(out), "--processes", "2"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + 60
    while not list(out.glob("*/result.json")) and time.time() < deadline and p.poll() is None:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=60)
    err = err.decode()
    if p.returncode == 1:  # it had finished before the signal came
        pytest.skip("the run ended before Ctrl-C")
    assert p.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("error: interrupted")
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 1 and "9 images: " in again.stderr, again.stderr  # notes.jpg fails; 9 inputs in all
    assert len(list(out.glob("*/result.json"))) == 8, again.stderr


def _live_in_session(sid: int) -> list[int]:
    """Processes of session sid still running (zombies, which only wait to be reaped, left out)."""
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if os.getsid(int(p.name)) == sid and (p / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                    out.append(int(p.name))
            except OSError:  # gone meanwhile
                pass
    return out


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux's /proc")
def test_a_run_with_worker_processes_leaves_none_behind(folder, tmp_path):
    """The `mug` command leaves by os._exit: its worker processes must have been joined before. Once they were
    not, and about one run in three left both workers (and multiprocessing's resource tracker) waiting for work
    for ever, each holding its models and the run's stderr. Three runs, each in its own session."""
    import subprocess
    import sys
    import time

    for k in range(3):
        cmd = [sys.executable, "-m", "mugcli.cli", "infer", str(folder), "--out", str(tmp_path / f"o{k}"),
               "--processes", "2"]
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        assert p.wait(timeout=120) == 1  # notes.jpg is no photo
        deadline = time.time() + 10
        while _live_in_session(p.pid) and time.time() < deadline:
            time.sleep(0.1)
        left = _live_in_session(p.pid)
        for pid in left:
            os.kill(pid, signal.SIGKILL)
        assert not left, f"run {k}: {len(left)} processes outlived it"
