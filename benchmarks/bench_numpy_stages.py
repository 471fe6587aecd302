"""The per-image numpy work after the network, stage by stage, on photo (a) of bench_pipeline.py (4 people, one of
them seated): the placement (align.place), the seated legs (align.sit), the upsampling (BodyAssets.upsample),
result.json (export.result_to_json + json_bytes) and the bytes of the OBJ and GLB files (export.result_files).
Medians of 5 rounds of N calls, ms, one process, models loaded.

    python benchmarks/bench_numpy_stages.py [--threads 2] [--rounds 5]

To time an older checkout's code with the same inputs: `git worktree add /tmp/old <commit>` and run this file with
PYTHONPATH=/tmp/old (it prints which mugcli it imported).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_pipeline as B  # noqa: E402  (photo (a))

import mugcli  # noqa: E402
from mugcli import export  # noqa: E402
from mugcli import pipeline as P  # noqa: E402
from mugcli.app import InferJob, Worker  # noqa: E402


def per_call_ms(fn, n: int, rounds: int) -> float:
    for _ in range(3):
        fn()
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        out.append((time.perf_counter() - t) / n * 1000)
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    print(f"mugcli from {Path(mugcli.__file__).parent}")
    tmp = Path(tempfile.mkdtemp())
    path, _ = B.make_photo_a(B.DATA, tmp)
    worker = Worker(InferJob(out=tmp / "o", fmt="glb", threads=args.threads), images=True)
    calls = {}

    def capture(name):
        real = getattr(P, name)

        def wrapped(*a, **k):
            calls[name] = (real, a, k)
            return real(*a, **k)
        setattr(P, name, wrapped)

    capture("place")
    capture("sit")
    entry = worker.read(path, path.name)
    result = worker.recon.reconstruct(*worker._scene_of(entry))
    assets = worker.recon.assets
    coarse = np.stack([p.vertices[assets.coarse_index] - p.root for p in result.people]).astype(np.float32)
    names = [f"person_{i:02d}.glb" for i in range(len(result.people))]
    rows = {}
    for name, (real, a, k) in calls.items():
        rows[f"align.{name}"] = per_call_ms(lambda r=real, a=a, k=k: r(*a, **k), 50, args.rounds)
    rows["BodyAssets.upsample"] = per_call_ms(lambda: assets.upsample(coarse), 200, args.rounds)
    rows["result.json"] = per_call_ms(lambda: export.json_bytes(export.result_to_json(result, names)), 200,
                                      args.rounds)

    def obj_files():
        return sum(len(bytes(f)) for f in export.result_files(result, assets.faces, "obj").values())
    rows["OBJ files (all bytes)"] = per_call_ms(obj_files, 10, args.rounds)

    def glb_files():
        return sum(len(bytes(f)) for f in export.result_files(result, assets.faces, "glb").values())
    rows["GLB files (all bytes)"] = per_call_ms(glb_files, 20, args.rounds)
    glb_bytes = glb_files()
    seated = int(np.sum(calls["sit"][1][2])) if "sit" in calls else 0
    print(f"photo (a): {len(result.people)} people, {seated} seated; result.json "
          f"{len(export.json_bytes(export.result_to_json(result, names)))} bytes; GLB files {glb_bytes} bytes")
    for k, v in rows.items():
        print(f"{k:24s} {v:7.3f} ms")
    print(f"{'sum':24s} {sum(rows.values()):7.3f} ms")


if __name__ == "__main__":
    main()
