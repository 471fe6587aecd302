"""runtime.create_session's cache of onnxruntime's optimised copies of the shipped models: made on the first load,
loaded after, the same outputs; a damaged copy, an unwritable cache and the switch "off" all fall back to the
shipped file."""
import numpy as np
import pytest

from mugcli import runtime
from mugcli.models import MODELS_DIR

MOVENET = MODELS_DIR / "movenet_multipose.onnx"


@pytest.fixture
def loads(monkeypatch):
    """The files onnxruntime was asked to load, in order."""
    seen = []
    real = runtime._session

    def spy(ort, path, opts):
        seen.append(path)
        return real(ort, path, opts)

    monkeypatch.setattr(runtime, "_session", spy)
    return seen


def _run(sess) -> np.ndarray:
    inp = sess.get_inputs()[0]
    shape = [d if isinstance(d, int) else 1 for d in inp.shape]
    x = np.random.default_rng(0).integers(0, 255, shape).astype(np.int32 if "int" in inp.type else np.float32)
    return sess.run(None, {inp.name: x})[0]


def test_first_load_makes_the_copy_the_next_loads_it(tmp_path, monkeypatch, loads):
    monkeypatch.setenv("MUG_CACHE_DIR", str(tmp_path))
    first = runtime.create_session(MOVENET, 1)
    (copy,) = list(tmp_path.glob("ort-*/*movenet_multipose.onnx"))
    assert loads == [MOVENET]
    second = runtime.create_session(MOVENET, 1)
    assert loads[-1] == copy
    monkeypatch.setenv("MUG_CACHE_DIR", "off")
    plain = runtime.create_session(MOVENET, 1)
    assert loads[-1] == MOVENET and not list(tmp_path.glob("ort-*/.*"))  # no temporary file left
    np.testing.assert_allclose(_run(second), _run(plain), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(_run(first), _run(plain), rtol=1e-5, atol=1e-5)


def test_a_new_copy_removes_the_copies_of_other_versions(tmp_path, monkeypatch, loads):
    """An upgraded model (another sha256) makes its copy and removes the old version's; other models' stay."""
    monkeypatch.setenv("MUG_CACHE_DIR", str(tmp_path))
    runtime.create_session(MOVENET, 1)
    (copy,) = list(tmp_path.glob("ort-*/*movenet_multipose.onnx"))
    stale = copy.with_name("0123456789abcdef-movenet_multipose.onnx")
    other = copy.with_name("0123456789abcdef-mug.onnx")
    stale.write_bytes(b"an older version's copy")
    other.write_bytes(b"another model's copy")
    copy.unlink()
    runtime.create_session(MOVENET, 1)
    assert copy.is_file() and not stale.exists() and other.exists()


def test_a_damaged_copy_is_dropped_and_made_again(tmp_path, monkeypatch, loads):
    monkeypatch.setenv("MUG_CACHE_DIR", str(tmp_path))
    runtime.create_session(MOVENET, 1)
    (copy,) = list(tmp_path.glob("ort-*/*movenet_multipose.onnx"))
    copy.write_bytes(b"not a model")
    sess = runtime.create_session(MOVENET, 1)
    assert loads[-2:] == [copy, MOVENET]
    assert _run(sess).shape[0] == 1
    assert copy.stat().st_size > 1000  # made again from the shipped file


def test_an_unwritable_cache_runs_without_it(tmp_path, monkeypatch, loads):
    blocker = tmp_path / "file"
    blocker.write_text("in the way")
    monkeypatch.setenv("MUG_CACHE_DIR", str(blocker / "cache"))
    sess = runtime.create_session(MOVENET, 1)
    assert _run(sess).shape[0] == 1 and loads[-1] == MOVENET
