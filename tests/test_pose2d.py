from pathlib import Path

import cv2
import numpy as np
import pytest

from mugcli.decoders import box_affine, decode_heatmaps, decode_simcc, square_affine, to_image_px
from mugcli.errors import MugError
from mugcli.joints import JOINT_INDEX, NUM_JOINTS
from mugcli.keypoints import Detections
from mugcli.pose2d import (
    LANDMARK_PATH,
    PoseEstimator,
    RotationFinder,
    TopDownEstimator,
    aligned_roi,
    load_pose_estimator,
    person_boxes,
    pose_detector_anchors,
    refine_from_heatmap,
    remove_duplicates,
)
from tests.test_detect import constant_model

DATA = Path(__file__).parent / "data"
SHARED_IMAGES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "images"

# 17 known sub-pixel peaks in input pixels of a 192 x 256 (W x H) crop.
PEAKS = np.stack([21.0 + 8.3 * np.arange(17), 31.0 + 11.7 * np.arange(17)], axis=1)
# A box centred at (96, 128), 153.6 x 204.8, padded 1.25x is 192 x 256: its crop is the identity map.
BOX = np.array([[19.2, 25.6, 172.8, 230.4]])


def gaussian_heatmaps(peaks_cells: np.ndarray, h: int = 64, w: int = 48, sigma: float = 2.0) -> np.ndarray:
    ys, xs = np.mgrid[0:h, 0:w]
    hm = [np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * sigma**2)) for x, y in peaks_cells]
    return np.stack(hm)[None].astype(np.float32)


def test_box_affine_centres_and_scales():
    m = box_affine(BOX[0], (192, 256))
    np.testing.assert_allclose(m, [[1, 0, 0], [0, 1, 0]], atol=1e-9)
    # a wide box is heightened to the input aspect: 100 x 10 -> 125 wide -> 125 x 166.7, scale 192 / 125
    m = box_affine(np.array([0, 0, 100, 10]), (192, 256))
    np.testing.assert_allclose(m @ [50, 5, 1], [96, 128])
    np.testing.assert_allclose(m[0, 0], 192 / 125)


def test_heatmap_dark_decoding_recovers_subpixel_peaks():
    hm = gaussian_heatmaps(PEAKS / 4.0)
    xy, score = decode_heatmaps(hm, (256, 192), dark=True)
    np.testing.assert_allclose(xy[0], PEAKS, atol=0.05)
    assert score.shape == (1, 17) and np.all(score > 0.8)
    xy_int, _ = decode_heatmaps(hm, (256, 192), dark=False)
    np.testing.assert_allclose(xy_int[0], np.round(PEAKS / 4.0) * 4.0, atol=1e-9)


def test_simcc_decoding():
    sx, sy = np.zeros((1, 17, 384), np.float32), np.zeros((1, 17, 512), np.float32)
    bins = np.round(PEAKS * 2).astype(int)
    sx[0, np.arange(17), bins[:, 0]] = 0.9
    sy[0, np.arange(17), bins[:, 1]] = 0.7
    xy, score = decode_simcc(sx, sy, (256, 192))
    np.testing.assert_allclose(xy[0], bins / 2.0)
    np.testing.assert_allclose(score, 0.7)


def test_heatmap_model_end_to_end(tmp_path):
    path = constant_model(tmp_path / "hrnet.onnx", ["N", 3, 256, 192], {"heatmaps": gaussian_heatmaps(PEAKS / 4.0)})
    est = load_pose_estimator(path, threads=1)
    assert isinstance(est, TopDownEstimator) and est.kind == "heatmap" and est.input_hw == (256, 192)
    kp = est(np.zeros((300, 300, 3), np.uint8), Detections(BOX.astype(np.float32), np.ones(1, np.float32)))
    assert kp.xy.shape == (1, NUM_JOINTS, 2)
    np.testing.assert_allclose(kp.xy[0, :17], PEAKS, atol=0.05)
    ls, rs = JOINT_INDEX["left_shoulder"], JOINT_INDEX["right_shoulder"]
    np.testing.assert_allclose(kp.xy[0, JOINT_INDEX["neck"]], 0.5 * (PEAKS[ls] + PEAKS[rs]), atol=0.05)


def test_simcc_model_end_to_end_batched(tmp_path):
    sx, sy = np.zeros((1, 17, 384), np.float32), np.zeros((1, 17, 512), np.float32)
    bins = np.round(PEAKS * 2).astype(int)
    sx[0, np.arange(17), bins[:, 0]] = 0.9
    sy[0, np.arange(17), bins[:, 1]] = 0.9
    path = constant_model(tmp_path / "rtmpose.onnx", ["N", 3, 256, 192], {"simcc_x": sx, "simcc_y": sy})
    est = TopDownEstimator(path, threads=1)
    assert est.kind == "simcc"
    # two boxes: the second twice as large and shifted; its joints scale and shift with it
    boxes = np.concatenate([BOX, 2 * BOX + [100, 50, 100, 50]]).astype(np.float32)
    kp = est(np.zeros((800, 800, 3), np.uint8), Detections(boxes, np.ones(2, np.float32)))
    got = kp.xy[np.argsort(kp.box_xyxy[:, 0]), :17]
    np.testing.assert_allclose(got[0], bins / 2.0, atol=1e-4)
    np.testing.assert_allclose(got[1], 2 * (bins / 2.0) + [100, 50], atol=1e-4)


def test_top_down_rejects_other_shapes(tmp_path):
    path = constant_model(tmp_path / "k21.onnx", ["N", 3, 64, 48], {"heatmaps": np.zeros((1, 21, 16, 12), np.float32)})
    with pytest.raises(MugError, match="COCO-17"):
        TopDownEstimator(path)
    path = constant_model(tmp_path / "flat.onnx", ["N", 3, 64, 48], {"x": np.zeros((1, 17), np.float32)})
    with pytest.raises(MugError, match="neither heatmaps"):
        TopDownEstimator(path)


def test_square_affine_and_aligned_roi():
    m = square_affine(100.0, 200.0, 50.0, 0.0, 256)
    np.testing.assert_allclose(m @ [100, 200, 1], [128, 128])
    np.testing.assert_allclose(m @ [100, 175, 1], [128, 0])  # 25 px up is the crop's top edge
    # upright person: scale point straight above the hips -> no rotation, side 2 x 100 x 1.25
    cx, cy, size, rot = aligned_roi(np.array([100.0, 200.0]), np.array([100.0, 100.0]))
    assert (cx, cy) == (100.0, 200.0) and size == pytest.approx(250.0) and rot == pytest.approx(0.0)
    # lying with the head to the right: turned by 90 degrees; the scale point lands straight above the centre
    cx, cy, size, rot = aligned_roi(np.array([100.0, 200.0]), np.array([200.0, 200.0]))
    assert rot == pytest.approx(np.pi / 2)
    m = square_affine(cx, cy, size, rot, 256)
    np.testing.assert_allclose(m @ [200, 200, 1], [128, 128 - 100 * 256 / 250], atol=1e-9)
    np.testing.assert_allclose(to_image_px((m @ [200, 200, 1])[None, None], m[None])[0, 0], [200, 200], atol=1e-9)


def test_refine_from_heatmap():
    heat = np.full((1, 64, 64, 2), -20.0, np.float32)
    heat[0, 10, 20, 0] = 20.0  # landmark 0: one confident cell (row 10, col 20)
    heat[0, 10, 21, 0] = 20.0  # and its right neighbour: the mean column is 20.5
    xy = np.array([[[21.3 / 64, 10.2 / 64], [0.5, 0.5]]])  # landmark 1 has no confident cell: unchanged
    out = refine_from_heatmap(xy, heat)
    np.testing.assert_allclose(out[0, 0], [20.5 / 64, 10 / 64], atol=1e-6)
    np.testing.assert_allclose(out[0, 1], [0.5, 0.5])


def test_remove_duplicates_and_person_boxes():
    a = np.tile(np.array([[50.0, 50.0]]), (17, 1)) + np.arange(17)[:, None] * [0, 10]
    b = a + 3.0  # the same person, 3 px away
    c = a + 200.0  # someone else
    boxes = np.array([[40, 40, 60, 220], [0, 0, 100, 300], [240, 240, 260, 420]], float)
    keep = remove_duplicates(np.stack([a, b, c]), boxes)
    np.testing.assert_array_equal(keep, [1, 2])  # of the duplicates the larger box stays
    got = person_boxes(np.array([[40.0, 40.0, 60.0, 60.0]]), a[None], (1000, 1000))
    np.testing.assert_allclose(got, [[40, 50 - 16, 60, 210 + 16]])  # extent 50..210 grown by 10 %


def make_landmark_input() -> np.ndarray:
    """A fixed cv2-drawn 256 x 256 RGB input in [0, 1]: a stick figure on a grey background."""
    img = np.full((256, 256, 3), 110, np.uint8)
    for a, b in [((128, 40), (128, 130)), ((128, 60), (80, 120)), ((128, 60), (176, 120)),
                 ((128, 130), (100, 220)), ((128, 130), (156, 220))]:
        cv2.line(img, a, b, (200, 160, 120), 14)
    cv2.circle(img, (128, 35), 20, (180, 150, 130), -1)
    return (img.astype(np.float32) / 255.0)[None]


@pytest.mark.slow
def test_shipped_landmark_model_matches_reference():
    ref = np.load(DATA / "landmark_reference.npz")
    est = PoseEstimator(LANDMARK_PATH, threads=1)
    assert est.batch_dynamic
    x = make_landmark_input()
    lm, flag, heat = est.session.run(["landmarks", "pose_flag", "heatmap"], {"image": np.concatenate([x, x])})
    np.testing.assert_allclose(lm[0], ref["landmarks"], atol=0.05)  # crop pixels (0..256)
    np.testing.assert_allclose(lm[1], lm[0], atol=1e-4)  # a batch of two gives the same twice
    np.testing.assert_allclose(flag[0], ref["pose_flag"], atol=1e-3)
    np.testing.assert_allclose(heat[0].mean(axis=(0, 1)), ref["heatmap_mean"], atol=1e-2)


@pytest.mark.slow
@pytest.mark.skipif(not SHARED_IMAGES.is_dir(), reason="../shared/data/images is absent")
def test_two_people_in_a_real_photo():
    from mugcli.images import read_image
    from mugcli.stage2d import Stage2D

    kp = Stage2D(threads=1, stage="top-down")(read_image(SHARED_IMAGES / "mhp" / "10084.jpg"))
    assert kp.num_people == 2
    assert np.all(kp.score >= 0) and np.all(kp.score <= 1)


def fake_blazepose(path: Path, lm_crop_px: np.ndarray, vis_logit: float = 2.0, pres_logit: float = 3.0,
                   flag: float = 0.9, batch="N") -> Path:
    """A constant 'BlazePose' model: the same 39 landmarks (crop pixels) for every crop, no heatmap peak."""
    lm = np.zeros((1, 39, 5), np.float32)
    lm[0, :, :2] = lm_crop_px
    lm[0, :, 3], lm[0, :, 4] = vis_logit, pres_logit
    outputs = {"landmarks": lm.reshape(1, 195), "pose_flag": np.array([[flag]], np.float32),
               "heatmap": np.full((1, 64, 64, 39), -20.0, np.float32)}
    return constant_model(path, [batch, 256, 256, 3], outputs)


def test_blazepose_logic_with_a_fake_model(tmp_path):
    rng = np.random.default_rng(0)
    lm = rng.uniform(60, 196, (39, 2))
    lm[33], lm[34] = (128, 160), (128, 60)  # hips centre below the crop centre, scale point above: upright
    est = PoseEstimator(fake_blazepose(tmp_path / "bp.onnx", lm), threads=1)
    box = np.array([[100.0, 100.0, 200.0, 300.0]], np.float32)
    # two copies of one box: the same person twice -> one person
    kp = est(np.zeros((400, 400, 3), np.uint8), Detections(np.concatenate([box, box]), np.ones(2, np.float32)))
    assert kp.num_people == 1
    # pass 1: square of 1.5 x 200 px centred on the box; pass 2 (kept: equal confidence) aligned on 33 -> 34
    k1 = 300 / 256
    hips, top = np.array([150, 200]) + (lm[33] - 128) * k1, np.array([150, 200]) + (lm[34] - 128) * k1
    cx, cy, size, rot = aligned_roi(hips, top)
    assert rot == pytest.approx(0.0) and size == pytest.approx(2 * 100 * k1 * 1.25)
    expected = np.array([cx, cy]) + (lm - 128) * size / 256
    coco = [0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28]
    np.testing.assert_allclose(kp.xy[0, :17], expected[coco], atol=1e-3)
    sig = lambda v: 1 / (1 + np.exp(-v))  # noqa: E731
    np.testing.assert_allclose(kp.score[0], sig(2.0) * sig(3.0), rtol=1e-5)
    np.testing.assert_allclose(kp.person_score, [0.9], rtol=1e-6)
    # the box is the detection joined with the landmarks' extent (grown 10 %)
    lo, hi = expected[:33].min(0), expected[:33].max(0)
    pad = 0.1 * (hi - lo)
    want = np.r_[np.minimum(lo - pad, [100, 100]), np.maximum(hi + pad, [200, 300])]
    np.testing.assert_allclose(kp.box_xyxy[0], want, atol=1e-3)


def test_blazepose_low_flag_drops_the_person(tmp_path):
    lm = np.full((39, 2), 128.0)
    lm[34] = (128, 60)
    est = PoseEstimator(fake_blazepose(tmp_path / "bp.onnx", lm, flag=0.2), threads=1)
    kp = est(np.zeros((400, 400, 3), np.uint8), Detections(np.array([[100, 100, 200, 300]], np.float32),
                                                           np.ones(1, np.float32)))
    assert kp.num_people == 0


def test_blazepose_model_with_batch_fixed_at_one(tmp_path):
    lm = np.random.default_rng(1).uniform(60, 196, (39, 2))
    lm[33], lm[34] = (128, 160), (128, 60)
    est = PoseEstimator(fake_blazepose(tmp_path / "bp1.onnx", lm, batch=1), threads=1)
    assert not est.batch_dynamic
    boxes = np.array([[10, 10, 60, 110], [250, 200, 350, 400]], np.float32)  # two people far apart
    kp = est(np.zeros((500, 500, 3), np.uint8), Detections(boxes, np.ones(2, np.float32)))
    assert kp.num_people == 2


def fake_pose_detector(path: Path, hips_px, scale_px, cell=(13, 13)) -> Path:
    """A constant BlazePose pose detector: one detection, on the stride-8 anchor of `cell`, with its hips-centre
    and scale keypoints at the given 224 x 224 input pixels; every other anchor scores far below the threshold."""
    anchors = pose_detector_anchors()
    i = 2 * (cell[1] * 28 + cell[0])
    raw = np.zeros((1, 2254, 12), np.float32)
    logits = np.full((1, 2254, 1), -10.0, np.float32)
    a = anchors[i] * 224
    raw[0, i, 0:2] = (112, 112) - a
    raw[0, i, 2:4] = 100
    raw[0, i, 4:6], raw[0, i, 6:8] = np.asarray(hips_px) - a, np.asarray(scale_px) - a
    logits[0, i, 0] = 5.0
    return constant_model(path, [1, 224, 224, 3], {"box_regressors": raw, "scores": logits})


def test_pose_detector_anchors():
    a = pose_detector_anchors()
    assert a.shape == (2254, 2)  # 28 x 28 x 2 + 14 x 14 x 2 + 7 x 7 x 6
    np.testing.assert_allclose(a[:2], [[0.5 / 28, 0.5 / 28]] * 2)
    np.testing.assert_allclose(a[-1], [6.5 / 7, 6.5 / 7])


def test_rotation_finder_and_a_lying_person(tmp_path):
    """The pose detector's keypoints give MediaPipe's rotated ROI; PoseEstimator uses it for a wide box only."""
    # the crop (cx, cy, side 224, upright) maps image pixels 1:1 shifted by 88: hips at (200, 200), the scale
    # point 60 px to its right: a person lying with the head to the right -> turned 90 degrees, side 2 x 60 x 1.25
    finder = RotationFinder(fake_pose_detector(tmp_path / "det.onnx", (112, 112), (172, 112)), threads=1)
    cx, cy, side, rot = finder(np.zeros((400, 400, 3), np.uint8), (200.0, 200.0, 224.0, 0.0))
    assert (cx, cy) == pytest.approx((200, 200), abs=1e-3) and side == pytest.approx(150, abs=1e-3)
    assert rot == pytest.approx(np.pi / 2)

    lm = np.random.default_rng(2).uniform(60, 196, (39, 2))
    lm[33], lm[34] = (128, 160), (128, 60)
    est = PoseEstimator(fake_blazepose(tmp_path / "bp.onnx", lm), threads=1)
    est.rotation, seen = finder, []
    run = est.run_rois
    est.run_rois = lambda image, rois: seen.append(list(rois)) or run(image, rois)
    wide = np.array([[125.0, 150.0, 275.0, 250.0]], np.float32)  # 150 x 100 px: not upright
    est(np.zeros((400, 400, 3), np.uint8), Detections(wide, np.ones(1, np.float32)))
    assert seen[0][0][3] == pytest.approx(np.pi / 2)  # the first pass is the detector's turned ROI
    seen.clear()
    tall = np.array([[150.0, 100.0, 250.0, 300.0]], np.float32)
    est(np.zeros((400, 400, 3), np.uint8), Detections(tall, np.ones(1, np.float32)))
    assert seen[0][0][3] == 0.0  # upright boxes keep the upright first crop


H36M = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real3d" / "h36m"


@pytest.mark.slow
@pytest.mark.skipif(not H36M.is_dir(), reason="../shared/data/real3d/h36m is absent")
def test_a_person_reclined_on_the_floor():
    """Human3.6M S5 SittingDown, reclined on the floor with a leg raised: one person, joints within 25 px of the
    ground truth on average (upright crops gave two wrong people, 72 and 53 px off)."""
    from mugcli.images import read_image
    from mugcli.stage2d import Stage2D
    from mugcli.train.evaluate import H36M_TO_OURS

    d = np.load(H36M / "test_h36m_body3d.npz")
    k = next(i for i, n in enumerate(d["imgname"]) if "SittingDown" in str(n))
    kp = Stage2D(threads=1, stage="top-down")(read_image(H36M / Path(str(d["imgname"][k])).name))
    assert kp.num_people == 1
    ours = [JOINT_INDEX[n] for n in H36M_TO_OURS if n is not None]
    theirs = [i for i, n in enumerate(H36M_TO_OURS) if n is not None]
    assert np.linalg.norm(kp.xy[0, ours] - d["part"][k, theirs, :2], axis=-1).mean() < 25


# -- MoveNet MultiPose (the bottom-up stage, the default) ---------------------------------------------------------


def fake_multipose(path: Path, rows: np.ndarray) -> Path:
    """A constant 'MultiPose' model: input (1, H, W, 3) int32, output rows (1, K, 56) whatever the image."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes = [helper.make_node("Cast", ["input"], ["f"], to=TensorProto.FLOAT),
             helper.make_node("ReduceMean", ["f"], ["m"], keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["z"]),
             helper.make_node("Add", ["z", "rows"], ["output_0"])]
    inits = [numpy_helper.from_array(np.zeros(1, np.float32), "zero"),
             numpy_helper.from_array(rows.astype(np.float32)[None], "rows")]
    graph = helper.make_graph(nodes, "multipose", [helper.make_tensor_value_info("input", TensorProto.INT32,
                                                                                 [1, "H", "W", 3])],
                              [helper.make_tensor_value_info("output_0", TensorProto.FLOAT, [1, len(rows), 56])],
                              initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_multipose_input_is_scaled_padded_rgb():
    from mugcli.multipose import MULTIPOSE_PATH, MultiPoseEstimator

    est = MultiPoseEstimator(MULTIPOSE_PATH, threads=1)
    img = np.zeros((200, 300, 3), np.uint8)
    img[..., 0] = 255  # pure blue in BGR
    x, to_px = est.preprocess(img)
    # long side 300 -> 256 (scale 0.8533): 256 x 171 of content, padded to 256 x 192 (multiples of 32)
    assert x.shape == (1, 192, 256, 3) and x.dtype == np.int32
    assert np.all(x[0, :171, :, 2] == 255) and np.all(x[0, :171, :, :2] == 0)  # RGB: blue is the last channel
    assert np.all(x[0, 171:] == 0)  # padding below the content
    # normalised (1, 1) is the padded corner: 256 / s = 300 px right, 192 / (171 / 200) = 224.6 px down
    np.testing.assert_allclose(to_px, [300.0, 192 * 200 / 171])


def test_multipose_decodes_people_in_score_order(tmp_path):
    from mugcli.multipose import MultiPoseEstimator

    rows = np.zeros((6, 56))
    kp = np.zeros((17, 3))
    kp[:, 0] = np.linspace(0.1, 0.9, 17)  # y
    kp[:, 1] = 0.25  # x
    kp[:, 2] = 0.8
    rows[0, :51], rows[0, 51:56] = kp.ravel(), [0.1, 0.2, 0.9, 0.3, 0.5]  # a weaker person first
    kp2 = kp.copy()
    kp2[:, 1] = 0.75
    rows[1, :51], rows[1, 51:56] = kp2.ravel(), [0.0, 0.6, 1.2, 0.9, 0.9]  # its box runs past the image
    rows[2, 55] = 0.1  # below the person threshold
    est = MultiPoseEstimator(fake_multipose(tmp_path / "mp.onnx", rows), threads=1)
    img = np.zeros((288, 384, 3), np.uint8)  # scale 2/3, input 192 x 256 unpadded: to_px = (384, 288)
    kp2d, full = est.run(img)
    assert kp2d.num_people == 2 and not full
    np.testing.assert_allclose(kp2d.person_score, [0.9, 0.5])
    first = kp2d.xy[0]
    np.testing.assert_allclose(first[JOINT_INDEX["nose"]], [0.75 * 384, 0.1 * 288], atol=1e-3)
    hips = 0.5 * (first[JOINT_INDEX["left_hip"]] + first[JOINT_INDEX["right_hip"]])
    np.testing.assert_allclose(first[JOINT_INDEX["pelvis"]], hips, atol=1e-3)
    np.testing.assert_allclose(kp2d.box_xyxy[0], [0.6 * 384, 0.0, 0.9 * 384, 288.0], atol=1e-3)  # clipped
    np.testing.assert_allclose(kp2d.box_xyxy[1], [0.2 * 384, 0.1 * 288, 0.3 * 384, 0.9 * 288], atol=1e-3)
    assert np.allclose(kp2d.score[:, JOINT_INDEX["nose"]], 0.8)


def test_multipose_windows_of_wide_and_tall_images():
    from mugcli.multipose import multipose_windows

    assert multipose_windows(640, 480) == [(0, 0, 640, 480)]
    assert multipose_windows(900, 600) == [(0, 0, 900, 600)]  # 3:2 is still one call
    assert multipose_windows(1280, 720) == [(0, 0, 720, 720), (280, 0, 720, 720), (560, 0, 720, 720)]  # 440 px overlap
    assert multipose_windows(600, 1000) == [(0, 0, 600, 1000)]  # tall: windows would cut standing people
    wins = multipose_windows(100_000, 100)  # a panorama: 16 windows, wider than tall, still overlapping by 25 %
    assert len(wins) == 16 and wins[0][0] == 0 and wins[-1][0] + wins[-1][2] == 100_000
    assert wins[1][0] <= 0.75 * wins[0][2] + 1


def test_multipose_places_each_windows_people_in_the_image(tmp_path):
    """The same person in every window's frame (the model is constant) is three people across a 16:9 image."""
    from mugcli.multipose import MultiPoseEstimator

    rows = np.zeros((6, 56))
    kp = np.zeros((17, 3))
    kp[:, 0], kp[:, 1], kp[:, 2] = np.linspace(0.2, 0.8, 17), 0.5, 0.9
    rows[0, :51], rows[0, 51:56] = kp.ravel(), [0.2, 0.4, 0.8, 0.6, 0.8]
    est = MultiPoseEstimator(fake_multipose(tmp_path / "mp.onnx", rows), threads=1)
    est.one_call = 0.0  # windows only
    kp2d = est(np.zeros((720, 1280, 3), np.uint8))  # windows at x 0, 280, 560, each 720 px: to_px = 720
    assert kp2d.num_people == 3
    np.testing.assert_allclose(np.sort(kp2d.xy[:, JOINT_INDEX["nose"], 0]), [360, 640, 920], atol=1e-3)
    np.testing.assert_allclose(np.sort(kp2d.box_xyxy[:, 0]), [288, 568, 848], atol=1e-3)


def _counted(est) -> list:
    shapes, run = [], est.session.run

    def counting(names, feed):
        shapes.append(next(iter(feed.values())).shape)
        return run(names, feed)

    est.session = type("Counted", (), {"run": staticmethod(counting)})()
    return shapes


def test_a_wide_image_is_one_call_at_the_windows_scale_unless_it_is_full(tmp_path):
    from mugcli.multipose import MULTIPOSE_MAX, MultiPoseEstimator

    rows = np.zeros((MULTIPOSE_MAX, 56))
    kp = np.zeros((17, 3))
    kp[:, 0], kp[:, 1], kp[:, 2] = np.linspace(0.2, 0.8, 17), 0.5, 0.9
    rows[0, :51], rows[0, 51:56] = kp.ravel(), [0.2, 0.4, 0.8, 0.6, 0.8]
    est = MultiPoseEstimator(fake_multipose(tmp_path / "mp.onnx", rows), threads=1)
    shapes = _counted(est)
    kp2d, full = est.run(np.zeros((720, 1280, 3), np.uint8))
    # the short side 720 -> 256 as in a window: 455 x 256 of content, padded to 480 x 256; to_px x = 480 * 1280 / 455
    assert shapes == [(1, 256, 480, 3)] and kp2d.num_people == 1 and not full
    np.testing.assert_allclose(kp2d.xy[0, JOINT_INDEX["nose"]], [0.5 * 480 * 1280 / 455, 0.2 * 720], atol=1e-2)
    assert est.run(np.zeros((720, 1600, 3), np.uint8))[0].num_people == 3  # wider than 2:1: the windows
    rows[:, 55] = 0.8  # the call returns its limit: there may be more people, read through the 3 windows
    full_est = MultiPoseEstimator(fake_multipose(tmp_path / "full.onnx", rows), threads=1)
    shapes = _counted(full_est)
    full_est.run(np.zeros((720, 1280, 3), np.uint8))
    assert shapes == [(1, 256, 480, 3)] + [(1, 256, 256, 3)] * 3


def test_the_shipped_multipose_reads_a_wide_input(tmp_path):
    from mugcli.multipose import MULTIPOSE_PATH, MultiPoseEstimator

    est = MultiPoseEstimator(MULTIPOSE_PATH, threads=1)
    img = cv2.imread(str(Path(__file__).resolve().parents[1] / "examples" / "astronaut.jpg"))
    pad = np.zeros_like(img)[:, : img.shape[1] // 3]
    wide = np.concatenate([pad, img, pad], 1)  # 5:3
    one, _ = est.run(wide)
    est.one_call = 0.0
    windows, _ = est.run(wide)
    assert one.num_people >= 1 and windows.num_people >= 1
    d = np.abs(one.xy[0] - windows.xy[0])[one.score[0] > 0.5]  # the same person, found both ways
    assert d.size and np.median(d) < 0.02 * wide.shape[0]


def test_the_shipped_multipose_reads_a_photos_windows_in_one_call():
    """The shipped model batches (tools/convert_movenet.py batch_decoder): with batch_windows a panorama's windows and
    the refinement crops go through one call each, with the people that calls one window at a time find, to the bit."""
    from mugcli.multipose import MULTIPOSE_PATH, MultiPoseEstimator

    assert not MultiPoseEstimator(MULTIPOSE_PATH, threads=1).batches  # off by default (no faster, measured)
    est = MultiPoseEstimator(MULTIPOSE_PATH, threads=1, refine=True, batch_windows=True)
    assert est.batches
    img = cv2.imread(str(Path(__file__).resolve().parents[1] / "examples" / "astronaut.jpg"))
    wide = np.concatenate([img, img[:, ::-1], img], 1)  # 3:1, wider than one call reads: 4 windows
    calls = []
    run = est.session.run
    est.session.run = lambda names, feed: calls.append(next(iter(feed.values())).shape) or run(names, feed)
    batched, _ = est.run(wide)
    assert len(calls) == 2 and calls[0] == (4, 256, 256, 3)  # the windows, then the square crops about people
    assert calls[1] == (batched.num_people, 256, 256, 3) and batched.num_people >= 3
    est.batches, calls[:] = False, []
    alone, _ = est.run(wide)
    assert len(calls) == 4 + alone.num_people
    for f in ("xy", "score", "person_score", "box_xyxy"):
        np.testing.assert_array_equal(getattr(batched, f), getattr(alone, f))


def test_a_full_window_sends_the_image_to_the_detector_stage(tmp_path):
    """Six people in one call is the model's limit: the bottom-up Stage2D reads such an image top-down."""
    from mugcli.keypoints import Keypoints2D
    from mugcli.multipose import MultiPoseEstimator
    from mugcli.stage2d import Stage2D

    rows = np.zeros((6, 56))
    for i in range(6):
        kp = np.zeros((17, 3))
        kp[:, 0], kp[:, 1], kp[:, 2] = np.linspace(0.2, 0.8, 17), 0.1 + 0.15 * i, 0.9
        rows[i, :51], rows[i, 51:56] = kp.ravel(), [0.2, 0.05 + 0.15 * i, 0.8, 0.15 + 0.15 * i, 0.8]
    est = MultiPoseEstimator(fake_multipose(tmp_path / "mp.onnx", rows), threads=1)
    img = np.zeros((288, 384, 3), np.uint8)
    assert est.run(img)[1]
    calls = []

    def full_stage(image):
        calls.append(image.shape)
        return Keypoints2D.empty()

    stage = Stage2D(threads=1)
    assert stage.stage == "bottom-up"
    stage.pose, stage._full = est, full_stage
    assert stage(img).num_people == 0 and calls == [img.shape]
    stage.max_people = 6  # asked for no more than the model gives: no second stage
    assert stage(img).num_people == 6 and len(calls) == 1


def test_min_score_is_each_stages_own_threshold(tmp_path):
    from mugcli.multipose import MULTIPOSE_MIN_SCORE
    from mugcli.stage2d import Stage2D

    assert Stage2D(threads=1).pose.min_pose_score == MULTIPOSE_MIN_SCORE
    assert Stage2D(threads=1, min_score=0.6).pose.min_pose_score == 0.6
    top = Stage2D(threads=1, stage="top-down")
    assert top.detector.min_score == 0.3
    assert Stage2D(threads=1, stage="top-down", min_score=0.5).detector.min_score == 0.5


def test_multipose_refuses_other_models(tmp_path):
    from mugcli.multipose import MultiPoseEstimator

    path = constant_model(tmp_path / "other.onnx", ["N", 256, 256, 3], {"landmarks": np.zeros((1, 195))})
    with pytest.raises(MugError, match="not MoveNet MultiPose"):
        MultiPoseEstimator(path, threads=1)


def make_multipose_input() -> np.ndarray:
    """A fixed 256 x 192 (W x H) int32 RGB input: the landmark test's stick figure, scaled, on grey."""
    img = np.full((192, 256, 3), 110, np.uint8)
    img[:, 32:224] = cv2.resize((make_landmark_input()[0] * 255).round().astype(np.uint8), (192, 192))
    return img[None].astype(np.int32)


@pytest.mark.slow
def test_shipped_multipose_matches_reference():
    from mugcli.multipose import MULTIPOSE_PATH, MultiPoseEstimator

    ref = np.load(DATA / "multipose_reference.npz")
    est = MultiPoseEstimator(MULTIPOSE_PATH, threads=1)
    out = est.session.run(None, {est.input_name: make_multipose_input()})[0][0]
    np.testing.assert_allclose(out, ref["rows"], atol=2e-3)


@pytest.mark.slow
@pytest.mark.skipif(not SHARED_IMAGES.is_dir(), reason="../shared/data/images is absent")
def test_bottom_up_stage_finds_two_people_in_a_real_photo():
    from mugcli.images import read_image
    from mugcli.stage2d import Stage2D

    kp = Stage2D(threads=1, stage="bottom-up")(read_image(SHARED_IMAGES / "mhp" / "10084.jpg"))
    assert kp.num_people == 2
    assert np.all(kp.person_score >= 0.15)
    # the two people stand side by side: their pelvises are far apart, their boxes hold their joints
    assert abs(kp.xy[0, JOINT_INDEX["pelvis"], 0] - kp.xy[1, JOINT_INDEX["pelvis"], 0]) > 50


def test_joints_guessed_on_the_border_are_dropped():
    """A low-scored joint within BORDER_MARGIN of the border is missing; a confident one there, or a low-scored one
    inside, stays."""
    from mugcli.constants import BORDER_MARGIN, BORDER_MIN_SCORE
    from mugcli.keypoints import Keypoints2D
    from mugcli.stage2d import drop_border_guesses

    xy = np.full((1, NUM_JOINTS, 2), 300.0, np.float32)
    score = np.full((1, NUM_JOINTS), 0.2, np.float32)
    xy[0, 0] = [300, 479]          # bottom border of 640 x 480, low score: dropped
    xy[0, 1] = [639 - 0.5 * BORDER_MARGIN * 640, 300]  # right border: dropped
    xy[0, 2] = [300, 479]
    score[0, 2] = BORDER_MIN_SCORE  # confident enough: kept
    xy[0, 3] = [300, 479 - 2 * BORDER_MARGIN * 640]    # inside: kept
    kp = Keypoints2D(xy, score, np.ones(1, np.float32), np.full((1, 4), np.nan, np.float32))
    out = drop_border_guesses(kp, 640, 480)
    assert out.score[0, 0] == 0 and out.score[0, 1] == 0
    assert out.score[0, 2] == BORDER_MIN_SCORE and out.score[0, 3] == np.float32(0.2)
    np.testing.assert_array_equal(out.xy, xy)
    assert drop_border_guesses(Keypoints2D.empty(), 640, 480).num_people == 0


# --- one pose per person (stage2d.one_per_person) -----------------------------------------------------------------

def _person(offset, scale=1.0):
    from mugcli.joints import coco17_to_19

    xy17 = np.array([[320, 100], [328, 92], [312, 92], [338, 96], [302, 96], [350, 140], [290, 140], [362, 200],
                     [278, 200], [368, 255], [272, 255], [340, 260], [300, 260], [342, 350], [298, 350], [344, 440],
                     [296, 440]], np.float32)
    return coco17_to_19(((xy17 - 270) * scale + 270 + np.asarray(offset, np.float32))[None],
                        np.ones((1, 17), np.float32))


def _people(parts, person_scores):
    from mugcli.keypoints import Keypoints2D

    xy = np.concatenate([p[0] for p in parts])
    score = np.concatenate([p[1] for p in parts])
    return Keypoints2D(xy, score, np.asarray(person_scores, np.float32), np.full((len(xy), 4), np.nan, np.float32))


def test_a_duplicate_is_dropped_and_separate_people_are_kept():
    from mugcli.stage2d import one_per_person

    a, b, far = _person([0, 0]), _person([3, -2]), _person([300, 0])
    b[1][:] = 0.6  # the duplicate is less sure of every joint
    out, dups = one_per_person(_people([a, b, far], [0.5, 0.2, 0.4]))
    assert dups == 1 and out.num_people == 2
    assert np.array_equal(out.xy[0], a[0][0]) and np.array_equal(out.xy[1], far[0][0])
    same, none = one_per_person(_people([a, far], [0.5, 0.4]))
    assert none == 0 and np.array_equal(same.score, _people([a, far], [0.5, 0.4]).score)


def test_joints_taken_from_a_neighbour_go_back_to_it():
    from mugcli.joints import JOINT_INDEX
    from mugcli.stage2d import one_per_person

    front, mixed = _person([0, 0]), _person([-150, 0])
    legs = [JOINT_INDEX[f"{s}_{j}"] for s in ("left", "right") for j in ("hip", "knee", "ankle")]
    legs += [JOINT_INDEX["pelvis"]]
    mixed[0][0, legs] = front[0][0, legs] + 2.0  # its legs are the front person's (a mixed pose)
    mixed[1][0, legs] = 0.5
    out, dups = one_per_person(_people([front, mixed], [0.3, 0.4]))
    assert dups == 0 and out.num_people == 2
    assert (out.score[1, legs] == 0).all() and (out.score[1, :5] == 1).all()  # the mixed one keeps its own head
    assert (out.score[0] == 1).all()


def test_refinement_reads_a_crop_about_each_person_in_image_pixels(tmp_path):
    """refine_people: a crop 1.4x the person's box about its centre (partly outside the image: black), the crop's
    people mapped back to the image; the matched one replaces the person only when surer."""
    from mugcli.multipose import MultiPoseEstimator, tile_windows

    rows = np.zeros((6, 56))
    kp = np.zeros((17, 3))
    kp[:, 0], kp[:, 1], kp[:, 2] = np.linspace(0.3, 0.7, 17), 0.5, 0.6
    rows[0, :51], rows[0, 51:56] = kp.ravel(), [0.3, 0.3, 0.7, 0.7, 0.8]
    est = MultiPoseEstimator(fake_multipose(tmp_path / "mp.onnx", rows), threads=1)
    img = np.zeros((256, 256, 3), np.uint8)
    crop = est.call(img, -50, -50, 256, 256)  # the window's normalised 0.5 is image pixel 128 - 50
    np.testing.assert_allclose(crop.xy[0, JOINT_INDEX["nose"]], [78, 0.3 * 256 - 50], atol=1e-3)
    np.testing.assert_allclose(crop.box_xyxy[0], [0.3 * 256 - 50, 0.3 * 256 - 50, 0.7 * 256 - 50, 0.7 * 256 - 50],
                               atol=1e-3)
    base = est.run(img)[0]
    est.refine = True
    refined = est.run(img)[0]  # the crop's person: box 0.56x as wide about the same centre, IoU 0.32, as sure: kept
    assert refined.num_people == 1 and np.array_equal(refined.xy, base.xy)
    assert tile_windows(400, 300, 2) == [(0, 0, 250, 188), (150, 0, 250, 188), (0, 112, 250, 188),
                                         (150, 112, 250, 188)]


def test_people_over_max_people_are_counted_not_silently_cut(tmp_path):
    from mugcli.multipose import MultiPoseEstimator
    from mugcli.stage2d import Stage2D

    rows = np.zeros((6, 56))
    for i in range(3):
        kp = np.zeros((17, 3))
        kp[:, 0], kp[:, 1], kp[:, 2] = np.linspace(0.2, 0.8, 17), 0.2 + 0.3 * i, 0.9
        rows[i, :51], rows[i, 51:56] = kp.ravel(), [0.2, 0.1 + 0.3 * i, 0.8, 0.3 + 0.3 * i, 0.9 - 0.1 * i]
    stage = Stage2D(threads=1)
    stage.pose = MultiPoseEstimator(fake_multipose(tmp_path / "mp.onnx", rows), threads=1)
    img = np.zeros((288, 384, 3), np.uint8)
    assert stage.max_people == 128
    people = stage(img)
    assert people.num_people == 3 and people.over_max == 0 and people.duplicates == 0
    stage.max_people = 2
    people = stage(img)
    assert people.num_people == 2 and people.over_max == 1
    np.testing.assert_allclose(people.person_score, [0.9, 0.8])  # the best scored kept
