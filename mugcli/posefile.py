"""A poses file's images held as names and people counts and read again from the file when they are wanted
(PosesFile, made by poses.open_poses): what `mug infer --poses` runs on, so that a big file never sits in memory as
arrays. Our schema's images are read again in order from the "images" list; COCO inputs (keypoint results with an
image list, or a dataset file) are gathered here: each good detection's place in the file is kept (12 bytes) and an
image's detections are parsed again from there (_CocoPoses; a file that is not ASCII keeps its people packed in
memory instead, 0.55 kB each)."""
from __future__ import annotations

import json
import threading
from array import array
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .constants import MAX_PEOPLE
from .errors import InputChanged, MugError
from .jsonfile import JsonStream
from .keypoints import ImagePoses, stack_people
from .pose_values import (
    MAX_POSES_BYTES,
    MAX_POSES_IMAGES,
    _map_people,
    _name,
    _parse_image,
    _parse_person,
    _show,
    _show_name,
    _side,
    _too_many,
    _too_many_images,
)


def _stamp(path: Path) -> tuple | None:
    try:
        st = path.stat()
    except OSError:
        return None  # JsonStream.open says why
    return st.st_size, st.st_mtime_ns


class PosesFile:
    """The good images of a poses file (open_poses), in its order: names and people counts in hand, each image's
    keypoints parsed again from the file when it is wanted (iteration, reader()), so a run holds a name and a count
    per image, not every person's arrays (0.25 kB a person: 345 MB for a 512 MiB file of 100 people an image). COCO
    inputs: _CocoPoses below; entries already in memory: PosesFile.of. A file changed (or gone) since it was checked
    stops the reading (errors.InputChanged) rather than being read as something else."""

    def __init__(self, path: Path | None, names: list[str], people: list[int], entries: list | None = None,
                 images_at: int | None = None, layout: str | None = None, stamp: tuple | None = None):
        self.path, self.names, self.people = path, names, people
        self._entries, self._images_at, self._layout, self._stamp = entries, images_at, layout, stamp

    @classmethod
    def of(cls, entries: list[ImagePoses]) -> "PosesFile":
        """Entries already in memory."""
        return cls(None, [e.name for e in entries], [e.keypoints.num_people for e in entries], entries=list(entries))

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        if self._entries is not None:
            yield from self._entries
            return
        try:
            stream = JsonStream.open(self.path, "poses file", MAX_POSES_BYTES)
        except MugError as exc:
            raise InputChanged(str(exc)) from exc
        try:
            if _stamp(self.path) != self._stamp:
                raise self._changed()
            stream.pos = self._images_at
            k = 0
            for i, img in enumerate(stream.elements()):
                try:
                    e = _parse_image(img, f"{self.path}: images[{i}]", self._layout)
                except MugError:
                    continue  # refused when the file was checked (open_poses' on_error)
                if k >= len(self.names) or (e.name, e.keypoints.num_people) != (self.names[k], self.people[k]):
                    raise self._changed()
                k += 1
                yield e
        finally:
            stream.close()
        if k != len(self.names):
            raise self._changed()

    def _changed(self) -> InputChanged:
        return InputChanged(f"{self.path}: the poses file changed while it was read; run the command again")

    def reader(self, keep: int = 64) -> "Callable[[int], ImagePoses | MugError]":
        """get(k) -> image k (or the MugError that stopped its reading), for the engine's reader threads: read on
        from the last one asked (a lock), the last `keep` kept; one asked before those reads the file again."""
        if self._entries is not None:
            return self._entries.__getitem__
        lock = threading.Lock()
        kept: OrderedDict = OrderedDict()
        state: list = [None, 0]  # the iteration in hand, the index it gives next

        def get(k: int):
            with lock:
                if k in kept:
                    return kept[k]
                if state[0] is None or k < state[1]:
                    state[:] = [iter(self), 0]
                try:
                    while state[1] <= k:
                        kept[state[1]] = next(state[0])
                        state[1] += 1
                        if len(kept) > keep:
                            kept.popitem(last=False)
                except StopIteration:
                    state[0] = None
                    return self._changed()
                except MugError as exc:
                    state[0] = None
                    return exc
                return kept[k]

        return get


class _CocoPoses(PosesFile):
    """A COCO input's images read again when wanted: each image's detections parsed from where they start in the
    file (_Found), 12 bytes a detection in hand instead of its person's arrays."""

    def __init__(self, path: Path, images: _CocoImages, kept: list[int], found: _Found, layout: str | None):
        """images: the image records; kept: the ordinals of those not refused."""
        image = np.frombuffer(found.image, np.int32)
        order = np.argsort(image, kind="stable")  # each image's detections in the file's order
        self._pos = np.frombuffer(found.pos, np.int64)[order] + found.bom
        self._at = np.searchsorted(image[order], np.arange(len(images) + 1))  # ordinal o: _pos[_at[o]:_at[o + 1]]
        del order, image
        found.starts = found.pos = found.image = None
        super().__init__(path, [images.names[o] for o in kept], [int(self._at[o + 1] - self._at[o]) for o in kept],
                         stamp=_stamp(path))
        images.ids = images.refused = images.packed = None  # where() needs the keys, names and records alone
        self._images, self._kept, self._layout = images, np.asarray(kept, np.int32), layout

    def __iter__(self):
        get = self.reader()
        for k in range(len(self)):
            e = get(k)
            if isinstance(e, MugError):
                raise e
            yield e

    def reader(self, keep: int = 0) -> "Callable[[int], ImagePoses | MugError]":
        lock = threading.Lock()

        def get(k: int):
            ordinal = int(self._kept[k])
            where, size = self._images.where(ordinal), self._images.size(ordinal)
            with lock:
                try:
                    if _stamp(self.path) != self._stamp:
                        return self._changed()
                    with open(self.path, "rb") as fh:
                        dets = [_value_at(fh, int(p)) for p in self._pos[self._at[ordinal]:self._at[ordinal + 1]]]
                except OSError as exc:
                    return InputChanged(f"{self.path}: cannot read the poses file again ({exc.strerror})")
            try:
                people = [_parse_person(d, where, self._layout, size, xywh=True) for d in dets]
            except (MugError, TypeError, KeyError):  # it was a good detection when the file was checked
                return self._changed()
            if len(people) != self.people[k]:
                return self._changed()
            return _coco_entry(self.names[k], size, people)

        return get


_DECODER = json.JSONDecoder()


def _value_at(fh, offset: int):
    """The JSON value that starts at byte offset of an ASCII file (a COCO detection: a few hundred bytes)."""
    size = 4096
    while True:
        fh.seek(offset)
        data = fh.read(size)
        try:
            return _DECODER.raw_decode(data.decode("ascii"))[0]
        except (ValueError, UnicodeDecodeError) as exc:
            if len(data) < size or size > MAX_POSES_BYTES:
                raise OSError(0, "it changed since it was checked") from exc
            size *= 8


def _coco_id(value, where: str, what: str = "image_id"):
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise MugError(f"{where}: {what} must be an integer or a string, got {_show(value)}")
    return value


class _CocoImages:
    """A COCO file's good "images" records, ordinal by ordinal in the file's order, compactly (names, sizes and
    detection counts in arrays: ~0.2 kB an image): ids {id: ordinal}, refused (ids of records refused: their
    detections go with them, unreported), packed (the packed path: each image's people, _add_detections)."""

    def __init__(self, path: Path):
        self.path, self.ids, self.refused = path, {}, set()
        self.keys, self.names, self.packed = [], [], []
        self.record, self.width, self.height, self.count = array("i"), array("i"), array("i"), array("i")

    def add(self, i: int, key, name: str, size: tuple[int, int]) -> None:
        self.ids[key] = len(self.keys)
        self.keys.append(key)
        self.names.append(name)
        self.record.append(i)
        self.width.append(size[0])
        self.height.append(size[1])
        self.count.append(0)
        self.packed.append(None)

    def __len__(self) -> int:
        return len(self.keys)

    def where(self, o: int) -> str:
        return f"{self.path}: images[{self.record[o]}] (id {_show(self.keys[o])}, {_show_name(self.names[o])})"

    def size(self, o: int) -> tuple[int, int]:
        return self.width[o], self.height[o]

    def kept(self, reject) -> list[int]:
        """The ordinals of the images not refused for more than MAX_PEOPLE detections (those rejected)."""
        out = []
        for o, count in enumerate(self.count):
            if count > MAX_PEOPLE:
                reject(_too_many(self.where(o), count))
            else:
                out.append(o)
        return out


def _coco_images(records, images_path: Path, reject) -> _CocoImages:
    """A COCO file's "images" records (any iterable: a list, or a stream's elements) -> _CocoImages."""
    images = _CocoImages(images_path)
    for i, rec in enumerate(records):
        if i >= MAX_POSES_IMAGES:
            raise _too_many_images(images_path)
        where = f"{images_path}: images[{i}]"
        try:
            if not isinstance(rec, dict):
                raise MugError(f'{where}: must be an object {{"id", "file_name", "width", "height"}}, '
                               f"got {_show(rec)}")
            key = _coco_id(rec.get("id"), where, "id")
            if key in images.ids or key in images.refused:
                raise MugError(f"{where}: id {_show(key)} appears twice; give each image its own id")
            images.refused.add(key)  # until the record proves good
            name = _name(rec.get("file_name"), f"{where} (id {_show(key)})")
            where = f"{where} (id {_show(key)}, {_show_name(name)})"
            size = (_side(rec.get("width"), f"{where}.width"), _side(rec.get("height"), f"{where}.height"))
            images.add(i, key, name, size)
            images.refused.discard(key)
        except MugError as exc:
            reject(exc)
    return images


def _add_detections(results, images: _CocoImages, images_path: Path, path: Path, layout: str | None,
                    reject, starts=None, found=None) -> None:
    """COCO keypoint results (any iterable) -> each person added to its image (at most MAX_PEOPLE kept: an image
    with more is refused later, _CocoImages.kept). With found (_Found): each good detection's position (from starts,
    the element positions JsonStream.elements records) and image ordinal kept instead of its person."""
    for k, det in enumerate(results):
        where = f"{path}: [{k}]"
        try:
            if not isinstance(det, dict) or "image_id" not in det or "keypoints" not in det:
                raise MugError(f'{where}: a COCO result needs "image_id" and "keypoints", got {_show(det)}')
            key = _coco_id(det["image_id"], where)
            if key in images.refused:
                continue
            if key not in images.ids:
                raise MugError(f"{where}: image_id {_show(key)} is not in {images_path}")
            o = images.ids[key]
            images.count[o] += 1
            if images.count[o] > MAX_PEOPLE:  # the image is refused at the end; no need to keep more of its people
                continue
            rows, name, pscore, box = _parse_person(det, f"{where} (image_id {_show(key)})", layout, images.size(o),
                                                    xywh=True)
            if found is not None:
                found.pos.append(starts[k])
                found.image.append(o)
                continue
            # one array a person (rows, box, score): 0.55 kB, not the 1.3 kB of the parsed arrays
            if images.packed[o] is None:
                images.packed[o] = []
            images.packed[o].append((np.concatenate([rows.ravel(), box, [np.nan if pscore is None else pscore]]),
                                     name))
        except MugError as exc:
            reject(exc)


def _coco_entry(name: str, size: tuple[int, int], people: list) -> ImagePoses:
    """A COCO image's ImagePoses from its _parse_person people (the layout theirs when they agree, else coco17)."""
    names = {p[1] for p in people}
    return ImagePoses(name, size[0], size[1], stack_people(_map_people(people)),
                      layout=names.pop() if len(names) == 1 else "coco17")


def _coco_out(images: _CocoImages, reject) -> list[ImagePoses]:
    out = []
    for o in images.kept(reject):
        packed, images.packed[o] = images.packed[o] or [], None  # each image's packed people freed as it is made
        people = []
        for row, layout in packed:
            pscore = float(row[-1])
            people.append((row[:-5].reshape(-1, 3), layout, None if np.isnan(pscore) else pscore, row[-5:-1]))
        out.append(_coco_entry(images.names[o], images.size(o), people))
    return out


class _Found:
    """Where a COCO file's good detections start (starts: every element's character position, from
    JsonStream.elements) and the ordinal of the image each names: what _CocoPoses reads them again from. Only for an
    ASCII file (of: None otherwise), where a character position is a byte offset (bom: the bytes of a UTF-8 BOM)."""

    def __init__(self, bom: int):
        self.bom, self.starts, self.pos, self.image = bom, array("q"), array("q"), array("i")

    @classmethod
    def of(cls, path: Path) -> "_Found | None":
        bom = 0
        try:
            with open(path, "rb") as fh:
                while block := fh.read(1 << 20):
                    if not bom and fh.tell() == len(block) and block.startswith(b"\xef\xbb\xbf"):
                        bom, block = 3, block[3:]
                    if not block.isascii():
                        return None
        except OSError:
            return None  # the stream says why
        return cls(bom)


def _coco_file(path: Path, images: _CocoImages, found: "_Found | None", layout: str | None,
               reject) -> "PosesFile":
    """A COCO input's images: read again detection by detection when wanted (_CocoPoses), or, when their positions
    are not kept (not ASCII, or the annotations before the images), made now (_coco_out)."""
    if found is None:
        return PosesFile.of(_coco_out(images, reject))
    return _CocoPoses(path, images, images.kept(reject), found, layout)


def _read_coco_images(images_path: Path, reject) -> _CocoImages:
    """_coco_images of the "images" records of a COCO-style file, read as they stream by (its other keys,
    "annotations" among them, streamed past)."""
    stream = JsonStream.open(images_path, "COCO image list", MAX_POSES_BYTES)
    images = None
    try:
        if stream.peek() != "{":
            stream.value()
            stream.end()
        else:
            for key in stream.members():
                if key == "images" and stream.peek() == "[":
                    images = _coco_images(stream.elements(), images_path, reject)
                else:
                    stream.skip()
            stream.end()
    finally:
        stream.close()
    if images is None:
        raise MugError(f'{images_path}: expected a COCO-style file with '
                       '"images": [{"id", "file_name", "width", "height"}]')
    return images
