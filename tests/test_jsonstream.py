"""jsonfile.JsonStream read from a file a chunk at a time: the same values and the same errors (line numbers too) as
from the whole text, whatever the chunk size, with only the values in hand kept in memory."""
import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mugcli.errors import MugError
from mugcli.jsonfile import JsonStream
from mugcli.poses import load_poses

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
FUZZ = settings(max_examples=120, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

scalars = st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.floats(allow_nan=False) \
    | st.text(alphabet=st.characters(codec="utf-8"), max_size=6)
values = st.recursive(scalars, lambda kids: st.lists(kids, max_size=4) | st.dictionaries(
    st.text(alphabet="abé€😀", max_size=3), kids, max_size=4), max_leaves=20)


@pytest.fixture
def small_chunks(monkeypatch):
    def use(chunk: int, margin: int = 64):  # longer than any number or word (production: 64 KiB)
        monkeypatch.setattr(JsonStream, "CHUNK", chunk)
        monkeypatch.setattr(JsonStream, "MARGIN", margin)
    return use


def _outcome(stream: JsonStream):
    try:
        v = list(stream.elements()) if stream.peek() == "[" else stream.value()
        stream.end()
        return "ok", v
    except MugError as exc:
        return "error", str(exc)


@FUZZ
@given(doc=values, indent=st.sampled_from([None, 0, 2]), bom=st.booleans(), chunk=st.sampled_from([1, 2, 3, 7, 50]),
       cut=st.sampled_from([None, 0.3, 0.9]))
def test_file_read_in_chunks_gives_what_the_whole_text_gives(tmp_path, small_chunks, doc, indent, bom, chunk, cut):
    text = json.dumps(doc, indent=indent, ensure_ascii=False)
    if cut is not None:  # a file cut short: the same error either way
        text = text[: int(len(text) * cut)]
    path = tmp_path / "doc.json"
    path.write_bytes(("\ufeff" if bom else "").encode() + text.encode())
    whole = _outcome(JsonStream(text, path, "poses file"))
    small_chunks(chunk)
    stream = JsonStream.open(path, "poses file", 2**20)
    assert _outcome(stream) == whole


def test_a_long_list_is_read_with_a_bounded_buffer(tmp_path, small_chunks):
    items = [{"name": f"im{i:05d}", "v": list(range(i % 7))} for i in range(3000)]
    path = tmp_path / "big.json"
    path.write_text(json.dumps(items))
    small_chunks(256, 64)
    stream = JsonStream.open(path, "poses file", 2**30)
    longest = 0
    out = []
    for e in stream.elements():
        out.append(e)
        longest = max(longest, len(stream.buf))
    stream.end()
    assert out == items
    assert path.stat().st_size > 100_000 and longest < 2_000  # a few chunks, not the file


def test_rewinding_to_a_passed_position_reads_the_file_again(tmp_path, small_chunks):
    doc = {"images": [{"name": f"a{i}", "x": "é" * i} for i in range(200)], "layout": "coco17"}
    path = tmp_path / "d.json"
    path.write_text(json.dumps(doc, ensure_ascii=False, indent=1))
    small_chunks(64, 16)
    stream = JsonStream.open(path, "poses file", 2**20)
    keys = []
    for key in stream.members():
        keys.append(key)
        if key == "images":
            at = stream.pos
            stream.skip()
            assert stream.off > at  # dropped from the buffer
            saved = stream.pos
            stream.pos = at
            assert list(stream.elements()) == doc["images"]
            assert stream.pos == saved
        else:
            assert stream.value() == "coco17"
    stream.end()
    assert keys == ["images", "layout"]


def test_a_fresh_stream_set_to_a_later_position_reads_on_to_it(tmp_path, small_chunks):
    doc = {"head": ["é" * 300] * 5, "images": [{"name": f"a{i}", "x": "é€" * i} for i in range(100)]}
    path = tmp_path / "d.json"
    path.write_text(json.dumps(doc, ensure_ascii=False, indent=1))
    small_chunks(64, 16)
    first = JsonStream.open(path, "poses file", 2**20)
    for key in first.members():
        if key == "images":
            at = first.peek() and first.pos
            break
        first.skip()
    first.close()
    again = JsonStream.open(path, "poses file", 2**20)  # a new handle: nothing of the file read but its first chunk
    again.pos = at
    assert at > 1000 and list(again.elements()) == doc["images"]


def test_search_finds_a_key_beyond_the_buffer_and_across_chunk_ends(tmp_path, small_chunks):
    path = tmp_path / "d.json"
    body = "[" + ",".join(["1"] * 5000) + "]"
    path.write_text('{"a": ' + body + ', "annotations" :[]}')
    small_chunks(100, 20)
    stream = JsonStream.open(path, "poses file", 2**20)
    key = re.compile(r'"annotations"\s*:')
    assert stream.search(key) and stream.search(key, stream.pos)
    assert not stream.search(re.compile(r'"layout"\s*:'))
    for _ in stream.members():
        stream.skip()
    assert not stream.search(key, stream.pos)  # behind us now


def test_bad_utf8_after_the_first_chunk_names_its_byte(tmp_path, small_chunks):
    path = tmp_path / "d.json"
    data = b'["' + b"a" * 300 + b'\xff"]'
    path.write_bytes(data)
    small_chunks(64)
    kind, msg = _outcome(JsonStream.open(path, "poses file", 2**20))
    assert kind == "error" and re.search(r"not UTF-8 text \(byte 302\)", msg), msg


def test_a_file_larger_than_the_limit_is_refused(tmp_path):
    path = tmp_path / "d.json"
    path.write_text("[" + "1," * 1000 + "1]")
    with pytest.raises(MugError, match="larger than"):
        JsonStream.open(path, "poses file", 100)


@pytest.mark.parametrize("chunk", [3, 40, 1 << 20])
def test_poses_files_load_the_same_read_in_chunks(tmp_path, small_chunks, chunk):
    """Our schema with "layout" after the images (read again), and a COCO dataset file."""
    doc = json.loads((EXAMPLES / "three_people.json").read_text())
    after = tmp_path / "after.json"
    after.write_text(json.dumps({"images": doc["images"] * 3, "note": "x" * 500, "layout": "coco17"}, indent=1))
    img = doc["images"][0]
    coco = tmp_path / "coco.json"
    anns = [{"image_id": 7, "category_id": 1, "num_keypoints": 17, "score": 0.9,
             "keypoints": np.ravel([[x, y, 2] for x, y, _ in p["keypoints"]]).tolist()} for p in img["people"]]
    coco.write_text(json.dumps({"images": [{"id": 7, "file_name": "a.jpg", "width": img["width"],
                                            "height": img["height"]}], "annotations": anns}))
    expected = [load_poses(p) for p in (after, coco)]
    small_chunks(chunk, 8)
    for p, want in zip((after, coco), expected):
        got = load_poses(p)
        assert [e.name for e in got] == [e.name for e in want]
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a.keypoints.xy, b.keypoints.xy)
            assert a.layout == b.layout and (a.width, a.height) == (b.width, b.height)
