"""Peak memory of one `mug infer` run at the README's other bounds (the poses file's: bench_poses_memory.py).

    python benchmarks/bench_bounds.py image --mpx 150 [--preview] [--ext png]  # one photo of the pixel limit
    python benchmarks/bench_bounds.py people --people 128 [--preview] [--format glb]  # one entry of the people limit
    python benchmarks/bench_bounds.py threads --threads 256           # the thread limit, a 3-photo folder

image: examples/astronaut.jpg (or --photo) enlarged to that many pixels, 3:2, written as JPEG (or PNG, BMP, WEBP).
Each runs the command in a fresh process and prints its peak RSS (VmHWM, read at exit) and its summary line.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

RUN = ("import atexit\n"
       "atexit.register(lambda: print([int(l.split()[1]) for l in open('/proc/self/status') "
       "if l.startswith('VmHWM')][0] // 1024))\n"
       "from mugcli.cli import main; main()")


def mug(*args) -> tuple[int, str]:
    r = subprocess.run([sys.executable, "-c", RUN, "infer", *map(str, args)], capture_output=True, text=True)
    summary = [ln for ln in r.stderr.splitlines() if " images: " in ln or ln.startswith("error:")]
    return int(r.stdout.strip().splitlines()[-1]), "; ".join(summary)[:300]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["image", "people", "threads"])
    ap.add_argument("--mpx", type=float, default=150)
    ap.add_argument("--people", type=int, default=128)
    ap.add_argument("--threads", type=int, default=256)
    ap.add_argument("--preview", action="store_true")
    ap.add_argument("--photo", type=Path, default=Path(__file__).resolve().parents[1] / "examples" / "astronaut.jpg")
    ap.add_argument("--format", default="obj", help="the mesh files' format (mug infer --format)")
    ap.add_argument("--ext", choices=["jpg", "png", "bmp", "webp"], default="jpg")
    args = ap.parse_args()
    extra = (["--preview"] if args.preview else []) + ["--format", args.format]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.what == "image":
            w = int(math.sqrt(args.mpx * 1e6 * 1.5))
            h = int(args.mpx * 1e6 // w)
            photo = cv2.imread(str(args.photo))
            side = min(w, h)  # the photo (square or not) enlarged into the middle of a grey 3:2 frame
            img = np.full((h, w, 3), 110, np.uint8)
            sh, sw = photo.shape[:2]
            s = side / max(sh, sw)
            big = cv2.resize(photo, (round(sw * s), round(sh * s)), interpolation=cv2.INTER_LINEAR)
            y, x = (h - big.shape[0]) // 2, (w - big.shape[1]) // 2
            img[y:y + big.shape[0], x:x + big.shape[1]] = big
            del big
            cv2.imwrite(str(tmp / f"big.{args.ext}"), img)
            del img
            peak, line = mug(tmp / f"big.{args.ext}", "--out", tmp / "o", *extra)
            what = f"one {w}x{h} {args.ext.upper()} ({w * h / 1e6:.0f} Mpx, {args.photo.name} in it)"
        elif args.what == "people":
            rng = np.random.default_rng(0)
            people = []
            for k in range(args.people):
                cx, cy = 100 + 140 * (k % 16), 300 + 500 * (k // 16)
                rows = [[cx + 30 * math.sin(j) + rng.normal(), cy + 20 * j, 0.9] for j in range(17)]
                people.append({"keypoints": rows, "score": 0.9})
            (tmp / "p.json").write_text(json.dumps({"images": [{"name": "crowd.jpg", "width": 2400, "height": 4400,
                                                                 "people": people}]}))
            peak, line = mug("--poses", tmp / "p.json", "--out", tmp / "o", *extra)
            what = f"one poses entry of {args.people} people"
        else:
            (tmp / "d").mkdir()
            for i in range(3):
                cv2.imwrite(str(tmp / "d" / f"{i}.jpg"), np.full((480, 640, 3), 60 + 40 * i, np.uint8))
            peak, line = mug(tmp / "d", "--out", tmp / "o", "--threads", args.threads, *extra[:-2], "--format", "none")
            what = f"3 photos with --threads {args.threads}"
        fmt = f", --format {args.format}" if args.what != "threads" else ""
        print(f"{what}{' with --preview' if args.preview else ''}{fmt}: peak RSS {peak} MB ({line})")


if __name__ == "__main__":
    main()
