"""What start-up costs and what onnxruntime's load options buy: each shipped model loaded in a fresh process.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 5]

For each model and each way of loading it — the graph optimisation level (all, extended, basic, none) and a
model saved already optimised (`SessionOptions.optimized_model_filepath`, written once beforehand into a temporary
folder) — a fresh Python process imports onnxruntime, creates the session (timed) and runs it once and then five
times on a zero input of its own shape (timed: the first run and the median of the others), so a lighter load
that costs speed later shows. Also the import times of `mugcli.cli` and onnxruntime. Medians over --repeats
processes, interleaved; the load average is printed, as these are small times on a shared machine.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from mugcli.models import MODELS_DIR

MODELS = ("mug.onnx", "movenet_multipose.onnx", "ssdlite_person.onnx", "pose_landmark_full.onnx")
LEVELS = ("all", "extended", "basic", "none")

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy as np
import onnxruntime as ort
t_import = time.perf_counter() - t0
path, level, save = sys.argv[1], sys.argv[2], sys.argv[3]
opts = ort.SessionOptions()
opts.intra_op_num_threads = 2
opts.inter_op_num_threads = 1
opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
opts.log_severity_level = 3
opts.graph_optimization_level = {"all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED, "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "none": ort.GraphOptimizationLevel.ORT_DISABLE_ALL}[level]
if save != "-":
    opts.optimized_model_filepath = save
t0 = time.perf_counter()
s = ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
t_load = time.perf_counter() - t0
def dim(d, name):
    if isinstance(d, int):
        return d
    return {"N": 4, "K": 4}.get(str(d), 4 if "laplacian" not in name else 76)
feed = {}
for i in s.get_inputs():
    shape = [dim(d, i.name) for d in i.shape]
    dtype = {"tensor(float)": np.float32, "tensor(int32)": np.int32, "tensor(uint8)": np.uint8,
             "tensor(int64)": np.int64}[i.type]
    feed[i.name] = np.zeros(shape, dtype)
t0 = time.perf_counter(); s.run(None, feed); t_first = time.perf_counter() - t0
runs = []
for _ in range(5):
    t0 = time.perf_counter(); s.run(None, feed); runs.append(time.perf_counter() - t0)
runs.sort()
print(json.dumps({"import": t_import, "load": t_load, "first": t_first, "run": runs[2]}))
"""


def child(path: Path, level: str, save: str = "-") -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), level, save], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def import_seconds(module: str) -> float:
    code = f"import time; t=time.perf_counter(); import {module}; print(time.perf_counter()-t)"
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench_startup_"))
    ways = [(lv, "-") for lv in LEVELS] + [("saved", "saved")]
    rows: dict[tuple[str, str], list[dict]] = {}
    for name in MODELS:  # the optimised copies, written once
        child(MODELS_DIR / name, "all", str(tmp / name))
    for _ in range(args.repeats):
        for name in MODELS:
            for level, how in ways:
                if how == "saved":  # the saved optimised model, loaded with optimisations off
                    got = child(tmp / name, "none")
                else:
                    got = child(MODELS_DIR / name, level)
                rows.setdefault((name, level), []).append(got)
    imports = {m: statistics.median(import_seconds(m) for _ in range(args.repeats))
               for m in ("onnxruntime", "cv2", "mugcli.cli", "mugcli.app")}
    print(f"{os.cpu_count()} cores, load average {load0:.1f} before / {os.getloadavg()[0]:.1f} after; medians of "
          f"{args.repeats} fresh processes; 2 threads; ms")
    print("| model | load option | session load | first run | later run |")
    print("|---|---|---|---|---|")
    for (name, level), got in rows.items():
        med = {k: 1000 * statistics.median(g[k] for g in got) for k in ("load", "first", "run")}
        print(f"| {name} | {level} | {med['load']:.0f} | {med['first']:.1f} | {med['run']:.1f} |")
    print("| import | seconds |")
    print("|---|---|")
    for m, s in imports.items():
        print(f"| `import {m}` | {s:.2f} |")


if __name__ == "__main__":
    main()
