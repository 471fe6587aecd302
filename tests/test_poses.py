import json
from pathlib import Path

import numpy as np
import pytest

from mugcli import pose_values, poses
from mugcli.constants import MAX_PEOPLE
from mugcli.errors import MugError
from mugcli.joints import JOINT_INDEX, LAYOUTS, NECK, ROOT, layout_to_19
from mugcli.poses import keypoints_from_rows, load_poses, poses_to_json

KP17 = [[100 + i, 200 + 2 * i, 0.9] for i in range(17)]
LAYOUT_DATA = Path(__file__).resolve().parent / "data" / "layouts"


def write(tmp_path, obj, name="poses.json"):
    p = tmp_path / name
    p.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return p


def image(name="a.jpg", **kw):
    return {"name": name, "width": 640, "height": 480, "people": [{"keypoints": KP17}], **kw}


def load_collecting(path, coco_images=None, layout=None):
    """load_poses with on_error: (entries, [error messages])."""
    errors = []
    out = load_poses(path, coco_images, errors.append, layout=layout)
    assert all(isinstance(e, MugError) and "\n" not in str(e) for e in errors)
    return out, [str(e) for e in errors]


def test_our_schema_17_keypoints_gain_pelvis_and_neck(tmp_path):
    p = write(tmp_path, {"images": [{"name": "a.jpg", "width": 640, "height": 480,
                                     "intrinsics": {"fx": 800, "cx": 320, "cy": 240},
                                     "people": [{"keypoints": KP17, "bbox": [1, 2, 3, 4]}]}]})
    (img,) = load_poses(p)
    kp = img.keypoints
    assert (img.name, img.width, img.height) == ("a.jpg", 640, 480)
    assert img.intrinsics == {"fx": 800.0, "fy": 800.0, "cx": 320.0, "cy": 240.0}
    assert kp.xy.shape == (1, 19, 2)
    lh, rh = JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"]
    np.testing.assert_allclose(kp.xy[0, ROOT], (np.array(KP17[lh][:2]) + KP17[rh][:2]) / 2)
    np.testing.assert_allclose(kp.box_xyxy[0], [1, 2, 3, 4])
    np.testing.assert_allclose(kp.person_score, [0.9], rtol=1e-6)  # no "score": the mean joint confidence


def test_round_trip_through_json(tmp_path):
    p = write(tmp_path, {"images": [{"name": "a.jpg", "width": 640, "height": 480, "people": [{"keypoints": KP17}]},
                                    {"name": "empty.jpg", "width": 10, "height": 10, "people": []}]})
    first = load_poses(p)
    again = load_poses(write(tmp_path, poses_to_json(first), "again.json"))
    np.testing.assert_allclose(again[0].keypoints.xy, first[0].keypoints.xy, atol=0.01)
    assert again[1].keypoints.num_people == 0
    assert np.isnan(again[0].keypoints.box_xyxy).all()


def test_saved_poses_read_back_to_the_same_file(tmp_path):
    """poses_to_json -> load_poses -> poses_to_json is the identity: "layout": "mug19" keeps our pelvis and neck
    as written, even where they are not the midpoints (a 2D stage's own); intrinsics with null cx/cy survive."""
    rows = [[10.25 + 3 * j, 20.5 + 7 * j, round(0.05 * j, 4)] for j in range(19)]
    rows[ROOT] = [400.0, 300.0, 0.75]  # not the mid-hips
    doc = {"images": [{"name": "sub/a.jpg", "width": 640, "height": 480, "intrinsics": {"fx": 700.0, "fy": 710.0,
                                                                                           "cx": None, "cy": None},
                       "people": [{"keypoints": rows, "score": 0.5, "bbox": [1.5, 2.0, 30.0, 40.25]}]},
                      {"name": "b.png", "width": 3, "height": 2, "people": []}]}
    first = load_poses(write(tmp_path, doc))
    saved = poses_to_json(first)
    assert saved["layout"] == "mug19" and saved["images"][0]["people"][0]["keypoints"] == rows
    again = load_poses(write(tmp_path, saved, "again.json"))
    assert poses_to_json(again) == saved
    np.testing.assert_allclose(again[0].keypoints.xy[0, ROOT], [400, 300])
    assert again[0].intrinsics == {"fx": 700.0, "fy": 710.0, "cx": None, "cy": None}
    np.testing.assert_allclose(again[0].keypoints.box_xyxy[0], [1.5, 2.0, 30.0, 40.25])


def test_coco_results_with_image_sizes(tmp_path):
    res = write(tmp_path, [{"image_id": 7, "keypoints": sum(KP17, []), "score": 0.8, "bbox": [10, 20, 30, 40]}])
    meta = write(tmp_path, {"images": [{"id": 7, "file_name": "x.jpg", "width": 100, "height": 50},
                                       {"id": 8, "file_name": "y.jpg", "width": 100, "height": 50}]}, "meta.json")
    out = load_poses(res, meta)
    assert [o.name for o in out] == ["x.jpg", "y.jpg"]
    assert out[0].keypoints.num_people == 1 and out[1].keypoints.num_people == 0
    np.testing.assert_allclose(out[0].keypoints.box_xyxy[0], [10, 20, 40, 60])
    np.testing.assert_allclose(out[0].keypoints.person_score, [0.8], rtol=1e-6)
    with pytest.raises(MugError, match="--coco-images"):
        load_poses(res)


@pytest.mark.parametrize("bad, message", [
    ("{not json", "not valid JSON"),
    ({"people": []}, "expected"),
    ({"images": [{"name": "a.jpg", "width": -3, "height": 4}]}, "positive"),
    ({"images": [{"name": "a.jpg", "width": 3, "height": 4, "people": [{"keypoints": [[1, 2, 3]] * 5}]}]}, "17"),
    ({"images": [{"name": "a.jpg", "width": 3, "height": 4, "people": [{"keypoints": [["a", 2, 1]] * 17}]}]},
     "not numbers"),
    ({"images": [{"name": "a.jpg", "width": 3, "height": 4, "intrinsics": {"fx": 0}, "people": []}]}, "outside 1 to"),
    ({"layout": "coco18", "images": []}, "layout"),
    ("[" * 100_000, "nested too deeply"),
])
def test_bad_files_are_one_line_user_errors(tmp_path, bad, message):
    with pytest.raises(MugError, match=message) as exc:
        load_poses(write(tmp_path, bad))
    assert "\n" not in str(exc.value)


def test_missing_file(tmp_path):
    with pytest.raises(MugError, match="cannot read"):
        load_poses(tmp_path / "nope.json")
    with pytest.raises(MugError, match="cannot read"):
        load_poses(tmp_path)  # a folder


def test_non_utf8_bytes(tmp_path):
    p = tmp_path / "poses.json"
    p.write_bytes(b'{"images": [{"name": "caf\xe9.jpg"}]}')  # Latin-1, not UTF-8
    with pytest.raises(MugError, match=r"poses.json: poses file is not UTF-8 text \(byte 25\)"):
        load_poses(p, on_error=lambda e: None)
    p.write_bytes(b"\xef\xbb\xbf" + json.dumps({"images": [image()]}).encode())  # a UTF-8 BOM is fine
    assert [e.name for e in load_poses(p)] == ["a.jpg"]


def test_file_over_the_size_limit_is_refused_before_reading(tmp_path, monkeypatch):
    p = write(tmp_path, {"images": [image()]})
    assert poses.MAX_POSES_BYTES == 512 * 2**20 and poses.MAX_BAD_ENTRIES == 1000
    monkeypatch.setattr(poses, "MAX_POSES_BYTES", p.stat().st_size - 1)
    with pytest.raises(MugError, match=r"poses.json: poses file is larger than .* MiB; split it"):
        load_poses(p, on_error=lambda e: None)
    monkeypatch.setattr(poses, "MAX_POSES_BYTES", p.stat().st_size)
    assert [e.name for e in load_poses(p)] == ["a.jpg"]


def test_5000_digit_number_is_a_bad_entry_not_a_crash(tmp_path):
    text = json.dumps({"images": [image("big.jpg", width=1), image("ok.jpg")]}).replace('"width": 1,',
                                                                                        '"width": ' + "9" * 5000 + ",")
    out, errors = load_collecting(write(tmp_path, text))
    assert [e.name for e in out] == ["ok.jpg"]
    assert len(errors) == 1 and "images[0] (big.jpg).width: inf is not a finite number" in errors[0]
    assert len(errors[0]) < 300


BAD_PEOPLE = [  # (person, what the message says), each the second person of image "bad.jpg" (640 x 480)
    ({"keypoints": KP17, "bbox": [1, 2, 3, "x"]},
     'images[0] (bad.jpg).people[1].bbox: must be [x0, y0, x1, y1] in pixels, got "x" in it'),
    ({"keypoints": KP17, "bbox": [1, 2, 3]}, "people[1].bbox: must be [x0, y0, x1, y1] in pixels, got a list of 3"),
    ({"keypoints": KP17, "bbox": [5, 2, 3, 4]}, "people[1].bbox: must be [x0, y0, x1, y1] in pixels with the far"),
    ({"keypoints": KP17, "bbox": [0, 0, 1e39, 4]}, "people[1].bbox: [0.0, 0.0, 1e+39, 4.0] lies far outside"),
    ({"keypoints": KP17, "score": "high"}, 'people[1].score: must be a number, got "high"'),
    ({"keypoints": KP17, "score": 1e308}, "people[1].score: 1e+308 is outside 0..1"),
    ({"keypoints": KP17, "score": -0.1}, "people[1].score: -0.1 is outside 0..1"),
    ({"keypoints": KP17, "score": True}, "people[1].score: must be a number, got True"),
    ([], 'people[1]: must be an object {"keypoints": [[x, y, confidence], ...]}, got a list of 0'),
    ({"score": 0.5}, 'people[1]: must be an object {"keypoints"'),
    ({"keypoints": [[1e39, 1, 1]] * 17}, "people[1].keypoints[0]: (1e+39, 1) px lies far outside the 640x480 image"),
    ({"keypoints": [[6400, 1, 1]] * 16 + [[7041, 1, 1]]}, "people[1].keypoints[16]: (7041, 1) px lies far outside"),
    ({"keypoints": [[1, -4801, 0]] * 17}, "people[1].keypoints[0]: (1, -4801) px lies far outside"),
    ({"keypoints": [[1, 2, float("nan")]] * 17}, "people[1].keypoints: keypoints contain NaN or infinity"),
    ({"keypoints": [[1, 2, 1]] * 18}, "people[1].keypoints: 18 rows fit no layout by their count"),
    ({"keypoints": [[1, 2, True]] * 17}, "people[1].keypoints[0]: keypoints are not numbers (True)"),
    ({"keypoints": [[1, 2, 3, 4]] * 17}, "people[1].keypoints[0]: must be [x, y, confidence], got a list of 4"),
    ({"keypoints": [[1, 2, 1]] * 1000}, "people[1].keypoints: 1000 rows; no layout has more than 26 joints"),
    ({"keypoints": "[[1, 2, 1]]"}, "people[1].keypoints: must be a list of [x, y, confidence] rows"),
]


@pytest.mark.parametrize("person, message", BAD_PEOPLE)
def test_a_bad_person_refuses_its_image_only(tmp_path, person, message):
    p = write(tmp_path, {"images": [image("bad.jpg", people=[{"keypoints": KP17}, person]), image("ok.jpg")]})
    out, errors = load_collecting(p)
    assert [e.name for e in out] == ["ok.jpg"]
    assert len(errors) == 1 and errors[0].startswith(f"{p}: images[0] (bad.jpg)")
    assert message in errors[0], errors[0]
    np.testing.assert_allclose(out[0].keypoints.xy[0, :17], np.asarray(KP17)[:, :2])
    with pytest.raises(MugError, match="bad.jpg"):  # without on_error the first bad entry raises
        load_poses(p)


BAD_IMAGES = [
    ({"name": 5, "width": 4, "height": 4}, 'images[0]: needs a "name" string (the image file name), got 5'),
    ({"name": "", "width": 4, "height": 4}, 'images[0]: needs a "name" string'),
    ({"name": ["a.jpg"], "width": 4, "height": 4}, 'images[0]: needs a "name" string (the image file name), got a'),
    ({"name": "\ud800.jpg", "width": 4, "height": 4}, "is not valid Unicode"),
    ({"width": 4, "height": 4}, 'images[0]: needs a "name" string (the image file name), got None'),
    ("a.jpg", 'images[0]: must be an object {"name", "width", "height", "people"}, got "a.jpg"'),
    (image("x.jpg", width=1e308), "images[0] (x.jpg).width: 1e+308 px is not an image size"),
    (image("x.jpg", height=100_001), "images[0] (x.jpg).height: 100001 px is not an image size"),
    (image("x.jpg", width=0.4), "images[0] (x.jpg).width: 0.4 px is not an image size"),
    (image("x.jpg", width="640"), 'images[0] (x.jpg).width: must be a number, got "640"'),
    (image("x.jpg", height=None), "images[0] (x.jpg).height: missing"),
    (image("x.jpg", intrinsics={"fx": 500, "cx": -1e308}), "images[0] (x.jpg): intrinsics cx = -1e+308 px lies far"),
    (image("x.jpg", intrinsics={"fx": 500, "cy": 5281}), "intrinsics cy = 5281 px lies far outside the 640x480"),
    (image("x.jpg", intrinsics={"fx": 2e6}), "images[0] (x.jpg): intrinsics fx = 2e+06 px is outside 1 to 1e+06 px"),
    (image("x.jpg", intrinsics={"fx": 500, "fy": 0.5}), "intrinsics fy = 0.5 px is outside 1 to 1e+06 px"),
    (image("x.jpg", intrinsics={"fx": "500"}), 'intrinsics fx must be a number, got "500"'),
    (image("x.jpg", intrinsics=[500]), "images[0] (x.jpg): intrinsics must be an object with fx"),
    (image("x.jpg", people={"keypoints": KP17}), "images[0] (x.jpg).people: must be a list"),
    (image("x.jpg", people=[{"keypoints": KP17}] * (MAX_PEOPLE + 1)),
     f"images[0] (x.jpg): {MAX_PEOPLE + 1} people, more than the {MAX_PEOPLE} one image may hold"),
    (image("a\nb.jpg", width=-1), r'images[0] ("a\nb.jpg").width'),
]


@pytest.mark.parametrize("entry, message", BAD_IMAGES)
def test_a_bad_image_entry_is_refused_alone(tmp_path, entry, message):
    p = write(tmp_path, {"images": [entry, image("ok.jpg")]})
    out, errors = load_collecting(p)
    assert [e.name for e in out] == ["ok.jpg"]
    assert len(errors) == 1 and errors[0].startswith(f"{p}: ") and message in errors[0], errors


def test_good_edge_values_are_kept(tmp_path):
    """Just inside every bound: 10 image sizes out, scores 0 and 1, [x, y] rows (confidence 1), a flat list,
    fy null (= fx), confidences outside 0..1 clipped, MAX_PEOPLE people."""
    rows = [[-6400, -4800, 2]] + [[7040, 5280, -1]] + [[1, 2]] * 15
    p = write(tmp_path, {"images": [
        {"name": "edge.jpg", "width": 640, "height": 480, "intrinsics": {"fx": 1, "fy": None, "cx": -6400, "cy": 5280},
         "people": [{"keypoints": rows, "score": 0, "bbox": [-6400, -4800, 7040, 5280]},
                    {"keypoints": sum(KP17, []), "score": 1}]},
        image("many.jpg", people=[{"keypoints": KP17}] * MAX_PEOPLE),
        {"name": "w.jpg", "width": 100_000, "height": 1.4, "people": []}]})
    edge, many, wide = load_poses(p)
    kp = edge.keypoints
    np.testing.assert_allclose(kp.xy[0, :2], [[-6400, -4800], [7040, 5280]])
    np.testing.assert_allclose(kp.score[0, :3], [1, 0, 1])
    np.testing.assert_allclose(kp.person_score, [0, 1])
    np.testing.assert_allclose(kp.xy[1, :17], np.asarray(KP17)[:, :2])
    assert edge.intrinsics == {"fx": 1.0, "fy": 1.0, "cx": -6400.0, "cy": 5280.0}
    assert many.keypoints.num_people == MAX_PEOPLE and (wide.width, wide.height) == (100_000, 1)


def test_coco_bad_detections_are_refused_one_by_one(tmp_path):
    flat = sum(KP17, [])
    dets = [{"image_id": 7, "keypoints": flat, "score": 0.8},
            {"image_id": [1], "keypoints": flat},                     # unhashable
            {"image_id": 7, "keypoints": flat, "score": "high"},
            {"image_id": 7, "keypoints": flat, "bbox": [1, 2, -3, 4]},  # negative width
            {"image_id": 7, "keypoints": flat[:-1]},
            {"image_id": 99, "keypoints": flat},                        # no such image
            {"image_id": 7},
            5,
            {"image_id": True, "keypoints": flat},
            {"image_id": 7, "keypoints": [1e39] * 51},
            {"image_id": 8, "keypoints": flat, "score": 0.25},
            {"image_id": 9, "keypoints": flat}]                         # its image record is refused: not reported
    meta = {"images": [{"id": 7, "file_name": "x.jpg", "width": 640, "height": 480},
                       {"id": 8, "file_name": "y.jpg", "width": 640, "height": 480},
                       {"id": 9, "file_name": "z.jpg", "width": "wide", "height": 480},
                       {"id": 8, "file_name": "again.jpg", "width": 640, "height": 480},
                       {"id": [3], "file_name": "w.jpg", "width": 1, "height": 1},
                       {"id": 10, "file_name": 3, "width": 1, "height": 1},
                       {"id": 11, "width": 1, "height": 1},
                       "zz",
                       {"id": 12, "file_name": "empty.jpg", "width": 2, "height": 2}]}
    res, m = write(tmp_path, dets), write(tmp_path, meta, "meta.json")
    out, errors = load_collecting(res, m)
    assert [(e.name, e.keypoints.num_people) for e in out] == [("x.jpg", 1), ("y.jpg", 1), ("empty.jpg", 0)]
    np.testing.assert_allclose([e.keypoints.person_score[0] for e in out[:2]], [0.8, 0.25])
    expected = [
        f"{m}: images[2] (id 9, z.jpg).width: must be a number, got \"wide\"",
        f"{m}: images[3]: id 8 appears twice",
        f"{m}: images[4]: id must be an integer or a string, got a list of 1",
        f"{m}: images[5] (id 10): needs a \"name\" string",
        f"{m}: images[6] (id 11): needs a \"name\" string",
        f"{m}: images[7]: must be an object",
        f"{res}: [1]: image_id must be an integer or a string, got a list of 1",
        f"{res}: [2] (image_id 7).score: must be a number, got \"high\"",
        f"{res}: [3] (image_id 7).bbox: must be [x, y, width, height] in pixels with the far corner",
        f"{res}: [4] (image_id 7).keypoints: a flat list of 50 numbers",
        f"{res}: [5]: image_id 99 is not in {m}",
        f"{res}: [6]: a COCO result needs \"image_id\" and \"keypoints\"",
        f"{res}: [7]: a COCO result needs \"image_id\" and \"keypoints\", got 5",
        f"{res}: [8]: image_id must be an integer or a string, got True",
        f"{res}: [9] (image_id 7).keypoints[0]: (1e+39, 1e+39) px lies far outside the 640x480 image",
    ]
    assert len(errors) == len(expected)
    for got, want in zip(errors, expected):
        assert got.startswith(want), (got, want)


def test_coco_image_with_too_many_people_is_one_line(tmp_path):
    dets = [{"image_id": 1, "keypoints": sum(KP17, [])}] * (MAX_PEOPLE + 1) + [{"image_id": 2, "keypoints": sum(KP17,
                                                                                                               [])}]
    meta = {"images": [{"id": 1, "file_name": "crowd.jpg", "width": 640, "height": 480},
                       {"id": 2, "file_name": "one.jpg", "width": 640, "height": 480}]}
    m = write(tmp_path, meta, "meta.json")
    out, errors = load_collecting(write(tmp_path, dets), m)
    assert [e.name for e in out] == ["one.jpg"]
    assert errors == [f"{m}: images[0] (id 1, crowd.jpg): {MAX_PEOPLE + 1} people, more than the {MAX_PEOPLE} one "
                      f"image may hold; keep the best-scored {MAX_PEOPLE} or split the image"]


@pytest.mark.parametrize("doc", [
    lambda: [1] * 20_000,  # COCO-like list of garbage
    lambda: {"images": [1] * 20_000},
    lambda: {"images": [{"name": f"{i}.jpg", "width": -1, "height": 1} for i in range(20_000)]},
])
def test_a_file_with_more_than_1000_bad_entries_stops(tmp_path, doc):
    meta = write(tmp_path, {"images": [{"id": 1, "file_name": "a.jpg", "width": 1, "height": 1}]}, "meta.json")
    p = write(tmp_path, doc())
    seen = []
    with pytest.raises(MugError) as exc:
        load_poses(p, meta, seen.append)
    assert str(exc.value) == f"{p}: more than 1000 bad entries; is this a poses file?"
    assert len(seen) == 1000


def test_10000_entries_5_percent_bad(tmp_path):
    """Every good entry comes out with its values, every bad one reaches on_error, in order."""
    images, bad = [], []
    for i in range(10_000):
        if i % 20 == 7:
            images.append(image(f"{i}.jpg", width=-i))
            bad.append(i)
        else:
            images.append(image(f"{i}.jpg", people=[{"keypoints": [[i % 600, 1, 0.5]] * 17, "score": 0.5}]))
    out, errors = load_collecting(write(tmp_path, {"images": images}))
    assert len(out) == 9_500 and len(errors) == 500
    assert [e.name for e in out] == [f"{i}.jpg" for i in range(10_000) if i % 20 != 7]
    assert all(f"images[{i}] ({i}.jpg).width: -{i} px" in err for i, err in zip(bad, errors))
    np.testing.assert_allclose([e.keypoints.xy[0, 0, 0] for e in out], [i % 600 for i in range(10_000) if i % 20 != 7])


# ---- layouts -------------------------------------------------------------------------------------------------------

def fixture_people(layout: str) -> list:
    return json.loads((LAYOUT_DATA / f"{layout}.json").read_text(encoding="utf-8"))


def expected_19(layout: str) -> tuple[np.ndarray, np.ndarray]:
    arr = np.asarray(fixture_people(layout), np.float64)
    return layout_to_19(arr[..., :2], arr[..., 2], layout)


def layout_file(tmp_path, layout, file_layout="same", name="poses.json"):
    doc = {"images": [{"name": "000817.jpg", "width": 800, "height": 1000,
                       "people": [{"keypoints": rows} for rows in fixture_people(layout)]}]}
    if file_layout is not None:
        doc["layout"] = layout if file_layout == "same" else file_layout
    return write(tmp_path, doc, name)


LAYOUT_CASES = [(layout, how) for layout in sorted(LAYOUTS) for how in ("argument", "file", "count")
                if (layout, how) not in (("h36m17", "count"), ("mpi17", "count"))]  # 17 rows are coco17 by count


@pytest.mark.parametrize("layout, how", LAYOUT_CASES)
def test_layouts_end_to_end(tmp_path, layout, how):
    """Each layout fixture (the two people of OCHuman 000817.jpg) read through load_poses: the argument, the
    file's "layout" key or the row count picks the layout; person 0's pelvis (265, 495.5) and neck (261, 321.5) are
    the mid-hips and mid-shoulders in every layout, the face is absent where the layout has none."""
    p = layout_file(tmp_path, layout, "same" if how == "file" else None)
    (entry,) = load_poses(p, layout=layout if how == "argument" else None)
    xy, score = expected_19(layout)
    kp = entry.keypoints
    np.testing.assert_allclose(kp.xy, xy, atol=1e-4)
    np.testing.assert_allclose(kp.score, score, atol=1e-6)
    np.testing.assert_allclose(kp.xy[0, ROOT], [265, 495.5], atol=1e-3)
    np.testing.assert_allclose(kp.xy[0, NECK], [261, 321.5], atol=1e-3)
    np.testing.assert_allclose(kp.xy[0, JOINT_INDEX["left_shoulder"]], [317, 320], atol=1e-3)
    nose = JOINT_INDEX["nose"]
    if layout in ("h36m17", "mpii16", "mpi17"):
        assert kp.score[0, nose] == 0
    else:
        np.testing.assert_allclose(kp.xy[0, nose], [274.65, 246.4], atol=1e-3)


def test_h36m17_must_be_named(tmp_path):
    """17 rows default to coco17; naming h36m17 (argument over the file's key) reads them right."""
    p = layout_file(tmp_path, "h36m17", file_layout="coco17")
    (as_coco,) = load_poses(p)
    (as_h36m,) = load_poses(p, layout="h36m17")
    xy, _ = expected_19("h36m17")
    np.testing.assert_allclose(as_h36m.keypoints.xy, xy, atol=1e-4)
    assert not np.allclose(as_coco.keypoints.xy, xy, atol=1)


def test_rows_that_do_not_fit_the_layout_are_bad_entries(tmp_path):
    doc = {"layout": "body25", "images": [
        {"name": "ok.jpg", "width": 800, "height": 1000, "people": [{"keypoints": fixture_people("body25")[0]}]},
        {"name": "coco.jpg", "width": 800, "height": 1000, "people": [{"keypoints": fixture_people("coco17")[0]}]}]}
    p = write(tmp_path, doc)
    out, errors = load_collecting(p)
    assert [e.name for e in out] == ["ok.jpg"]
    assert errors == [f"{p}: images[1] (coco.jpg).people[0].keypoints: 17 rows, but layout body25 has 25 joints; "
                      "give one row per joint or the right layout"]
    out, errors = load_collecting(p, layout="coco17")  # the argument wins over the file
    assert [e.name for e in out] == ["coco.jpg"] and "25 rows, but layout coco17 has 17 joints" in errors[0]
    with pytest.raises(MugError, match="layout 'coco' is unknown|layout \"coco\" is unknown"):
        load_poses(p, layout="coco")


def test_coco_results_in_other_layouts(tmp_path):
    """COCO-style results with 25 (BODY_25) keypoints a detection: read by their count or the named layout."""
    dets = [{"image_id": 1, "keypoints": sum(rows, []), "score": 0.9} for rows in fixture_people("body25")]
    res = write(tmp_path, dets)
    meta = write(tmp_path, {"images": [{"id": 1, "file_name": "000817.jpg", "width": 800, "height": 1000}]}, "m.json")
    xy, score = expected_19("body25")
    for layout in (None, "body25"):
        (entry,) = load_poses(res, meta, layout=layout)
        np.testing.assert_allclose(entry.keypoints.xy, xy, atol=1e-4)
    out, errors = load_collecting(res, meta, layout="halpe26")
    assert out[0].keypoints.num_people == 0 and len(errors) == 2 and "25 rows, but layout halpe26" in errors[0]


def test_keypoints_from_rows_17_19_and_layouts():
    xy, score = keypoints_from_rows(KP17, "p")
    assert xy.shape == (19, 2) and xy.dtype == np.float32 and score.shape == (19,)
    np.testing.assert_allclose(xy[ROOT], [(111 + 112) / 2, (222 + 224) / 2])
    rows19 = [[float(j), 2.0 * j, 1.0] for j in range(19)]
    xy19, _ = keypoints_from_rows(np.asarray(rows19), "p")  # arrays too; 19 rows are ours, passed through
    np.testing.assert_allclose(xy19[:, 0], np.arange(19))
    xy16, s16 = keypoints_from_rows(fixture_people("mpii16")[0], "p", "mpii16", size=(800, 1000))
    np.testing.assert_allclose(xy16, expected_19("mpii16")[0][0], atol=1e-4)
    with pytest.raises(MugError, match="p: 16 rows, but layout coco17 has 17 joints"):
        keypoints_from_rows(fixture_people("mpii16")[0], "p", "coco17")
    with pytest.raises(MugError, match=r"p\[0\]: \(1e\+39, 0\) px lies far outside the image"):
        keypoints_from_rows([[1e39, 0, 1]] * 17, "p")  # no size: only what float32 holds


def test_a_coco_dataset_file_reads_as_poses(tmp_path):
    """A COCO ground-truth file (images + annotations): visibility 1 or 2 is a present joint, 0 an absent one."""
    kps = [v for i in range(17) for v in (100 + i, 20 + 2 * i, 0 if i == 3 else (1 if i == 4 else 2))]
    data = {"images": [{"id": 1, "file_name": "a.jpg", "width": 640, "height": 480},
                       {"id": 2, "file_name": "b.jpg", "width": 320, "height": 240}],
            "annotations": [{"image_id": 1, "keypoints": kps, "bbox": [90, 10, 40, 50], "num_keypoints": 16},
                            {"image_id": 1, "keypoints": kps, "bbox": [90, 10, 40, 50], "num_keypoints": 16}],
            "categories": [{"id": 1, "name": "person"}]}
    out = load_poses(write(tmp_path, data))
    assert [(o.name, o.width, o.keypoints.num_people) for o in out] == [("a.jpg", 640, 2), ("b.jpg", 320, 0)]
    score = out[0].keypoints.score[0]
    assert score[3] == 0 and score[4] == 1 and score[0] == 1
    np.testing.assert_allclose(out[0].keypoints.xy[0, 5], [105, 30])
    np.testing.assert_allclose(out[0].keypoints.box_xyxy[0], [90, 10, 130, 60])


def _same(a, b) -> None:
    assert (a.name, a.width, a.height, a.layout, a.intrinsics) == (b.name, b.width, b.height, b.layout, b.intrinsics)
    np.testing.assert_array_equal(a.keypoints.xy, b.keypoints.xy)
    np.testing.assert_array_equal(a.keypoints.score, b.keypoints.score)


def test_open_poses_checks_the_file_and_reads_each_image_again_when_wanted(tmp_path, monkeypatch):
    from mugcli.jsonfile import JsonStream

    def person(i):
        return {"keypoints": [[100 + i + j, 200 + j, 0.9] for j in range(17)]}

    images = [image(f"im{i:02d}.jpg", people=[person(i)] * (i % 3)) for i in range(40)]
    images[7]["width"] = -1  # refused, when checked and again when read
    p = write(tmp_path, {"images": images, "layout": "coco17"})  # a layout after the images: read twice
    monkeypatch.setattr(JsonStream, "CHUNK", 256)
    monkeypatch.setattr(JsonStream, "MARGIN", 64)
    whole, errors = load_collecting(p)
    bad = []
    pf = poses.open_poses(p, on_error=bad.append)
    assert len(errors) == len(bad) == 1 and "images[7]" in str(bad[0])
    assert pf._entries is None and len(pf) == 39  # names and counts in hand, no arrays
    assert pf.names == [e.name for e in whole] and pf.people == [e.keypoints.num_people for e in whole]
    for a, b in zip(pf, whole, strict=True):
        _same(a, b)
    get = pf.reader(keep=4)
    for k in (10, 12, 11, 30, 2, 38, 38):  # ahead, behind within the kept, before them (the file read again)
        _same(get(k), whole[k])
    assert get(38) is get(38)


def test_a_poses_file_changed_after_its_check_is_refused_not_misread(tmp_path):
    p = write(tmp_path, {"images": [image(f"im{i}.jpg") for i in range(5)]})
    pf = poses.open_poses(p)
    write(tmp_path, {"images": [image(f"other{i}.jpg") for i in range(5)]})
    err = pf.reader()(0)
    assert isinstance(err, MugError) and "changed while it was read" in str(err)
    with pytest.raises(MugError, match="changed"):
        list(pf)
    p.unlink()  # gone: the same one line that stops a run (errors.InputChanged)
    from mugcli.errors import InputChanged

    assert isinstance(pf.reader()(0), InputChanged)


def test_coco_inputs_are_read_again_detection_by_detection(tmp_path):
    meta = write(tmp_path, {"images": [{"id": i, "file_name": f"{i}.jpg", "width": 640, "height": 480}
                                       for i in range(4)]}, "meta.json")

    def det(i, dx, **kw):
        return {"image_id": i, "keypoints": [v for r in KP17 for v in (r[0] + dx, r[1], 2)], "score": 0.9, **kw}

    dets = [det(2, 0), det(1, 5), det(2, 9), {"image_id": 1, "keypoints": [1, 2]}, det(2, 3, bbox=[1, 2, 30, 40])]
    lazy_file = write(tmp_path, dets, "det.json")
    packed_file = write(tmp_path, json.dumps(dets[:-1] + [det(2, 3, bbox=[1, 2, 30, 40], note="é")],
                                             ensure_ascii=False), "det_utf8.json")
    bad = []
    lazy = poses.open_poses(lazy_file, meta, bad.append)
    packed = poses.open_poses(packed_file, meta, lambda e: None)
    assert len(bad) == 1 and lazy._entries is None and packed._entries is not None  # not ASCII: held packed
    assert lazy.names == packed.names == ["0.jpg", "1.jpg", "2.jpg", "3.jpg"] and lazy.people == [0, 1, 3, 0]
    for a, b in zip(lazy, packed, strict=True):
        _same(a, b)
    two = lazy.reader()(2)  # the file's order within the image
    np.testing.assert_allclose(two.keypoints.xy[:, JOINT_INDEX["nose"], 0], [100, 109, 103])
    np.testing.assert_allclose(two.keypoints.box_xyxy[2], [1, 2, 31, 42])
    dataset = write(tmp_path, {"images": json.loads(meta.read_text())["images"], "annotations": dets[:3]}, "gt.json")
    gt = poses.open_poses(dataset, on_error=lambda e: None)
    assert gt._entries is None and gt.people == [0, 1, 2, 0]
    write(tmp_path, dets[::-1], "det.json")
    assert "changed while it was read" in str(lazy.reader()(1))


def test_a_poses_file_of_too_many_images_is_one_line(tmp_path, monkeypatch):
    from mugcli import posefile

    for module in (pose_values, posefile):  # our schema's check, COCO's
        monkeypatch.setattr(module, "MAX_POSES_IMAGES", 3)
    assert len(poses.open_poses(write(tmp_path, {"images": [image(f"{i}.jpg") for i in range(3)]}))) == 3
    p = write(tmp_path, {"images": [image(f"{i}.jpg") for i in range(4)]})
    with pytest.raises(MugError, match=r"more than 3 images; split it"):
        poses.open_poses(p, on_error=lambda e: None)
    meta = write(tmp_path, {"images": [{"id": i, "file_name": f"{i}.jpg", "width": 64, "height": 48}
                                       for i in range(4)]}, "meta.json")
    with pytest.raises(MugError, match=r"meta.json: more than 3 images"):
        poses.open_poses(write(tmp_path, [], "det.json"), meta)
