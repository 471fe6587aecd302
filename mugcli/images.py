"""Reading photos safely, their EXIF focal length, and listing a folder of them.

Images are (H, W, 3) uint8 BGR arrays (OpenCV's order), EXIF orientation applied.
read_image checks the file before decoding: it must be a JPEG, PNG, BMP or WEBP by its first bytes, its
header-declared size must be at most MAX_IMAGE_PIXELS (a small file can declare a huge image: a
decompression bomb), and its structure must be complete (a truncated file is refused, not decoded to grey).
"""
from __future__ import annotations

import logging
import os
import struct
import sys
import tempfile
import threading
import warnings
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from .errors import MugError

log = logging.getLogger(__name__)

STDERR_LOCK = threading.Lock()
"""Held while a decoder's stderr is captured (libjpeg and libpng print warnings such as "Corrupt JPEG data" straight
to file descriptor 2); whoever prints to stderr while images are decoded in another thread holds it too (cli.py)."""


@contextmanager
def _decoder_messages(path: Path):
    """Capture what C decoders print on fd 2 during the block and log it (debug) instead of letting it leak.
    When fd 2 cannot be redirected (closed, a full disk behind it) the block runs as it is: what the decoders say
    is lost, never the image."""
    with STDERR_LOCK, tempfile.TemporaryFile() as tmp:
        try:
            if sys.stderr is not None:
                sys.stderr.flush()
        except (OSError, ValueError):
            pass
        try:
            saved = os.dup(2)
        except OSError:
            yield
            return
        try:
            os.dup2(tmp.fileno(), 2)
        except OSError:
            os.close(saved)
            yield
            return
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode(errors="replace").strip()
            if text:
                log.debug("%s: decoder said: %s", path, text.replace("\n", "; "))

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
MAX_IMAGE_PIXELS = 150_000_000  # 150 Mpx (~450 MB decoded): more than any phone camera takes
MAX_FILE_BYTES = 512 * 1024 * 1024
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_WHAT_TO_DO = "pass a JPEG, PNG, BMP or WEBP photo"


def _u16be(b: bytes, i: int) -> int:
    return struct.unpack_from(">H", b, i)[0]


def _jpeg_scan(data: bytes) -> tuple[int, int, int]:
    """(width, height) from the first SOF marker, and where the first scan's entropy-coded data starts (-1: not
    within data)."""
    i, w, h = 2, 0, 0
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise ValueError("bad JPEG marker")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = _u16be(data, i + 2)
        if length < 2:
            raise ValueError("bad JPEG segment length")
        if marker in _JPEG_SOF:
            if i + 9 > len(data):
                break
            h, w = _u16be(data, i + 5), _u16be(data, i + 7)
        if marker == 0xDA:  # start of scan: entropy-coded data follows; 0xFF bytes in it are stuffed
            return w, h, i + 2 + length
        i += 2 + length
    return w, h, -1


def _jpeg_size(data: bytes) -> tuple[int, int, bool]:
    """(width, height, complete) from the first SOF marker; complete when an EOI follows the scan data."""
    w, h, scan = _jpeg_scan(data)
    return w, h, scan != -1 and data.find(b"\xff\xd9", scan) != -1


def _png_size(data: bytes) -> tuple[int, int, bool]:
    if data[12:16] != b"IHDR" or len(data) < 24:
        raise ValueError("no IHDR")
    w, h = struct.unpack_from(">II", data, 16)
    return w, h, data.rfind(b"IEND", max(0, len(data) - 64)) != -1


def _bmp_size(data: bytes, size: int | None = None) -> tuple[int, int, bool]:
    offset, header = struct.unpack_from("<II", data, 10)
    if header == 12:
        w, h = struct.unpack_from("<HH", data, 18)
        bpp, compression = struct.unpack_from("<H", data, 24)[0], 0
    else:
        w, h = struct.unpack_from("<ii", data, 18)
        bpp, compression = struct.unpack_from("<HI", data, 28)
    h = abs(h)
    complete = True
    if compression in (0, 3) and w > 0 and bpp > 0:  # uncompressed rows, 4-byte aligned
        complete = offset + (w * bpp + 31) // 32 * 4 * h <= (len(data) if size is None else size)
    return w, h, complete


def _webp_size(data: bytes, size: int | None = None) -> tuple[int, int, bool]:
    riff_size = struct.unpack_from("<I", data, 4)[0]
    chunk = data[12:16]
    p = 20
    if chunk == b"VP8 ":
        if data[p + 3:p + 6] != b"\x9d\x01\x2a":
            raise ValueError("bad VP8 start code")
        w, h = struct.unpack_from("<HH", data, p + 6)
        w, h = w & 0x3FFF, h & 0x3FFF
    elif chunk == b"VP8L":
        if data[p] != 0x2F:
            raise ValueError("bad VP8L signature")
        bits = struct.unpack_from("<I", data, p + 1)[0]
        w, h = (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    elif chunk == b"VP8X":
        w = int.from_bytes(data[p + 4:p + 7], "little") + 1
        h = int.from_bytes(data[p + 7:p + 10], "little") + 1
    else:
        raise ValueError("unknown WEBP chunk")
    return w, h, riff_size + 8 <= (len(data) if size is None else size)


def image_header(data: bytes) -> tuple[str, int, int, bool]:
    """(format, width, height, complete) from an image file's bytes, without decoding its pixels.

    Raises ValueError when the bytes are not a JPEG, PNG, BMP or WEBP file or its header is malformed."""
    try:
        if data[:3] == b"\xff\xd8\xff":
            return ("JPEG",) + _jpeg_size(data)
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return ("PNG",) + _png_size(data)
        if data[:2] == b"BM" and len(data) >= 26:
            return ("BMP",) + _bmp_size(data)
        if data[:4] == b"RIFF" and data[8:12] == b"WEBP" and len(data) >= 30:
            return ("WEBP",) + _webp_size(data)
    except (struct.error, IndexError) as exc:
        raise ValueError("header cut short") from exc
    raise ValueError("unknown format")


def _checked_header(path: Path, max_pixels: int, head_bytes: int | None = None) -> tuple[bytes, str, int, int]:
    """A photo file's bytes (all of them, or its first head_bytes when given), its format and header-declared size,
    each check of read_image passed (completeness of a file read in part: _large_complete). Raises MugError."""
    try:
        if not path.is_file():
            raise MugError(f"{path}: not a file; {_WHAT_TO_DO}")
        nbytes = path.stat().st_size
        if nbytes == 0:
            raise MugError(f"{path}: empty file (0 bytes); {_WHAT_TO_DO}")
        if nbytes > MAX_FILE_BYTES:
            raise MugError(f"{path}: file is {nbytes / 2**20:.0f} MiB, over the {MAX_FILE_BYTES // 2**20} MiB limit; "
                           "pass a smaller photo")
        if head_bytes is None:
            data = path.read_bytes()
        else:
            with open(path, "rb") as f:
                data = f.read(head_bytes)
    except OSError as exc:
        raise MugError(f"{path}: cannot read ({exc.strerror or exc}); check the path and its permissions") from exc
    try:
        fmt, w, h, complete = image_header(data)
    except ValueError as exc:
        what = "not an image" if str(exc) == "unknown format" else f"corrupt image header ({exc})"
        raise MugError(f"{path}: {what}; {_WHAT_TO_DO}") from exc
    if w <= 0 or h <= 0:
        raise MugError(f"{path}: corrupt {fmt} header (size {w} x {h}); {_WHAT_TO_DO}")
    if w * h > max_pixels:
        raise MugError(f"{path}: {fmt} header declares {w} x {h} = {w * h / 1e6:.0f} Mpx, over the "
                       f"{max_pixels / 1e6:.0f} Mpx limit (not decoded); resize the photo")
    if head_bytes is not None:
        complete = _large_complete(path, fmt, data, nbytes)
    if not complete:
        raise MugError(f"{path}: truncated {fmt} file ({nbytes} bytes); re-export or re-copy the photo")
    return data, fmt, w, h


def _large_complete(path: Path, fmt: str, head: bytes, size: int) -> bool:
    """Whether a file read only in part (head: its first bytes, size: its length) is complete, as image_header
    tells for a whole one: a JPEG's EOI after its scan, a PNG's IEND at its end, a BMP's rows or a WEBP's RIFF
    length within its size."""
    if fmt == "JPEG":
        return _jpeg_complete(path, head)
    if fmt == "PNG":
        with open(path, "rb") as f:
            f.seek(max(0, size - 64))
            return b"IEND" in f.read()
    return (_bmp_size if fmt == "BMP" else _webp_size)(head, size)[2]


def _jpeg_complete(path: Path, head: bytes, chunk: int = 1 << 20) -> bool:
    """Whether an EOI marker follows the first scan's header, read through the file a chunk at a time (a JPEG may
    carry data after its image: a phone's motion photo appends a video)."""
    start = _jpeg_scan(head)[2]
    if start == -1:
        return False
    with open(path, "rb") as f:
        f.seek(start)
        last = b""
        while block := f.read(chunk):
            if (last + block).find(b"\xff\xd9") != -1:
                return True
            last = block[-1:]
    return False


def read_image(path: str | Path, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """A photo as (H, W, 3) uint8 BGR. Raises MugError (one line) for anything that is not a complete,
    decodable JPEG/PNG/BMP/WEBP of at most max_pixels pixels, before decoding where the header tells."""
    path = Path(path)
    data, fmt, _, _ = _checked_header(path, max_pixels)
    with _decoder_messages(path):
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise MugError(f"{path}: cannot decode {fmt} data (corrupt file); {_WHAT_TO_DO}")
    return image


# What read_photo decodes at most: a photo of more pixels is decoded at 1/2, 1/4 or 1/8 of its size (a JPEG in
# the decoder itself, the others decoded whole and then reduced), so that a 150 Mpx photo costs 9 Mpx of memory.
# The 2D models read 256-px windows and crops of people: a 4000 x 4000 decode keeps every person they can see.
WORK_PIXELS = 16_000_000
# OpenCV decodes only a JPEG reduced; the other formats are decoded whole first, 3 bytes a pixel, so they are held to
# this (6000 x 4000 px) to keep a run's memory bounded (README: Errors).
MAX_LOSSLESS_PIXELS = 24_000_000
_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
_HEAD_BYTES = 1 << 20  # where a large file's header is looked for (a JPEG's APP segments are at most 64 KiB each)
_STREAM_BYTES = 64 << 20  # a file larger than this is decoded from disk, not from its bytes in memory


def read_photo(path: str | Path, max_pixels: int = MAX_IMAGE_PIXELS,
               work_pixels: int | None = None) -> tuple[np.ndarray, int, int]:
    """A photo for the 2D stage: (image, width, height), image (H', W', 3) uint8 BGR decoded at 1, 1/2, 1/4 or 1/8 of
    the photo's size, the least reduction that keeps it within work_pixels (None: WORK_PIXELS); width, height: the
    photo's own size (EXIF orientation applied), which its keypoints and camera are in (scale them by width / W',
    height / H'). Checked as read_image, and a PNG, BMP or WEBP (decoded whole before it is reduced) of at most
    MAX_LOSSLESS_PIXELS; a file over _STREAM_BYTES is not held in memory: it is read from disk as it decodes."""
    path = Path(path)
    work_pixels = WORK_PIXELS if work_pixels is None else work_pixels
    try:
        big_file = path.is_file() and path.stat().st_size > _STREAM_BYTES
    except OSError:
        big_file = False
    data, fmt, w, h = _checked_header(path, max_pixels, head_bytes=_HEAD_BYTES if big_file else None)
    if fmt != "JPEG" and w * h > min(max_pixels, MAX_LOSSLESS_PIXELS):
        raise MugError(f"{path}: {fmt} of {w} x {h} = {w * h / 1e6:.0f} Mpx, over the {MAX_LOSSLESS_PIXELS / 1e6:.0f} "
                       f"Mpx limit of PNG, BMP and WEBP photos (JPEG: {max_pixels / 1e6:.0f} Mpx; not decoded); "
                       "save it as JPEG or resize it")
    f = next((f for f in (1, 2, 4, 8) if w * h <= work_pixels * f * f), 8)
    flag = _REDUCED[f] if f > 1 and fmt == "JPEG" else cv2.IMREAD_COLOR
    with _decoder_messages(path):
        image = cv2.imread(str(path), flag) if big_file else cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    del data
    if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise MugError(f"{path}: cannot decode {fmt} data (corrupt file); {_WHAT_TO_DO}")
    hh, ww = image.shape[:2]
    if (ww > hh) != (w > h) and w != h:  # EXIF orientation turned it a quarter
        w, h = h, w
    if f > 1 and fmt != "JPEG":
        image = cv2.resize(image, (-(-w // f), -(-h // f)), interpolation=cv2.INTER_AREA)
    return image, w, h


# EXIF tags: the Exif sub-IFD, and in it FocalLengthIn35mmFilm (mm, the focal length a 36 x 24 mm frame would need
# for the same field of view, taken along the diagonal)
_EXIF_IFD, _FOCAL_35MM = 0x8769, 0xA405
_FRAME_35MM_DIAGONAL = float(np.hypot(36.0, 24.0))  # 43.27 mm


def exif_focal_px(path: str | Path, width: int, height: int) -> float | None:
    """The photo's focal length in pixels from its EXIF FocalLengthIn35mmFilm (what phones and most cameras
    write), for the width x height image as decoded: f_px = f35 * image diagonal / 43.27 mm. None when the file has
    no such tag (or an implausible one, outside 8-2000 mm); EXIF is optional, so an unreadable one is None too.
    Why: the root depths scale with f (camera.measure_to_depth); a photo's own focal length beats any default."""
    try:
        from PIL import Image

        with warnings.catch_warnings():
            # before Image.open, which warns itself (DecompressionBombWarning); "Corrupt EXIF data" and the like
            # come later: EXIF is only a hint
            warnings.simplefilter("ignore")
            with Image.open(path) as im:  # reads the header only, never decodes the pixels
                f35 = im.getexif().get_ifd(_EXIF_IFD).get(_FOCAL_35MM)
    except Exception:  # noqa: BLE001 - Pillow raises many kinds for odd files; EXIF is a hint, not required
        return None
    if not isinstance(f35, (int, float)) or not 8 <= f35 <= 2000:
        return None
    return float(f35) * float(np.hypot(width, height)) / _FRAME_35MM_DIAGONAL


def list_images(folder: str | Path, recursive: bool = False, exclude: str | Path | None = None,
                on_error=None) -> list[Path]:
    """Image files (by suffix: jpg, jpeg, png, bmp, webp, any case) in a folder, sorted; hidden files skipped.

    exclude: a folder (the run's --out) whose files are never inputs, nor those of any result folder (one holding a
    result.json), so a run never reads its own outputs back. on_error(path, MugError) is told of every sub-folder
    that cannot be listed (no permission); without it the first such folder raises."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MugError(f"{folder}: not a folder; pass a folder of photos or one photo")
    skip = None if exclude is None else os.path.realpath(exclude)

    def unreadable(exc: OSError) -> None:
        where = Path(exc.filename) if exc.filename else folder
        err = MugError(f"{where}: cannot list this folder ({exc.strerror or exc}); check its permissions")
        if on_error is None:
            raise err from exc
        on_error(where, err)

    found = []
    for root, dirs, files in os.walk(folder, onerror=unreadable):
        if recursive:
            dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                             and (skip is None or os.path.realpath(os.path.join(root, d)) != skip))
        else:
            dirs[:] = []
        if "result.json" in files and Path(root) != folder:
            continue  # a result folder of ours (its preview.jpg is no photo)
        for name in files:
            if not name.startswith(".") and Path(name).suffix.lower() in IMAGE_SUFFIXES:
                found.append(Path(root) / name)
    return sorted(found)
