"""The package's shape: no import cycles, modules of a readable size, models shipped as package data, the public
API, and the shipped network's outputs on the example file unchanged by the reorganisation."""
import ast
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO

PKG = REPO / "mugcli"
MAX_LINES = 450  # "~400 lines": a little slack, no 600-line modules


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every mugcli module `path` imports, at module level or inside a function (both can close a cycle)."""
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("mugcli")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("mugcli"):
                continue
            for a in node.names:  # `from . import export` imports the module mugcli.export
                out.add(f"{mod}.{a.name}" if (PKG.parent / f"{mod}.{a.name}".replace(".", "/")).with_suffix(".py")
                        .exists() else mod)
    return out - {me}


def test_no_import_cycles():
    graph = {_module_name(p): _imports(p) for p in PKG.rglob("*.py")}
    graph = {m: {d for d in deps if d in graph} for m, deps in graph.items()}
    # a package's __init__ is imported with any of its modules: only cycles between modules count
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if d == m.rsplit(".", 1)[0] or m == d.rsplit(".", 1)[0]:
                continue
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_cycle_finder_finds_a_cycle(tmp_path, monkeypatch):
    """The test above can fail: a two-module cycle through a function-level import is found."""
    a, b = tmp_path / "mugcli" / "a.py", tmp_path / "mugcli" / "b.py"
    a.parent.mkdir()
    a.write_text("from .b import x\n")
    b.write_text("def f():\n    from . import a\n")
    me = sys.modules[__name__]
    monkeypatch.setattr(me, "REPO", tmp_path)
    monkeypatch.setattr(me, "PKG", tmp_path / "mugcli")
    with pytest.raises(AssertionError, match="import cycle"):
        test_no_import_cycles()


def test_modules_stay_readable():
    long = {str(p.relative_to(REPO)): n for p in PKG.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, long


def test_shipped_models_are_package_data_with_recorded_sha256():
    from mugcli import models

    for name, digest in models.SHA256.items():
        assert (models.MODELS_DIR / name).is_file()
        assert models.file_sha256(models.MODELS_DIR / name) == digest, f"{name}: update models.SHA256"
    assert not list(models.MODELS_DIR.glob("*.pt"))  # training-only weights stay out of the package


def test_a_damaged_shipped_model_is_refused(tmp_path, monkeypatch):
    """A flipped byte in a shipped file (here a copy of the body assets) is caught by its sha256 at load."""
    from mugcli import models
    from mugcli.body import load_body_assets
    from mugcli.errors import MugError

    data = bytearray((models.MODELS_DIR / "body_assets.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "body_assets.npz").write_bytes(bytes(data))
    monkeypatch.setattr(models, "MODELS_DIR", tmp_path)
    with pytest.raises(MugError, match="damaged.*reinstall"):
        load_body_assets(tmp_path / "body_assets.npz")


def test_public_api_names():
    import mugcli

    for name in mugcli.__all__:
        assert getattr(mugcli, name) is not None


@pytest.mark.slow
def test_shipped_network_outputs_are_unchanged_on_the_example(tmp_path):
    """The example file through the library gives what the shipped network gave when it was shipped
    (tests/data/example_reference.json, written by tests/data/record_references.py record_example)."""
    import mugcli
    from mugcli.poses import load_poses

    ref = json.loads((REPO / "tests" / "data" / "example_reference.json").read_text())
    entry = load_poses(REPO / "examples" / "three_people.json")[0]
    scene = mugcli.reconstruct_poses(entry.keypoints.xy, entry.keypoints.score, entry.width, entry.height,
                                     layout="mug19", intrinsics=entry.intrinsics, name=entry.name)
    np.testing.assert_allclose([p.root for p in scene.people], ref["roots"], rtol=1e-4, atol=2e-4)
    np.testing.assert_allclose([p.depth_measure for p in scene.people], ref["depth_measure"], rtol=1e-4, atol=2e-6)
    np.testing.assert_allclose([p.joints for p in scene.people], ref["joints"], rtol=1e-4, atol=2e-4)
    for p, v in zip(scene.people, ref["vertices"]):
        assert len(p.vertices) == v["n"]
        np.testing.assert_allclose(p.vertices[:5], v["first"], rtol=1e-4, atol=2e-4)
        np.testing.assert_allclose(p.vertices.mean(0), v["mean"], rtol=1e-4, atol=2e-4)
    folder = mugcli.write(scene, tmp_path, fmt="glb")
    res = json.loads((folder / "result.json").read_text())
    assert res["mesh_axes"] == "opengl" and sorted(p.name for p in folder.iterdir()) == [
        "person_00.glb", "person_01.glb", "person_02.glb", "result.json", "scene.glb"]
