"""Keypoint layouts other than COCO-17 map onto our 19 joints (mugcli.joints.layout_to_19).

Fixtures (tests/data/layouts/<layout>.json, see its README.md): the two people of OCHuman image 000817.jpg,
COCO-17 ground truth rounded to 0.01 px, confidence = visibility / 2, written in each layout's order. Joints
COCO lacks are synthesised from the real ones (smallest confidence of those used; absent if any is absent),
with mid-hips M_h and mid-shoulders M_s:
    pelvis, mid_hip, halpe_hip = M_h;  thorax, body25_neck, halpe_neck, neck = M_s;  spine = (M_h + M_s) / 2;
    h36m_neck_nose, upper_neck = (M_s + nose) / 2;  head_top, halpe_head = nose + 0.5 (nose - M_s);
    shin s = ankle - knee: heel = ankle + 0.1 s, small toe = ankle + 0.2 s, big toe = ankle + 0.25 s.
"""
import json
from pathlib import Path

import numpy as np
import pytest

from mugcli.joints import (
    COCO17_NAMES,
    DEFAULT_LAYOUT,
    JOINT_INDEX,
    JOINT_NAMES,
    LAYOUTS,
    NECK,
    ROOT,
    coco17_to_19,
    layout_for_count,
    layout_to_19,
)

DATA = Path(__file__).resolve().parent / "data" / "layouts"
SHARED_OCHUMAN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "images" / "ochuman"
TOL = dict(rtol=1e-6, atol=1e-4)  # float32, pixels
FACE = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
OWN_PELVIS = {"h36m17": "pelvis", "mpii16": "pelvis", "body25": "mid_hip", "halpe26": "halpe_hip"}
OWN_NECK = {"h36m17": "thorax", "mpii16": "thorax", "body25": "body25_neck", "halpe26": "halpe_neck"}


def load(layout: str) -> tuple[np.ndarray, np.ndarray]:
    """Fixture -> xy (N, K, 2) float64 pixels, score (N, K)."""
    arr = np.asarray(json.loads((DATA / f"{layout}.json").read_text(encoding="utf-8")), np.float64)
    assert arr.shape[1:] == (len(LAYOUTS[layout]), 3)
    return arr[..., :2], arr[..., 2]


@pytest.fixture(scope="module")
def coco19() -> tuple[np.ndarray, np.ndarray]:
    """The COCO-17 original as our 19 joints: (2, 19, 2), (2, 19)."""
    xy, score = load("coco17")
    return coco17_to_19(xy, score)


def test_layout_names():
    assert DEFAULT_LAYOUT == "coco17" and LAYOUTS["coco17"] == COCO17_NAMES and LAYOUTS["mug19"] == JOINT_NAMES
    counts = {"coco17": 17, "mug19": 19, "h36m17": 17, "mpii16": 16, "mpi17": 17, "body25": 25, "halpe26": 26}
    assert {name: len(names) for name, names in LAYOUTS.items()} == counts
    for names in LAYOUTS.values():
        assert len(set(names)) == len(names)
    assert LAYOUTS["halpe26"][:17] == COCO17_NAMES
    assert LAYOUTS["h36m17"][9] == "h36m_neck_nose" and LAYOUTS["mpii16"][7] == "thorax"
    assert LAYOUTS["body25"][1] == "body25_neck" and LAYOUTS["body25"][8] == "mid_hip"


def test_coco17_is_coco17_to_19(coco19):
    xy19, s19 = layout_to_19(*load("coco17"), "coco17")
    assert xy19.dtype == np.float32 and s19.dtype == np.float32
    assert xy19.shape == (2, 19, 2) and s19.shape == (2, 19)
    np.testing.assert_array_equal(xy19, coco19[0])
    np.testing.assert_array_equal(s19, coco19[1])


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_layout_matches_coco_for_the_joints_it_has(layout, coco19):
    xy19, s19 = layout_to_19(*load(layout), layout)
    assert xy19.shape == (2, 19, 2) and s19.shape == (2, 19) and xy19.dtype == s19.dtype == np.float32
    have = [JOINT_INDEX[n] for n in COCO17_NAMES if n in LAYOUTS[layout]] + [ROOT, NECK]
    np.testing.assert_allclose(xy19[:, have], coco19[0][:, have], **TOL)
    np.testing.assert_allclose(s19[:, have], coco19[1][:, have], **TOL)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_pelvis_and_neck_are_mid_hips_and_mid_shoulders(layout):
    xy19, s19 = layout_to_19(*load(layout), layout)
    np.testing.assert_allclose(xy19[0, ROOT], [265.0, 495.5], **TOL)  # hips (300, 495), (230, 496)
    np.testing.assert_allclose(xy19[0, NECK], [261.0, 321.5], **TOL)  # shoulders (317, 320), (205, 323)
    np.testing.assert_allclose(xy19[1, ROOT], [247.0, 492.0], **TOL)  # hips (270, 491), (224, 493)
    np.testing.assert_allclose(xy19[1, NECK], [236.0, 333.5], **TOL)  # shoulders (285, 328), (187, 339)
    np.testing.assert_array_equal(s19[:, [ROOT, NECK]], 1.0)


@pytest.mark.parametrize("layout", ["h36m17", "mpii16"])
def test_face_is_absent_without_face_joints(layout):
    xy19, s19 = layout_to_19(*load(layout), layout)
    face = [JOINT_INDEX[n] for n in FACE]
    np.testing.assert_array_equal(s19[:, face], 0.0)
    np.testing.assert_array_equal(xy19[:, face], 0.0)
    assert s19[0, JOINT_INDEX["left_wrist"]] == 1.0


def test_h36m_neck_nose_is_not_the_nose():
    xy, score = load("h36m17")
    assert score[0, LAYOUTS["h36m17"].index("h36m_neck_nose")] == 1.0
    _, s19 = layout_to_19(xy, score, "h36m17")
    assert s19[0, JOINT_INDEX["nose"]] == 0.0


@pytest.mark.parametrize("layout", ["body25", "halpe26"])
def test_face_is_copied_where_present(layout, coco19):
    xy19, s19 = layout_to_19(*load(layout), layout)
    face = [JOINT_INDEX[n] for n in FACE]
    np.testing.assert_allclose(xy19[:, face], coco19[0][:, face], **TOL)
    np.testing.assert_array_equal(s19[0, face], [1, 1, 1, 0, 1])  # person 0 lacks the left ear
    np.testing.assert_allclose(xy19[0, JOINT_INDEX["nose"]], [274.65, 246.4], **TOL)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_pelvis_score_is_the_smaller_hip_score(layout):
    xy, score = load(layout)
    score[0, LAYOUTS[layout].index("left_hip")] = 0.5
    _, s19 = layout_to_19(xy, score, layout)
    expected = 1.0 if layout == "mug19" else 0.5  # mug19 keeps its own pelvis
    assert s19[0, ROOT] == pytest.approx(expected) and s19[1, ROOT] == 1.0


@pytest.mark.parametrize("layout", sorted(OWN_PELVIS))
@pytest.mark.parametrize("ours, hip, own", [(ROOT, "left_hip", OWN_PELVIS), (NECK, "right_shoulder", OWN_NECK)])
def test_missing_hip_or_shoulder_falls_back_to_the_layouts_own_joint(layout, ours, hip, own):
    xy, score = load(layout)
    names = LAYOUTS[layout]
    xy[0, names.index(hip)], score[0, names.index(hip)] = 0.0, 0.0  # absent, as a detector writes it
    k = names.index(own[layout])
    xy[0, k] += (3.0, -4.0)  # tell the layout's own joint apart from the midpoint it was made as
    score[0, k] = 0.7
    xy19, s19 = layout_to_19(xy, score, layout)
    np.testing.assert_allclose(xy19[0, ours], xy[0, k], **TOL)
    assert s19[0, ours] == pytest.approx(0.7)
    assert s19[0, JOINT_INDEX[hip]] == 0.0
    # The other person, both present, keeps the midpoint.
    expected = {ROOT: [247.0, 492.0], NECK: [236.0, 333.5]}[ours]
    np.testing.assert_allclose(xy19[1, ours], expected, **TOL)


@pytest.mark.parametrize("layout", sorted(OWN_PELVIS))
def test_own_pelvis_and_thorax_are_ignored_while_hips_and_shoulders_are_present(layout):
    xy, score = load(layout)
    for own in (OWN_PELVIS[layout], OWN_NECK[layout]):
        xy[:, LAYOUTS[layout].index(own)] += 50.0
    xy19, s19 = layout_to_19(xy, score, layout)
    np.testing.assert_allclose(xy19[0, [ROOT, NECK]], [[265.0, 495.5], [261.0, 321.5]], **TOL)


def test_coco17_without_a_hip_has_no_pelvis():
    xy, score = load("coco17")
    lh = JOINT_INDEX["left_hip"]
    xy[0, lh], score[0, lh] = 0.0, 0.0
    xy19, s19 = layout_to_19(xy, score, "coco17")
    assert s19[0, ROOT] == 0.0
    np.testing.assert_allclose(xy19[0, ROOT], [115.0, 248.0], **TOL)  # as coco17_to_19: half the right hip


def test_mug19_is_passed_through():
    xy, score = load("mug19")
    xy[0, ROOT] += (7.0, 7.0)
    xy19, s19 = layout_to_19(xy, score, "mug19")
    np.testing.assert_allclose(xy19, xy, **TOL)
    np.testing.assert_allclose(s19, score, **TOL)


def test_no_people():
    xy19, s19 = layout_to_19(np.zeros((0, 25, 2)), np.zeros((0, 25)), "body25")
    assert xy19.shape == (0, 19, 2) and s19.shape == (0, 19)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_wrong_joint_count_raises(layout):
    k = len(LAYOUTS[layout])
    with pytest.raises(ValueError, match=f"{layout!r} has {k} joints"):
        layout_to_19(np.zeros((1, k + 1, 2)), np.zeros((1, k + 1)), layout)
    with pytest.raises(ValueError, match="want xy"):
        layout_to_19(np.zeros((1, k, 2)), np.zeros((1, k - 1)), layout)
    with pytest.raises(ValueError, match="want xy"):
        layout_to_19(np.zeros((k, 2)), np.zeros(k), layout)


def test_unknown_layout_raises_with_the_known_ones():
    with pytest.raises(ValueError, match="unknown keypoint layout 'openpose18'") as info:
        layout_to_19(np.zeros((1, 18, 2)), np.zeros((1, 18)), "openpose18")
    assert "coco17, mug19, h36m17, mpii16, mpi17, body25, halpe26" in str(info.value)


def test_layout_for_count():
    assert layout_for_count(17) == "coco17"  # never h36m17: that one must be named
    assert layout_for_count(19) == "mug19"
    assert layout_for_count(16) == "mpii16"
    assert layout_for_count(25) == "body25"
    assert layout_for_count(26) == "halpe26"
    assert layout_for_count(14) is None and layout_for_count(18) is None and layout_for_count(0) is None
    for k in (16, 17, 19, 25, 26):
        assert len(LAYOUTS[layout_for_count(k)]) == k


@pytest.mark.skipif(not SHARED_OCHUMAN.is_dir(), reason="../shared/data absent")
def test_coco17_fixture_is_the_ochuman_ground_truth():
    data = json.loads((SHARED_OCHUMAN / "test_ochuman.json").read_text(encoding="utf-8"))
    (image,) = [im for im in data["images"] if im["file_name"] == "000817.jpg"]
    anns = sorted((a for a in data["annotations"] if a["image_id"] == image["id"]), key=lambda a: a["id"])
    truth = np.asarray([a["keypoints"] for a in anns], np.float64).reshape(-1, 17, 3)
    xy, score = load("coco17")
    vis = truth[..., 2] > 0
    np.testing.assert_allclose(xy[vis], truth[..., :2][vis], atol=0.005)
    np.testing.assert_array_equal(score, truth[..., 2] / 2)
