"""`mug eval`: accuracy of a shipped (ONNX) network, on the held-out synthetic set and on real frames.

Synthetic: the fixed held-out scenes of train/loop.py (HELDOUT_SEED, own bodies), run through the same
path as `mug infer` (graph -> ONNX network -> depth -> back-projected root), with clean 2D input and with
simulated detector errors. Joints are the regressor applied to the output mesh (what result.json holds).
Real: the four Human3.6M frames in ../shared/data/real3d/h36m with their ground-truth 2D as input and
their own intrinsics; limbs compared after mid-hip alignment (evaluation only, never training).
"""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from ..body import DEFAULT_ASSETS, load_body_assets
from ..camera import Camera, backproject, measure_to_depth
from ..graph.features import build_scene_graph
from ..joints import JOINT_INDEX, LIMB_NAMES, ROOT, SKELETON_EDGES
from ..metrics import depth_order_correct, mpjpe, pa_mpjpe, rotation_error_deg
from ..runtime import MugSession
from . import require_torch

PEOPLE_BINS = ((1, 1), (2, 3), (4, 5), (6, 8))
# Small bodies: total length of the 20 skeleton edges (joints.SKELETON_EDGES) below this. Held-out adults: median
# 4.5 m; the smallest ~6 % of Anny's SimpleShapeDistribution bodies, children, are below ~3.1 m. Reported apart:
# from 2D alone a child looks like a farther adult.
SMALL_SKELETON_M = 3.1
MANY_MISSING = 6  # people with at least this many of the 19 joints missing (mostly outside the image), reported apart
# (and those with none missing: with clean 2D, whole people, all in the image)
# People whose root ray is this far off the optical axis (degrees), reported apart: near the axis and far off it, the
# 2D pose of the same body differs by perspective (model.py PersonLifter, "ray" form)
NEAR_AXIS_DEG, OFF_AXIS_DEG = 10.0, 20.0

# Human3.6M 17-joint order of the real3d file -> our joint names (None: not compared / not given).
H36M_TO_OURS = ["pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle", None,
                "neck", "nose", None, "left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow",
                "right_wrist"]


def _predict(net: MugSession, graph, camera: Camera, reg_coarse: np.ndarray):
    out = net(graph)
    depth = measure_to_depth(out.depth_measure, camera.long_edge, camera.focal)
    root = backproject(graph.xy_px[:, ROOT], depth, camera)
    joints = np.einsum("jv,nvd->njd", reg_coarse, out.vertices)
    return out, root, joints


def evaluate_synthetic(net: MugSession, scenes: list, assets) -> dict:
    rows = []
    order_ok = order_n = 0
    for s in scenes:
        out, root, joints = _predict(net, s.graph, s.camera, assets.regressor_coarse)
        gt_joints = s.joints
        full = assets.upsample(out.vertices)
        for n in range(s.graph.num_people):
            rows.append({
                "people": s.graph.num_people,
                "missing": int((~s.graph.present[n]).sum()),
                "ray_deg": float(np.degrees(np.arccos(s.root_cam[n, 2] / np.linalg.norm(s.root_cam[n])))),
                "skeleton_m": float(sum(np.linalg.norm(gt_joints[n, a] - gt_joints[n, b]) for a, b in SKELETON_EDGES)),
                "mpjpe": float(mpjpe(joints[n], gt_joints[n])),
                "pa_mpjpe": float(pa_mpjpe(joints[n], gt_joints[n])),
                "orient_deg": float(rotation_error_deg(joints[n], gt_joints[n])),
                "mpvpe": float(mpjpe(full[n], s.vertices_full[n])) if s.vertices_full is not None else np.nan,
                "depth_abs": float(abs(root[n, 2] - s.root_cam[n, 2])),
                "depth_rel": float(abs(root[n, 2] - s.root_cam[n, 2]) / s.root_cam[n, 2]),
            })
        ok, tot = depth_order_correct(root[:, 2], s.root_cam[:, 2])
        order_ok, order_n = order_ok + ok, order_n + tot

    def summary(sel):
        if not sel:
            return {}
        return {"persons": len(sel), "mpjpe_mm": np.mean([r["mpjpe"] for r in sel]),
                "pa_mpjpe_mm": np.mean([r["pa_mpjpe"] for r in sel]), "mpvpe_mm": np.mean([r["mpvpe"] for r in sel]),
                "root_depth_err_m": np.mean([r["depth_abs"] for r in sel]),
                "root_depth_err_pct": 100 * np.mean([r["depth_rel"] for r in sel]),
                "root_depth_err_median_pct": 100 * np.median([r["depth_rel"] for r in sel]),
                "orient_median_deg": np.median([r["orient_deg"] for r in sel])}

    res = {"all": summary(rows), "depth_order_pct": 100.0 * order_ok / max(order_n, 1), "pairs": order_n}
    for lo, hi in PEOPLE_BINS:
        res[f"people_{lo}-{hi}"] = summary([r for r in rows if lo <= r["people"] <= hi])
    res["small_bodies"] = summary([r for r in rows if r["skeleton_m"] < SMALL_SKELETON_M])
    res["other_bodies"] = summary([r for r in rows if r["skeleton_m"] >= SMALL_SKELETON_M])
    res["none_missing"] = summary([r for r in rows if r["missing"] == 0])
    res["many_missing"] = summary([r for r in rows if r["missing"] >= MANY_MISSING])
    res["near_axis"] = summary([r for r in rows if r["ray_deg"] < NEAR_AXIS_DEG])
    res["off_axis"] = summary([r for r in rows if r["ray_deg"] >= OFF_AXIS_DEG])
    return {k: ({a: float(b) for a, b in v.items()} if isinstance(v, dict) else float(v)) for k, v in res.items()}


def _limb_errors(joints: np.ndarray, gt17: np.ndarray) -> tuple[float, float]:
    """(limb MPJPE after mid-hip alignment, limb PA-MPJPE), mm; joints (J, 3) ours, gt17 (17, 3) Human3.6M."""
    ours = [JOINT_INDEX[n] for n in LIMB_NAMES]
    theirs = [H36M_TO_OURS.index(n) for n in LIMB_NAMES]
    pred, gt = joints[ours], gt17[theirs]
    hip_p = 0.5 * (joints[JOINT_INDEX["left_hip"]] + joints[JOINT_INDEX["right_hip"]])
    hip_g = 0.5 * (gt17[H36M_TO_OURS.index("left_hip")] + gt17[H36M_TO_OURS.index("right_hip")])
    return float(mpjpe(pred - hip_p, gt - hip_g)), float(pa_mpjpe(pred, gt))


def _photo_person(front, image_path: Path, gt_xy: np.ndarray):
    """(xy, score, mean 2D joint error px) of the detected person whose joints best match the GT 2D, or None."""
    from ..images import read_image

    kp = front(read_image(image_path))
    if kp.num_people == 0:
        return None
    cols = [JOINT_INDEX[n] for n in H36M_TO_OURS if n is not None]
    rows = [i for i, n in enumerate(H36M_TO_OURS) if n is not None]
    d = np.linalg.norm(kp.xy[:, cols] - gt_xy[None, rows], axis=-1).mean(1)
    k = int(np.argmin(d))
    return kp.xy[k:k + 1], kp.score[k:k + 1], float(d[k])


def evaluate_h36m(net: MugSession, folder: Path, assets, front=None) -> dict | None:
    """Per-frame limb MPJPE (mid-hip aligned) and PA-MPJPE on the four real frames; None if absent.
    With `front` (a stage2d.Stage2D), also from the photos through the image path."""
    npz, cams = folder / "test_h36m_body3d.npz", folder / "cameras.pkl"
    if not npz.is_file() or not cams.is_file():
        return None
    d = np.load(npz)
    cameras = pickle.load(open(cams, "rb"))
    frames = {}
    for k, name in enumerate(d["imgname"]):
        stem = Path(str(name)).name
        subject, cam_id = stem.split("_")[0], stem.split(".")[1].split("_")[0]
        c = cameras[(subject, cam_id)]
        f, cc = np.asarray(c["f"]).ravel(), np.asarray(c["c"]).ravel()
        cam = Camera(float(f[0]), float(f[1]), float(cc[0]), float(cc[1]), int(c["w"]), int(c["h"]), "intrinsics")
        xy = np.zeros((1, 19, 2), np.float32)
        score = np.zeros((1, 19), np.float32)
        for i, n in enumerate(H36M_TO_OURS):
            if n is not None and n not in ("pelvis", "neck"):
                xy[0, JOINT_INDEX[n]] = d["part"][k, i, :2]
                score[0, JOINT_INDEX[n]] = 1.0
        for mid, (a, b) in {"pelvis": ("left_hip", "right_hip"), "neck": ("left_shoulder", "right_shoulder")}.items():
            xy[0, JOINT_INDEX[mid]] = 0.5 * (xy[0, JOINT_INDEX[a]] + xy[0, JOINT_INDEX[b]])
            score[0, JOINT_INDEX[mid]] = 1.0
        graph = build_scene_graph(xy, score, cam.width, cam.height, assets, whole_pose=net.whole_pose, camera=cam)
        _, root, joints = _predict(net, graph, cam, assets.regressor_coarse)
        gt = d["S"][k, :, :3]
        mp, pa = _limb_errors(joints[0], gt)
        row = {"limb_mpjpe_mm": mp, "limb_pa_mpjpe_mm": pa, "root_depth_m": float(root[0, 2]),
               "true_depth_m": float(gt[0, 2])}
        if front is not None and (folder / stem).is_file():
            found = _photo_person(front, folder / stem, d["part"][k, :, :2])
            if found is not None:
                g = build_scene_graph(found[0], found[1], cam.width, cam.height, assets, whole_pose=net.whole_pose,
                                      camera=cam)
                _, root_p, joints_p = _predict(net, g, cam, assets.regressor_coarse)
                row["photo_limb_mpjpe_mm"], row["photo_limb_pa_mpjpe_mm"] = _limb_errors(joints_p[0], gt)
                row["photo_root_depth_m"] = float(root_p[0, 2])
                row["photo_2d_err_px"] = found[2]
        frames[stem.split(".")[0]] = row
    keys = ("limb_mpjpe_mm", "limb_pa_mpjpe_mm", "photo_limb_mpjpe_mm", "photo_limb_pa_mpjpe_mm")
    mean = {m: float(np.mean([f[m] for f in frames.values() if m in f])) for m in keys
            if any(m in f for f in frames.values())}
    return {"frames": frames, "mean": mean}


def run(model: Path, scenes: int, real: Path, assets_path: Path = DEFAULT_ASSETS, noise_level: float = 1.0,
        stage: str | None = None) -> dict:
    """noise_level: data.simulate_detector's level for the noisy held-out set (the same 3D scenes at any level);
    stage: the 2D stage for the real photos (stage2d.Stage2D's, None for its default)."""
    require_torch("mug eval")  # its synthetic scenes are Anny bodies
    from . import data as D
    from .config import TrainConfig
    from .loop import heldout_scenes, pose_sampler

    assets = load_body_assets(assets_path)
    net = MugSession(model, assets_path)
    cfg = TrainConfig()
    cfg.scene.whole_pose = net.whole_pose
    maker = D.BodyMaker(assets, pose_sampler(cfg))
    report = {"model": str(model), "trained": net.trained, "step": net.step, "scenes": scenes,
              "noise_level": noise_level}
    for noise in (False, True):
        held = heldout_scenes(maker, assets, cfg.scene, scenes, noise=noise, keep_full=True, noise_level=noise_level)
        report["synthetic_noisy" if noise else "synthetic_clean"] = evaluate_synthetic(net, held, assets)
    from ..stage2d import Stage2D

    front = Stage2D(stage=stage)
    report["stage_2d"] = front.stage
    report["h36m"] = evaluate_h36m(net, Path(real), assets, front)
    return report


def format_report(r: dict) -> str:
    lines = [f"model {r['model']} (trained: {r['trained']}, step {r['step']}), {r['scenes']} held-out scenes"]
    head = ("| 2D input | people | persons | MPJPE | PA-MPJPE | MPVPE | root depth err (median) | orientation err "
            "(median) | depth order |")
    lines += [head, "|---|---|---|---|---|---|---|---|---|"]
    level = r.get("noise_level", 1.0)
    noisy = "detector noise" if level == 1.0 else f"detector noise x{level:g}"
    for key, label in (("synthetic_clean", "clean"), ("synthetic_noisy", noisy)):
        s = r[key]
        names = {"small_bodies": f"bones < {SMALL_SKELETON_M} m", "other_bodies": f"bones >= {SMALL_SKELETON_M} m",
                 "none_missing": "no joint missing", "many_missing": f">= {MANY_MISSING} joints missing",
                 "near_axis": f"ray < {NEAR_AXIS_DEG:g}° off axis",
                 "off_axis": f"ray >= {OFF_AXIS_DEG:g}° off axis"}
        labels = dict(names, all="all",
                      **{f"people_{lo}-{hi}": str(lo) if lo == hi else f"{lo}-{hi}" for lo, hi in PEOPLE_BINS})
        for bin_ in ["all"] + [f"people_{lo}-{hi}" for lo, hi in PEOPLE_BINS] + list(names):
            m = s.get(bin_) or {}
            if not m:
                continue
            order = f"{s['depth_order_pct']:.1f} % of {s['pairs']:.0f}" if bin_ == "all" else ""
            group = labels[bin_]
            lines.append(f"| {label} | {group} | {m['persons']:.0f} | {m['mpjpe_mm']:.1f} | "
                         f"{m['pa_mpjpe_mm']:.1f} | {m['mpvpe_mm']:.1f} | {m['root_depth_err_m']:.2f} m "
                         f"({m['root_depth_err_pct']:.1f} %; {m['root_depth_err_median_pct']:.1f} %) | "
                         f"{m['orient_median_deg']:.1f}° | {order} |")
    if r.get("h36m"):
        lines += ["", "| Human3.6M frame | GT 2D: limb MPJPE (mid-hip) | PA-MPJPE | root depth / true | "
                  f"photo ({r.get('stage_2d', 'top-down')} 2D stage): limb MPJPE | PA-MPJPE | root depth |",
                  "|---|---|---|---|---|---|---|"]

        def cell(f, key, fmt="{:.1f}"):
            return fmt.format(f[key]) if key in f else "not found"

        for name, f in r["h36m"]["frames"].items():
            lines.append(f"| {name} | {f['limb_mpjpe_mm']:.1f} | {f['limb_pa_mpjpe_mm']:.1f} | "
                         f"{f['root_depth_m']:.2f} / {f['true_depth_m']:.2f} m | {cell(f, 'photo_limb_mpjpe_mm')} | "
                         f"{cell(f, 'photo_limb_pa_mpjpe_mm')} | {cell(f, 'photo_root_depth_m', '{:.2f} m')} |")
        m = r["h36m"]["mean"]
        lines.append(f"| mean | {m['limb_mpjpe_mm']:.1f} | {m['limb_pa_mpjpe_mm']:.1f} | | "
                     f"{m.get('photo_limb_mpjpe_mm', float('nan')):.1f} | "
                     f"{m.get('photo_limb_pa_mpjpe_mm', float('nan')):.1f} | |")
    return "\n".join(lines)
