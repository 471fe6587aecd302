"""`mug eval`: accuracy of a shipped (ONNX) network, on the held-out synthetic set and on real frames.

Synthetic: the fixed held-out scenes of train/loop.py (HELDOUT_SEED, own bodies), run through the same
path as `mug infer` (graph -> ONNX network -> depth -> back-projected root), with clean 2D input and with
simulated detector errors. Joints are the regressor applied to the output mesh (what result.json holds).
Real: the four Human3.6M frames in ../shared/data/real3d/h36m with their ground-truth 2D as input and
their own intrinsics; limbs compared after mid-hip alignment (evaluation only, never training).
Also (issue 19): the reprojection error of the output joints against the 2D input (eval_rows.py says how), and rows
for groups: people cut at the knees or the waist by the bottom border, the face removed, the h36m17 keypoint layout,
and the default camera (camera.make_camera, DEFAULT_FOV_DEG) instead of the real frames' intrinsics.
"""
from __future__ import annotations

import functools
import pickle
from pathlib import Path

import numpy as np

from ..body import DEFAULT_ASSETS, load_body_assets
from ..camera import Camera, make_camera
from ..constants import MIN_JOINT_SCORE
from ..graph.features import build_scene_graph
from ..joints import JOINT_INDEX, LIMB_NAMES, ROOT, SKELETON_EDGES
from ..metrics import depth_order_correct, mpjpe, pa_mpjpe, rotation_error_deg
from ..pipeline import predict_scene
from ..runtime import MugSession
from . import eval_rows as R
from . import require_torch
from .eval_mupots import FLEXED_DEG, joint_angle
from .eval_mupots import LIMBS as MUPOTS_LIMBS
from .eval_rows import H36M_TO_OURS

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

# The extra rows (issue 19), after the model card's: key in the synthetic result / in an H36M frame's "variants",
# and the row's label.
GROUP_BINS = (("cut_knees", "cut at the knees (both ankles below the image)"),
            ("cut_waist", "cut at the waist (knees and ankles below)"),
            ("root_given", "pelvis given"), ("root_absent", "pelvis absent (root placed by its seen joints)"),
            ("hip_flexed", "a hip flexed under 120° (sitting, crouching, a knee raised)"),
            ("knee_bent", "a knee bent under 120°"), ("straight", "neither"))
H36M_VARIANTS = (("gt", "GT 2D, coco17-mapped, own intrinsics"), ("gt_h36m17", "GT 2D, h36m17 layout (face absent)"),
                 ("gt_cut_knees", "GT 2D, image cut above the ankles"),
                 ("gt_cut_waist", "GT 2D, image cut above the knees"),
                 ("gt_default_camera", "GT 2D, default camera (60° across)"), ("photo", "photo, own intrinsics"),
                 ("photo_no_face", "photo, face joints removed"),
                 ("photo_default_camera", "photo, default camera (60° across)"))


def evaluate_synthetic(net: MugSession, scenes: list, assets, align_steps: int = 0) -> dict:
    rows = []
    order_ok = order_n = 0
    for s in scenes:
        out, root, joints = predict_scene(net, s.graph, s.camera, assets, align_steps)
        gt_joints = s.joints
        full = assets.upsample(out.vertices)
        score = s.graph.present.astype(np.float32)
        height = R.height_px(s.xy_true)
        cam_joints = joints + root[:, None]  # (N, J, 3) m, camera frame: result.json's joints
        reproj = R.reprojection_error_pct(cam_joints, s.camera, s.graph.xy_px, score, height)
        reproj_true = R.reprojection_error_pct(cam_joints, s.camera, s.xy_true, score, height)
        cut = R.legs_cut(s.xy_true, s.camera)
        limbs = gt_joints[:, [JOINT_INDEX[x] for x in MUPOTS_LIMBS]]
        hip_deg, knee_deg = joint_angle(limbs, "shoulder", "hip", "knee"), joint_angle(limbs, "hip", "knee", "ankle")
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
                "reproj": float(reproj[n]), "reproj_true": float(reproj_true[n]), "cut": int(cut[n]),
                "root_given": bool(s.graph.present[n, ROOT]), "hip_deg": float(hip_deg[n]),
                "knee_deg": float(knee_deg[n]),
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
                "orient_median_deg": np.median([r["orient_deg"] for r in sel]),
                **{f"{k}_pct_{m}": v for k in ("reproj", "reproj_true")
                   for m, v in R.mean_median([r[k] for r in sel]).items()}}

    res = {"all": summary(rows), "depth_order_pct": 100.0 * order_ok / max(order_n, 1), "pairs": order_n}
    for lo, hi in PEOPLE_BINS:
        res[f"people_{lo}-{hi}"] = summary([r for r in rows if lo <= r["people"] <= hi])
    res["small_bodies"] = summary([r for r in rows if r["skeleton_m"] < SMALL_SKELETON_M])
    res["other_bodies"] = summary([r for r in rows if r["skeleton_m"] >= SMALL_SKELETON_M])
    res["none_missing"] = summary([r for r in rows if r["missing"] == 0])
    res["many_missing"] = summary([r for r in rows if r["missing"] >= MANY_MISSING])
    res["near_axis"] = summary([r for r in rows if r["ray_deg"] < NEAR_AXIS_DEG])
    res["off_axis"] = summary([r for r in rows if r["ray_deg"] >= OFF_AXIS_DEG])
    res["cut_knees"] = summary([r for r in rows if r["cut"] == R.CUT_KNEES])
    res["cut_waist"] = summary([r for r in rows if r["cut"] == R.CUT_WAIST])
    res["root_given"] = summary([r for r in rows if r["root_given"]])
    res["root_absent"] = summary([r for r in rows if not r["root_given"]])
    res["hip_flexed"] = summary([r for r in rows if r["hip_deg"] < FLEXED_DEG])  # as MuPoTS's rows (eval_mupots)
    res["knee_bent"] = summary([r for r in rows if r["knee_deg"] < FLEXED_DEG])
    res["straight"] = summary([r for r in rows if min(r["hip_deg"], r["knee_deg"]) >= FLEXED_DEG])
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


def _h36m_variant(net: MugSession, assets, align_steps: int, xy: np.ndarray, score: np.ndarray, cam: Camera,
                  gt: np.ndarray, gt_xy: np.ndarray, gt_score: np.ndarray, height: np.ndarray,
                  exact: bool = False, centre: bool = False) -> dict:
    """One real frame through one route: xy (1, J, 2) px and score (1, J) given, gt (17, 3) m the H36M 3D joints,
    gt_xy (1, J, 2) px / gt_score (1, J) our joints of the GT 2D, height (1,) px its extent in y; exact: the network
    is told the 2D is exact (feature (j)), centre: that it marks joint centres (feature (i)), when it reads them."""
    graph = build_scene_graph(xy, score, cam.width, cam.height, assets, whole_pose=net.whole_pose, camera=cam,
                              exact=exact and net.reads_exact, centre=centre and net.reads_joint_kind)
    _, root, joints = predict_scene(net, graph, cam, assets, align_steps)
    mp, pa = _limb_errors(joints[0], gt)
    cam_joints = joints + root[:, None]
    both = np.where(gt_score > 0, score, 0.0)  # against the GT 2D: the given joints the GT has
    depth, true_d = float(root[0, 2]), float(gt[0, 2])
    return {"limb_mpjpe_mm": mp, "limb_pa_mpjpe_mm": pa, "root_depth_m": depth, "depth_err_m": abs(depth - true_d),
            "depth_err_pct": 100 * abs(depth - true_d) / true_d,
            "reproj_pct": float(R.reprojection_error_pct(cam_joints, cam, xy, score, height)[0]),
            "reproj_true_pct": float(R.reprojection_error_pct(cam_joints, cam, gt_xy, both, height)[0]),
            "joints_given": int((score >= MIN_JOINT_SCORE).sum())}


def evaluate_h36m(net: MugSession, folder: Path, assets, front=None, align_steps: int = 0,
                  exact_2d: bool = True) -> dict | None:
    """Per-frame limb MPJPE (mid-hip aligned) and PA-MPJPE on the four real frames; None if absent.
    With `front` (a stage2d.Stage2D), also from the photos through the image path. Each frame's "variants" hold
    the routes of H36M_VARIANTS (with root depth and reprojection errors); "variants" the means over the frames.
    exact_2d: the ground-truth 2D routes are told exact (feature (j)); the photos' never are."""
    npz, cams = folder / "test_h36m_body3d.npz", folder / "cameras.pkl"
    if not npz.is_file() or not cams.is_file():
        return None
    d = np.load(npz)
    cameras = pickle.load(open(cams, "rb"))
    frames = {}
    variant = functools.partial(_h36m_variant, net, assets, align_steps)
    for k, name in enumerate(d["imgname"]):
        stem = Path(str(name)).name
        subject, cam_id = stem.split("_")[0], stem.split(".")[1].split("_")[0]
        c = cameras[(subject, cam_id)]
        f, cc = np.asarray(c["f"]).ravel(), np.asarray(c["c"]).ravel()
        cam = Camera(float(f[0]), float(f[1]), float(cc[0]), float(cc[1]), int(c["w"]), int(c["h"]), "intrinsics")
        default_cam = make_camera(cam.width, cam.height)
        xy, score = R.h36m_direct_19(d["part"][k])
        height = R.height_px(np.where(score[..., None] > 0, xy, np.nan))
        gt = d["S"][k, :, :3]
        truth = (gt, xy, score, height)
        v = {"gt": variant(xy, score, cam, *truth, exact=exact_2d),
             "gt_h36m17": variant(*R.h36m_layout_19(d["part"][k]), cam, *truth, exact=exact_2d, centre=True),
             "gt_default_camera": variant(xy, score, default_cam, *truth, exact=exact_2d)}
        for key, y_cut in R.cut_rows(xy, score).items():
            cut_cam, cut_score = R.crop_bottom(cam, xy, score, y_cut)
            v["gt_" + key] = variant(xy, cut_score, cut_cam, *truth, exact=exact_2d)
        row = {m: v["gt"][m] for m in ("limb_mpjpe_mm", "limb_pa_mpjpe_mm", "root_depth_m")}
        row["true_depth_m"] = float(gt[0, 2])
        if front is not None and (folder / stem).is_file():
            found = _photo_person(front, folder / stem, d["part"][k, :, :2])
            if found is not None:
                v["photo"] = variant(found[0], found[1], cam, *truth)
                v["photo_no_face"] = variant(found[0], R.drop_face(found[1]), cam, *truth)
                v["photo_default_camera"] = variant(found[0], found[1], default_cam, *truth)
                row["photo_limb_mpjpe_mm"] = v["photo"]["limb_mpjpe_mm"]
                row["photo_limb_pa_mpjpe_mm"] = v["photo"]["limb_pa_mpjpe_mm"]
                row["photo_root_depth_m"] = v["photo"]["root_depth_m"]
                row["photo_2d_err_px"] = found[2]
        row["variants"] = v
        frames[stem.split(".")[0]] = row
    keys = ("limb_mpjpe_mm", "limb_pa_mpjpe_mm", "photo_limb_mpjpe_mm", "photo_limb_pa_mpjpe_mm")
    mean = {m: float(np.mean([f[m] for f in frames.values() if m in f])) for m in keys
            if any(m in f for f in frames.values())}
    variants = {}
    for key, _ in H36M_VARIANTS:
        got = [f["variants"][key] for f in frames.values() if key in f["variants"]]
        if got:
            variants[key] = {"frames": len(got), **{m: float(np.mean([g[m] for g in got])) for m in got[0]},
                             **{f"{m}_{s}": x for m in ("reproj_pct", "reproj_true_pct")
                                for s, x in R.mean_median([g[m] for g in got]).items()}}
    return {"frames": frames, "mean": mean, "variants": variants}


def run(model: Path, scenes: int, real: Path, assets_path: Path = DEFAULT_ASSETS, noise_level: float = 1.0,
        stage: str | None = None, mupots: Path | None = None, mupots_every: int = 5, synthetic: bool = True,
        exact_2d: bool = True) -> dict:
    """noise_level: data.simulate_detector's level for the noisy held-out set (the same 3D scenes at any level);
    stage: the 2D stage for the real photos (stage2d.Stage2D's, None for its default); mupots: MuPoTS-3D's folder
    (eval_mupots.py; skipped when None or absent), every mupots_every-th frame; synthetic False: the real rows only;
    exact_2d: the real ground-truth 2D told exact (a network that reads feature (j)), False: read as a detector's.
    The synthetic clean scenes are told exact and the noisy ones not, as in training (data.make_scene)."""
    require_torch("mug eval")  # its synthetic scenes are Anny bodies
    from . import data as D
    from .config import TrainConfig
    from .loop import heldout_scenes, pose_sampler

    assets = load_body_assets(assets_path)
    net = MugSession(model, assets_path)
    cfg = TrainConfig()
    cfg.scene.whole_pose = net.whole_pose
    maker = D.BodyMaker(assets, pose_sampler(cfg))
    report = {"model": str(model), "trained": net.trained, "step": net.step, "scenes": scenes if synthetic else 0,
              "noise_level": noise_level}
    if mupots is not None:
        from .eval_mupots import evaluate_mupots

        report["mupots"] = evaluate_mupots(net, Path(mupots), assets, mupots_every, exact_2d=exact_2d)
    for noise in (False, True) if synthetic else ():
        held = heldout_scenes(maker, assets, cfg.scene, scenes, noise=noise, keep_full=True, noise_level=noise_level)
        key = "synthetic_noisy" if noise else "synthetic_clean"
        report[key] = evaluate_synthetic(net, held, assets)
        no_face = [f for f in (R.remove_face(h, assets, cfg.scene, net.whole_pose) for h in held) if f is not None]
        report[key + "_no_face"] = evaluate_synthetic(net, no_face, assets)
    from ..stage2d import Stage2D

    front = Stage2D(stage=stage)
    report["stage_2d"] = front.stage
    report["h36m"] = evaluate_h36m(net, Path(real), assets, front, exact_2d=exact_2d)
    return report


def format_report(r: dict) -> str:
    lines = [f"model {r['model']} (trained: {r['trained']}, step {r['step']}), {r['scenes']} held-out scenes"]
    head = ("| 2D input | people | persons | MPJPE | PA-MPJPE | MPVPE | root depth err (median) | orientation err "
            "(median) | depth order |")
    lines += [head, "|---|---|---|---|---|---|---|---|---|"]
    level = r.get("noise_level", 1.0)
    noisy = "detector noise" if level == 1.0 else f"detector noise x{level:g}"
    for key, label in (("synthetic_clean", "clean"), ("synthetic_noisy", noisy)):
        if key not in r:
            continue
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
    if r.get("mupots"):
        from .eval_mupots import format_mupots

        lines += format_mupots(r["mupots"])
    return "\n".join(lines + _format_extra(r, noisy))


def _format_extra(r: dict, noisy: str) -> list[str]:
    """The issue-19 tables after the model card's: reprojection error and the group rows."""
    def reproj(m, key):
        return f"{m[key + '_pct_mean']:.1f} % ({m[key + '_pct_median']:.1f} %)"

    lines = ["", "Reprojection error: the output joints (result.json's) projected with the image's camera, against the "
             f"2D input on its joints with score >= {MIN_JOINT_SCORE:g}; per person the mean in % of its true 2D "
             "height (y extent of its 19 exact projections; Human3.6M: of its GT 2D joints); mean (median) over "
             "people.",
             "| 2D input | group | persons | MPJPE | PA-MPJPE | MPVPE | root depth err (median) | orientation err "
             "(median) | depth order | reprojection vs given 2D | vs true 2D |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, label in (("synthetic_clean", "clean"), ("synthetic_noisy", noisy)):
        if key not in r:
            continue
        groups = [(r[key], "all", "all"), *((r[key], b, name) for b, name in GROUP_BINS)]
        if key + "_no_face" in r:
            groups.append((r[key + "_no_face"], "all", "face joints removed (all)"))
        for s, bin_, name in groups:
            m = s.get(bin_) or {}
            if not m:
                continue
            order = f"{s['depth_order_pct']:.1f} % of {s['pairs']:.0f}" if bin_ == "all" else ""
            lines.append(f"| {label} | {name} | {m['persons']:.0f} | {m['mpjpe_mm']:.1f} | {m['pa_mpjpe_mm']:.1f} | "
                         f"{m['mpvpe_mm']:.1f} | {m['root_depth_err_m']:.2f} m ({m['root_depth_err_pct']:.1f} %; "
                         f"{m['root_depth_err_median_pct']:.1f} %) | {m['orient_median_deg']:.1f}° | {order} | "
                         f"{reproj(m, 'reproj')} | {reproj(m, 'reproj_true')} |")
    v = (r.get("h36m") or {}).get("variants")
    if v:
        lines += ["", "| Human3.6M, mean over frames | frames | joints given | limb MPJPE (mid-hip) | PA-MPJPE | "
                  "root depth err | reprojection vs given 2D | vs GT 2D |", "|---|---|---|---|---|---|---|---|"]
        for key, name in H36M_VARIANTS:
            if key in v:
                m = v[key]
                lines.append(f"| {name} | {m['frames']} | {m['joints_given']:.1f} | {m['limb_mpjpe_mm']:.1f} | "
                             f"{m['limb_pa_mpjpe_mm']:.1f} | {m['depth_err_m']:.2f} m ({m['depth_err_pct']:.1f} %) | "
                             f"{reproj(m, 'reproj')} | {reproj(m, 'reproj_true')} |")
    return lines
