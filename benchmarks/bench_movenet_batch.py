"""MoveNet MultiPose: a panorama's windows in one batched call against one call each (issue 30), and, given an older
file, a single call of the shipped (batched) model against that file's.

    python benchmarks/bench_movenet_batch.py [--threads 2] [--runs 25] [--old OLD.onnx]

The panoramas are the first shared photo, mirrored and repeated (3 and 2 copies side by side: 5 and 3 windows);
each run of `MultiPoseEstimator.run` with `batches` on and off in turn (the order alternating), the first three
rounds not counted; medians. --old: the earlier file (e.g. `git show 7c943e0:mugcli/models/movenet_multipose.onnx >
/tmp/old.onnx`), the same inputs through both sessions, interleaved, 60 calls each.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

from mugcli.images import read_image
from mugcli.multipose import MULTIPOSE_PATH, MultiPoseEstimator

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "images"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=25)
    ap.add_argument("--old", type=Path, default=None)
    args = ap.parse_args()
    photos = sorted(DATA.rglob("*.jpg"))
    if not photos:
        raise SystemExit(f"{DATA}: no photos")
    img = read_image(photos[0])
    est = MultiPoseEstimator(threads=args.threads, batch_windows=True)
    for wide in (np.concatenate([img, img[:, ::-1], img], 1), np.concatenate([img, img[:, ::-1]], 1)):
        one, each = [], []
        for i in range(args.runs):
            for batched, into in ((True, one), (False, each)) if i % 2 else ((False, each), (True, one)):
                est.batches = batched
                t = time.perf_counter()
                est.run(wide)
                if i >= 3:
                    into.append(1000 * (time.perf_counter() - t))
        print(f"{args.threads} threads, {wide.shape[1]}x{wide.shape[0]}: windows in one batched call "
              f"{np.median(one):.1f} ms, one call each {np.median(each):.1f} ms")
    if args.old is None:
        return
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = args.threads
    new, old = (ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"]) for p in (MULTIPOSE_PATH,
                                                                                                  args.old))
    for w, h in ((256, 256), (480, 256), (256, 192)):
        import cv2

        x = cv2.resize(img, (w, h))[None, ..., ::-1].astype(np.int32)
        times: dict = {"new": [], "old": []}
        for i in range(63):
            for name in ("new", "old") if i % 2 else ("old", "new"):
                sess = new if name == "new" else old
                t = time.perf_counter()
                sess.run(None, {"input": x})
                if i >= 3:
                    times[name].append(1000 * (time.perf_counter() - t))
        print(f"one {w}x{h} call: shipped {np.median(times['new']):.2f} ms, {args.old.name} "
              f"{np.median(times['old']):.2f} ms")


if __name__ == "__main__":
    main()
