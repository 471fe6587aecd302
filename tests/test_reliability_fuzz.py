"""Property tests of issue 25's classes: generated image sizes and names, option values, stderr states and poses
files. Whatever is generated within the documented bounds, a batch is never stopped, no result is lost (each input is
done, skipped or listed in failures.jsonl with a reason) and nothing but MugError (or a usage error) comes out.
Bounded (max_examples, no database written) to ~1-2 min of CPU on 2 cores."""
import json
import math
import os
import subprocess
import sys
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mugcli import app, engine, outputs, poses
from mugcli.cli import main
from mugcli.constants import MAX_IMAGE_SIDE_PX
from mugcli.errors import MugError
from mugcli.joints import LAYOUTS
from tests.conftest import REPO

EXAMPLE = REPO / "examples" / "three_people.json"
ONE = json.loads(EXAMPLE.read_text())["images"][0]
FEW = settings(max_examples=12, deadline=None, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.function_scoped_fixture])
MANY = settings(max_examples=60, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@lru_cache(maxsize=1)
def _worker() -> app.Worker:
    return app.Worker(app.InferJob(out=Path(tempfile.gettempdir())))


def _failures(out: Path) -> list[dict]:
    p = out / "failures.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines()] if p.is_file() else []


# ---- image sizes and names ---------------------------------------------------------------------------------------

sides = st.one_of(st.integers(1, 64), st.integers(1, 4000), st.sampled_from([1, 2, 3, 40000, MAX_IMAGE_SIDE_PX]))
names = st.one_of(
    st.sampled_from(["failures.jsonl", "failures.jsonl.jpg", "FAILURES.JSONL.png", "failures.jsonl/x.jpg", "a.jpg",
                     "a.png", "a/b.jpg", "A.JPG", ".hidden.jpg", "..", "/", "", "x" * 300 + ".jpg", "é/ü.jpg",
                     "a\x00b.jpg", "con.jpg", "sub/", ".mug-tmp-x.jpg"]),
    st.text(st.characters(codec="utf-8"), min_size=1, max_size=12))


@st.composite
def entries(draw):
    """Entries of one run: sizes from 1 px to the bound, names from the awkward ones and any text, 0-2 people."""
    out = []
    for _ in range(draw(st.integers(1, 6))):
        w, h = draw(sides), draw(sides)
        kp = [[w * draw(st.floats(0, 1)), h * (k + 1) / 18, 1.0] for k in range(17)]
        people = [{"keypoints": kp}] * draw(st.integers(0, 2))
        out.append({"name": draw(names), "width": w, "height": h, "people": people})
    return out


@FEW
@given(entries(), st.booleans())
def test_generated_sizes_and_names_lose_no_result(batch, preview):
    """Every entry is done or failed with a reason; previews only where the canvas stays small (in this process no
    memory cap can be set; the capped runs are in test_reliability_batch.py)."""
    if preview:
        batch = [e for e in batch if e["width"] * e["height"] <= 4000 * 4000]
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "p.json"
        p.write_text(json.dumps({"images": batch}))
        bad: list = []
        parsed = poses.load_poses(p, on_error=bad.append)
        job = app.InferJob(out=Path(tmp) / "o", fmt="obj", preview=preview)
        worker = _worker()
        worker.job = job
        report = engine.run_poses(job, worker, parsed, rejected=[(str(p), str(e)) for e in bad])
        assert report.done + report.skipped + len(report.failures) == len(batch)
        assert report.stopped is None and all(isinstance(r, str) and r for _, r in report.failures)
        assert len(_failures(Path(tmp) / "o")) == len(report.failures)
        done = [f for f in (Path(tmp) / "o").rglob("result.json")]
        assert len(done) == report.done
        assert (Path(tmp) / "o" / "failures.jsonl").is_file() == bool(report.failures)


@MANY
@given(st.lists(names, min_size=1, max_size=8))
def test_generated_names_get_distinct_folders_or_a_reason(batch):
    got = outputs.assign_folders(batch)
    folders = [tuple(p.casefold() for p in v) for v in got.values() if not isinstance(v, MugError)]
    assert len(folders) == len(set(folders))
    for parts in folders:
        assert parts[0] not in outputs.RESERVED_NAMES and not parts[0].startswith(".")
        assert not any(a == b[:len(a)] for a in folders for b in folders if a != b)  # none inside another's


# ---- option values -----------------------------------------------------------------------------------------------

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**7),
                    st.sampled_from(["nan", "inf", "-inf", "-0", "1e-300", "1e308", "x", ""]))
OPTIONS = ["--epsilon", "--min-score", "--focal", "--fov", "--align", "--max-people", "--threads"]


@FEW
@given(st.dictionaries(st.sampled_from(OPTIONS), numbers, min_size=1, max_size=3))
def test_generated_option_values_are_results_or_one_usage_line(tmp_path, values):
    args = [x for k, v in values.items() for x in (k, str(v))]
    out = Path(tempfile.mkdtemp(dir=tmp_path)) / "o"
    r = CliRunner().invoke(main, ["infer", "--poses", str(EXAMPLE), "--out", str(out), "--format", "none", *args])
    assert r.exception is None or isinstance(r.exception, SystemExit), (args, r.output, r.exception)
    assert r.exit_code in (0, 1, 2), (args, r.output)
    assert "Traceback" not in r.output
    if r.exit_code == 2:
        assert len(r.output.strip().splitlines()) == 1 and r.output.startswith("error:") and not out.exists()
    else:
        assert r.exit_code == 0 and (out / "three_people" / "result.json").is_file(), (args, r.output)


# ---- stderr states -----------------------------------------------------------------------------------------------

@settings(max_examples=4, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["closed", "full", "pipe", "devnull"]), st.integers(0, 60))
def test_generated_stderr_states_keep_every_result(tmp_path, state, bad):
    if state == "full" and not os.path.exists("/dev/full"):
        return
    good = 6
    batch = [dict(ONE, name=f"im{i}.jpg") for i in range(good)] + [{"name": f"bad{i}.jpg"} for i in range(bad)]
    p = tmp_path / f"p{state}{bad}.json"
    p.write_text(json.dumps({"images": batch}))
    out = tmp_path / f"o{state}{bad}"
    args = ["infer", "--poses", str(p), "--out", str(out), "--format", "none"]
    prefix = "import os; os.close(2); " if state == "closed" else ""
    code = f"{prefix}from mugcli.cli import main; main({args!r})"
    r_fd, w_fd = os.pipe()
    if state == "pipe":
        os.close(r_fd)
        target = w_fd
    else:
        os.close(r_fd), os.close(w_fd)
        target = {"full": "/dev/full", "devnull": os.devnull}.get(state)
    stream = open(target, "w") if isinstance(target, str) else target
    try:
        proc = subprocess.run([sys.executable, "-c", code], stdout=subprocess.DEVNULL, timeout=300,
                              stderr=stream if stream is not None else subprocess.DEVNULL)
    finally:
        if isinstance(stream, int):
            os.close(stream)
        elif stream is not None:
            stream.close()
    assert proc.returncode == (1 if bad else 0)
    assert len(list(out.glob("im*/result.json"))) == good and len(_failures(out)) == bad


# ---- poses files: the streaming reader against a whole-file parse --------------------------------------------------

@st.composite
def poses_texts(draw):
    """Our schema in any formatting: keys in any order ("layout" before or after "images"), extra keys with lists,
    whitespace, 0-20 images of 0-4 people (good and bad entries mixed)."""
    layout = draw(st.sampled_from([None, "coco17", "mpii16", "h36m17"]))
    k = len(LAYOUTS[layout or "coco17"])
    images = []
    for i in range(draw(st.integers(0, 20))):
        if draw(st.integers(0, 9)) == 0:
            images.append(draw(st.sampled_from([1, None, "x", [], {"name": 3}, {"name": "n.jpg", "width": -1}])))
            continue
        rows = [[10.0 + j, 20.0 + 2 * j, 0.5] for j in range(k)]
        images.append({"name": f"im{i}.jpg", "width": 640, "height": 480,
                       "people": [{"keypoints": rows, "score": 0.8}] * draw(st.integers(0, 4))})
    doc = {"images": images, "extra": [[1, 2]] * draw(st.integers(0, 3))}
    if layout is not None:
        doc["layout"] = layout
    keys = draw(st.permutations(list(doc)))
    indent = draw(st.sampled_from([None, 0, 2]))
    seps = draw(st.sampled_from([(",", ":"), (", ", ": "), (" ,\n", " :\t")]))
    body = "{" + ",".join(json.dumps(key) + ":" + json.dumps(doc[key], indent=indent, separators=seps)
                          for key in keys) + "}"
    return draw(st.sampled_from(["", "\ufeff", "  \n"])) + body + draw(st.sampled_from(["", "\n", "  "]))


def _reference(text: str, path: Path) -> tuple[list, list]:
    """The file parsed whole (json.loads), then entry by entry as load_poses does: what it must return."""
    data = json.loads(text.lstrip("\ufeff"))
    bad: list = []
    reject = poses._rejecter(path, bad.append)
    layout = poses._check_layout(data.get("layout"), f'{path}: "layout"')
    return poses._parse_images(data["images"], path, layout, reject), [str(e) for e in bad]


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        x.name == y.name and (x.width, x.height) == (y.width, y.height)
        and np.array_equal(x.keypoints.xy, y.keypoints.xy) and np.array_equal(x.keypoints.score, y.keypoints.score)
        for x, y in zip(a, b))


@MANY
@given(poses_texts())
def test_the_streaming_reader_reads_what_json_reads(text):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.json"
        path.write_text(text, encoding="utf-8")
        want, want_bad = _reference(text, path)
        bad: list = []
        got = poses.load_poses(path, on_error=bad.append)
        assert _same(got, want) and [str(e) for e in bad] == want_bad


@MANY
@given(poses_texts(), st.data())
def test_cut_or_damaged_files_are_one_json_error(text, data):
    """Any cut or one changed character: where json refuses the text, load_poses raises one MugError saying so;
    where json reads it, so does load_poses. Nothing else ever escapes."""
    cut = data.draw(st.integers(0, len(text)))
    damaged = data.draw(st.sampled_from([text[:cut], text[:cut] + data.draw(st.sampled_from(list("{}[],:\"x0 "))) +
                                         text[cut + 1:]]))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.json"
        path.write_text(damaged, encoding="utf-8")
        try:
            json.loads(damaged.lstrip("\ufeff"))
            valid = True
        except ValueError:
            valid = False
        try:
            poses.load_poses(path, on_error=lambda e: None)
        except MugError as exc:
            assert valid or "not valid JSON" in str(exc), (damaged, str(exc))
            assert "\n" not in str(exc)


@settings(max_examples=8, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 3000), st.integers(0, 12))
def test_generated_poses_file_sizes_are_read_whole_in_bounded_memory(images, people):
    """Sizes up to ~3 MB here (the benchmark goes to the 512 MiB limit): every entry read, and the arrays kept are of
    the size of the entries (no JSON tree kept)."""
    rows = [[300.25 + j, 100.5 + 20 * j, 0.9] for j in range(17)]
    doc = {"images": [{"name": f"im{i}.jpg", "width": 640, "height": 480,
                       "people": [{"keypoints": rows, "score": 0.9}] * people} for i in range(images)]}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.json"
        path.write_text(json.dumps(doc))
        got = poses.load_poses(path)
        assert len(got) == images and sum(e.keypoints.num_people for e in got) == images * people
        kept = sum(e.keypoints.xy.nbytes + e.keypoints.score.nbytes + e.keypoints.box_xyxy.nbytes for e in got)
        assert kept <= images * (people * (19 * 3 + 4) * 4 + 4 * 4) + 1
        assert math.isfinite(float(sum(e.keypoints.xy.sum() for e in got)))


def test_the_limits_are_what_the_module_says():
    assert poses.MAX_POSES_BYTES == 512 * 2**20 and poses.MAX_JSON_BYTES == 16 * 2**20
    with pytest.raises(MugError, match="intrinsics JSON is larger than"):
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "k.json").write_text(json.dumps({"fx": 1000, "pad": "x" * 200}))
            poses.read_json(Path(tmp) / "k.json", max_bytes=100)
