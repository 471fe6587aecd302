"""The README's two pictures, made by the current code: `mug infer --preview` on a public-domain photo and on the
shipped poses example.

    pip install scikit-image   # only for its public-domain sample photo (NASA: the astronaut Eileen Collins)
    python tools/readme_pictures.py            # writes docs/images/astronaut_preview.jpg, three_people_preview.jpg
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "images"


def main() -> None:
    import skimage.data

    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        photo = Path(tmp) / "astronaut.png"
        cv2.imwrite(str(photo), skimage.data.astronaut()[..., ::-1])
        mug = [sys.executable, "-m", "mugcli.cli"]
        subprocess.run(mug + ["infer", str(photo), "--out", tmp, "--preview", "--format", "none"], check=True)
        subprocess.run(mug + ["infer", "--poses", str(REPO / "examples" / "three_people.json"), "--out", tmp,
                              "--preview", "--format", "none"], check=True)
        for name in ("astronaut", "three_people"):
            shutil.copyfile(Path(tmp) / name / "preview.jpg", OUT / f"{name}_preview.jpg")
            print("wrote", OUT / f"{name}_preview.jpg")


if __name__ == "__main__":
    main()
