"""Speed of the MUG network alone under onnxruntime (no 2D stage): median ms for one scene of N people.

    python benchmarks/bench_net.py mugcli/models/mug.onnx [other.onnx ...] --people 4 --threads 2
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from mugcli.body import DEFAULT_ASSETS, load_body_assets
from mugcli.graph.features import build_scene_graph
from mugcli.runtime import MugSession


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("models", nargs="+")
    ap.add_argument("--people", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=20)
    args = ap.parse_args()
    assets = load_body_assets(DEFAULT_ASSETS)
    rng = np.random.default_rng(0)
    xy = rng.uniform(100, 900, (args.people, 19, 2)).astype(np.float32)
    graph = build_scene_graph(xy, np.ones((args.people, 19), np.float32), 1280, 960, assets)
    for path in args.models:
        net = MugSession(path, threads=args.threads)
        for _ in range(3):
            net(graph)
        times = []
        for _ in range(args.runs):
            t = time.perf_counter()
            net(graph)
            times.append(time.perf_counter() - t)
        print(f"{path}: {args.people} people, {args.threads} threads: median {1000 * np.median(times):.1f} ms, "
              f"min {1000 * min(times):.1f} ms over {args.runs} runs")


if __name__ == "__main__":
    main()
