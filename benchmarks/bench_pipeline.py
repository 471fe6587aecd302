"""Speed and memory of the whole `mug infer` pipeline on the CPU (issue 18 item 4): one table, medians after warm-up.

    .venv/bin/python benchmarks/bench_pipeline.py [--threads 2] [--quick] [--json-out FILE] [--data DIR]
                                                  [--copies 200]

Measured on (a) one 640x480 JPEG with 4 people and (b) the 15 photos of ../shared/data/images (recursive):
  - each stage alone, in this process: decode (images.read_image), the 2D stage (stage2d.Stage2D), graph + features
    (graph.features.build_scene_graph as pipeline.Reconstructor calls it), MUG (runtime.MugSession.__call__), upsample +
    back-projection (the rest of Reconstructor.reconstruct), each format's writer (export.result_files) and the disk
    write (outputs.write_result_folder into a temporary folder), and the whole per-image work (app.Worker); with
    --rig's parts: the fit of Anny's skeleton (rig_fit.fit_people) and the rig writers (rig_export.rig_files: rig.glb
    + BVH; target <= 20 ms a person), with the files' sizes;
  - whole processes (`mug infer`, start-up included): one photo (median of 5), its time to first result split into
    imports, model loads and work; the folder of 15 per format (median of 3: images/s, OBJ / GLB); peak RSS (os.wait4)
    of the folder runs and of a folder of --copies hard-linked copies of the 15 (memory must not grow with the folder);
  - the MUG network alone for K = 1 ... 64 people (scenes made of the real 2D people of the 15 photos, tiled);
  - the paper's 2D stage as a yardstick: HRNet-W32 256x192 (benchmarks/hrnet_yardstick.py, random weights, cached in
    cache/hrnet_w32.onnx) on the 4 person crops of photo (a), against our whole per-image pipeline on that photo and
    against a whole `mug infer` run (start-up included) over a folder of --copies-a copies of it, per image.
Photo (a): no photo of the 15 has 4 people in its ground truth (at most 3), so (a) is a composite: mhp/10084.jpg and
mhp/10112.jpg (2 + 2 people in MHP's ground truth) each fitted into one 320x480 half, saved as a JPEG (quality 95).
The machine may be shared: the load average is recorded at the start and the end.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from mugcli import export, outputs
from mugcli.app import InferJob, Worker, collect_images
from mugcli.camera import backproject, make_camera, measure_to_depth
from mugcli.constants import MIN_JOINT_SCORE
from mugcli.graph.features import MIN_PRESENT_JOINTS, build_scene_graph
from mugcli.images import exif_focal_px, read_image
from mugcli.joints import ROOT
from mugcli.models import BODY_ASSETS, MOVENET_MULTIPOSE, MUG_ONNX, file_sha256
from mugcli.multipose import multipose_windows
from mugcli.pipeline import Keypoints2D, PersonMesh, SceneResult
from mugcli.runtime import create_session

REPO = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
DATA = REPO.parent / "shared" / "data" / "images"
COMPOSITE = ("mhp/10084.jpg", "mhp/10112.jpg")
FORMATS = ("obj", "ply", "glb", "npz", "none")
KS = (1, 2, 4, 8, 16, 32, 64)
HRNET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
HRNET_STD = np.array([0.229, 0.224, 0.225], np.float32)
GNU_TIME = "/usr/bin/time" if os.access("/usr/bin/time", os.X_OK) else None
SUMMARY = re.compile(r"; ([\d.]+) s \(([\d.]+) images/s\)")

# numpy's BLAS on a small product of the pipeline (the joint regressor on one person), in a fresh process
BLAS_CHILD = r"""
import json, time
import numpy as np
from mugcli.body import load_body_assets
r = load_body_assets().regressor
v = np.random.default_rng(0).standard_normal((r.shape[1], 3)).astype(np.float32)
ts = []
for i in range(60):
    t = time.perf_counter()
    r @ v
    ts.append(time.perf_counter() - t)
print(json.dumps({"ms": 1000 * float(np.median(ts[10:]))}))
"""

# A child process that times what `mug infer PHOTO` does before and for its first result.
PLAIN_MAIN = "import sys; from mugcli.cli import main; sys.argv[0] = 'mug'; main()"  # no cli.entry: no quick exit
STARTUP_CHILD = r"""
import json, sys, time
t = [time.perf_counter()]
import mugcli.cli  # noqa
t.append(time.perf_counter())
import cv2, onnxruntime, tqdm  # noqa  (what a run imports after the CLI module)
from mugcli import app, export, images, pipeline, render, stage2d  # noqa
t.append(time.perf_counter())
from pathlib import Path
from mugcli.body import load_body_assets
load_body_assets()
t.append(time.perf_counter())
worker = app.Worker(app.InferJob(out=Path(sys.argv[2]), fmt=sys.argv[3], threads=int(sys.argv[4])))
t.append(time.perf_counter())
worker.stage
t.append(time.perf_counter())
photo = Path(sys.argv[1])
for i in range(3):
    rec = worker.process(worker.read(photo, photo.name), photo.name, (f"r{i}",))
    t.append(time.perf_counter())
print(json.dumps({"t": t, "status": rec.status, "people": rec.people}))
"""


def med(xs) -> float:
    return float(statistics.median(xs))


def timed(fn, repeat: int, warmup: int = 2) -> tuple[float, float]:
    """Median wall time and median CPU time (this process, all its threads) of fn() in ms, after `warmup` untimed
    calls. CPU below wall: the call waited (for a core, the disk); CPU above wall: it ran on several cores."""
    for _ in range(warmup):
        fn()
    walls, cpus = [], []
    for _ in range(repeat):
        c, t = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return 1000.0 * med(walls), 1000.0 * med(cpus)


def time_ms(fn, repeat: int, warmup: int = 2) -> float:
    """Median wall time of fn() in ms, after `warmup` untimed calls."""
    return timed(fn, repeat, warmup)[0]


def _tree_rss_mb(root: int) -> float:
    """The resident memory of a process and all its descendants now (MB, /proc), 0 when it is gone."""
    parent, rss = {}, {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/status") as f:
                st = dict(line.split(":", 1) for line in f if ":" in line)
            parent[int(d)] = int(st["PPid"])
            rss[int(d)] = int(st.get("VmRSS", "0 kB").split()[0])
        except (OSError, KeyError, ValueError):
            continue

    def under(pid):
        while pid in parent and pid != root:
            pid = parent[pid]
        return pid == root

    return sum(kb for pid, kb in rss.items() if under(pid)) / 1024.0


def run_child(cmd: list[str], env: dict | None = None, tree: bool = False) -> dict:
    """Run a command to its end: wall s, exit code, its own peak RSS (MB), CPU s, stdout, stderr.

    Peak RSS by GNU time (/usr/bin/time -f %M): os.wait4's ru_maxrss of a child spawned from this process is at
    least this process's own RSS (the child is vfork'ed from it and the kernel keeps the old address space's peak
    across exec), so it cannot show a child smaller than the benchmark itself. Without /usr/bin/time, wait4's."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err, \
            tempfile.NamedTemporaryFile("r", suffix=".time") as tf:
        full = ([GNU_TIME, "-f", "%M %U %S", "-o", tf.name] if GNU_TIME else []) + cmd
        t = time.perf_counter()
        p = subprocess.Popen(full, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                             env=None if env is None else {**os.environ, **env})
        peak = [0.0]
        if tree:  # the sum over the process and its worker processes, sampled every 50 ms
            import threading

            def sample():
                while p.poll() is None:
                    peak[0] = max(peak[0], _tree_rss_mb(p.pid))
                    time.sleep(0.05)

            threading.Thread(target=sample, daemon=True).start()
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        rss_kb, cpu = ru.ru_maxrss, ru.ru_utime + ru.ru_stime
        if GNU_TIME:
            fields = tf.read().split()[-3:]
            rss_kb, cpu = float(fields[0]), float(fields[1]) + float(fields[2])
        out.seek(0)
        err.seek(0)
        return {"wall_s": wall, "rc": p.returncode, "maxrss_mb": rss_kb / 1024.0, "cpu_s": cpu, "tree_rss_mb": peak[0],
                "stdout": out.read().decode(errors="replace"), "stderr": err.read().decode(errors="replace")}


def check(r: dict, what: str) -> dict:
    if r["rc"] != 0:
        raise SystemExit(f"{what} failed (exit {r['rc']}): {r['stderr'][-800:]}")
    return r


def fit(image: np.ndarray, w: int, h: int) -> np.ndarray:
    """The image scaled to fit w x h (aspect kept), centred on black."""
    s = min(w / image.shape[1], h / image.shape[0])
    nw, nh = round(image.shape[1] * s), round(image.shape[0] * s)
    small = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    canvas = np.zeros((h, w, 3), np.uint8)
    y, x = (h - nh) // 2, (w - nw) // 2
    canvas[y:y + nh, x:x + nw] = small
    return canvas


def make_photo_a(data: Path, tmp: Path) -> tuple[Path, str]:
    """The 640x480 JPEG with 4 people, and where it comes from."""
    a, b = (data / p for p in COMPOSITE)
    path = tmp / "four_people_640x480.jpg"
    if a.is_file() and b.is_file():
        image = np.concatenate([fit(read_image(a), 320, 480), fit(read_image(b), 320, 480)], 1)
        what = f"composite of {COMPOSITE[0]} + {COMPOSITE[1]} (2 + 2 people in MHP's ground truth), 640x480 JPEG q95"
    else:
        src = sorted(data.rglob("*.jpg"))[0]
        image = fit(read_image(src), 640, 480)
        what = f"{src.relative_to(data)} letterboxed to 640x480 (the MHP photos of the composite are missing)"
    cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return path, what


# --- the stages of one image, in this process ----------------------------------------------------------------------

def movenet_calls(stage, image: np.ndarray) -> int:
    """The MoveNet MultiPose calls the 2D stage makes on an image (a wide photo: one, or its windows: multipose.py)."""
    pose = getattr(stage, "pose", None)
    if pose is None or not hasattr(pose, "one_call"):
        return len(multipose_windows(image.shape[1], image.shape[0]))
    calls, session = [0], pose.session

    class Counted:
        def run(self, *a, **k):
            calls[0] += 1
            return session.run(*a, **k)

    pose.session = Counted()
    try:
        stage(image)
    finally:
        pose.session = session
    return calls[0]


def movenet_windows(stage, image: np.ndarray, repeat: int) -> dict:
    """A 3:1 panorama of the photo (it, mirrored, it: 4 MoveNet windows) through the bottom-up stage's MoveNet with
    its windows in one batched call and one call each, interleaved (issue 30)."""
    pose = getattr(stage, "pose", None)
    if pose is None or not hasattr(pose, "batches") or pose.session.get_inputs()[0].shape[0] == 1:
        return {}  # not MoveNet, or a model with batch 1
    wide = np.concatenate([image, image[:, ::-1], image], 1)
    one, each, default = [], [], pose.batches
    try:
        for i in range(repeat + 1):
            for batches, into in ((True, one), (False, each)):
                pose.batches = batches
                t = time.perf_counter()
                pose.run(wide)
                if i:  # the first round warms up
                    into.append(1000 * (time.perf_counter() - t))
    finally:
        pose.batches = default
    return {"windows": len(multipose_windows(wide.shape[1], wide.shape[0])), "wh": [wide.shape[1], wide.shape[0]],
            "batched_ms": med(one), "each_ms": med(each), "default_batched": default}


def graph_stage(recon, keypoints: Keypoints2D, camera):
    """What Reconstructor.reconstruct does before the network: drop thin people, build the scene graph."""
    keep = (keypoints.score >= MIN_JOINT_SCORE).sum(1) >= MIN_PRESENT_JOINTS
    kp = Keypoints2D(keypoints.xy[keep], keypoints.score[keep], keypoints.person_score[keep],
                     keypoints.box_xyxy[keep])
    graph = build_scene_graph(kp.xy, kp.score, camera.width, camera.height, recon.assets, recon.epsilon_px,
                              recon.inter, recon.net.whole_pose, camera=camera, mesh=recon.net.reads_mesh)
    return kp, graph, int((~keep).sum())


def rest_stage(recon, name, kp, graph, out, camera, dropped):
    """What Reconstructor.reconstruct does after the network: depth, back-projection, upsampling, joints."""
    depth = measure_to_depth(out.depth_measure, camera.long_edge, camera.focal)
    roots = backproject(graph.xy_px[:, ROOT], depth, camera)
    full = recon.assets.upsample(out.vertices)
    people = []
    for n in range(kp.num_people):
        verts = (full[n] + roots[n]).astype(np.float32)
        people.append(PersonMesh(verts, (recon.assets.regressor @ verts).astype(np.float32), roots[n],
                                 float(out.depth_measure[n]), kp.xy[n], kp.score[n], float(kp.person_score[n]),
                                 kp.box_xyxy[n]))
    return SceneResult(name, camera, people, dropped, recon.net.trained, recon.net.step)


def image_stages(path: Path, worker: Worker, tmp: Path, repeat: int, detail: bool = False) -> dict:
    """Median ms of each stage of one photo (each alone, on the same inputs), plus file sizes."""
    recon, stage, faces = worker.recon, worker.stage, worker.recon.assets.faces
    image = read_image(path)
    h, w = image.shape[:2]
    t: dict = {"people_2d": 0}

    def m(key, fn):
        t[key], t[key + "_cpu"] = timed(fn, repeat)

    m("decode", lambda: read_image(path))
    m("camera", lambda: make_camera(w, h, None, None, exif_focal_px(path, w, h), None))
    camera = make_camera(w, h, None, None, exif_focal_px(path, w, h), None)
    m("2d", lambda: stage(image))
    t["windows"] = movenet_calls(stage, image)
    keypoints = stage(image)
    t["people_2d"] = keypoints.num_people
    m("graph", lambda: graph_stage(recon, keypoints, camera))
    kp, graph, dropped = graph_stage(recon, keypoints, camera)
    t["people"] = kp.num_people
    m("mug", lambda: recon.net(graph))
    out = recon.net(graph)
    m("rest", lambda: rest_stage(recon, path.name, kp, graph, out, camera, dropped))
    m("upsample_only", lambda: recon.assets.upsample(out.vertices))
    m("reconstruct", lambda: recon.reconstruct(path.name, keypoints, camera))
    result = recon.reconstruct(path.name, keypoints, camera)
    counter = iter(range(10 ** 9))
    for fmt in FORMATS:
        m(f"writer_{fmt}", partial(result_bytes, result, faces, fmt))
        files = result_bytes(result, faces, fmt)
        t[f"bytes_{fmt}"] = sum(len(b) for b in files.values())
        t[f"files_{fmt}"] = len(files)
        root = tmp / "disk" / fmt
        # a fresh folder each call, as a run into a new --out writes
        m(f"disk_{fmt}", lambda r=root, f=files: outputs.write_result_folder(r, (f"i{next(counter)}",), f))
        shutil.rmtree(root, ignore_errors=True)
    if detail:
        t.update(writer_parts(result, recon, faces, out, repeat))
    t.update(rig_stages(result, recon, faces, repeat))
    job = worker.job
    for fmt in ("glb", "obj"):
        worker.job = InferJob(out=tmp / "whole" / fmt, fmt=fmt, threads=job.threads)
        m(f"whole_{fmt}", lambda: worker.process(worker.read(path, path.name), path.name, (f"i{next(counter)}",)))
        shutil.rmtree(tmp / "whole" / fmt, ignore_errors=True)
    worker.job = job
    t["keypoints"] = keypoints
    t["image"] = image
    return t


def rig_stages(result, recon, faces, repeat: int) -> dict:
    """--rig: the fit of Anny's skeleton (rig_fit.fit_people) and the rig writers (rig.glb + BVH), with sizes."""
    from dataclasses import replace

    from mugcli.rig_export import rig_files
    from mugcli.rig_fit import fit_people

    d = {}
    d["rig_fit"], d["rig_fit_cpu"] = timed(lambda: fit_people(result.people, recon.assets), max(1, repeat // 3), 1)
    rigged = replace(result, people=fit_people(result.people, recon.assets))
    d["rig_write"], d["rig_write_cpu"] = timed(lambda: rig_files(rigged, faces), repeat)
    files = rig_files(rigged, faces)
    d["bytes_rig_glb"] = len(files.get("rig.glb", b""))
    d["bytes_rig_bvh"] = sum(len(b) for n, b in files.items() if n.endswith(".bvh"))
    return d


def writer_parts(result, recon, faces, out, repeat: int) -> dict:
    """Where the writers and the rest of reconstruct spend their time (photo (a) only)."""
    import scipy.sparse

    t = export.AXES["opengl"]
    verts = [p.vertices for p in result.people]
    moved = [v @ t.T for v in verts]
    d = {"part_axes": time_ms(lambda: [v @ t.T for v in verts], repeat),
         "part_glb_persons": time_ms(lambda: [export.export_glb(v, faces) for v in moved], repeat),
         "part_glb_scene": time_ms(lambda: export.export_scene_glb([(f"p{i}", v, faces) for i, v in enumerate(moved)]),
                                   repeat),
         "part_obj_vlines": time_ms(lambda: [export.obj_vertex_lines(v) for v in verts], repeat),
         "part_json": time_ms(lambda: export.json_bytes(export.result_to_json(result, None)), repeat),
         "part_regressor": time_ms(lambda: [recon.assets.regressor @ v for v in verts], repeat)}
    a = recon.assets
    n = len(a.upsample_indices)
    csr = scipy.sparse.csr_matrix((a.upsample_weights.ravel(), a.upsample_indices.ravel(),
                                   np.arange(0, 3 * n + 1, 3)), shape=(n, a.num_coarse))
    d["part_upsample_csr"] = time_ms(lambda: [csr @ c for c in out.vertices], repeat)  # not the library's code
    return d


# --- the MUG network alone for K people ----------------------------------------------------------------------------

def tiled_scene(pool: list[tuple[np.ndarray, np.ndarray]], k: int, height_px: float = 300.0):
    """K real 2D people (cycled from pool), each scaled to height_px tall, on a grid: (xy, score, width, height)."""
    cols = int(np.ceil(np.sqrt(k)))
    rows = int(np.ceil(k / cols))
    cell_w, cell_h = 0.8 * height_px, 1.15 * height_px
    xy, sc = [], []
    for i in range(k):
        p_xy, p_sc = pool[i % len(pool)]
        ok = p_sc >= MIN_JOINT_SCORE
        pts = p_xy[ok] if ok.sum() >= 2 else p_xy
        lo, hi = pts.min(0), pts.max(0)
        s = height_px / max(float(hi[1] - lo[1]), 1.0)
        centre = (lo + hi) / 2
        cell = np.array([(i % cols + 0.5) * cell_w, (i // cols + 0.5) * cell_h])
        xy.append((p_xy - centre) * s + cell)
        sc.append(p_sc)
    return np.stack(xy).astype(np.float32), np.stack(sc).astype(np.float32), int(cols * cell_w), int(rows * cell_h)


def result_bytes(result, faces, fmt: str) -> dict[str, bytes]:
    """export.result_files with every file made (its FileParts are made as they are written)."""
    return {k: bytes(v) for k, v in export.result_files(result, faces, fmt).items()}


def mug_one(recon, pool, k: int, repeat: int) -> dict:
    xy, sc, w, h = tiled_scene(pool, k)
    camera = make_camera(w, h)
    build = partial(build_scene_graph, xy, sc, w, h, recon.assets, recon.epsilon_px, recon.inter,
                    recon.net.whole_pose, camera=camera, mesh=recon.net.reads_mesh)  # as Reconstructor._prepare
    graph = build()
    ms, cpu = timed(partial(recon.net, graph), repeat, warmup=3)
    return {"ms": ms, "cpu_ms": cpu, "ms_per_person": ms / k, "graph_ms": time_ms(build, max(3, repeat // 2), warmup=1),
            "inter_edges": int(len(graph.inter_edges)), "image_wh": [w, h]}


def mug_sweep(recon, pool, repeat: int) -> dict:
    return {k: mug_one(recon, pool, k, repeat if k <= 16 else max(3, repeat // 2)) for k in KS}


BATCHED_KS = (1, 2, 4, 8, 16)


def mug_batched(recon, pool, k: int, repeat: int) -> dict:
    """K people an image, as many images as one batched call takes (runtime.BATCH_PEOPLE people, at most
    engine.POSES_BATCH images): MugSession.run_many, ms per person."""
    from mugcli.engine import POSES_BATCH
    from mugcli.runtime import BATCH_PEOPLE

    n = max(1, min(POSES_BATCH, BATCH_PEOPLE // k))
    graphs = []
    for i in range(n):
        xy, sc, w, h = tiled_scene(pool[i * k % len(pool):] + pool, k)
        graphs.append(build_scene_graph(xy, sc, w, h, recon.assets, recon.epsilon_px, recon.inter,
                                        recon.net.whole_pose, camera=make_camera(w, h), mesh=recon.net.reads_mesh))
    ms, cpu = timed(partial(recon.net.run_many, graphs), repeat, warmup=3)
    return {"images": n, "ms": ms, "cpu_ms": cpu, "ms_per_person": ms / (n * k), "batches": recon.net.batches}


# --- the HRNet-W32 yardstick ---------------------------------------------------------------------------------------

def hrnet_crops(image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Top-down crops as mmpose makes them: each box widened to 192:256 and by 1.25, warped to 256x192, RGB,
    ImageNet-normalised: (N, 3, 256, 192) float32."""
    crops = []
    for x1, y1, x2, y2 in boxes:
        cx, cy, bw, bh = (x1 + x2) / 2, (y1 + y2) / 2, max(x2 - x1, 1.0), max(y2 - y1, 1.0)
        if bw > 0.75 * bh:
            bh = bw / 0.75
        else:
            bw = 0.75 * bh
        s = 192.0 / (1.25 * bw)
        m = np.array([[s, 0, 96 - s * cx], [0, s, 128 - s * cy]], np.float32)
        crop = cv2.warpAffine(image, m, (192, 256), flags=cv2.INTER_LINEAR)
        crops.append(((crop[..., ::-1].astype(np.float32) / 255.0 - HRNET_MEAN) / HRNET_STD).transpose(2, 0, 1))
    return np.ascontiguousarray(np.stack(crops), np.float32)


def hrnet_yardstick(image: np.ndarray, boxes: np.ndarray, threads: int, repeat: int) -> dict:
    sys.path.insert(0, str(BENCH))
    from hrnet_yardstick import export_hrnet_w32, time_hrnet  # imports torch: last, after everything else

    path = export_hrnet_w32(REPO / "cache" / "hrnet_w32.onnx")
    sess = create_session(path, threads)  # mugcli's session options (time_hrnet uses the same)
    name = sess.get_inputs()[0].name
    crop_ms = time_ms(lambda: hrnet_crops(image, boxes), repeat)
    crops = hrnet_crops(image, boxes)
    batch, batch_cpu = timed(lambda: sess.run(None, {name: crops}), repeat, warmup=2)
    single = [time_ms(lambda c=c: sess.run(None, {name: c[None]}), repeat, warmup=1) for c in crops]
    rnd = time_hrnet(path, batch=len(crops), threads=threads, repeat=max(3, repeat // 2))
    return {"people": len(crops), "crop_ms": crop_ms, "batch_ms": batch, "batch_ms_cpu": batch_cpu,
            "per_person_ms": single, "per_person_sum_ms": float(sum(single)),
            "random_input_batch_ms": rnd["ms_per_call"], "onnx_mb": path.stat().st_size / 2 ** 20}


# --- report --------------------------------------------------------------------------------------------------------

def fmt_ms(x) -> str:
    if x is None:
        return "-"
    return f"{x:.1f} ms" if x < 1000 else f"{x / 1000:.2f} s"


def wc(d: dict, key: str) -> str:
    """Wall time, and the CPU time of this process over it."""
    return f"{fmt_ms(d[key])} (CPU {fmt_ms(d[key + '_cpu'])})"


def verdict(ok) -> str:
    return "-" if ok is None else ("yes" if ok else "**NO**")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--json-out", type=Path, default=None)
    ap.add_argument("--data", type=Path, default=DATA, help="the 15 photos (recursive)")
    ap.add_argument("--copies", type=int, default=200, help="size of the big folder for the memory check")
    ap.add_argument("--copies-a", type=int, default=60, help="copies of photo (a) in the folder that is timed against "
                    "HRNet-W32 on the same people")
    ap.add_argument("--mug", type=Path, default=Path(sys.executable).with_name("mug"))
    ap.add_argument("--from-json", type=Path, default=None, help="print the table of an earlier --json-out, no run")
    args = ap.parse_args()
    if args.from_json:
        res = json.loads(args.from_json.read_text())
        report(res, res["env"]["quick"])
        return
    q = args.quick
    rep_a, rep_b, rep_k = (5, 2, 7) if q else (20, 5, 20)
    rep_one, rep_folder, rep_imp = (2, 1, 1) if q else (5, 3, 3)
    th = str(args.threads)
    py = sys.executable
    load_start = os.getloadavg()
    import onnxruntime

    env = {"python": platform.python_version(), "onnxruntime": onnxruntime.__version__, "cpus": os.cpu_count(),
           "affinity": len(os.sched_getaffinity(0)), "threads": args.threads, "quick": q,
           "load_start": load_start}
    print(f"# bench_pipeline: {args.threads} threads, {env['affinity']} usable cores, onnxruntime "
          f"{env['onnxruntime']}, Python {env['python']}; load average at start {load_start[0]:.2f} "
          f"{load_start[1]:.2f} {load_start[2]:.2f}", flush=True)
    res: dict = {"env": env}
    tmp = Path(tempfile.mkdtemp(prefix="mug_bench_"))
    try:
        if not args.data.is_dir() or not collect_images([args.data], True):
            print(f"{args.data}: no photos here (../shared/data is not part of a clone); nothing to measure on "
                  "photos, skipped")
            return
        photos = [p for p, _ in collect_images([args.data], True)]
        photo_a, what_a = make_photo_a(args.data, tmp)
        res["photo_a"] = what_a
        print(f"photo (a): {what_a}\n(b): {len(photos)} photos of {args.data}", flush=True)

        # 1. each stage alone, in this process
        t0 = time.perf_counter()
        worker = Worker(InferJob(out=tmp / "inproc", fmt="glb", threads=args.threads))
        recon_load_ms = 1000 * (time.perf_counter() - t0)
        t0 = time.perf_counter()
        _ = worker.stage
        stage_load_ms = 1000 * (time.perf_counter() - t0)
        a = image_stages(photo_a, worker, tmp, rep_a, detail=True)
        print(f"(a) stages done: {a['people_2d']} people found", flush=True)
        per_b, pool = [], []
        for p in photos:
            t = image_stages(p, worker, tmp, rep_b)
            kp = t.pop("keypoints")
            t.pop("image")
            pool += [(kp.xy[n], kp.score[n]) for n in range(kp.num_people)]
            per_b.append(t)
        keys = [k for k in per_b[0] if isinstance(per_b[0][k], (int, float))]
        b = {k: float(sum(t[k] for t in per_b)) for k in keys}
        res["a"] = {k: v for k, v in a.items() if k not in ("keypoints", "image")}
        res["b_sum"], res["b_per_image"] = b, [{"photo": str(p.relative_to(args.data)), **t}
                                                 for p, t in zip(photos, per_b)]
        print(f"(b) stages done: {int(b['people'])} people in {len(photos)} photos", flush=True)

        # model loads, split: sha256 of the shipped files (once per process) and onnxruntime session creation
        loads = {"reconstructor_ms": recon_load_ms, "stage2d_ms": stage_load_ms}
        for f in (MUG_ONNX, MOVENET_MULTIPOSE, BODY_ASSETS):
            loads[f"sha256_{f.name}_ms"] = time_ms(lambda f=f: file_sha256(f), 3, warmup=1)
        loads["session_mug_ms"] = time_ms(lambda: create_session(MUG_ONNX, args.threads), 3, warmup=1)
        loads["session_movenet_ms"] = time_ms(lambda: create_session(MOVENET_MULTIPOSE, args.threads), 3, warmup=1)
        res["loads"] = loads
        res["movenet_windows"] = movenet_windows(worker.stage, read_image(photo_a), rep_a)
        res["blas_regressor_ms"] = {
            n: json.loads(check(run_child([py, "-c", BLAS_CHILD], env=e), "BLAS child")["stdout"])["ms"]
            for n, e in (("default", None), ("one_thread", {"OPENBLAS_NUM_THREADS": "1"}))}

        # 2. MUG alone for K people
        res["mug_k"] = mug_sweep(worker.recon, pool, rep_k)
        res["mug_batched"] = {k: mug_batched(worker.recon, pool, k, rep_k) for k in BATCHED_KS}
        print("MUG sweep done", flush=True)

        # 3. whole process, one photo; start-up split
        imports = {}
        for mod in ("pass", "numpy", "cv2", "onnxruntime", "click", "mugcli.cli"):
            code = "pass" if mod == "pass" else f"import {mod}"
            check(run_child([py, "-c", code]), code)
            imports[mod] = 1000 * med([check(run_child([py, "-c", code]), code)["wall_s"]
                                       for _ in range(rep_imp if mod != "mugcli.cli" else rep_one)])
        res["imports_process_ms"] = imports
        # mug infer GLB, OBJ and the start-up child interleaved, so that a change of load hits them alike
        # and "teardown": the same GLB run by cli.main, not the `mug` command's cli.entry: the interpreter's own
        # exit after the run (cli._finish leaves by os._exit)
        one_runs: dict = {"glb": [], "obj": [], "teardown": []}
        starts = []
        for i in range(rep_one + 1):  # the first round warms the page cache, not counted
            for fmt in one_runs:
                cmd = [str(args.mug)] if fmt != "teardown" else [py, "-c", PLAIN_MAIN]
                r = check(run_child(cmd + ["infer", str(photo_a), "--out", str(tmp / f"one_{fmt}_{i}"), "--format",
                                           "obj" if fmt == "obj" else "glb", "--threads", th, "--overwrite"]),
                          f"mug infer {fmt}")
                one_runs[fmt].append(r)
            r = check(run_child([py, "-c", STARTUP_CHILD, str(photo_a), str(tmp / f"start_{i}"), "glb", th]),
                      "start-up child")
            d = np.diff(json.loads(r["stdout"].strip().splitlines()[-1])["t"]) * 1000
            if i:
                starts.append({"import_cli": d[0], "lazy_imports": d[1], "body_assets": d[2],
                               "mug_session": d[3], "stage2d": d[4], "first_image": d[5], "second_image": d[6],
                               "third_image": d[7]})
        res["one_photo"] = {fmt: {"wall_s": med([r["wall_s"] for r in runs[1:]]),
                                  "maxrss_mb": max(r["maxrss_mb"] for r in runs),
                                  "cpu_s": med([r["cpu_s"] for r in runs[1:]])} for fmt, runs in one_runs.items()}
        startup = {k: med([s[k] for s in starts]) for k in starts[0]}
        res["startup_child_ms"] = startup
        print("one-photo processes done", flush=True)

        # 4. the folder of 15, per format, whole process; peak RSS
        folder = {}
        check(run_child([str(args.mug), "infer", str(args.data), "--recursive", "--out", str(tmp / "warm"),
                         "--format", "none", "--threads", th, "--overwrite"]), "warm-up run")
        for fmt in FORMATS:
            runs = []
            for i in range(rep_folder):
                out = tmp / f"folder_{fmt}_{i}"
                runs.append(check(run_child([str(args.mug), "infer", str(args.data), "--recursive", "--out", str(out),
                                             "--format", fmt, "--threads", th, "--overwrite"], tree=True),
                                  f"folder {fmt}"))
                shutil.rmtree(out, ignore_errors=True)
            wall = med([r["wall_s"] for r in runs])
            m = [SUMMARY.search(r["stderr"]) for r in runs]
            folder[fmt] = {"wall_s": wall, "images_per_s": len(photos) / wall, "maxrss_mb": max(r["maxrss_mb"]
                                                                                              for r in runs),
                           "tree_rss_mb": max(r["tree_rss_mb"] for r in runs),
                           "cpu_s": med([r["cpu_s"] for r in runs]),
                           "engine_s": med([float(x.group(1)) for x in m if x]) if all(m) else None}
            print(f"folder {fmt}: {wall:.2f} s", flush=True)
        res["folder"] = folder
        # the engine choice: the same folder in two worker processes (--processes 2, one thread each, engine.py)
        # against the default (one process, --threads as above)
        one_proc: dict = {"glb": [], "obj": []}
        for i in range(rep_folder):
            for fmt in ("glb", "obj"):
                out = tmp / f"workers_{fmt}_{i}"
                one_proc[fmt].append(check(run_child([str(args.mug), "infer", str(args.data), "--recursive", "--out",
                                                      str(out), "--format", fmt, "--overwrite", "--processes", "2"],
                                                     tree=True), f"two worker processes {fmt}"))
                shutil.rmtree(out, ignore_errors=True)
        res["folder_workers"] = {fmt: {"wall_s": med([r["wall_s"] for r in runs]),
                                           "tree_rss_mb": max(r["tree_rss_mb"] for r in runs)}
                                     for fmt, runs in one_proc.items()}
        # diagnostic: the same runs with numpy's BLAS on one thread (it wakes a second thread for small products,
        # which waits for a core the models' threads hold)
        blas1 = {}
        for fmt in ("glb", "obj"):
            runs = []
            for i in range(rep_folder):
                out = tmp / f"blas1_{fmt}_{i}"
                runs.append(check(run_child([str(args.mug), "infer", str(args.data), "--recursive", "--out", str(out),
                                             "--format", fmt, "--threads", th, "--overwrite"],
                                            env={"OPENBLAS_NUM_THREADS": "1"}), f"folder {fmt} BLAS 1"))
                shutil.rmtree(out, ignore_errors=True)
            blas1[fmt] = {"wall_s": med([r["wall_s"] for r in runs])}
        res["folder_blas1"] = blas1

        # 5. a big folder (hard links, else copies) for memory
        big = tmp / "big"
        big.mkdir()
        for i in range(args.copies):
            src = photos[i % len(photos)]
            dst = big / f"{i:04d}_{src.parent.name}_{src.name}"
            try:
                os.link(src, dst)
            except OSError:
                shutil.copyfile(src, dst)
        r = check(run_child([str(args.mug), "infer", str(big), "--recursive", "--out", str(tmp / "big_out"),
                             "--format", "glb", "--threads", th, "--overwrite"], tree=True), "big folder")
        m = SUMMARY.search(r["stderr"])
        res["big"] = {"images": args.copies, "wall_s": r["wall_s"], "images_per_s": args.copies / r["wall_s"],
                      "maxrss_mb": r["maxrss_mb"], "tree_rss_mb": r["tree_rss_mb"],
                      "engine_s": float(m.group(1)) if m else None}
        shutil.rmtree(tmp / "big_out", ignore_errors=True)
        print(f"{args.copies} copies: {r['wall_s']:.1f} s", flush=True)

        # 5b. a folder of copies of photo (a): the "whole folder run on the same people" as HRNet's below
        same = tmp / "same"
        same.mkdir()
        for i in range(args.copies_a):
            try:
                os.link(photo_a, same / f"{i:04d}.jpg")
            except OSError:
                shutil.copyfile(photo_a, same / f"{i:04d}.jpg")
        runs = []
        for _ in range(rep_folder):
            runs.append(check(run_child([str(args.mug), "infer", str(same), "--out", str(tmp / "same_out"),
                                         "--format", "glb", "--threads", th, "--overwrite"]), "folder of (a)"))
            shutil.rmtree(tmp / "same_out", ignore_errors=True)
        engine = [SUMMARY.search(r["stderr"]) for r in runs]
        res["same_a"] = {"images": args.copies_a, "wall_s": med([r["wall_s"] for r in runs]),
                         "engine_s": med([float(m.group(1)) for m in engine]) if all(engine) else None}
        print(f"{args.copies_a} copies of (a): {res['same_a']['wall_s']:.1f} s", flush=True)

        # 6. HRNet-W32 on the crops of photo (a)
        kp_a = a["keypoints"]
        boxes = kp_a.box_xyxy[np.isfinite(kp_a.box_xyxy).all(1)]
        res["hrnet"] = hrnet_yardstick(a["image"], boxes, args.threads, rep_a)
        res["env"]["load_end"] = os.getloadavg()
        res["n_b"], res["data"] = len(photos), str(args.data)
        if args.json_out:  # before the table, so that a failing report loses nothing (--from-json prints it again)
            args.json_out.parent.mkdir(parents=True, exist_ok=True)
            args.json_out.write_text(json.dumps(res, indent=1, default=float) + "\n")
            print(f"written {args.json_out}")
        report(res, args.quick)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def report(res: dict, quick: bool) -> None:
    a, b, k, one, folder, big, hr = (res[x] for x in ("a", "b_sum", "mug_k", "one_photo", "folder", "big", "hrnet"))
    st, imp, loads = res["startup_child_ms"], res["imports_process_ms"], res["loads"]
    n_b, cores = res["n_b"], min(res["env"]["threads"], res["env"]["affinity"])
    rows = []  # (measure, (a), (b), target, met, notes)

    def row(name, va, vb, target="", ok=None, notes=""):
        rows.append((name, va, vb, target, verdict(ok), notes))

    pa, pb = a["people"], int(b["people"])
    row("people (2D stage found / kept)", f"{a['people_2d']} / {pa}", f"{int(b['people_2d'])} / {pb}")
    row("decode (images.read_image)", wc(a, "decode"), wc(b, "decode"), notes="(b): sum over the 15 photos")
    row("EXIF focal + camera (exif_focal_px, make_camera)", wc(a, "camera"), wc(b, "camera"),
        notes="Pillow opens the header")
    row("2D stage (Stage2D, MoveNet MultiPose)", wc(a, "2d"), wc(b, "2d"),
        notes=f"MoveNet calls: (a) {a['windows']}, (b) {int(b['windows'])} (a photo wider than 3:2 and up to 2:1: one "
        "call at its windows' scale, its windows only when that call returns 6 people)")
    mw = res.get("movenet_windows") or {}
    if mw:
        row(f"  MoveNet, a {mw['wh'][0]}x{mw['wh'][1]} panorama of (a): {mw['windows']} windows in one batched call",
            fmt_ms(mw["batched_ms"]), "", "", None, f"one call each: {fmt_ms(mw['each_ms'])} (the same people; "
            "tools/convert_movenet.py batch_decoder); the default at these threads: "
            + ("batched" if mw.get("default_batched", True) else "one call each"))
    row("graph + features (build_scene_graph)", wc(a, "graph"), wc(b, "graph"))
    row("MUG (MugSession.__call__)", wc(a, "mug"), wc(b, "mug"),
        notes=f"(a) {a['mug'] / max(pa, 1):.2f} ms/person; (b) {b['mug'] / max(pb, 1):.2f} ms/person")
    row("upsample + back-projection (rest of reconstruct)", wc(a, "rest"), wc(b, "rest"),
        notes=f"of which BodyAssets.upsample {fmt_ms(a['upsample_only'])} / {fmt_ms(b['upsample_only'])} (as a "
        f"scipy CSR product: (a) {fmt_ms(a['part_upsample_csr'])}), joint regressor (a) {fmt_ms(a['part_regressor'])}")
    row("= Reconstructor.reconstruct (check)", wc(a, "reconstruct"), wc(b, "reconstruct"),
        notes="graph + MUG + rest, one call")
    models_a = a["2d"] + a["mug"]
    row("models (2D stage + MUG run, not their loads)", fmt_ms(models_a), fmt_ms(b["2d"] + b["mug"]), "(a) <= 80 ms",
        models_a <= 80, f"model loads (not run time): Worker {fmt_ms(loads['reconstructor_ms'])} + "
        f"Stage2D {fmt_ms(loads['stage2d_ms'])} in this process")
    parts = {"obj": f"; (a) obj_vertex_lines {fmt_ms(a['part_obj_vlines'])}",
             "glb": f"; (a) axes {fmt_ms(a['part_axes'])}, export_glb per person {fmt_ms(a['part_glb_persons'])}, "
                    f"scene {fmt_ms(a['part_glb_scene'])}",
             "none": f"; (a) result.json {fmt_ms(a['part_json'])}"}
    for fmt in FORMATS:
        row(f"writer {fmt} (export.result_files)", wc(a, f"writer_{fmt}"), wc(b, f"writer_{fmt}"),
            notes=f"(a) {a[f'files_{fmt}']} files, {a[f'bytes_{fmt}'] / 2 ** 20:.2f} MiB; (b) "
            f"{b[f'bytes_{fmt}'] / 2 ** 20:.1f} MiB" + parts.get(fmt, ""))
    row("--rig fit (rig_fit.fit_people: Anny's pose + shape)", wc(a, "rig_fit"), wc(b, "rig_fit"),
        notes=f"(a) {a['rig_fit'] / max(pa, 1):.0f} ms/person; (b) {b['rig_fit'] / max(pb, 1):.0f} ms/person")
    row("--rig writer (rig_export.rig_files: rig.glb + BVH)", wc(a, "rig_write"), wc(b, "rig_write"),
        "<= 20 ms a person", a["rig_write"] / max(pa, 1) <= 20,
        f"(a) {a['rig_write'] / max(pa, 1):.1f} ms/person, rig.glb {a['bytes_rig_glb'] / 2 ** 20:.2f} MiB "
        f"({a['bytes_rig_glb'] / max(pa, 1) / 2 ** 20:.2f} MiB/person), BVH {a['bytes_rig_bvh'] / 1024:.0f} KiB")
    for fmt in FORMATS:
        mib_s = a[f"bytes_{fmt}"] / 2 ** 20 / max(a[f"disk_{fmt}"] / 1000, 1e-9)
        row(f"disk write {fmt} (write_result_folder)", wc(a, f"disk_{fmt}"), wc(b, f"disk_{fmt}"),
            notes=f"(a) {mib_s:.0f} MiB/s, fresh folder each call")
    for fmt in ("glb", "obj"):
        row(f"whole per-image work {fmt.upper()} (Worker.read + reconstruct + write)", wc(a, f"whole_{fmt}"),
            wc(b, f"whole_{fmt}"),
            notes=f"in this process, models loaded; (b) {n_b / (b[f'whole_{fmt}'] / 1000):.1f} images/s sequential")
    ours = a["whole_glb"]
    row("HRNet-W32 256x192 on the crops (batch of 4)", wc(hr, "batch_ms"), "", "slower than our whole pipeline",
        ours < hr["batch_ms"], f"crops {hr['people']}; per person {', '.join(f'{x:.0f}' for x in hr['per_person_ms'])}"
        f" ms (sum {fmt_ms(hr['per_person_sum_ms'])}); random input {fmt_ms(hr['random_input_batch_ms'])}; "
        f"crop prep {fmt_ms(hr['crop_ms'])}; network only, no detector")
    same = res.get("same_a")
    if same:  # the whole folder run (start-up included) over HRNet-W32 alone on the same people, image by image
        per = 1000 * same["wall_s"] / same["images"]
        row(f"folder of {same['images']} copies of (a), whole process, GLB, over HRNet-W32 on the same people",
            f"{per:.1f} ms an image = {per / hr['batch_ms']:.2f}x", "", "<= 0.15x", per / hr["batch_ms"] <= 0.15,
            f"HRNet-W32 {hr['batch_ms']:.0f} ms an image (its 4 crops in one batch, no detector); "
            + (f"engine alone {1000 * same['engine_s'] / same['images']:.1f} ms an image" if same["engine_s"] else ""))
    row("process start: `python -c pass`", fmt_ms(imp["pass"]), "")
    row("process: `python -c 'import mugcli.cli'`", fmt_ms(imp["mugcli.cli"]), "",
        notes="; ".join(f"import {m} {imp[m] - imp['pass']:.0f} ms" for m in ("numpy", "cv2", "onnxruntime",
                                                                               "click")) + " (each alone, minus start)")
    lazy = st["lazy_imports"]
    loads_child = st["body_assets"] + st["mug_session"] + st["stage2d"]
    row("first result: import mugcli.cli + what a run imports later (cv2, onnxruntime, ...)",
        f"{fmt_ms(st['import_cli'])} + {fmt_ms(lazy)}", "",
        notes="in a fresh process (start-up child); GLB is written by numpy, no trimesh")
    sha = {n: loads[f"sha256_{n}_ms"] for n in (MUG_ONNX.name, MOVENET_MULTIPOSE.name, BODY_ASSETS.name)}
    row("first result: model loads (body assets + MUG session + Stage2D)", fmt_ms(loads_child), "",
        notes=f"assets {st['body_assets']:.0f}, MugSession {st['mug_session']:.0f}, Stage2D {st['stage2d']:.0f} ms; "
        f"of which sha256 check {sum(sha.values()):.0f} ms ({', '.join(f'{n} {v:.0f}' for n, v in sha.items())}),"
        f" ort sessions MUG {loads['session_mug_ms']:.0f} / MoveNet {loads['session_movenet_ms']:.0f} ms")
    row("first result: work, 1st / 2nd / 3rd image in that process", fmt_ms(st["first_image"]), "",
        notes=f"2nd {fmt_ms(st['second_image'])}, 3rd {fmt_ms(st['third_image'])} (GLB, disk write included)")
    for fmt in ("glb", "obj"):
        w = one[fmt]["wall_s"] * 1000
        imports_ms = imp["pass"] + st["import_cli"] + lazy
        rest = w - imports_ms - loads_child - st["first_image"]
        row(f"whole process `mug infer PHOTO --format {fmt}`", fmt_ms(w), "", "(a) <= 0.8 s" if fmt == "glb" else "",
            w <= 800 if fmt == "glb" else None,
            f"start + imports {imports_ms:.0f} + loads {loads_child:.0f} + "
            f"work {st['first_image']:.0f} (GLB) + other {rest:.0f} ms (click, engine threads, exit); "
            f"peak RSS {one[fmt]['maxrss_mb']:.0f} MB; CPU {one[fmt]['cpu_s']:.2f} s")
    if "teardown" in one:
        w = one["teardown"]["wall_s"] * 1000
        row("  same, GLB, by cli.main (the interpreter's exit, no os._exit)", fmt_ms(w), "", "", None,
            f"the `mug` command's quick exit (cli._finish) saves {w - one['glb']['wall_s'] * 1000:.0f} ms")
    targets = {"glb": ">= 10 images/s", "obj": ">= 10 images/s"}  # issue 30: both
    for fmt in FORMATS:
        f = folder[fmt]
        ok = None if fmt not in targets else f["images_per_s"] >= 10
        eng = f"engine {f['engine_s']:.2f} s ({n_b / f['engine_s']:.1f} images/s) after start-up; " \
            if f["engine_s"] else ""
        row(f"folder of {n_b}, whole process, --format {fmt}", "", f"{f['wall_s']:.2f} s = {f['images_per_s']:.1f} "
            "images/s", targets.get(fmt, ""), ok, f"{eng}peak RSS {f['maxrss_mb']:.0f} MB; CPU {f['cpu_s']:.1f} s "
            f"({f['cpu_s'] / f['wall_s']:.2f} cores busy; its CPU work on {cores} free cores: at most "
            f"{n_b / (f['cpu_s'] / cores):.1f} images/s)")
    for fmt, f in res.get("folder_workers", {}).items():
        row(f"  same, --format {fmt}, two worker processes (--processes 2)", "", f"{f['wall_s']:.2f} s = "
            f"{n_b / f['wall_s']:.1f} images/s", "", None, f"the default above: one process (engine.py); "
            f"memory of all processes {f['tree_rss_mb']:.0f} MB here vs {folder[fmt].get('tree_rss_mb', 0):.0f} MB")
    for fmt in ("glb", "obj"):
        w = res["folder_blas1"][fmt]["wall_s"]
        row(f"  same, --format {fmt}, OPENBLAS_NUM_THREADS=1 (diagnostic)", "",
            f"{w:.2f} s = {n_b / w:.1f} images/s", "", None, "numpy's BLAS on one thread")
    bl = res["blas_regressor_ms"]
    row("  numpy BLAS: joint regressor on one person (19x13718 @ 13718x3)", f"{bl['default']:.2f} ms", "", "", None,
        f"OPENBLAS_NUM_THREADS=1: {bl['one_thread']:.2f} ms (fresh process, machine as loaded now)")
    ratio = folder["obj"]["wall_s"] / folder["glb"]["wall_s"]
    row("OBJ / GLB folder time", "", f"{ratio:.2f}x", "<= 1.3x", ratio <= 1.3)
    rss = max([f["maxrss_mb"] for f in folder.values()] + [big["maxrss_mb"]])
    row(f"folder of {big['images']} copies, GLB, whole process", "", f"{big['wall_s']:.1f} s = "
        f"{big['images_per_s']:.1f} images/s", "", None,
        f"peak RSS {big['maxrss_mb']:.0f} MB a process ({big.get('tree_rss_mb', 0):.0f} MB all processes) vs "
        f"{folder['glb']['maxrss_mb']:.0f} MB for {n_b}"
        + (f"; engine {big['images'] / big['engine_s']:.1f} images/s" if big["engine_s"] else ""))
    row("peak RSS, any folder", "", f"{rss:.0f} MB", "<= 400 MB", rss <= 400, "max over all folder runs, per "
        "process (the worker processes hold their own models)")
    for kk, v in k.items():
        kk = int(kk)
        tgt, ok = ("<= 1 ms/person", v["ms_per_person"] <= 1) if kk >= 16 else ("", None)
        row(f"MUG alone, K = {kk}", f"{v['ms']:.1f} ms = {v['ms_per_person']:.2f} ms/person (CPU {v['cpu_ms']:.0f} ms)",
            "", tgt, ok,
            f"graph build {v['graph_ms']:.1f} ms; {v['inter_edges']} inter-human edges")
    for kk, v in res.get("mug_batched", {}).items():
        kk = int(kk)
        tgt, ok = ("<= 1.5 ms/person", v["ms_per_person"] <= 1.5) if kk == 4 else \
            (("<= 1 ms/person", v["ms_per_person"] <= 1) if kk >= 16 else ("", None))
        row(f"MUG batched, K = {kk} an image x {v['images']} images", f"{v['ms']:.1f} ms = "
            f"{v['ms_per_person']:.2f} ms/person (CPU {v['cpu_ms']:.0f} ms)", "", tgt, ok,
            "one call (MugSession.run_many)" if v["batches"]
            else "one call an image (MugSession.batches: an int8 network, or one without scene_id)")

    load = res["env"]
    print(f"\nphoto (a): {res['photo_a']}; (b): the {n_b} photos of {res['data']}; {load['threads']} threads; "
          f"medians after warm-up{' (--quick)' if quick else ''}; (CPU x): CPU time of the process over the same call")
    print(f"load average: start {' '.join(f'{x:.2f}' for x in load['load_start'])}, end "
          f"{' '.join(f'{x:.2f}' for x in load['load_end'])} ({load['affinity']} cores)\n")
    print("| stage / measure | (a) 640x480, 4 people | (b) 15 photos | target | met | notes |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print("| " + " | ".join(str(c) for c in r) + " |")
    print(f"\nour whole pipeline {ours:.0f} ms vs HRNet-W32 on the crops {hr['batch_ms']:.0f} ms "
          f"({hr['people']} crops of photo (a) in one batch; one by one {hr['per_person_sum_ms']:.0f} ms; CPU time "
          f"{a['whole_glb_cpu']:.0f} ms vs {hr['batch_ms_cpu']:.0f} ms)")
    print("\nTargets:")
    for r in rows:
        if r[3]:
            print(f"- {r[0]}: {r[1] or r[2]} (target {r[3]}): {r[4]}")
    res["rows"] = rows


if __name__ == "__main__":
    main()
