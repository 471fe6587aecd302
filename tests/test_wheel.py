"""A real install: the wheel, built from this tree, installed into a fresh venv and run from a folder outside the
repo, does both modes of `mug infer`. Its dependencies come from the package registry (pip's cache makes this quick
after the first time); set MUG_SKIP_WHEEL_TEST=1 to leave it out offline."""
import json
import os
import subprocess
import sys
import zipfile

import cv2
import numpy as np
import pytest

from tests.conftest import REPO, SHARED_DATA

pytestmark = [pytest.mark.slow, pytest.mark.skipif(os.environ.get("MUG_SKIP_WHEEL_TEST") == "1",
                                                   reason="MUG_SKIP_WHEEL_TEST=1")]


def _run(cmd, cwd, **kw):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, **kw)
    assert r.returncode == 0, f"{cmd}: {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def test_wheel_installs_and_runs_outside_the_repo(tmp_path):
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", dist, REPO], tmp_path)
    (wheel,) = dist.glob("mugcli-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for f in ("mug.onnx", "body_assets.npz", "movenet_multipose.onnx", "ssdlite_person.onnx",
              "pose_landmark_full.onnx", "PROVENANCE.md"):
        assert f"mugcli/models/{f}" in names
    assert not [n for n in names if n.endswith(".pt")], "training-only weights must stay out of the wheel"
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", venv], tmp_path)
    py = venv / "bin" / "python"
    _run([py, "-m", "pip", "install", "-q", "--disable-pip-version-check", wheel], tmp_path, timeout=900)
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = _run([py, "-c", "import mugcli, sys; print(mugcli.__file__)"], work).stdout.strip()
    assert where.startswith(str(venv)), where  # the installed package, not this checkout
    mug = venv / "bin" / "mug"
    _run([mug, "infer", "--poses", REPO / "examples" / "three_people.json", "--out", work / "a", "--format", "glb"],
         work)
    res = json.loads((work / "a" / "three_people" / "result.json").read_text())
    assert len(res["people"]) == 3 and res["model"]["trained"]
    photo = SHARED_DATA / "images" / "mhp" / "10084.jpg"
    if not photo.is_file():
        photo = work / "drawn.jpg"
        img = np.full((360, 480, 3), 200, np.uint8)
        cv2.circle(img, (240, 120), 30, (40, 40, 40), -1)
        cv2.imwrite(str(photo), img)
    _run([mug, "infer", photo, "--out", work / "b"], work)
    res = json.loads((work / "b" / photo.stem / "result.json").read_text())
    assert res["image"]["name"] == photo.name
    if photo.parent.name == "mhp":
        assert len(res["people"]) >= 2
