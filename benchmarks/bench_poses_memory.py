"""Peak memory of a poses file at a given size: the bound behind the README's "poses files of 512 MiB".

    python benchmarks/bench_poses_memory.py --mib 512 --people 100     # the issue-25 shape: 100 people an image
    python benchmarks/bench_poses_memory.py --mib 512 --people 1       # many small entries
    python benchmarks/bench_poses_memory.py --mib 512 --coco --coco-people 5   # COCO results + an image list
    python benchmarks/bench_poses_memory.py --mib 512 --infer 60       # `mug infer --poses` itself, stopped at 60 s

Writes the file into a temporary folder and, in a fresh process (its own peak: VmHWM, not ru_maxrss, which a child
inherits from its parent), either reads it as `mug infer --poses` does (poses.open_poses, then every image in turn:
names and people counts kept, one image's arrays at a time) and as load_poses does (every image's arrays kept), or
with --infer runs `mug infer --poses FILE --format npz` for that many seconds and stops it as Ctrl-C would (the
models, the batches and the writes in flight included). Prints the file's size, the entries, the seconds and the peak
RSS. The process needs ~60 MB before it reads anything (Python, numpy).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

READ = """
import sys, time
from mugcli.poses import load_poses, open_poses
t = time.time()
if sys.argv[1] == "load":
    entries = load_poses(sys.argv[2], sys.argv[3] if len(sys.argv) > 3 else None)
    people = sum(e.keypoints.num_people for e in entries)
else:
    entries = open_poses(sys.argv[2], sys.argv[3] if len(sys.argv) > 3 else None)
    people = sum(e.keypoints.num_people for e in entries)  # each image read again, one at a time
seconds = time.time() - t
hwm = [ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]
print(len(entries), people, round(seconds, 1), int(hwm) // 1024)
"""
INFER = """
import atexit, os, signal, sys, threading
def peak():
    hwm = [ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]
    os.write(2, f"PEAK {int(hwm) // 1024}\\n".encode())
atexit.register(peak)
threading.Timer(float(sys.argv[3]), lambda: os.kill(os.getpid(), signal.SIGINT)).start()
from mugcli.cli import main
main(["infer", "--poses", sys.argv[1], "--out", sys.argv[2], "--format", "npz"]
     + (["--coco-images", sys.argv[4]] if len(sys.argv) > 4 else []))
"""


def person(i: int, j: int) -> str:
    rows = ",".join(f"[{300.25 + (i + j) % 50 + 10 * (k % 2):.2f},{100.5 + 20 * k:.2f},0.9{k % 10}]" for k in range(17))
    return f'{{"keypoints":[{rows}],"score":0.9}}'


def write_ours(path: Path, target: int, people: int) -> int:
    n = 0
    with open(path, "w") as fh:
        head = '{"layout": "coco17", "images": ['
        fh.write(head)
        size = len(head) + 2  # and the closing "]}"
        while True:
            entry = (f'{{"name":"im{n:07d}.jpg","width":640,"height":480,"people":['
                     + ",".join(person(n, j) for j in range(people)) + "]}")
            if size + len(entry) + 1 > target:
                break
            fh.write(("," if n else "") + entry)
            size += len(entry) + 1
            n += 1
        fh.write("]}")
    return n


def write_coco(path: Path, meta: Path, target: int, per_image: int = 4) -> int:
    n = 0
    with open(path, "w") as fh:
        fh.write("[")
        size = 2
        while True:
            rows = ",".join(f"{300.25 + n % 50 + 10 * (k % 2):.2f},{100.5 + 20 * k:.2f},2" for k in range(17))
            det = f'{{"image_id":{n // per_image},"category_id":1,"keypoints":[{rows}],"score":0.9}}'
            if size + len(det) + 1 > target:
                break
            fh.write(("," if n else "") + det)
            size += len(det) + 1
            n += 1
        fh.write("]")
    images = [{"id": i, "file_name": f"im{i:07d}.jpg", "width": 640, "height": 480}
              for i in range(n // per_image + 1)]
    meta.write_text(json.dumps({"images": images}))
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mib", type=float, default=512, help="file size, MiB")
    ap.add_argument("--people", type=int, default=100, help="people an image (our schema)")
    ap.add_argument("--coco", action="store_true", help="COCO keypoint results + an image list")
    ap.add_argument("--coco-people", type=int, default=4, help="--coco: detections an image")
    ap.add_argument("--infer", type=float, default=None, metavar="SECONDS",
                    help="run mug infer --poses on the file for this long (then Ctrl-C) instead of reading it")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "poses.json"
        extra = []
        if args.coco:
            n = write_coco(path, Path(tmp) / "meta.json", int(args.mib * 2**20), args.coco_people)
            extra = [str(Path(tmp) / "meta.json")]
        else:
            n = write_ours(path, int(args.mib * 2**20), args.people)
        size = path.stat().st_size
        kind = (f"COCO results, {args.coco_people} people an image" if args.coco
                else f"our schema, {args.people} people an image")
        head = f"{kind}: {size / 2**20:.0f} MiB file ({n} {'detections' if args.coco else 'entries'})"
        if args.infer is not None:
            out = Path(tmp) / "out"
            r = subprocess.run([sys.executable, "-c", INFER, str(path), str(out), str(args.infer), *extra],
                               capture_output=True, text=True)
            peak = [ln.split()[1] for ln in r.stderr.splitlines() if ln.startswith("PEAK")]
            if not peak:
                sys.exit(r.stderr[-2000:])
            done = sum(1 for _ in out.glob("*/result.json"))
            print(f"{head}: mug infer --poses stopped after {args.infer:g} s with {done} images written; "
                  f"peak RSS {peak[0]} MB")
            return
        for how in ("open", "load"):
            r = subprocess.run([sys.executable, "-c", READ, how, str(path), *extra], capture_output=True, text=True)
            if r.returncode:
                sys.exit(r.stderr)
            entries, people, seconds, peak_mb = r.stdout.split()
            label = ("open_poses, images read one at a time (mug infer --poses)" if how == "open"
                     else "load_poses, every image's arrays kept")
            print(f"{head}, {label}: {entries} images, {people} people in {seconds} s; peak RSS {peak_mb} MB "
                  f"({int(peak_mb) / (size / 2**20):.2f} MB per MiB of file)")


if __name__ == "__main__":
    main()
