"""A poses file's images made together (engine.POSES_BATCH): their MUG calls shared, the results those of one image
at a time to float rounding, the same bytes on every run, a failing image failing alone."""
import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from mugcli import engine, pipeline
from mugcli.cli import main
from mugcli.errors import MugError

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "three_people.json"


def _poses(tmp_path, n=11) -> Path:
    img = json.loads(EXAMPLE.read_text())["images"][0]
    rng = np.random.default_rng(1)
    images = []
    for i in range(n):
        people = [dict(p, keypoints=(np.array(p["keypoints"]) + [[*rng.normal(0, 3, 2), 0]]).tolist())
                  for p in img["people"][: 1 + i % 3]]
        images.append(dict(img, name=f"im{i:02d}.jpg", people=people))
    path = tmp_path / "poses.json"
    path.write_text(json.dumps({"images": images}))
    return path


def _run(poses, out) -> None:
    r = CliRunner().invoke(main, ["infer", "--poses", str(poses), "--out", str(out), "--threads", "1"])
    assert r.exit_code in (0, 1), r.output


def _joints(out: Path, name: str) -> np.ndarray:
    res = json.loads((out / name / "result.json").read_text())
    return np.array([p["joints_3d_cam"] for p in res["people"]])


def test_batched_poses_run_equals_one_image_at_a_time_and_repeats_byte_for_byte(tmp_path, monkeypatch):
    poses = _poses(tmp_path)
    calls = []
    real = pipeline.Reconstructor.reconstruct_many

    def counted(self, scenes):
        calls.append(len(scenes))
        return real(self, scenes)

    monkeypatch.setattr(pipeline.Reconstructor, "reconstruct_many", counted)
    _run(poses, tmp_path / "a")
    _run(poses, tmp_path / "b")
    assert calls and max(calls) > 1  # images were made together
    monkeypatch.setattr(engine, "POSES_BATCH", 1)
    calls.clear()
    _run(poses, tmp_path / "one")
    assert not calls
    for i in range(11):
        name = f"im{i:02d}"
        for f in sorted((tmp_path / "a" / name).iterdir()):
            assert (tmp_path / "b" / name / f.name).read_bytes() == f.read_bytes(), f
        np.testing.assert_allclose(_joints(tmp_path / "a", name), _joints(tmp_path / "one", name), atol=2e-4)


def test_a_failing_image_in_a_batch_fails_alone(tmp_path, monkeypatch):
    poses = _poses(tmp_path, 6)
    real = pipeline.Reconstructor._finish

    def finish(self, prepared, out):
        if prepared[0] == "im03.jpg":
            raise MugError("im03.jpg: made to fail")
        return real(self, prepared, out)

    monkeypatch.setattr(pipeline.Reconstructor, "_finish", finish)
    _run(poses, tmp_path / "o")
    done = sorted(p.name for p in (tmp_path / "o").iterdir() if (p / "result.json").is_file())
    assert done == ["im00", "im01", "im02", "im04", "im05"]
    failures = [json.loads(line) for line in (tmp_path / "o" / "failures.jsonl").read_text().splitlines()]
    assert [f["input"] for f in failures] == ["im03.jpg"] and "made to fail" in failures[0]["error"]


def test_resumed_batched_run_makes_the_same_bytes(tmp_path):
    """Some images done already: each group is made with its done images again (not written), so the rest come out
    as a fresh run writes them."""
    import shutil

    poses = _poses(tmp_path, 11)
    _run(poses, tmp_path / "fresh")
    shutil.copytree(tmp_path / "fresh", tmp_path / "resumed")
    for name in ("im01", "im02", "im06", "im09"):  # the rest of their groups to do again
        shutil.rmtree(tmp_path / "resumed" / name)
    _run(poses, tmp_path / "resumed")
    for name in ("im01", "im02", "im06", "im09"):
        for f in sorted((tmp_path / "fresh" / name).iterdir()):
            assert (tmp_path / "resumed" / name / f.name).read_bytes() == f.read_bytes(), f


def test_groups_follow_the_input_alone():
    from mugcli.keypoints import ImagePoses, Keypoints2D

    def entry(name, n):
        kp = Keypoints2D(np.zeros((n, 19, 2), np.float32), np.ones((n, 19), np.float32), np.ones(n, np.float32),
                         np.zeros((n, 4), np.float32))
        return name, ImagePoses(name, 10, 10, kp)

    items = [entry(f"i{k}", n) for k, n in enumerate([3, 3, 30, 1, 1, 1, 2])]
    groups, members = engine._groups(items, 3)
    assert [[n for n, _ in m] for m in members] == [["i0", "i1"], ["i2", "i3", "i4"], ["i5", "i6"]]  # <= 32 people
    assert groups["i3"] == 1 and engine._groups(items, 1) == ({}, [])


def test_a_poses_file_changed_during_the_run_stops_it_with_one_line(tmp_path):
    from mugcli import app
    from mugcli.poses import open_poses

    poses = _poses(tmp_path, 6)
    entries = open_poses(poses)
    job = app.InferJob(out=tmp_path / "out", fmt="none")
    worker = app.Worker(job)
    _poses(tmp_path, 4)  # rewritten after it was checked
    report = engine.run_poses(job, worker, entries)
    assert report.stopped and "changed while it was read" in report.stopped
    assert report.done == 0 and not report.failures  # one line, not six failed images
