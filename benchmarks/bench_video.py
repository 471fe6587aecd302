"""Video: tracking, smoothing and speed (issue 27). Prints one table.

    python benchmarks/bench_video.py [--mupots] [--speed] [--seqs 1 3 ...] [--noise 0.02] [--json-out FILE]

--mupots: the MuPoTS-3D odd sequences (../shared/data/real3d/mupots, every frame, 30 fps; evaluation only), poses mode:
  each frame's ground-truth 2D (MPI-INF-3DHP joints given as the mpii16 layout: no face), the people shuffled in each
  frame's list (their order gives no help), the sequence's intrinsics; person-frames the annotation marks invalid are
  left out (a missed detection). Run once clean and once with per-frame 2D noise: a Gaussian of `--noise` x the
  person's 2D height (joint box) on every coordinate (a detector's jitter, fixed seed). Each frame goes through
  pipeline.Reconstructor and motion.Clip exactly as `mug infer --video` runs it; measured with and without smoothing:
  - ID switches, MOTA, IDF1 (motmetrics; a hypothesis matches the ground-truth person its 2D came from);
  - jitter: mean joint acceleration |x[t+1] - 2 x[t] + x[t-1]|, mm / frame^2, over the 12 limb joints in camera space
    (and root-relative), against the ground truth's own;
  - limb MPJPE (12 limb joints after mid-hip alignment), limb PA-MPJPE, root depth error (our pelvis against the mid-hip
    of the ground truth, mm and %).
--speed: `mug infer` as a user runs it (whole process, start-up included, and frames/s of the run itself from its
  summary line), on the real clip (../shared/data/video/posetrack18_000001_mpiinew_test, 5 frames, 1280x720) and on a
  640x480 clip with 4 people made of it (two half-size copies of its frames side by side, one mirrored; the clip 8
  times over, back and forth, 40 frames, so that the first frames' loads are amortised), with and without --preview;
  the same clip with 10 frames too, so that the cost of one more frame (40-frame run less 10-frame run: wall time and
  CPU time, user + sys, of the process) comes out without the start-up. On a shared machine the CPU time per frame is
  the steadier number: 1000 / (CPU ms a frame) is the rate one idle core would give.
The machine may be shared: the load average is recorded.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
MUPOTS = SHARED / "real3d" / "mupots" / "mupots_odd_sequences.npz"
CLIP = SHARED / "video" / "posetrack18_000001_mpiinew_test" / "000001_mpiinew_test.mp4"
# MPI-INF-3DHP 17 (head_top, neck, r_sho, r_elb, r_wri, l_sho, l_elb, l_wri, r_hip, r_knee, r_ank, l_hip, l_knee,
# l_ank, pelvis, spine, head) -> the rows of joints.LAYOUTS["mpii16"]
TO_MPII16 = [10, 9, 8, 11, 12, 13, 14, 1, 16, 0, 4, 3, 2, 5, 6, 7]
# our 12 limb joints (joints.LIMB_NAMES: l/r shoulder, elbow, wrist, hip, knee, ankle) in MPI-INF-3DHP order
GT_LIMBS = [5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10]
GT_HIPS = (8, 11)
LOOPS = 8  # the 640x480 clip: the real clip's 5 frames 8 times over, back and forth (40 frames)


def _load_mupots(seqs):
    d = np.load(MUPOTS)
    cams = {int(s): c for s, c in zip(d["cams_seq"], d["cams"])}
    keep = d["valid"] & np.isin(d["seq"], seqs)
    return {k: d[k][keep] for k in ("seq", "frame", "person", "j2d", "j3d")}, cams


def _raw_runs(data, cams, seqs, noise, seed=0):
    """Every sequence through Reconstructor + Clip: {seq: (clip, sources)}; sources[frame] = GT person of each input."""
    from mugcli.camera import make_camera
    from mugcli.joints import layout_to_19
    from mugcli.keypoints import Keypoints2D
    from mugcli.motion import Clip
    from mugcli.pipeline import Reconstructor

    recon = Reconstructor(threads=2)
    rng = np.random.default_rng(seed)
    out = {}
    for s in seqs:
        fx, fy, cx, cy, w, h = cams[s]
        cam = make_camera(int(w), int(h), intrinsics={"fx": fx, "fy": fy, "cx": cx, "cy": cy})
        clip = Clip(recon.assets, fps=30.0)
        m = data["seq"] == s
        frames, persons, j2d = data["frame"][m], data["person"][m], data["j2d"][m]
        sources = {}
        for f in np.unique(frames):
            rows = np.flatnonzero(frames == f)
            rows = rows[rng.permutation(len(rows))]
            xy = j2d[rows].astype(np.float64)
            height = xy[..., 1].max(1) - xy[..., 1].min(1)
            if noise > 0:
                xy = xy + rng.normal(size=xy.shape) * (noise * height)[:, None, None]
            xy19, s19 = layout_to_19(xy[:, TO_MPII16], np.ones((len(rows), 16)), "mpii16")
            kp = Keypoints2D(xy19, s19, np.ones(len(rows), np.float32), np.full((len(rows), 4), np.nan, np.float32))
            res = recon.reconstruct(f"{s}/{f}", kp, cam)
            assert res.dropped == 0
            clip.add(int(f), res)
            sources[int(f)] = persons[rows]
        out[s] = (clip, sources)
    return out


def _jitter_mm(x):
    """(T, K, 3) m, consecutive frames -> sum and count of |acceleration| mm / frame^2."""
    if len(x) < 3:
        return 0.0, 0
    a = np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1) * 1000
    return float(a.sum()), a.size


def _evaluate(runs, data, smooth):
    import motmetrics as mm

    from mugcli.joints import JOINT_INDEX, LIMB_NAMES, ROOT
    from mugcli.metrics import mpjpe, pa_mpjpe

    limbs = [JOINT_INDEX[n] for n in LIMB_NAMES]
    hips = (JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"])
    accs, names = [], []
    err, pa, depth_mm, depth_pct = [], [], [], []
    jit = {"pred": [0.0, 0], "gt": [0.0, 0], "pred_rel": [0.0, 0], "gt_rel": [0.0, 0]}
    for s, (clip, sources) in runs.items():
        frames, _ = clip.finish(smooth)
        m = data["seq"] == s
        gt = {(int(f), int(p)): j for f, p, j in zip(data["frame"][m], data["person"][m], data["j3d"][m] / 1000.0)}
        acc = mm.MOTAccumulator(auto_id=True)
        series: dict = {}
        for f, res, ids in frames:
            src = sources[f]
            acc.update(list(map(int, src)), list(ids),
                       [[0.0 if a == b else np.nan for b in range(len(ids))] for a in range(len(src))])
            for k, p in enumerate(res.people):
                g = gt[(f, int(src[k]))]
                series.setdefault(int(src[k]), {})[f] = (p.joints[limbs], g[GT_LIMBS], p.joints[ROOT], g[list(GT_HIPS)])
        accs.append(acc)
        names.append(f"TS{s}")
        for per in series.values():
            fr = np.array(sorted(per))
            pred = np.stack([per[f][0] for f in fr])
            true = np.stack([per[f][1] for f in fr])
            pred_mid = pred[:, [limbs.index(h) for h in hips]].mean(1, keepdims=True)
            true_mid = true[:, [GT_LIMBS.index(h) for h in GT_HIPS]].mean(1, keepdims=True)
            err.append(mpjpe(pred - pred_mid, true - true_mid))
            pa.append(pa_mpjpe(pred, true))
            root = np.stack([per[f][2] for f in fr])
            gt_root = np.stack([per[f][3] for f in fr]).mean(1)
            depth_mm.append(np.abs(root[:, 2] - gt_root[:, 2]) * 1000)
            depth_pct.append(np.abs(root[:, 2] - gt_root[:, 2]) / gt_root[:, 2] * 100)
            for seg in np.split(np.arange(len(fr)), np.flatnonzero(np.diff(fr) != 1) + 1):
                for key, arr in (("pred", pred), ("gt", true), ("pred_rel", pred - pred_mid),
                                 ("gt_rel", true - true_mid)):
                    a, n = _jitter_mm(arr[seg])
                    jit[key][0] += a
                    jit[key][1] += n
    mh = mm.metrics.create()
    summ = mh.compute_many(accs, metrics=["num_switches", "mota", "idf1", "num_frames"], names=names,
                           generate_overall=True)
    j = {k: v[0] / max(v[1], 1) for k, v in jit.items()}
    per_seq = {n: int(summ.loc[n, "num_switches"]) for n in names}
    return {"id_switches": int(summ.loc["OVERALL", "num_switches"]), "id_switches_per_seq": per_seq,
            "mota": float(summ.loc["OVERALL", "mota"]), "idf1": float(summ.loc["OVERALL", "idf1"]),
            "jitter_mm": j["pred"], "jitter_gt_mm": j["gt"], "jitter_ratio": j["pred"] / j["gt"],
            "jitter_rel_mm": j["pred_rel"], "jitter_rel_ratio": j["pred_rel"] / j["gt_rel"],
            "mpjpe_mm": float(np.concatenate(err).mean()), "pa_mpjpe_mm": float(np.concatenate(pa).mean()),
            "root_depth_mm": float(np.concatenate(depth_mm).mean()),
            "root_depth_pct": float(np.concatenate(depth_pct).mean())}


def bench_mupots(seqs, noise):
    data, cams = _load_mupots(seqs)
    rows = {}
    for label, level in (("clean", 0.0), (f"noise {noise:g}", noise)):
        t0 = time.time()
        runs = _raw_runs(data, cams, seqs, level)
        sec = time.time() - t0
        for smooth in (False, True):
            rows[f"{label}, {'smoothed' if smooth else 'per frame'}"] = _evaluate(runs, data, smooth)
        rows[f"{label}, per frame"]["seconds"] = sec
    return rows


def _make_clips(folder: Path, loops: int = LOOPS) -> tuple[Path, Path]:
    """The real clip, and a 640x480 4-person clip made of it (two half-size copies side by side, `loops` times over)."""
    import cv2

    cap = cv2.VideoCapture(str(CLIP))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    out = folder / f"four_640x480_{loops}.mp4"
    vw = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
    for k in range(loops):  # back and forth, so that the motion stays continuous
        for img in frames if k % 2 == 0 else frames[::-1]:
            half = cv2.resize(img[:, 160:1120], (320, 240), interpolation=cv2.INTER_AREA)  # 960x720 -> 320x240
            canvas = np.full((480, 640, 3), 127, np.uint8)
            canvas[120:360, :320] = half
            canvas[120:360, 320:] = cv2.flip(half, 1)
            vw.write(canvas)
    vw.release()
    return CLIP, out


def _run_infer(video: Path, out: Path, *extra) -> dict:
    cmd = [sys.executable, "-m", "mugcli.cli", "infer", str(video), "--out", str(out), "--threads", "2", *extra]
    t0 = time.time()
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    wall = time.time() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    m = re.search(r"(\d+) frames.*?\(([\d.]+) frames/s\)", p.stderr)
    if p.returncode != 0 or not m:
        raise SystemExit(f"mug infer failed ({p.returncode}): {p.stderr[-2000:]}")
    tracks = json.loads((out / "tracks.json").read_text())
    return {"frames": int(m.group(1)), "frames_per_s": float(m.group(2)), "process_s": round(wall, 2),
            "process_cpu_s": round(cpu, 2), "tracks": len(tracks["tracks"])}


def bench_speed():
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        real, four = _make_clips(tmp)
        short = _make_clips(tmp, 2)[1]
        clips = (("real clip 1280x720", real), ("640x480, 4 people", four), ("640x480, 4 people, short", short))
        for name, clip in clips:
            for extra in ((), ("--preview",)) + ((("--rig",),) if clip == four else ()):
                label = f"{name}{' ' + extra[0] if extra else ''}"
                rows[label] = _run_infer(clip, tmp / label.replace(" ", "_").replace(",", ""), *extra)
    for extra in ("", " --preview"):  # the cost of one more frame: the 40-frame run less the 10-frame one
        long, brief = rows[f"640x480, 4 people{extra}"], rows[f"640x480, 4 people, short{extra}"]
        n = long["frames"] - brief["frames"]
        rows[f"640x480, 4 people{extra}: one more frame"] = {
            "frames": n, "frames_per_s": n / (long["process_s"] - brief["process_s"]),
            "process_s": long["process_s"] - brief["process_s"],
            "process_cpu_s": long["process_cpu_s"] - brief["process_cpu_s"], "tracks": long["tracks"],
            "cpu_ms_per_frame": 1000 * (long["process_cpu_s"] - brief["process_cpu_s"]) / n}
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mupots", action="store_true")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--seqs", type=int, nargs="*", default=[1, 3, 5, 7, 9, 11, 13, 15, 17, 19])
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--json-out", type=Path)
    a = ap.parse_args()
    if not (a.mupots or a.speed):
        a.mupots = a.speed = True
    report = {"load_average_start": os.getloadavg()}
    if a.mupots:
        if not MUPOTS.is_file():
            raise SystemExit(f"{MUPOTS} is absent")
        report["mupots"] = bench_mupots(a.seqs, a.noise)
        print("MuPoTS-3D odd sequences, poses mode, people shuffled | ID sw | MOTA | IDF1 | jitter mm/f² (× GT) | "
              "root-rel jitter (× GT) | MPJPE | PA-MPJPE | root depth mm (%)")
        for k, r in report["mupots"].items():
            print(f"{k:28s} | {r['id_switches']:3d} | {r['mota']:.3f} | {r['idf1']:.3f} | {r['jitter_mm']:5.1f} "
                  f"({r['jitter_ratio']:.2f}×, GT {r['jitter_gt_mm']:.1f}) | {r['jitter_rel_mm']:5.1f} "
                  f"({r['jitter_rel_ratio']:.2f}×) | {r['mpjpe_mm']:5.1f} | {r['pa_mpjpe_mm']:5.1f} | "
                  f"{r['root_depth_mm']:5.0f} ({r['root_depth_pct']:.1f} %)")
    if a.speed:
        report["speed"] = bench_speed()
        print("speed (mug infer CLIP --out DIR --threads 2) | frames | frames/s of the run | whole process s | "
              "its CPU s (user + sys) | tracks")
        for k, r in report["speed"].items():
            print(f"{k:32s} | {r['frames']} | {r['frames_per_s']:.1f} | {r['process_s']:.1f} | "
                  f"{r['process_cpu_s']:.1f} | {r['tracks']}"
                  + (f" | CPU {r['cpu_ms_per_frame']:.0f} ms a frame" if "cpu_ms_per_frame" in r else ""))
    report["load_average_end"] = os.getloadavg()
    print(f"load average: start {report['load_average_start'][0]:.1f}, end {report['load_average_end'][0]:.1f} "
          f"(2 cores, shared)")
    if a.json_out:
        a.json_out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
