"""Throughput of `mug infer --engine ray` with 1 and 2 actors against the local engine, in one process and run.

    .venv/bin/python benchmarks/bench_ray.py [--images ../shared/data/images] [--copies 200] [--format obj]
    .venv/bin/python benchmarks/bench_ray.py --nodes 1 2 3 [--copies 60]   # a cluster of N single-CPU nodes

With --nodes, each N starts a cluster of N single-CPU nodes simulated on this machine (ray.cluster_utils.Cluster,
every node and the driver on 127.0.0.1, asserted) and runs the Ray engine on the copies; images/s per N.

Two sources: the shared photos (recursive) and a flat folder of `--copies` copies of them (made in a temporary
folder). Each engine writes into its own temporary --out. Ray runs on one in-process instance (ray.init once, its
start-up timed apart); a Ray row's seconds include its actors' start-up (sessions loaded once per actor), shown
apart as "first result"; the local row's run excludes loading its sessions (wall includes it).
images/s = images done / the run's seconds (app.Report.seconds); steady images/s leaves out the first and the last
quarter of the records (start-up, the pool's tail).
"""
from __future__ import annotations

import argparse
import logging
import math
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from mugcli import app, distributed
from mugcli import engine as local_engine
from mugcli.images import list_images
from mugcli.runtime import DEFAULT_THREADS

REPO = Path(__file__).resolve().parents[1]
MIN_STEADY = 50
"""Records a run needs for a steady rate (fewer arrive in a few bursts of a batch each)."""


def make_copies(photos: list[Path], n: int, folder: Path) -> Path:
    folder.mkdir(parents=True)
    for i in range(n):
        src = photos[i % len(photos)]
        shutil.copyfile(src, folder / f"{i:04d}_{src.stem}{src.suffix}")
    return folder


def timed(run) -> tuple[app.Report, float, float]:
    """(report, seconds from the start to the first record, steady images/s) of one engine run; steady: the
    records between the first and the last quarter of the run, over the time between them."""
    t0, stamps = time.time(), []
    report = run(lambda rec: stamps.append(time.time() - t0))
    a, b = len(stamps) // 4, 3 * len(stamps) // 4
    steady = (b - a) / (stamps[b] - stamps[a]) if len(stamps) >= MIN_STEADY and stamps[b] > stamps[a] else float("nan")
    return report, (stamps[0] if stamps else float("nan")), steady


def _loopback(ray) -> None:
    addresses = {n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]}
    if addresses != {"127.0.0.1"}:
        raise SystemExit(f"Ray's nodes are not on loopback: {addresses}")


def cluster_rows(args, src: Path) -> None:
    """images/s of the Ray engine on clusters of 1, 2, 3 … single-CPU nodes (one actor a node)."""
    import ray
    from ray.cluster_utils import Cluster

    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; --format {args.format}, {args.copies} "
          f"images, median of {args.repeats} runs; the cluster's start is not in the rows")
    print("| nodes (1 CPU each) | actors | images | run s | images/s |")
    print("|---|---|---|---|---|")
    for n in args.nodes:
        c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
        for _ in range(n - 1):
            c.add_node(num_cpus=1)
        c.wait_for_nodes()
        ray.init(address=c.address, log_to_driver=False, logging_level=logging.WARNING)
        try:
            _loopback(ray)
            plan = distributed.plan_actors(*distributed._cluster_cpus(ray))
            got = []
            for k in range(args.repeats):
                out = Path(tempfile.mkdtemp(prefix=f"bench_ray_{n}_{k}_"))
                got.append(distributed.run(app.InferJob(out=out, fmt=args.format), [src],
                                           batch_size=args.batch_size))
                shutil.rmtree(out, ignore_errors=True)
            secs = statistics.median(r.seconds for r in got)
            print(f"| {n} | {plan.actors} | {got[0].done} | {secs:.1f} | {got[0].done / secs:.2f} |")
        finally:
            ray.shutdown()
            c.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=Path, default=REPO.parent / "shared" / "data" / "images")
    ap.add_argument("--copies", type=int, default=200)
    ap.add_argument("--format", default="obj")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=2, help="rounds over all engines, interleaved; medians shown")
    ap.add_argument("--nodes", type=int, nargs="*", help="cluster sizes (single-CPU nodes) to compare instead")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # nodes on 127.0.0.1, not the machine's other address
    import ray

    if args.nodes:
        photos = list_images(args.images, recursive=True)
        tmp = Path(tempfile.mkdtemp(prefix="bench_ray_"))
        try:
            cluster_rows(args, make_copies(photos, args.copies, tmp / "copies"))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return

    photos = list_images(args.images, recursive=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_ray_"))
    runs: dict[tuple[str, str], list] = {}
    load0 = os.getloadavg()
    try:
        sources = [(f"{len(photos)} photos", args.images)]
        if args.copies:
            sources.append((f"{args.copies} copies", make_copies(photos, args.copies, tmp / "copies")))
        t0 = time.time()
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        _loopback(ray)
        init_s = time.time() - t0
        cpus = ray.cluster_resources()["CPU"]
        for _ in range(args.repeats):
            for label, src in sources:
                for workers in (None, 1, 2):  # None: the local engine
                    out = tmp / f"out{sum(map(len, runs.values()))}"
                    job = app.InferJob(out=out, fmt=args.format)
                    if workers is None:
                        engine = f"local ({DEFAULT_THREADS} threads)"
                        t0 = time.time()
                        got = timed(lambda cb, job=job, src=src: local_engine.run_images(
                            job, app.Worker(job), [src], True, on_record=cb, processes=1))
                    else:
                        plan = distributed.plan_actors(cpus, workers=workers)
                        engine = (f"ray, {workers} actor{'s' * (workers > 1)} ({plan.cpus:g} CPU, {plan.threads} "
                                  "thread each)")
                        t0 = time.time()
                        got = timed(lambda cb, job=job, src=src, w=workers: distributed.run(
                            job, [src], workers=w, batch_size=args.batch_size, recursive=True, on_record=cb))
                    runs.setdefault((label, engine), []).append((*got, time.time() - t0))
                    shutil.rmtree(out, ignore_errors=True)
        ray.shutdown()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()
    print(f"{os.cpu_count()} cores, load average {load0[0]:.1f} before / {load1[0]:.1f} after, ray.init {init_s:.1f} s "
          f"(not in the rows), --format {args.format}, batch size {args.batch_size}, median of {args.repeats} runs "
          "(range of images/s in brackets)")
    print("| source | engine | images | people | first result s | run s | wall s | images/s | steady images/s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (label, engine), got in runs.items():
        r = got[0][0]
        med = [statistics.median(g[i] for g in got) for i in (1, 2, 3)]
        rate = [g[0].done / g[0].seconds for g in got]
        print(f"| {label} | {engine} | {r.done} | {r.people} | {med[0]:.1f} | "
              f"{statistics.median(g[0].seconds for g in got):.1f} | {med[2]:.1f} | {statistics.median(rate):.2f} "
              f"[{min(rate):.2f}–{max(rate):.2f}] | {'—' if math.isnan(med[1]) else f'{med[1]:.2f}'} |")


if __name__ == "__main__":
    main()
