"""Throughput of `mug infer --engine ray` with 1 and 2 actors against the local engine, in one process and run.

    .venv/bin/python benchmarks/bench_ray.py [--images ../shared/data/images] [--copies 200] [--format obj]

Two sources: the shared photos (recursive) and a flat folder of `--copies` copies of them (made in a temporary
folder). Each engine writes into its own temporary --out. Ray runs on one in-process instance (ray.init once, its
start-up timed apart); a Ray row's seconds include its actors' start-up (sessions loaded once per actor), shown
apart as "first result"; the local row's run excludes loading its sessions (wall includes it).
images/s = images done / the run's seconds (app.Report.seconds).
"""
from __future__ import annotations

import argparse
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path

from mugcli import app, distributed
from mugcli.images import list_images
from mugcli.runtime import DEFAULT_THREADS

REPO = Path(__file__).resolve().parents[1]


def make_copies(photos: list[Path], n: int, folder: Path) -> Path:
    folder.mkdir(parents=True)
    for i in range(n):
        src = photos[i % len(photos)]
        shutil.copyfile(src, folder / f"{i:04d}_{src.stem}{src.suffix}")
    return folder


def timed(run) -> tuple[app.Report, float | None]:
    """(report, seconds from the start to the first record) of one engine run."""
    t0, first = time.time(), []
    report = run(lambda rec: first or first.append(time.time() - t0))
    return report, (first[0] if first else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=Path, default=REPO.parent / "shared" / "data" / "images")
    ap.add_argument("--copies", type=int, default=200)
    ap.add_argument("--format", default="obj")
    ap.add_argument("--batch-size", type=int, default=8)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    import ray

    photos = list_images(args.images, recursive=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_ray_"))
    rows = []
    try:
        sources = [(f"{len(photos)} photos", args.images)]
        if args.copies:
            sources.append((f"{args.copies} copies", make_copies(photos, args.copies, tmp / "copies")))
        t0 = time.time()
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        init_s = time.time() - t0
        cpus = ray.cluster_resources()["CPU"]
        for label, src in sources:
            n_out = len(rows)

            def local(on_record, src=src, n_out=n_out):
                job = app.InferJob(out=tmp / f"out{n_out}", fmt=args.format)
                return app.run_images(job, app.Worker(job), [src], recursive=True, on_record=on_record)

            t0 = time.time()
            report, first = timed(local)
            rows.append((label, f"local ({DEFAULT_THREADS} threads)", report, first, time.time() - t0))
            for workers in (1, 2):
                plan = distributed.plan_actors(cpus, workers=workers)
                job = app.InferJob(out=tmp / f"out{len(rows)}", fmt=args.format)
                t0 = time.time()
                report, first = timed(lambda on_record, job=job, workers=workers, src=src: distributed.run(
                    job, [src], workers=workers, batch_size=args.batch_size, recursive=True, on_record=on_record))
                rows.append((label, f"ray, {workers} actor{'s' * (workers > 1)} ({plan.cpus:g} CPU, "
                             f"{plan.threads} thread)", report, first, time.time() - t0))
        ray.shutdown()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{os.cpu_count()} cores, ray.init {init_s:.1f} s (not in the rows), --format {args.format}, "
          f"batch size {args.batch_size}")
    print("| source | engine | images | people | first result s | run s | wall s | images/s |")
    print("|---|---|---|---|---|---|---|---|")
    for label, engine, r, first, wall in rows:
        print(f"| {label} | {engine} | {r.done} | {r.people} | {first or 0:.1f} | {r.seconds:.1f} | {wall:.1f} | "
              f"{r.done / r.seconds:.2f} |")


if __name__ == "__main__":
    main()
