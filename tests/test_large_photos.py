"""Large photos: decoded reduced (images.read_photo), their people back in the photo's own pixels, a large file read
from disk (never whole in memory), PNG/BMP/WEBP held to MAX_LOSSLESS_PIXELS (README: Errors, memory)."""
from pathlib import Path

import cv2
import numpy as np
import pytest

import mugcli
import mugcli.camera
from mugcli import images
from mugcli.errors import MugError
from mugcli.images import read_image, read_photo
from mugcli.keypoints import Keypoints2D

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _picture(h=300, w=400) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([xx * 255 // w, yy * 255 // h, (xx + yy) % 256], -1).astype(np.uint8)
    cv2.rectangle(img, (w // 4, h // 4), (w // 2, 3 * h // 4), (0, 0, 255), -1)
    return img


@pytest.mark.parametrize("ext", [".jpg", ".png", ".bmp", ".webp"])
def test_small_photo_is_read_whole_and_as_read_image(tmp_path, ext):
    path = tmp_path / f"a{ext}"
    cv2.imwrite(str(path), _picture())
    image, w, h = read_photo(path)
    assert (w, h) == (400, 300)
    np.testing.assert_array_equal(image, read_image(path))


@pytest.mark.parametrize("work,factor", [(400 * 300, 1), (400 * 300 // 4, 2), (400 * 300 // 5, 4),
                                         (400 * 300 // 16, 4), (400 * 300 // 17, 8), (10, 8)])
@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_large_photo_is_decoded_reduced_by_the_least_power_of_two(tmp_path, ext, work, factor):
    path = tmp_path / f"a{ext}"
    cv2.imwrite(str(path), _picture(), [cv2.IMWRITE_JPEG_QUALITY, 98])
    image, w, h = read_photo(path, work_pixels=work)
    assert (w, h) == (400, 300)
    assert image.shape == (-(-300 // factor), -(-400 // factor), 3) and image.dtype == np.uint8
    # the same picture, smaller: close to the whole decode shrunk by area averaging
    small = cv2.resize(read_image(path), image.shape[1::-1], interpolation=cv2.INTER_AREA)
    assert np.abs(image.astype(int) - small).mean() < 6


def test_exif_turned_photo_reports_its_turned_size(tmp_path):
    from PIL import Image

    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    path = tmp_path / "turned.jpg"
    Image.fromarray(_picture()[..., ::-1]).save(path, exif=exif)
    whole = read_image(path)
    assert whole.shape[:2] == (400, 300)  # shown upright: 300 wide, 400 tall
    image, w, h = read_photo(path, work_pixels=400 * 300 // 4)
    assert (w, h) == (300, 400) and image.shape[:2] == (200, 150)


@pytest.mark.parametrize("ext", [".jpg", ".png", ".bmp", ".webp"])
def test_file_read_from_disk_gives_the_same_pixels(tmp_path, monkeypatch, ext):
    path = tmp_path / f"a{ext}"
    cv2.imwrite(str(path), _picture())
    expected = read_photo(path, work_pixels=400 * 300 // 4)
    monkeypatch.setattr(images, "_STREAM_BYTES", 0)  # every file counts as large: header from its head only
    got = read_photo(path, work_pixels=400 * 300 // 4)
    assert got[1:] == expected[1:]
    np.testing.assert_array_equal(got[0], expected[0])


@pytest.mark.parametrize("ext", [".jpg", ".png", ".bmp", ".webp"])
def test_truncated_file_read_from_disk_is_refused(tmp_path, monkeypatch, ext):
    path = tmp_path / f"cut{ext}"
    ok, buf = cv2.imencode(ext, _picture())
    path.write_bytes(buf.tobytes()[: len(buf) * 2 // 3])
    monkeypatch.setattr(images, "_STREAM_BYTES", 0)
    with pytest.raises(MugError) as exc:
        read_photo(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and ("truncated" in msg or "corrupt" in msg)


def test_jpeg_with_data_after_its_image_read_from_disk(tmp_path, monkeypatch):
    """A phone's motion photo: a video appended after the JPEG's end; the end marker is found chunk by chunk."""
    ok, buf = cv2.imencode(".jpg", _picture())
    path = tmp_path / "motion.jpg"
    path.write_bytes(buf.tobytes() + bytes(range(256)) * 9000)  # 2.3 MB after the image, more than one chunk
    monkeypatch.setattr(images, "_STREAM_BYTES", 0)
    image, w, h = read_photo(path)
    assert (w, h) == (400, 300) and image.shape == (300, 400, 3)


def test_lossless_formats_over_their_limit_are_refused_before_decoding(tmp_path, monkeypatch):
    monkeypatch.setattr(images, "MAX_LOSSLESS_PIXELS", 400 * 300 - 1)
    for ext in (".png", ".bmp", ".webp"):
        path = tmp_path / f"a{ext}"
        cv2.imwrite(str(path), _picture())
        with pytest.raises(MugError, match="over the 0 Mpx limit of PNG, BMP and WEBP photos.*save it as JPEG"):
            read_photo(path)
    path = tmp_path / "a.jpg"
    cv2.imwrite(str(path), _picture())
    assert read_photo(path)[1:] == (400, 300)  # a JPEG of the same size decodes


def test_keypoints_scaled_into_the_larger_image():
    kp = Keypoints2D(np.full((1, 19, 2), 10.0, np.float32), np.ones((1, 19), np.float32), np.ones(1, np.float32),
                     np.array([[1.0, 2.0, 3.0, 4.0]], np.float32))
    assert kp.scaled(1, 1) is kp
    big = kp.scaled(4.0, 2.0)
    np.testing.assert_array_equal(big.xy[0, 0], [40.0, 20.0])
    np.testing.assert_array_equal(big.box_xyxy[0], [4.0, 4.0, 12.0, 8.0])
    assert big.xy.dtype == np.float32 and big.box_xyxy.dtype == np.float32


def test_photo_of_size_accepts_the_photo_and_its_reductions():
    from mugcli.app import _photo_of_size

    assert _photo_of_size(np.zeros((300, 400, 3), np.uint8), 400, 300)
    assert _photo_of_size(np.zeros((75, 100, 3), np.uint8), 400, 300)
    assert _photo_of_size(np.zeros((38, 50, 3), np.uint8), 401, 301)  # ceil(301 / 8), ceil(401 / 8)
    assert not _photo_of_size(np.zeros((100, 100, 3), np.uint8), 400, 300)  # another shape
    assert not _photo_of_size(np.zeros((600, 800, 3), np.uint8), 400, 300)  # larger
    assert not _photo_of_size(np.zeros((300, 400), np.uint8), 400, 300)
    assert not _photo_of_size(np.zeros((300, 400, 3), np.float32), 400, 300)


def test_reduced_decode_places_people_as_the_whole_photo_does(tmp_path, monkeypatch):
    """The shipped example decoded at half size: the same people, joints in the photo's own pixels, roots within a
    few per cent of the whole-photo run."""
    whole = mugcli.reconstruct(EXAMPLES / "camera.jpg", threads=1)
    h, w = read_image(EXAMPLES / "camera.jpg").shape[:2]
    monkeypatch.setattr(images, "WORK_PIXELS", w * h // 4)
    half = mugcli.reconstruct(EXAMPLES / "camera.jpg", threads=1)
    assert (half.camera.width, half.camera.height) == (w, h)
    assert len(half.people) == len(whole.people) >= 1
    for a, b in zip(whole.people, half.people):
        assert np.linalg.norm(a.root - b.root) <= 0.05 * np.linalg.norm(a.root)
        diag = np.hypot(w, h)
        uv_a = mugcli.camera.project_points(a.joints, whole.camera)
        uv_b = mugcli.camera.project_points(b.joints, half.camera)
        assert np.median(np.linalg.norm(uv_a - uv_b, axis=-1)) < 0.02 * diag


def test_cli_on_a_photo_decoded_reduced(tmp_path, monkeypatch):
    """`mug infer` (the folder engine, one process) on a photo decoded at half size: result.json in the photo's own
    size and pixels, a preview drawn on the reduced decode."""
    import json

    from click.testing import CliRunner

    from mugcli.cli import main

    def run(out):
        r = CliRunner().invoke(main, ["infer", str(EXAMPLES / "camera.jpg"), "--out", str(out), "--preview",
                                      "--format", "none", "--threads", "1"])
        assert r.exit_code == 0, r.output
        return json.loads((out / "camera" / "result.json").read_text())

    whole = run(tmp_path / "whole")
    h, w = read_image(EXAMPLES / "camera.jpg").shape[:2]
    monkeypatch.setattr(images, "WORK_PIXELS", w * h // 4)
    res = run(tmp_path / "half")
    assert (res["image"]["width"], res["image"]["height"]) == (w, h)
    assert len(res["people"]) == len(whole["people"]) >= 1
    for a, b in zip(whole["people"], res["people"]):
        xa, xb = np.array(a["keypoints_2d"], float), np.array(b["keypoints_2d"], float)
        assert np.median(np.linalg.norm(xa[:, :2] - xb[:, :2], axis=-1)) < 0.02 * np.hypot(w, h)
    pic = cv2.imread(str(tmp_path / "half" / "camera" / "preview.jpg"))
    assert pic is not None and pic.shape[0] > 0


def test_video_frames_decoded_reduced_keep_their_own_size(tmp_path, monkeypatch):
    """`mug infer FRAMES --video --preview` on frames decoded at half size: each frame's result in its own pixels
    (as the whole decode gives it), the preview video of the frames' size."""
    import json
    import shutil

    from click.testing import CliRunner

    from mugcli.cli import main

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        shutil.copy(EXAMPLES / "camera.jpg", frames / f"f{i}.jpg")
    h, w = read_image(EXAMPLES / "camera.jpg").shape[:2]

    def run(out):
        r = CliRunner().invoke(main, ["infer", str(frames), "--video", "--out", str(out), "--fps", "10",
                                      "--preview", "--threads", "1"])
        assert r.exit_code == 0, r.output
        return [json.loads((out / "frames" / f"f{i}" / "result.json").read_text()) for i in range(3)]

    whole = run(tmp_path / "whole")
    monkeypatch.setattr(images, "WORK_PIXELS", w * h // 4)
    half = run(tmp_path / "half")
    for a, b in zip(whole, half):
        assert (b["image"]["width"], b["image"]["height"]) == (w, h) and len(b["people"]) == len(a["people"]) >= 1
        for p, q in zip(a["people"], b["people"]):
            d = np.array(p["keypoints_2d"], float)[:, :2] - np.array(q["keypoints_2d"], float)[:, :2]
            assert np.median(np.linalg.norm(d, axis=-1)) < 0.02 * np.hypot(w, h)
    firsts = []
    for run_name in ("whole", "half"):
        cap = cv2.VideoCapture(str(tmp_path / run_name / "preview.mp4"))
        assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (w, h)
        ok, first = cap.read()
        cap.release()
        assert ok
        firsts.append(first.astype(int))
    # the photo under the meshes (enlarged from the half-size decode), not the grey of a missing frame
    assert np.abs(firsts[0] - firsts[1]).mean() < 8 and np.abs(firsts[1] - 90).mean() > 20
