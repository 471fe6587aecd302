"""The README's and the model card's pictures, made by the current code: `mug infer --preview` on the two shipped
public-domain photos (examples/astronaut.jpg, examples/camera.jpg; examples/README.md) and on the shipped poses
example. One command, nothing to install beyond mugcli; rerun it whenever the network or the placement changes:

    python tools/readme_pictures.py   # docs/images/astronaut_preview.jpg, camera_preview.jpg, three_people_preview.jpg
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
OUT = REPO / "docs" / "images"
PHOTOS = ("astronaut", "camera")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        mug = [sys.executable, "-m", "mugcli.cli"]
        photos = [str(EXAMPLES / f"{name}.jpg") for name in PHOTOS]
        subprocess.run(mug + ["infer", *photos, "--out", tmp, "--preview", "--format", "none"], check=True, cwd=REPO)
        subprocess.run(mug + ["infer", "--poses", str(EXAMPLES / "three_people.json"), "--out", tmp,
                              "--preview", "--format", "none"], check=True, cwd=REPO)
        for name in (*PHOTOS, "three_people"):
            shutil.copyfile(Path(tmp) / name / "preview.jpg", OUT / f"{name}_preview.jpg")
            print("wrote", OUT / f"{name}_preview.jpg")


if __name__ == "__main__":
    main()
