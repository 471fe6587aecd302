import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from mugcli.errors import MugError
from mugcli.images import image_header, list_images, read_image

SHARED_IMAGES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "images"


def _photo(h=48, w=64) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    cv2.rectangle(img, (5, 5), (30, 40), (0, 0, 255), -1)
    cv2.circle(img, (45, 20), 10, (0, 255, 0), -1)
    return img


def _encoded(ext: str, params=()) -> bytes:
    ok, buf = cv2.imencode(ext, _photo(), list(params))
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize("ext,fmt,params", [(".jpg", "JPEG", ()), (".png", "PNG", ()), (".bmp", "BMP", ()),
                                            (".webp", "WEBP", ()), (".webp", "WEBP", (cv2.IMWRITE_WEBP_QUALITY, 101))])
def test_header_and_read_each_format(tmp_path, ext, fmt, params):
    data = _encoded(ext, params)
    assert image_header(data) == (fmt, 64, 48, True)
    path = tmp_path / f"a{ext}"
    path.write_bytes(data)
    img = read_image(path)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    if ext in (".png", ".bmp") or params:  # lossless: exact BGR pixels back
        np.testing.assert_array_equal(img, _photo())


def _error(tmp_path, name: str, data: bytes) -> str:
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(MugError) as exc:
        read_image(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_empty_file(tmp_path):
    assert "empty file" in _error(tmp_path, "empty.jpg", b"")


def test_text_file(tmp_path):
    assert "not an image" in _error(tmp_path, "notes.jpg", b"hello, this is text\n" * 10)


@pytest.mark.parametrize("ext", [".jpg", ".png", ".bmp", ".webp"])
def test_truncated(tmp_path, ext):
    data = _encoded(ext)
    msg = _error(tmp_path, f"cut{ext}", data[: len(data) * 2 // 3])
    assert "truncated" in msg or "corrupt" in msg


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(MugError, match="not a file"):
        read_image(tmp_path / "nope.jpg")
    with pytest.raises(MugError, match="not a file"):
        read_image(tmp_path)


def _png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def test_png_bomb_refused_before_decoding(tmp_path):
    # 100,000 x 100,000 RGB declared by a 100-byte file: 30 GB if decoded.
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 1000)
    data = b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", idat) + _png_chunk(b"IEND", b"")
    assert image_header(data)[1:3] == (100_000, 100_000)
    msg = _error(tmp_path, "bomb.png", data)
    assert "10000 Mpx" in msg and "not decoded" in msg


def test_jpeg_bomb_refused(tmp_path):
    data = bytearray(_encoded(".jpg"))
    i = 2
    while data[i + 1] not in (0xC0, 0xC1, 0xC2):  # walk to the frame header
        i += 2 + struct.unpack_from(">H", data, i + 2)[0]
    struct.pack_into(">HH", data, i + 5, 65000, 65000)
    assert "Mpx" in _error(tmp_path, "bomb.jpg", bytes(data))


def test_custom_pixel_limit(tmp_path):
    path = tmp_path / "a.png"
    path.write_bytes(_encoded(".png"))
    with pytest.raises(MugError, match="Mpx limit"):
        read_image(path, max_pixels=1000)


def _jpeg_with_focal(path, f35, w=400, h=300):
    """A JPEG whose EXIF says FocalLengthIn35mmFilm = f35 mm (None: no EXIF)."""
    from PIL import Image

    im = Image.fromarray(np.full((h, w, 3), 128, np.uint8))
    if f35 is None:
        im.save(path)
        return path
    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = f35
    im.save(path, exif=exif)
    return path


def test_exif_focal_length(tmp_path):
    """A 26 mm-equivalent lens on a 4000 x 3000 photo: f = 26 * 5000 / 43.27 = 3005 px (and 8 x fewer pixels
    on a 500 x 375 copy); no EXIF, a non-image, or an absurd value: None."""
    from mugcli.camera import make_camera
    from mugcli.images import exif_focal_px

    path = _jpeg_with_focal(tmp_path / "phone.jpg", 26)
    f = exif_focal_px(path, 4000, 3000)
    assert f == pytest.approx(26 * 5000 / np.hypot(36, 24)) and f == pytest.approx(3004.6, abs=0.1)
    assert exif_focal_px(path, 500, 375) == pytest.approx(f / 8)
    assert exif_focal_px(_jpeg_with_focal(tmp_path / "plain.jpg", None), 400, 300) is None
    assert exif_focal_px(_jpeg_with_focal(tmp_path / "odd.jpg", 5000), 400, 300) is None
    (tmp_path / "text.jpg").write_text("not an image")
    assert exif_focal_px(tmp_path / "text.jpg", 400, 300) is None
    cam = make_camera(4000, 3000, exif_focal_px=f)
    assert (cam.fx, cam.cx, cam.cy, cam.source) == (f, 2000, 1500, "exif")
    assert make_camera(4000, 3000, focal_px=2000.0, exif_focal_px=f).source == "focal"  # the user's value wins
    assert make_camera(4000, 3000, intrinsics={"fx": 900.0}, exif_focal_px=f).fx == 900.0


def test_list_images(tmp_path):
    for rel in ["b.PNG", "a.jpg", "notes.txt", ".hidden.jpg", "sub/c.webp", "sub/d.jpeg", ".git/e.jpg"]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"x")
    assert [p.name for p in list_images(tmp_path)] == ["a.jpg", "b.PNG"]
    assert [p.relative_to(tmp_path).as_posix() for p in list_images(tmp_path, recursive=True)] == [
        "a.jpg", "b.PNG", "sub/c.webp", "sub/d.jpeg"]
    with pytest.raises(MugError, match="not a folder"):
        list_images(tmp_path / "a.jpg")


@pytest.mark.skipif(not SHARED_IMAGES.is_dir(), reason="../shared/data/images is absent")
def test_reads_real_photos():
    for path in sorted(SHARED_IMAGES.glob("*/*.jpg"))[:5]:
        img = read_image(path)
        assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8


@pytest.mark.slow
def test_image_to_2d_finds_nobody_in_a_blank_or_tiny_image():
    from mugcli.constants import STAGES
    from mugcli.stage2d import Stage2D

    for name in STAGES:
        stage = Stage2D(threads=1, stage=name)
        for img in (np.full((480, 640, 3), 127, np.uint8), np.zeros((7, 5, 3), np.uint8), _photo(),
                    np.zeros((7, 500, 3), np.uint8)):  # the last one wide: 16 windows
            kp = stage(img)
            assert kp.num_people == 0 and kp.xy.shape == (0, 19, 2), name
