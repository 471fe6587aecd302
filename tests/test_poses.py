import json

import numpy as np
import pytest

from mugcli.errors import MugError
from mugcli.joints import JOINT_INDEX, ROOT
from mugcli.poses import load_poses, poses_to_json

KP17 = [[100 + i, 200 + 2 * i, 0.9] for i in range(17)]


def write(tmp_path, obj, name="poses.json"):
    p = tmp_path / name
    p.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return p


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


def test_round_trip_through_json(tmp_path):
    p = write(tmp_path, {"images": [{"name": "a.jpg", "width": 640, "height": 480, "people": [{"keypoints": KP17}]},
                                    {"name": "empty.jpg", "width": 10, "height": 10, "people": []}]})
    first = load_poses(p)
    again = load_poses(write(tmp_path, poses_to_json(first), "again.json"))
    np.testing.assert_allclose(again[0].keypoints.xy, first[0].keypoints.xy, atol=0.01)
    assert again[1].keypoints.num_people == 0
    assert np.isnan(again[0].keypoints.box_xyxy).all()


def test_coco_results_with_image_sizes(tmp_path):
    res = write(tmp_path, [{"image_id": 7, "keypoints": sum(KP17, []), "score": 0.8, "bbox": [10, 20, 30, 40]}])
    meta = write(tmp_path, {"images": [{"id": 7, "file_name": "x.jpg", "width": 100, "height": 50},
                                       {"id": 8, "file_name": "y.jpg", "width": 100, "height": 50}]}, "meta.json")
    out = load_poses(res, meta)
    assert [o.name for o in out] == ["x.jpg", "y.jpg"]
    assert out[0].keypoints.num_people == 1 and out[1].keypoints.num_people == 0
    np.testing.assert_allclose(out[0].keypoints.box_xyxy[0], [10, 20, 40, 60])
    with pytest.raises(MugError, match="--coco-images"):
        load_poses(res)


@pytest.mark.parametrize("bad, message", [
    ("{not json", "not valid JSON"),
    ({"people": []}, "expected"),
    ({"images": [{"name": "a.jpg", "width": -3, "height": 4}]}, "positive"),
    ({"images": [{"name": "a.jpg", "width": 3, "height": 4, "people": [{"keypoints": [[1, 2, 3]] * 5}]}]}, "17"),
    ({"images": [{"name": "a.jpg", "width": 3, "height": 4, "people": [{"keypoints": [["a", 2, 1]] * 17}]}]},
     "not numbers"),
    ({"images": [{"name": "a.jpg", "width": 3, "height": 4, "intrinsics": {"fx": 0}, "people": []}]}, "positive"),
])
def test_bad_files_are_one_line_user_errors(tmp_path, bad, message):
    with pytest.raises(MugError, match=message) as exc:
        load_poses(write(tmp_path, bad))
    assert "\n" not in str(exc.value)


def test_missing_file(tmp_path):
    with pytest.raises(MugError, match="cannot read"):
        load_poses(tmp_path / "nope.json")
