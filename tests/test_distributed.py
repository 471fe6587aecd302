"""The Ray engine (mugcli.distributed): the local engine's folders, files and numbers; resume; failures; exit codes.

One in-process Ray (2 CPUs) serves the whole module; the tests needing it skip when the `ray` extra is absent."""
import json
import logging
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from mugcli import app, distributed, engine, outputs
from mugcli.cli import main
from mugcli.errors import MugError
from tests.conftest import SHARED_DATA

REAL = [SHARED_DATA / "images" / p for p in ("mhp/10084.jpg", "crowdpose/103319.jpg", "mpii/004645041.jpg")]
RTOL, ATOL = 1e-5, 1e-6


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    addresses = {n["NodeManagerAddress"] for n in ray.nodes()}
    if addresses != {"127.0.0.1"}:
        ray.shutdown()
        pytest.fail(f"Ray's node is not on loopback: {addresses}")
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """cv2-drawn images (nobody in them), 3 real photos when ../shared/data/images is there, one bad file."""
    folder = tmp_path_factory.mktemp("photos")
    (folder / "sub").mkdir()
    img = np.full((120, 160, 3), 200, np.uint8)
    cv2.circle(img, (80, 60), 20, (0, 0, 255), -1)
    cv2.imwrite(str(folder / "blank.png"), img)
    cv2.rectangle(img, (20, 20), (60, 100), (40, 120, 0), -1)
    cv2.imwrite(str(folder / "sub" / "drawn.jpg"), img)
    (folder / "notes.jpg").write_text("not an image")
    if all(p.is_file() for p in REAL):
        (folder / "real").mkdir()
        for p in REAL:
            (folder / "real" / p.name).write_bytes(p.read_bytes())
    return folder


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


def _same_json(a, b, where=""):
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _same_json(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same_json(x, y, f"{where}[{i}]")
    elif isinstance(a, (int, float)) and not isinstance(a, bool):
        np.testing.assert_allclose(b, a, rtol=RTOL, atol=ATOL, err_msg=where)
    else:
        assert a == b, where


def _same_file(a: Path, b: Path):
    if a.suffix == ".json":
        _same_json(json.loads(a.read_text()), json.loads(b.read_text()), a.name)
    elif a.read_bytes() != b.read_bytes():  # equal bytes, else the same mesh within float tolerance
        ma, mb = trimesh.load(a, process=False, force="mesh"), trimesh.load(b, process=False, force="mesh")
        np.testing.assert_allclose(mb.vertices, ma.vertices, rtol=RTOL, atol=ATOL, err_msg=str(a))
        np.testing.assert_array_equal(mb.faces, ma.faces)


def test_the_ray_engine_writes_what_the_local_engine_writes_and_resumes(ray, photos, tmp_path):
    job = app.InferJob(out=tmp_path / "local")
    local = engine.run_images(job, app.Worker(job), [photos], recursive=True, processes=1)
    r = run("infer", photos, "--out", tmp_path / "ray", "--engine", "ray", "--recursive")
    assert r.exit_code == 1, r.output  # notes.jpg failed, the rest went on
    assert "error:" in r.output and "notes.jpg: not an image" in r.output and "Traceback" not in r.output
    good = 2 + (3 if (photos / "real").is_dir() else 0)
    assert f"{good} done" in r.output and local.done == good
    assert _files(tmp_path / "ray") == _files(tmp_path / "local")  # same folders, same file names
    assert not any(outputs.TMP_PREFIX in f for f in _files(tmp_path / "ray"))
    for f in sorted(_files(tmp_path / "local")):
        _same_file(tmp_path / "local" / f, tmp_path / "ray" / f)
    failures = [json.loads(ln) for ln in (tmp_path / "ray" / "failures.jsonl").read_text().splitlines()]
    assert [f["input"] for f in failures] == ["notes.jpg"] and "not an image" in failures[0]["error"]
    if good > 2:
        people = json.loads((tmp_path / "ray" / "real" / "10084" / "result.json").read_text())["people"]
        assert len(people) == 2

    stamps = {f: (tmp_path / "ray" / f).stat().st_mtime_ns for f in _files(tmp_path / "ray") if "result" in f}
    r = run("infer", photos, "--out", tmp_path / "ray", "--engine", "ray", "--recursive")  # resume: all skipped
    assert r.exit_code == 1 and f"0 done (0 people), {good} skipped" in r.output, r.output
    assert stamps == {f: (tmp_path / "ray" / f).stat().st_mtime_ns for f in stamps}
    listing = photos / "list.txt"  # the same images as a text file of paths: the same names, so all skipped
    listing.write_text("# done already\n\nblank.png\nsub/drawn.jpg\n" + "".join(f"real/{p.name}\n" for p in REAL
                                                                               if good > 2))
    r = run("infer", listing, "--out", tmp_path / "ray", "--engine", "ray")
    listing.unlink()
    assert r.exit_code == 0 and f"{good} skipped" in r.output, r.output
    assert not (tmp_path / "ray" / "failures.jsonl").exists()


def test_an_unusable_model_stops_the_ray_job_with_one_line(ray, photos, tmp_path):
    r = run("infer", photos / "blank.png", "--out", tmp_path / "o", "--engine", "ray", "--model", tmp_path / "no.onnx")
    assert r.exit_code == 1 and "no.onnx: model file not found" in r.output and "Traceback" not in r.output
    assert "failed" not in r.output.splitlines()[-1] and not (tmp_path / "o" / "blank").exists()


def test_without_ray_the_engine_says_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(MugError, match=r"pip install 'mugcli\[ray\]'"):
        distributed.run(app.InferJob(out=tmp_path / "o"), [tmp_path])
    r = run("infer", tmp_path, "--out", tmp_path / "o", "--engine", "ray")
    assert r.exit_code == 1 and "error: --engine ray needs Ray: pip install 'mugcli[ray]'" in r.output


def test_uri_outputs_are_refused_with_what_to_do(tmp_path):
    with pytest.raises(MugError, match="mount the bucket"):
        distributed.run(app.InferJob(out=Path("s3://bucket/out")), [tmp_path])


def test_actor_pools_leave_cpus_for_ray_datas_own_tasks():
    P = distributed.ActorPlan
    assert distributed.plan_actors(2) == P(2, 0.75, 1)  # 2 cores: two actors of 0.75 CPU, 0.5 CPU free
    assert distributed.plan_actors(1) == P(1, 0.75, 1)
    assert distributed.plan_actors(16) == P(15, 1.0, 1)  # one CPU free, one 1-CPU actor per other CPU
    assert distributed.plan_actors(2, workers=1) == P(1, 1.5, 1)
    assert distributed.plan_actors(16, workers=4) == P(4, 3.75, 3)  # fewer actors share the CPUs, threads follow
    assert distributed.plan_actors(64, node_cpus=8, workers=2) == P(2, 4, 4)  # at most MAX_ACTOR_CPUS
    assert distributed.plan_actors(64, node_cpus=2, workers=2, threads=8) == P(2, 2, 8)  # fits the biggest node
    with pytest.raises(MugError, match="0 CPUs"):
        distributed.plan_actors(0)


def test_sources_are_folders_lists_of_paths_and_globs(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    for p in ("a/x.jpg", "a/b/y.png", "a/b/.hidden.jpg", "a/notes.txt"):
        (tmp_path / p).write_bytes(b"")
    names = [n for _, n in distributed.collect_sources([tmp_path / "a"], recursive=True)]
    assert names == ["b/y.png", "x.jpg"]
    assert [n for _, n in distributed.collect_sources([tmp_path / "a"])] == ["x.jpg"]
    listing = tmp_path / "a" / "list.txt"
    listing.write_text("# photos\nx.jpg\n\n  b/y.png  \n/elsewhere/z.jpg\n")
    assert distributed.collect_sources([listing]) == [(tmp_path / "a" / "x.jpg", "x.jpg"),
                                                      (tmp_path / "a" / "b" / "y.png", "b/y.png"),
                                                      (Path("/elsewhere/z.jpg"), "/elsewhere/z.jpg")]
    got = distributed.collect_sources([f"{tmp_path}/a/**/*.*g"])
    assert got == [(tmp_path / "a" / "b" / "y.png", "b/y.png"), (tmp_path / "a" / "x.jpg", "x.jpg")]
    assert distributed.collect_sources([tmp_path / "a" / "x.jpg"]) == [(tmp_path / "a" / "x.jpg", "x.jpg")]
    with pytest.raises(MugError, match="no file matches"):
        distributed.collect_sources([f"{tmp_path}/*.gif"])
    with pytest.raises(MugError, match="no such file or folder"):
        distributed.collect_sources([tmp_path / "missing"])
    (tmp_path / "model.bin").write_bytes(b"\x00\xff\xfe binary")
    with pytest.raises(MugError, match="neither an image"):
        distributed.collect_sources([tmp_path / "model.bin"])


def test_an_address_where_nothing_answers_fails_fast_with_what_to_do():
    import socket

    with socket.socket() as s:  # a port that was free a moment ago: connection refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
        with pytest.raises(MugError, match=f"--address {address}: nothing answers there"):
            distributed._check_reachable(address)
    distributed._check_reachable("auto")  # left to Ray


# ---- issue 25 on the Ray engine: one image's failure is its own, the local engine's rules ----------------------

def test_ray_a_failing_preview_and_a_file_in_the_way_fail_their_images_alone(ray, tmp_path):
    """A 40000x10 PNG's preview once raised in the actor (a UserCodeException traceback, the job gone); a file where
    a folder goes stopped the run. Each fails its image alone now (the PNG works once render.py bounds its canvas)."""
    d = tmp_path / "d"
    d.mkdir()
    for name, shape in {"a.png": (60, 80), "wide.png": (10, 40000), "b.png": (60, 80), "c.png": (60, 80)}.items():
        cv2.imwrite(str(d / name), np.full((*shape, 3), 120, np.uint8))
    out = tmp_path / "o"
    out.mkdir()
    (out / "b").write_text("mine")
    r = run("infer", d, "--out", out, "--engine", "ray", "--preview", "--format", "none")
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    failed = {json.loads(x)["input"]: json.loads(x)["error"] for x in (out / "failures.jsonl").read_text().splitlines()}
    assert "b.png" in failed and "a file stands where an output folder goes" in failed["b.png"]
    assert (out / "b").read_text() == "mine"
    assert (out / "a" / "preview.jpg").is_file() and (out / "c" / "preview.jpg").is_file()
    assert ("wide.png" in failed) != (out / "wide" / "result.json").is_file()
    assert "Traceback" not in r.output and f"4 images: {4 - len(failed)} done" in r.output


def test_ray_refuses_duplicates_as_the_local_engine_does(ray, photos, tmp_path):
    listing = tmp_path / "twice.txt"
    lines = [str(photos / "blank.png"), str(photos / "sub" / "drawn.jpg")]
    listing.write_text("\ufeff" + "\n".join(lines + lines) + "\n")  # a BOM too, as Windows editors write
    r = run("infer", listing, "--out", tmp_path / "o", "--engine", "ray", "--format", "none")
    assert r.exit_code == 1 and "4 images: 2 done" in r.output and "2 failed" in r.output, r.output
    errors = [json.loads(x)["error"] for x in (tmp_path / "o" / "failures.jsonl").read_text().splitlines()]
    assert len(errors) == 2 and all("appears twice in the input" in e for e in errors)


def test_ray_never_reads_its_own_outputs_back(ray, tmp_path):
    inside = tmp_path / "inside"
    inside.mkdir()
    cv2.imwrite(str(inside / "a.png"), np.full((60, 80, 3), 90, np.uint8))
    for _ in range(2):
        r = run("infer", inside, "--recursive", "--out", inside / "out", "--engine", "ray", "--preview")
        assert r.exit_code == 0, r.output
    assert "1 images: 0 done (0 people), 1 skipped" in r.output


def test_a_path_list_with_a_bom_names_its_first_path_right(tmp_path):
    listing = tmp_path / "list.txt"
    listing.write_bytes("\ufeffa.jpg\nb.jpg\n".encode())
    assert [n for _, n in distributed.read_path_list(listing)] == ["a.jpg", "b.jpg"]


def test_a_ray_that_cannot_start_is_one_line(monkeypatch):
    """ray.init raises a bare Exception when its node cannot start (an object store that cannot be mapped)."""
    class FakeRay:
        @staticmethod
        def is_initialized():
            return False

        @staticmethod
        def init(**kw):
            raise Exception("The current node timed out during startup. This could happen because some of the raylet "
                            "failed to startup or the GCS has become overloaded.")

    with pytest.raises(MugError, match=r"^a local Ray instance: cannot start or join Ray \(The current node timed out"):
        distributed._connect(FakeRay, None)
