"""Property tests of the poses input: load_poses over generated files mixing good and bad entries, and the whole
`mug infer --poses` command over a few of them. Bounded (max_examples, no database written): ~25 s of CPU on 2 cores.

A generated file: a top-level "layout" or none, then image entries, each good (every value inside the bounds the
poses.py docstring lists: keypoints up to 10 image sizes outside the image, fx 1 .. 1e6 px, ...) or made bad by one
corruption known to be refused. Good entries must come out with their values (the keypoints mapped by
joints.layout_to_19), bad ones each reach on_error naming images[i]; nothing but MugError is ever raised.
"""
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mugcli import export
from mugcli.constants import MAX_PEOPLE
from mugcli.errors import MugError
from mugcli.joints import LAYOUTS, layout_for_count, layout_to_19
from mugcli.poses import load_poses

FUZZ = settings(max_examples=150, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
CLI = settings(max_examples=20, deadline=None, database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
COUNT_LAYOUTS = [n for n in LAYOUTS if layout_for_count(len(LAYOUTS[n])) == n]  # those a row count picks

json_scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
json_values = st.recursive(json_scalars, lambda kids: st.lists(kids, max_size=4)
                           | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=12)


def _coords(rng, side, n) -> list:
    """n pixel coordinates along an image side: mostly anywhere up to 10 sides outside, some exactly on a bound, some
    integers (JSON ints), some tiny."""
    kind = rng.integers(0, 10, n)
    v = rng.uniform(-10 * side, 11 * side, n)
    v[kind == 0] = rng.choice([-10 * side, 11 * side, 0.0, side], int((kind == 0).sum()))
    v[kind == 1] *= 1e-300
    return [int(round(x)) if k == 2 else float(x) for x, k in zip(v, kind)]


@st.composite
def good_image(draw, layout, name, small=False):
    """(entry, expected) of an image that load_poses must accept; layout None: each person's count picks it.
    Structure from hypothesis, the many numbers from a seeded generator (fast to draw)."""
    w = draw(st.integers(16, 64 if small else 4000))
    h = draw(st.integers(16, 64 if small else 4000))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    people, expected = [], []
    for _ in range(draw(st.integers(0, 2 if small else 3))):
        lay = layout or draw(st.sampled_from(COUNT_LAYOUTS))
        k = len(LAYOUTS[lay])
        conf = np.where(rng.random(k) < 0.3, rng.integers(0, 2, k), rng.uniform(-1, 2, k)).tolist()
        pairs = zip(_coords(rng, w, k), _coords(rng, h, k), conf)
        form = draw(st.sampled_from(["rows", "flat", "xy", "mixed"]))
        rows = [[x, y] if form == "xy" or (form == "mixed" and j % 2) else [x, y, c] for j, (x, y, c) in
                enumerate(pairs)]
        person = {"keypoints": sum(rows, []) if form == "flat" else rows}
        score = draw(st.none() | st.floats(0, 1) | st.sampled_from([0, 1]))
        if score is not None:
            person["score"] = score
        box = None
        if draw(st.booleans()):
            xs, ys = sorted(_coords(rng, w, 2)), sorted(_coords(rng, h, 2))
            box = person["bbox"] = [xs[0], ys[0], xs[1], ys[1]]
        arr = np.array([r if len(r) == 3 else [*r, 1.0] for r in rows], np.float64)
        xy19, s19 = layout_to_19(arr[None, :, :2], np.clip(arr[None, :, 2], 0, 1), lay)
        expected.append((xy19[0], s19[0], float(s19[0].mean()) if score is None else score, box))
        people.append(person)
    entry = {"name": name, "width": w, "height": h, "people": people}
    intrinsics = None
    if draw(st.booleans()):
        intrinsics = {"fx": draw(st.floats(1, 1e6)), "cx": _coords(rng, w, 1)[0], "cy": _coords(rng, h, 1)[0]}
        if draw(st.booleans()):
            intrinsics["fy"] = draw(st.floats(1, 1e6))
        entry["intrinsics"] = intrinsics
    return entry, (w, h, expected, intrinsics)


BAD_NUMBERS = [math.nan, math.inf, -math.inf, "1", True, None, [1], {"a": 1}]


@st.composite
def corrupted(draw, entry, layout):
    """A copy of a good entry with one thing wrong that load_poses must refuse."""
    e = json.loads(json.dumps(entry))
    w, h = e["width"], e["height"]
    kinds = ["name", "width", "height", "people", "too_many", "fx", "cx", "entry"]
    if e["people"]:
        kinds += ["person", "rows", "row", "value", "far", "score", "bbox"]
    kind = draw(st.sampled_from(kinds))
    p = e["people"][draw(st.integers(0, len(e["people"]) - 1))] if e["people"] else None
    if kind == "name":
        e["name"] = draw(st.sampled_from(["", 5, None, ["a.jpg"], True, "\ud800x"]))
    elif kind in ("width", "height"):
        e[kind] = draw(st.sampled_from([0, -1, 0.49, 100_001, 1e308, "640"] + BAD_NUMBERS))
    elif kind == "people":
        e["people"] = draw(st.sampled_from([{}, "x", 3, None]))
    elif kind == "too_many":
        e["people"] = [{"keypoints": [[1, 1, 1]] * 17}] * (MAX_PEOPLE + 1)
    elif kind == "fx":
        e["intrinsics"] = {"fx": draw(st.sampled_from([0, 0.5, 1e6 + 1, 1e308, -3] + BAD_NUMBERS[:5]))}
    elif kind == "cx":
        e["intrinsics"] = {"fx": 500, "cx": draw(st.sampled_from([-10 * w - 1, 11 * w + 1, -1e308, "3", math.nan]))}
    elif kind == "entry":
        return draw(json_values.filter(lambda v: not isinstance(v, dict)))
    elif kind == "person":
        e["people"][e["people"].index(p)] = draw(st.sampled_from([[], {}, "p", 1, None, {"score": 0.5}]))
    elif kind == "rows":
        k = len(LAYOUTS[layout]) + 1 if layout else draw(st.sampled_from([1, 15, 18, 20, 24, 27]))
        p["keypoints"] = [[1, 1, 1]] * k
    elif kind == "row":
        rows = p["keypoints"] if isinstance(p["keypoints"][0], list) else [[1, 1, 1]] * len(LAYOUTS["coco17"])
        rows[draw(st.integers(0, len(rows) - 1))] = draw(st.sampled_from([[1], [1, 2, 3, 4], 7, [], None]))
        p["keypoints"] = rows
    elif kind in ("value", "far"):
        flat = not isinstance(p["keypoints"][0], list)
        rows = [p["keypoints"][i:i + 3] for i in range(0, len(p["keypoints"]), 3)] if flat else p["keypoints"]
        r, c = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, 1))
        side = w if c == 0 else h
        rows[r][c] = draw(st.sampled_from(BAD_NUMBERS + [1e39] if kind == "value" else
                                          [-10 * side - 0.5, 11 * side + 0.5, 1e39, -1e300]))
        p["keypoints"] = sum(rows, []) if flat else rows
    elif kind == "score":
        p["score"] = draw(st.sampled_from([-0.01, 1.01, 1e308, "high"] + BAD_NUMBERS[:5]))
    elif kind == "bbox":
        p["bbox"] = draw(st.sampled_from([[1, 2, 3, "x"], [1, 2, 3], [5, 0, 1, 1], [0, 0, 1e39, 1], "box", {},
                                          [0, 0, 11 * w + 1, 1], [math.nan, 0, 1, 1], [True, 0, 1, 1]]))
    return e


@st.composite
def poses_file(draw, max_images=6, small=False):
    """(document, [(index, expected or None for a bad entry)], layout named in the file)."""
    layout = draw(st.none() | st.sampled_from(sorted(LAYOUTS)))
    entries, truth = [], []
    for i in range(draw(st.integers(0, max_images))):
        entry, expected = draw(good_image(layout, f"img{i}.jpg", small))
        if draw(st.booleans()):
            entries.append(draw(corrupted(entry, layout)))
            truth.append(None)
        else:
            entries.append(entry)
            truth.append(expected)
    doc = {"images": entries}
    if layout is not None:
        doc["layout"] = layout
    return doc, truth


_FILES = tempfile.TemporaryDirectory(prefix="mug-fuzz-")  # hypothesis' examples: one folder, removed at exit


def write(doc) -> Path:
    d = Path(tempfile.mkdtemp(dir=_FILES.name))
    p = d / "poses.json"
    p.write_text(json.dumps(doc), encoding="utf-8", errors="surrogatepass")
    return p


def check_loaded(path, truth, out, errors):
    good = [i for i, t in enumerate(truth) if t is not None]
    assert [e.name for e in out] == [f"img{i}.jpg" for i in good]
    for e, i in zip(out, good):
        w, h, people, intrinsics = truth[i]
        assert (e.width, e.height, e.keypoints.num_people) == (w, h, len(people))
        for n, (xy, score, pscore, box) in enumerate(people):
            np.testing.assert_allclose(e.keypoints.xy[n], xy, rtol=1e-6, atol=1e-3)
            np.testing.assert_allclose(e.keypoints.score[n], score, rtol=1e-6)
            np.testing.assert_allclose(e.keypoints.person_score[n], pscore, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(e.keypoints.box_xyxy[n], [np.nan] * 4 if box is None else box, rtol=1e-6,
                                       atol=1e-3)
        if intrinsics is None:
            assert e.intrinsics is None
        else:
            assert e.intrinsics == {"fy": intrinsics["fx"], **{k: float(v) for k, v in intrinsics.items()}}
    bad = [i for i, t in enumerate(truth) if t is None]
    assert len(errors) == len(bad), [str(x) for x in errors]
    for exc, i in zip(errors, bad):
        assert isinstance(exc, MugError)
        msg = str(exc)
        assert msg.startswith(f"{path}: images[{i}]") and "\n" not in msg and len(msg) < 600, msg


@FUZZ
@given(poses_file())
def test_load_poses_mixed_entries(case):
    doc, truth = case
    p = write(doc)
    errors = []
    out = load_poses(p, on_error=errors.append)
    check_loaded(p, truth, out, errors)
    bad = [i for i, t in enumerate(truth) if t is None]
    if bad:  # without on_error: the first bad entry raises
        with pytest.raises(MugError, match=rf"images\[{bad[0]}\]"):
            load_poses(p)


@FUZZ
@given(json_values | st.fixed_dictionaries({"images": st.lists(json_values, max_size=4)},
                                           optional={"layout": json_values}))
def test_load_poses_any_json_raises_only_mugerror(doc):
    p = write(doc)
    meta = p.parent / "meta.json"
    meta.write_text(json.dumps({"images": [{"id": 0, "file_name": "a.jpg", "width": 8, "height": 8}]}))
    for coco in (None, meta):
        try:
            out = load_poses(p, coco, on_error=lambda e: None)
        except MugError as exc:
            assert "\n" not in str(exc)
        else:
            assert isinstance(out, list)


@settings(max_examples=60, deadline=None, database=None)
@given(st.binary(max_size=200))
def test_load_poses_any_bytes_raises_only_mugerror(data):
    p = write(None)
    p.write_bytes(data)
    try:
        load_poses(p, on_error=lambda e: None)
    except MugError as exc:
        assert "\n" not in str(exc)


BAD_DETECTION = [("score", 1.5), ("score", "0.5"), ("score", math.nan), ("bbox", [0, 0, -1, 1]), ("bbox", [0, 0, 1]),
                 ("bbox", [0, "0", 1, 1]), ("keypoints", [1, 1, 1] * 18), ("keypoints", [1, 1, "x"] * 17),
                 ("keypoints", [1e39, 1, 1] * 17), ("keypoints", []), ("image_id", [0]), ("image_id", "nope"),
                 ("image_id", None), ("image_id", True), ("whole", 3), ("whole", {"keypoints": [1, 1, 1] * 17})]


@st.composite
def coco_case(draw):
    """(results, meta, layout argument, [(name, [expected people])] of the good images, number of bad entries)."""
    layout = draw(st.none() | st.sampled_from(sorted(LAYOUTS)))
    records, dets, truth, bad = [], [], [], 0
    for i in range(draw(st.integers(0, 4))):
        entry, (w, h, people, _) = draw(good_image(layout, f"img{i}.jpg"))
        rec = {"id": draw(st.sampled_from([i, f"id{i}", 10**30 + i])), "file_name": entry["name"], "width": w,
               "height": h}
        record_fault = draw(st.sampled_from([None] * 4 + ["width", "file_name", "whole"]))
        if record_fault is not None:
            bad += 1
            rec = 7 if record_fault == "whole" else {**rec, record_fault: draw(st.sampled_from([0, "", None, [1]]))}
        records.append(rec)
        good_people = []
        for person, (xy, score, pscore, _) in zip(entry["people"], people):
            rows = person["keypoints"]
            flat = rows if not isinstance(rows[0], list) else sum([r if len(r) == 3 else [*r, 1.0] for r in rows], [])
            det = {"image_id": records[-1]["id"] if isinstance(rec, dict) else i, "keypoints": flat,
                   "category_id": 1}
            if isinstance(rec, int):
                det["image_id"] = f"gone{i}"  # its record is no object: the id is unknown
            if "score" in person:
                det["score"] = person["score"]
            box = None
            if draw(st.booleans()):
                x, y = draw(st.floats(0, w)), draw(st.floats(0, h))
                det["bbox"] = [x, y, draw(st.floats(0, w)), draw(st.floats(0, h))]
                box = [x, y, x + det["bbox"][2], y + det["bbox"][3]]
            fault = draw(st.sampled_from([None] * 3 + BAD_DETECTION))
            if fault is not None:
                det = fault[1] if fault[0] == "whole" else {**det, fault[0]: fault[1]}
                # a detection of a refused image record goes with it unreported, unless its image_id is wrong too
                bad += record_fault in (None, "whole") or fault[0] in ("image_id", "whole")
            elif isinstance(rec, int):
                bad += 1  # "image_id is not in the image list"
            elif record_fault is None:
                good_people.append((len(dets), (xy, score, pscore, box)))
            dets.append(det)
        if record_fault is None:
            truth.append((entry["name"], good_people))
    order = draw(st.permutations(range(len(dets))))
    rank = {k: r for r, k in enumerate(order)}
    truth = [(name, [p for _, p in sorted(people, key=lambda kp: rank[kp[0]])]) for name, people in truth]
    return [dets[k] for k in order], {"images": records}, layout, truth, bad


@FUZZ
@given(coco_case())
def test_load_poses_coco_mixed_entries(case):
    dets, meta, layout, truth, bad = case
    p = write(dets)
    m = p.parent / "meta.json"
    m.write_text(json.dumps(meta))
    errors = []
    out = load_poses(p, m, errors.append, layout=layout)
    assert len(errors) == bad, [str(e) for e in errors]
    assert all(str(e).startswith((f"{p}: [", f"{m}: images[")) and "\n" not in str(e) for e in errors)
    assert [e.name for e in out] == [name for name, _ in truth]
    for e, (_, people) in zip(out, truth):
        assert e.keypoints.num_people == len(people)
        for n, (xy, score, pscore, box) in enumerate(people):
            np.testing.assert_allclose(e.keypoints.xy[n], xy, rtol=1e-6, atol=1e-3)
            np.testing.assert_allclose(e.keypoints.score[n], score, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(e.keypoints.person_score[n], pscore, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(e.keypoints.box_xyxy[n], [np.nan] * 4 if box is None else box, rtol=1e-6,
                                       atol=1e-3)


# ---- the whole command --------------------------------------------------------------------------------------------

def _no_constant(name):
    raise ValueError(f"not standard JSON: {name}")


def _mesh_vertices(path: Path) -> np.ndarray:
    if path.suffix == ".obj":
        return np.array([[float(v) for v in line.split()[1:4]] for line in path.read_text().splitlines()
                         if line.startswith("v ")])
    if path.suffix == ".npz":
        return np.load(path)["vertices"]
    import trimesh

    mesh = trimesh.load(path, process=False, force="mesh")
    return np.asarray(mesh.vertices)


@CLI
@given(poses_file(max_images=4, small=True), st.sampled_from(export.FORMATS), st.booleans())
def test_cli_poses_mode(case, fmt, layout_flag):
    """exit 0 or 1 as entries are bad, no traceback, standard JSON, finite meshes, a folder for every good entry
    and failures.jsonl listing every bad one; layout_flag: the file's layout given as --layout instead."""
    from click.testing import CliRunner

    from mugcli.cli import main

    doc, truth = case
    flag = ["--layout", doc.pop("layout")] if layout_flag and "layout" in doc else []
    p = write(doc)
    out = p.parent / "out"
    r = CliRunner().invoke(main, ["infer", "--poses", str(p), "--out", str(out), "--format", fmt, *flag])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.output
    assert r.exit_code == (1 if None in truth else 0), r.output
    assert "Traceback" not in r.output
    for rj in out.rglob("result.json"):
        res = json.loads(rj.read_text(), parse_constant=_no_constant)
        for person in res["people"]:
            assert all(math.isfinite(v) for v in person["root_cam"]) and person["root_cam"][2] != 0
    for mesh in [m for m in out.rglob("*") if m.suffix in (".obj", ".ply", ".glb", ".npz")]:
        v = _mesh_vertices(mesh)
        assert v.size and np.isfinite(v).all(), mesh
    for i, t in enumerate(truth):
        if t is not None:
            folder = out / f"img{i}"
            res = json.loads((folder / "result.json").read_text())
            assert res["image"] == {"name": f"img{i}.jpg", "width": t[0], "height": t[1]}
            assert len(res["people"]) + res["dropped_people"] == len(t[2])
        else:
            assert not (out / f"img{i}").exists()
    failures = out / "failures.jsonl"
    bad = [i for i, t in enumerate(truth) if t is None]
    if bad:
        lines = [json.loads(line) for line in failures.read_text().splitlines()]
        assert all(line["input"] == str(p) for line in lines)
        # in any order: cli.py lists the unreadable entries last first
        listed = sorted(int(line["error"][len(f"{p}: images["):].split("]")[0]) for line in lines)
        assert listed == bad, lines
    else:
        assert not failures.exists()
