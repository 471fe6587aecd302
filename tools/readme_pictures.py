"""The README's and the model card's pictures, made by the current code: `mug infer --preview` on two public-domain
photos of scikit-image and on the shipped poses example.

    pip install scikit-image   # only for its sample photos: NASA's astronaut Eileen Collins; the cameraman
    python tools/readme_pictures.py   # docs/images/astronaut_preview.jpg, camera_preview.jpg, three_people_preview.jpg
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
        photos = [Path(tmp) / "astronaut.png", Path(tmp) / "camera.png"]
        cv2.imwrite(str(photos[0]), skimage.data.astronaut()[..., ::-1])
        cv2.imwrite(str(photos[1]), skimage.data.camera())
        mug = [sys.executable, "-m", "mugcli.cli"]
        subprocess.run(mug + ["infer", *map(str, photos), "--out", tmp, "--preview", "--format", "none"], check=True)
        subprocess.run(mug + ["infer", "--poses", str(REPO / "examples" / "three_people.json"), "--out", tmp,
                              "--preview", "--format", "none"], check=True)
        for name in ("astronaut", "camera", "three_people"):
            shutil.copyfile(Path(tmp) / name / "preview.jpg", OUT / f"{name}_preview.jpg")
            print("wrote", OUT / f"{name}_preview.jpg")


if __name__ == "__main__":
    main()
