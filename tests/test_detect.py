from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from mugcli.detect import (
    KIND_METADATA_KEY,
    SSDLITE_PATH,
    Detector,
    decode_ssd_boxes,
    inside_fraction,
    nms,
    ssd_anchors,
    ssd_feature_map_sizes,
    tile_windows,
)
from mugcli.errors import MugError

DATA = Path(__file__).parent / "data"


def constant_model(path: Path, input_shape: list, outputs: dict[str, np.ndarray], batch_from_input: bool = True,
                   kind: str | None = None):
    """An ONNX model whose outputs are constants, repeated over the input's batch: out = c + 0 * mean(input); kind:
    the detector kind its metadata records."""
    nodes = [helper.make_node("ReduceMean", ["image"], ["m"], axes=list(range(1, len(input_shape))), keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["z"])]
    inits = [numpy_helper.from_array(np.zeros(1, np.float32), "zero")]
    outs = []
    for i, (name, value) in enumerate(outputs.items()):
        shape = [-1] + [1] * (value.ndim - 1)
        inits += [numpy_helper.from_array(value.astype(np.float32), f"c{i}"),
                  numpy_helper.from_array(np.array(shape, np.int64), f"s{i}")]
        nodes += [helper.make_node("Reshape", ["z", f"s{i}"], [f"z{i}"]),
                  helper.make_node("Add", [f"z{i}", f"c{i}"], [name])]
        outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["N"] + list(value.shape[1:])))
    graph = helper.make_graph(nodes, "const", [helper.make_tensor_value_info("image", TensorProto.FLOAT, input_shape)],
                              outs, initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    if kind is not None:
        helper.set_model_props(model, {KIND_METADATA_KEY: kind})
    onnx.save(model, str(path))
    return path


def test_feature_maps_and_anchor_count_at_300():
    sizes = ssd_feature_map_sizes(300, 300)
    assert sizes == [(19, 19), (10, 10), (5, 5), (3, 3), (2, 2), (1, 1)]
    assert len(ssd_anchors(sizes)) == 19 * 19 * 3 + (100 + 25 + 9 + 4 + 1) * 6 == 1917


def test_anchor_hand_values():
    a = ssd_anchors(ssd_feature_map_sizes(300, 300))
    # layer 0, cell (0, 0): (scale 0.1, ratio 1), (0.2, 2), (0.2, 1/2); centres at half a cell of 19
    np.testing.assert_allclose(a[0], [0.5 / 19, 0.5 / 19, 0.1, 0.1], atol=1e-6)
    np.testing.assert_allclose(a[1], [0.5 / 19, 0.5 / 19, 0.2 / np.sqrt(2), 0.2 * np.sqrt(2)], atol=1e-6)
    np.testing.assert_allclose(a[2], [0.5 / 19, 0.5 / 19, 0.2 * np.sqrt(2), 0.2 / np.sqrt(2)], atol=1e-6)
    # layer 1 (10 x 10, scale 0.35) first cell's sixth anchor: interpolated scale sqrt(0.35 * 0.5), ratio 1
    s = np.sqrt(0.35 * 0.5)
    np.testing.assert_allclose(a[1083 + 5], [0.05, 0.05, s, s], atol=1e-6)
    # the 1 x 1 layer: scale 0.95 at the centre
    np.testing.assert_allclose(a[1917 - 6], [0.5, 0.5, 0.95, 0.95], atol=1e-6)


def test_decode_hand_values():
    anchors = np.array([[0.5, 0.4, 0.2, 0.1]], np.float32)  # yc, xc, h, w
    np.testing.assert_allclose(decode_ssd_boxes(np.zeros((1, 4), np.float32), anchors), [[0.35, 0.4, 0.45, 0.6]],
                               atol=1e-6)
    # ty = 1 (x10) moves yc by one anchor height (0.2); th = ln 2 (x5) doubles the height
    enc = np.array([[10.0, 0.0, 5 * np.log(2.0), 0.0]], np.float32)
    np.testing.assert_allclose(decode_ssd_boxes(enc, anchors), [[0.35, 0.5, 0.45, 0.9]], atol=1e-6)


def test_nms_and_inside_fraction():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 5, 10]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.95])
    # box 1 overlaps box 0 with IoU 9/11 > 0.5; box 3 overlaps box 0 with IoU 0.5 (kept at <= 0.5)
    np.testing.assert_array_equal(nms(boxes, scores, 0.5), [3, 0, 2])
    frac = inside_fraction(boxes)
    assert frac[3, 0] == 1.0 and frac[0, 3] == 0.5 and frac[2, 0] == 0.0


def test_tile_windows_640x480():
    assert tile_windows(640, 480) == [(0, 0, 640, 480), (0, 0, 384, 288), (256, 0, 640, 288),
                                      (0, 192, 384, 480), (256, 192, 640, 480)]


def _ssd_outputs(person_anchor: int, logit: float = 4.0):
    enc = np.zeros((1, 1917, 4), np.float32)
    logits = np.zeros((1, 1917, 2), np.float32)
    logits[0, :, 1] = -10.0
    logits[0, person_anchor, 1] = logit
    return {"box_encodings": enc, "class_logits": logits}


# Anchor 1857: the 3 x 3 layer (starts at 1083 + 600 + 150), cell (1, 1), ratio 1, scale 0.65 ->
# the box (0.175, 0.175) .. (0.825, 0.825) of the window.
CENTRE_ANCHOR = 1083 + 600 + 150 + 4 * 6


def test_ssd_raw_detector_whole_image(tmp_path):
    path = constant_model(tmp_path / "ssd.onnx", ["N", "H", "W", 3], _ssd_outputs(CENTRE_ANCHOR), kind="ssd-raw")
    det = Detector(path, tiles=False, threads=1)
    assert det.kind == "ssd-raw"
    out = det(np.zeros((480, 640, 3), np.uint8))
    np.testing.assert_allclose(out.box_xyxy, [[0.175 * 640, 0.175 * 480, 0.825 * 640, 0.825 * 480]], atol=1e-3)
    np.testing.assert_allclose(out.score, [1 / (1 + np.exp(-4.0))], rtol=1e-5)


def test_ssd_raw_detector_tiles_map_back(tmp_path):
    path = constant_model(tmp_path / "ssd.onnx", ["N", "H", "W", 3], _ssd_outputs(CENTRE_ANCHOR), kind="ssd-raw")
    out = Detector(path, tiles=True, threads=1)(np.zeros((480, 640, 3), np.uint8))
    expected = []
    for x0, y0, x1, y1 in tile_windows(640, 480):
        w, h = x1 - x0, y1 - y0
        expected.append([x0 + 0.175 * w, y0 + 0.175 * h, x0 + 0.825 * w, y0 + 0.825 * h])
    got = sorted(out.box_xyxy.tolist())
    np.testing.assert_allclose(got, sorted(expected), atol=1e-3)
    assert len(Detector(path, tiles=True, max_people=2, threads=1)(np.zeros((480, 640, 3), np.uint8)).score) == 2
    assert len(Detector(path, tiles=True, min_score=0.99, threads=1)(np.zeros((480, 640, 3), np.uint8)).score) == 0


def test_tile_box_cut_by_inner_edge_is_dropped_when_inside_another(tmp_path):
    # The 1 x 1 layer's anchor (scale 0.95), grown to 0.95 * 1.2 = 1.14 windows: clipped, it fills each window.
    outputs = _ssd_outputs(1917 - 6)
    outputs["box_encodings"][0, 1917 - 6] = [0, 0, 5 * np.log(1.2), 5 * np.log(1.2)]
    path = constant_model(tmp_path / "ssd.onnx", ["N", "H", "W", 3], outputs)
    out = Detector(path, tiles=True, threads=1, kind="ssd-raw")(np.zeros((480, 640, 3), np.uint8))
    # Each tile's box ends on the tile's inner edges (cut there) and lies inside the whole-image box: dropped.
    np.testing.assert_allclose(out.box_xyxy, [[0, 0, 640, 480]], atol=1e-3)


def test_yolox_raw_detector(tmp_path):
    # 64 x 64 input: grids 8 x 8 (stride 8), 4 x 4, 2 x 2 -> 84 predictions of (cx, cy, w, h, obj, person)
    pred = np.zeros((1, 84, 6), np.float32)
    pred[0, 2 * 8 + 3] = [0.5, 0.5, np.log(2.0), np.log(4.0), 1.0, 0.9]  # cell (x 3, y 2) of stride 8
    path = constant_model(tmp_path / "yolox.onnx", [1, 3, 64, 64], {"output": pred})
    det = Detector(path, tiles=False, threads=1, kind="yolox")
    assert det.kind == "yolox"
    out = det(np.zeros((128, 128, 3), np.uint8))  # letterbox ratio 0.5
    # centre (3.5 * 8, 2.5 * 8) = (28, 20), size 16 x 32 input px -> box (20, 4, 36, 36) -> image x2
    np.testing.assert_allclose(out.box_xyxy, [[40, 8, 72, 72]], atol=1e-3)
    np.testing.assert_allclose(out.score, [0.9], rtol=1e-5)


def test_yolox_end_to_end_detector(tmp_path):
    dets = np.array([[[10, 5, 30, 25, 0.8], [0, 0, 5, 5, 0.9]]], np.float32)
    labels = np.array([[0, 3]], np.float32)  # the second is not a person
    path = constant_model(tmp_path / "e2e.onnx", [1, 3, 64, 64], {"dets": dets, "labels": labels}, kind="yolox-e2e")
    out = Detector(path, tiles=False, threads=1)(np.zeros((64, 128, 3), np.uint8))  # ratio 0.5
    np.testing.assert_allclose(out.box_xyxy, [[20, 10, 60, 50]], atol=1e-3)


def test_bad_detector_inputs(tmp_path):
    with pytest.raises(MugError, match="model file not found"):
        Detector(tmp_path / "missing.onnx")
    with pytest.raises(MugError, match="min_score"):
        Detector(tmp_path / "missing.onnx", min_score=2.0)
    path = constant_model(tmp_path / "odd.onnx", [1, 5], {"x": np.zeros((1, 3), np.float32)})
    with pytest.raises(MugError, match="which kind of detector"):
        Detector(path)
    with pytest.raises(MugError, match="not a yolox detector"):
        Detector(path, kind="yolox")
    with pytest.raises(MugError, match="kind 'auto' is unknown"):
        Detector(path, kind="auto")


def make_detector_input() -> np.ndarray:
    """A fixed seeded input for the shipped SSDlite: 300 x 300 in [-1, 1]."""
    return np.random.default_rng(7).uniform(-1, 1, (1, 300, 300, 3)).astype(np.float32)


@pytest.mark.slow
def test_shipped_ssdlite_matches_reference():
    ref = np.load(DATA / "ssdlite_reference.npz")
    det = Detector(SSDLITE_PATH, threads=1)
    enc, logits = det.session.run(["box_encodings", "class_logits"], {"image": make_detector_input()})
    idx = ref["index"]
    np.testing.assert_allclose(logits[0, idx], ref["class_logits"], atol=2e-3)
    np.testing.assert_allclose(enc[0, idx], ref["box_encodings"], atol=2e-3)


@pytest.mark.slow
def test_shipped_blazepose_detector_matches_reference():
    from mugcli.runtime import create_session

    ref = np.load(DATA / "pose_detection_reference.npz")
    sess = create_session(SSDLITE_PATH.parent / "pose_detection.onnx", threads=1)
    boxes, scores = sess.run(["box_regressors", "scores"], {"image": make_detector_input()[:, 38:262, 38:262]})
    np.testing.assert_allclose(scores[0, ref["index"], 0], ref["scores"], atol=2e-3)
    np.testing.assert_allclose(boxes[0, ref["index"]], ref["box_regressors"], atol=2e-2)


def test_tf_object_detection_api_export(tmp_path):
    outputs = {"detection_boxes": np.array([[[0.1, 0.2, 0.5, 0.6], [0.0, 0.0, 0.1, 0.1]]], np.float32),  # y0 x0 y1 x1
               "detection_scores": np.array([[0.9, 0.95]], np.float32),
               "detection_classes": np.array([[1, 3]], np.float32),  # person, car
               "num_detections": np.array([2], np.float32)}
    path = constant_model(tmp_path / "tfod.onnx", [1, "H", "W", 3], outputs)
    det = Detector(path, tiles=False, threads=1, kind="tfod")
    assert det.kind == "tfod"
    out = det(np.zeros((100, 200, 3), np.uint8))
    np.testing.assert_allclose(out.box_xyxy, [[40, 10, 120, 50]], atol=1e-3)
    np.testing.assert_allclose(out.score, [0.9])


def test_a_decoded_yolox_is_read_as_decoded_not_guessed(tmp_path):
    """Boxes already in input pixels, small enough (< 8 px) that a guess by their size took them for grid offsets:
    the kind says how to read them."""
    pred = np.zeros((1, 84, 6), np.float32)
    pred[0, 5] = [6.0, 7.0, 10.0, 12.0, 1.0, 0.9]  # cx, cy, w, h in input pixels
    path = constant_model(tmp_path / "dec.onnx", [1, 3, 64, 64], {"output": pred}, kind="yolox-decoded")
    out = Detector(path, tiles=False, threads=1)(np.zeros((64, 64, 3), np.uint8))  # ratio 1
    np.testing.assert_allclose(out.box_xyxy, [[1, 1, 11, 13]], atol=1e-3)
    # the same outputs named raw (no metadata, kind given): one row per grid cell, so read as offsets: the user's word
    path = constant_model(tmp_path / "raw.onnx", [1, 3, 64, 64], {"output": pred})
    raw = Detector(path, tiles=False, threads=1, kind="yolox", min_box_px=0)(np.zeros((64, 64, 3), np.uint8))
    assert raw.box_xyxy.shape != (1, 4) or not np.allclose(raw.box_xyxy, [[1, 1, 11, 13]], atol=1)


def test_a_detector_whose_shapes_do_not_fit_its_kind_is_refused(tmp_path):
    yolox = constant_model(tmp_path / "y.onnx", [1, 3, 64, 64], {"output": np.zeros((1, 50, 6), np.float32)})
    with pytest.raises(MugError, match="one output row per grid cell"):  # 50 rows: not the 84 cells of 64 x 64
        Detector(yolox, kind="yolox")
    assert Detector(yolox, kind="yolox-decoded", threads=1).kind == "yolox-decoded"
    with pytest.raises(MugError, match="not a ssd-raw detector"):
        Detector(yolox, kind="ssd-raw")
    with pytest.raises(MugError, match="not a yolox-e2e detector"):
        Detector(yolox, kind="yolox-e2e")
    with pytest.raises(MugError, match="not a tfod detector"):
        Detector(yolox, kind="tfod")
    ssd = constant_model(tmp_path / "s.onnx", ["N", "H", "W", 3], _ssd_outputs(CENTRE_ANCHOR), kind="ssd-raw")
    with pytest.raises(MugError, match="not the one its metadata records"):
        Detector(ssd, kind="yolox")
    odd = constant_model(tmp_path / "o.onnx", [1, 3, 64, 64], {"output": np.zeros((1, 84, 6), np.float32)},
                         kind="retinanet")
    with pytest.raises(MugError, match="records the detector kind 'retinanet'"):
        Detector(odd)


def test_the_bundled_detector_is_known_without_metadata():
    assert Detector(SSDLITE_PATH, threads=1).kind == "ssd-raw"
