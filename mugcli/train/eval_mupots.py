"""`mug eval`'s real multi-person rows (issue 28): MuPoTS-3D's odd sequences from their ground-truth 2D.

The file (`mupots_odd_sequences.npz`, evaluation only, never training data) holds per person-frame the 17 joints of the
MPI-INF-3DHP order (joints.MPI17_NAMES) in 2D (px) and 3D (camera frame, mm), a camera per sequence and occlusion
flags. Each frame is one scene: all its valid people through the path of `mug infer` (graph, network, depth, roots;
pipeline.predict_scene) with the sequence's intrinsics; joints outside the image are absent. Two routes of the same 2D:
  * "h36m17": the 2D given as the h36m17 layout (MPI's neck as H36M's thorax, its head as H36M's neck/nose), the way
    a user's mocap-style 2D comes in: the network is told it marks joint centres (graph/features.py (i)) when it
    reads that, and its joints in that layout are the rig's joint centres regressed from the output mesh
    (body.JointCentres);
  * "coco17": the same 2D read as COCO keypoints with the face absent, our 19 joints (the regressor on the mesh).
Compared: the 12 limb joints (shoulders, elbows, wrists, hips, knees, ankles), mm. MPJPE and PCK@150 mm after
aligning the mid-hips (the MPI pelvis is the mid-hip point), PA-MPJPE after a similarity fit; per joint (after the
fit, and split by the file's occlusion flags); bone lengths against the ground truth's (medians); the root depth
error of the mid-hip point, |z - z*| / z*; depth order of the pairs of people of a frame by that point. Each route
compares two joint sets: the route's own ("own": centres for h36m17, ours for coco17) and the other one.
A documented subset by default: every EVERY_DEFAULT-th frame of each sequence (`mug eval --mupots-every 1`: all).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..body import load_joint_centres
from ..camera import Camera
from ..graph.features import MIN_PRESENT_JOINTS, build_scene_graph
from ..joints import COCO17_NAMES, JOINT_INDEX, LAYOUTS, MPI17_NAMES, layout_to_19
from ..metrics import procrustes_align
from ..pipeline import predict_scene

MUPOTS_FILE = "mupots_odd_sequences.npz"
EVERY_DEFAULT = 5
LIMBS = COCO17_NAMES[5:]  # the 12 compared joints, COCO order
PCK_MM = 150.0
# MPI name of each h36m17 joint (MPI's "thorax" is its neck; its "head" stands for H36M's neck/nose)
_H36M_FROM_MPI = {"h36m_neck_nose": "head"}
BONES = {"thigh": ("hip", "knee"), "shin": ("knee", "ankle"), "upper arm": ("shoulder", "elbow"),
         "forearm": ("elbow", "wrist")}
ROUTES = ("h36m17", "coco17")
FLEXED_DEG = 120.0  # PA-MPJPE also of the people whose hip (shoulder-hip-knee) or knee angle is below this (sitting,
# crouching, a knee raised) against the rest
LIMB_DZ_MM = 200.0  # a limb's depth direction (its far end nearer or farther than its near one) is counted where
# its ends differ by more than this in the ground truth's depth
ORDER_GAPS_MM = (250.0, 500.0)  # depth order also by the pair's true depth gap: under 250 mm, 250-500, 500 and more


def _sided(n):
    return [f"left_{n}", f"right_{n}"]


def bone_lengths(j: np.ndarray) -> dict:
    """(N, 12, 3) limb joints (LIMBS order) -> {bone: (N,) lengths}, both sides averaged; hip and shoulder width, torso
    (mid-hip to mid-shoulder)."""
    at = {n: i for i, n in enumerate(LIMBS)}

    def length(a, b):
        return np.linalg.norm(j[:, at[a]] - j[:, at[b]], axis=-1)

    out = {name: 0.5 * sum(length(f"{s}_{a}", f"{s}_{b}") for s in ("left", "right")) for name, (a, b) in BONES.items()}
    out["hip width"] = length("left_hip", "right_hip")
    out["shoulder width"] = length("left_shoulder", "right_shoulder")
    hip = 0.5 * (j[:, at["left_hip"]] + j[:, at["right_hip"]])
    sho = 0.5 * (j[:, at["left_shoulder"]] + j[:, at["right_shoulder"]])
    out["torso"] = np.linalg.norm(sho - hip, axis=-1)
    return out


def joint_angle(j: np.ndarray, a: str, b: str, c: str) -> np.ndarray:
    """(N, 12, 3) LIMBS joints -> (N,) the angle at joint b between a and c, degrees (the smaller of both sides)."""
    at = {n: i for i, n in enumerate(LIMBS)}
    out = []
    for side in ("left_", "right_"):
        u, v = j[:, at[side + a]] - j[:, at[side + b]], j[:, at[side + c]] - j[:, at[side + b]]
        cos = (u * v).sum(-1) / np.maximum(np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1), 1e-9)
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.minimum(*out)


def depth_direction_pct(pred: np.ndarray, gt: np.ndarray, people: np.ndarray | None = None) -> dict:
    """Of the limbs (BONES, both sides) whose ends differ by more than LIMB_DZ_MM in the ground truth's depth (camera
    z), the share whose direction (which end is nearer) the prediction gets right, %, and how many; people: a (N,)
    mask of the people to count (None: all)."""
    at = {n: i for i, n in enumerate(LIMBS)}
    keep = np.ones(len(gt), bool) if people is None else people
    out = {}
    def dz(j, a, b):
        return np.concatenate([j[keep, at[f"{s}_{b}"], 2] - j[keep, at[f"{s}_{a}"], 2] for s in ("left", "right")])

    for name, (a, b) in BONES.items():
        dz_g, dz_p = dz(gt, a, b), dz(pred, a, b)
        m = np.abs(dz_g) > LIMB_DZ_MM
        right = (np.sign(dz_g[m]) == np.sign(dz_p[m])).mean() if m.any() else np.nan
        out[name] = {"limbs": int(m.sum()), "right_pct": float(100 * right)}
    return out


def _mid_hip(j):
    return 0.5 * (j[:, LIMBS.index("left_hip")] + j[:, LIMBS.index("right_hip")])


def _route_input(j2d: np.ndarray, route: str, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(N, 17, 2) MPI 2D px -> our (N, 19, 2) xy and scores through the route's layout; joints outside the image 0."""
    inside = ((j2d >= 0) & (j2d < [cam.width, cam.height])).all(-1).astype(np.float32)
    names = LAYOUTS["h36m17"]
    at = [MPI17_NAMES.index(_H36M_FROM_MPI.get(n, n)) for n in names]
    return layout_to_19(j2d[:, at], inside[:, at], "h36m17")  # coco17 with the face absent: the same 19 slots


def load(folder: Path) -> dict | None:
    path = Path(folder) / MUPOTS_FILE
    if not path.is_file():
        return None
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


ALIGNED_STEPS = 10
"""The report's aligned rows: each person's mesh pulled onto its 2D joints by this many steps (mug infer --align N,
align.align) after the placement; more steps change nothing (10 and 40 the same to 0.1 mm on the odd sequences)."""


def evaluate_mupots(net, folder: Path, assets, every: int = EVERY_DEFAULT, align_steps: int = 0,
                    aligned_steps: int = ALIGNED_STEPS, exact_2d: bool = True) -> dict | None:
    """The rows of the module docstring for the network `net` (runtime.MugSession); None when the file is absent.
    aligned_steps > 0: also each route's own joints with `mug infer --align aligned_steps` (report["aligned"]).
    exact_2d: a network that reads feature (j) is told the ground-truth 2D is exact (`mug infer --exact-2d`);
    False: read as a detector's (report["exact_2d"] says which)."""
    d = load(folder)
    if d is None:
        return None
    keep = d["valid"] & (d["frame"] % every == 0)
    frames: dict = {}
    for i in np.flatnonzero(keep):
        frames.setdefault((int(d["seq"][i]), int(d["frame"][i])), []).append(i)
    exact = bool(exact_2d and getattr(net, "reads_exact", False))
    rows = _route_rows(net, d, frames, assets, align_steps, exact)
    report = {"every": every, "frames": len(frames), "persons": len(rows[ROUTES[0]]), "exact_2d": exact,
              "reads_exact": bool(getattr(net, "reads_exact", False))}
    for route in ROUTES:
        report[route] = {name: _summary(rows[route], name) for name in ("centre", "ours")}
        report[route]["own"] = "centre" if route == "h36m17" else "ours"
    if aligned_steps > 0 and align_steps == 0:
        rows = _route_rows(net, d, frames, assets, aligned_steps, exact)
        report["aligned"] = {"steps": aligned_steps, **{r: _summary(rows[r], report[r]["own"]) for r in ROUTES}}
    return report


def _route_rows(net, d: dict, frames: dict, assets, align_steps: int, exact: bool) -> dict:
    """{route: [per person: its frame, occlusion flags, GT and predicted joints (both joint kinds), mm]}."""
    cams = {int(s): c for s, c in zip(d["cams_seq"], d["cams"], strict=True)}
    centres = load_joint_centres()
    reg = {"centre": centres.centre_limbs_coarse(assets),
           "ours": assets.regressor_coarse[[JOINT_INDEX[n] for n in LIMBS]]}
    gt_at = [MPI17_NAMES.index(n) for n in LIMBS]
    rows: dict = {r: [] for r in ROUTES}
    for (seq, _), idx in sorted(frames.items()):
        fx, fy, cx, cy, w, h = cams[seq]
        cam = Camera(float(fx), float(fy), float(cx), float(cy), int(w), int(h), "intrinsics")
        idx = np.asarray(idx)
        gt = d["j3d"][idx][:, gt_at].astype(np.float64)  # (N, 12, 3) mm
        occ = d["occ"][idx][:, gt_at]
        for route in ROUTES:
            xy, score = _route_input(d["j2d"][idx].astype(np.float32), route, cam)
            ok = (score > 0).sum(1) >= MIN_PRESENT_JOINTS
            if not ok.any():
                continue
            centre = route == "h36m17" and getattr(net, "reads_joint_kind", False)
            graph = build_scene_graph(xy[ok], score[ok], cam.width, cam.height, assets, whole_pose=net.whole_pose,
                                      camera=cam, centre=centre, exact=exact)
            out, root, _ = predict_scene(net, graph, cam, assets, align_steps)
            own = "centre" if route == "h36m17" else "ours"
            for k, n in enumerate(np.flatnonzero(ok)):
                rec = {"seq": seq, "occ": occ[n], "gt": gt[n], "own": own}
                for name, r in reg.items():
                    rec[name] = 1000.0 * (np.einsum("jv,vd->jd", r, out.vertices[k]) + root[k])  # mm, camera
                rec["frame_key"] = (seq, int(d["frame"][idx[n]]))
                rows[route].append(rec)
    return rows


def _summary(rows: list, joints: str) -> dict:
    if not rows:
        return {}
    pred = np.stack([r[joints] for r in rows])  # (N, 12, 3) mm
    gt = np.stack([r["gt"] for r in rows])
    occ = np.stack([r["occ"] for r in rows])
    rel_p, rel_g = pred - _mid_hip(pred)[:, None], gt - _mid_hip(gt)[:, None]
    err = np.linalg.norm(rel_p - rel_g, axis=-1)  # (N, 12)
    pa_joint = np.linalg.norm(procrustes_align(pred, gt) - gt, axis=-1)  # (N, 12) mm after the similarity fit
    pa = pa_joint.mean(1)
    zp, zg = _mid_hip(pred)[:, 2], _mid_hip(gt)[:, 2]
    depth_rel = np.abs(zp - zg) / zg
    by_frame: dict = {}
    for k, r in enumerate(rows):
        by_frame.setdefault(r["frame_key"], []).append(k)
    pairs = np.array([(ks[a], ks[b]) for ks in by_frame.values() for a in range(len(ks))
                      for b in range(a + 1, len(ks))], int).reshape(-1, 2)
    gap = np.abs(zg[pairs[:, 0]] - zg[pairs[:, 1]])
    right = (zp[pairs[:, 0]] - zp[pairs[:, 1]]) * (zg[pairs[:, 0]] - zg[pairs[:, 1]]) > 0
    ok, tot = int(right.sum()), len(pairs)
    edges, by_gap = (0.0, *ORDER_GAPS_MM, np.inf), {}
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (gap >= lo) & (gap < hi)
        by_gap[f"{lo:.0f}-{hi:.0f}"] = {"pairs": int(m.sum()),
                                        "order_pct": float(100 * right[m].mean()) if m.any() else float("nan")}
    bones_p, bones_g = bone_lengths(pred), bone_lengths(gt)
    pose_class = {"hip flexed": joint_angle(gt, "shoulder", "hip", "knee") < FLEXED_DEG,
                  "knee bent": joint_angle(gt, "hip", "knee", "ankle") < FLEXED_DEG}
    pose_class["neither"] = ~(pose_class["hip flexed"] | pose_class["knee bent"])
    seqs = sorted({r["seq"] for r in rows})
    seq_of = np.array([r["seq"] for r in rows])
    return {
        "persons": len(rows), "pa_mpjpe_mm": float(pa.mean()), "pa_mpjpe_median_mm": float(np.median(pa)),
        "mpjpe_mm": float(err.mean()), "pck150_pct": float(100 * (err < PCK_MM).mean()),
        "root_depth_err_pct": float(100 * depth_rel.mean()),
        "root_depth_err_median_pct": float(100 * np.median(depth_rel)),
        "root_depth_bias_median_pct": float(100 * np.median((zp - zg) / zg)),
        "depth_order_pct": float(100 * ok / max(tot, 1)), "pairs": tot, "depth_order_by_gap_mm": by_gap,
        "per_joint_pa_mm": {n: float(pa_joint[:, i].mean()) for i, n in enumerate(LIMBS)},
        "pa_joint_seen_mm": float(pa_joint[~occ].mean()) if (~occ).any() else float("nan"),
        "pa_joint_occluded_mm": float(pa_joint[occ].mean()) if occ.any() else float("nan"),
        "occluded_share_pct": float(100 * occ.mean()),
        "bones_mm": {b: {"ours": float(np.median(bones_p[b])), "truth": float(np.median(bones_g[b])),
                         "ratio_median": float(np.median(bones_p[b] / bones_g[b]))} for b in bones_p},
        "per_sequence_pa_mm": {f"TS{s}": float(pa[seq_of == s].mean()) for s in seqs},
        "depth_direction": depth_direction_pct(pred, gt),
        "depth_direction_hip_flexed": depth_direction_pct(pred, gt, pose_class["hip flexed"]),
        "pa_by_pose_mm": {k: {"persons": int(m.sum()), "pa_mpjpe_mm": float(pa[m].mean()) if m.any() else float("nan")}
                          for k, m in pose_class.items()},
    }


def format_mupots(m: dict) -> list[str]:
    """The report's MuPoTS tables (markdown lines)."""
    told = ("told exact" if m.get("exact_2d") else "read as a detector's") if m.get("reads_exact", True) else \
        "a network that is not told whether it is exact"
    lines = ["", f"MuPoTS-3D odd sequences from GT 2D ({told}): every {m['every']}th frame, {m['frames']} frames, "
             f"{m['persons']} people; 12 limb joints, mm (MPJPE and PCK@150 after aligning the mid-hips)",
             "| route | joints compared | persons | PA-MPJPE (median) | MPJPE | PCK@150 | root depth err (median) | "
             "depth order | seen / occluded joints (PA) |", "|---|---|---|---|---|---|---|---|---|"]
    for route in ROUTES:
        for name in (m[route]["own"], "ours" if m[route]["own"] == "centre" else "centre"):
            s = m[route][name]
            if not s:
                continue
            label = ("rig joint centres" if name == "centre" else "our 19 (COCO-style)") + (
                " (own)" if name == m[route]["own"] else "")
            lines.append(f"| {route} | {label} | {s['persons']} | {s['pa_mpjpe_mm']:.1f} "
                         f"({s['pa_mpjpe_median_mm']:.1f}) | {s['mpjpe_mm']:.1f} | {s['pck150_pct']:.1f} % | "
                         f"{s['root_depth_err_pct']:.1f} % "
                         f"({s['root_depth_err_median_pct']:.1f} %) | {s['depth_order_pct']:.1f} % of {s['pairs']} | "
                         f"{s['pa_joint_seen_mm']:.1f} / {s['pa_joint_occluded_mm']:.1f} |")
    s = m["h36m17"][m["h36m17"]["own"]]
    if s:
        lines += ["", "MuPoTS per joint after the fit (h36m17 route, own joints), mm: " + ", ".join(
            f"{n} {v:.0f}" for n, v in s["per_joint_pa_mm"].items()),
            "Bone lengths, median, ours / truth (mm) and median ratio: " + ", ".join(
            f"{b} {v['ours']:.0f} / {v['truth']:.0f} ({v['ratio_median']:.2f})" for b, v in s["bones_mm"].items()),
            "Per sequence PA-MPJPE: " + ", ".join(f"{k} {v:.1f}" for k, v in s["per_sequence_pa_mm"].items()),
            f"PA-MPJPE by the true pose (hip or knee angle under {FLEXED_DEG:.0f} degrees): " + ", ".join(
                f"{k} {v['pa_mpjpe_mm']:.1f} ({v['persons']})" for k, v in s["pa_by_pose_mm"].items()),
            f"Limbs whose ends differ by more than {LIMB_DZ_MM:.0f} mm in depth, which end is nearer right (all / hip "
            "flexed): " + ", ".join(f"{b} {v['right_pct']:.1f} % of {v['limbs']} / "
                                    f"{s['depth_direction_hip_flexed'][b]['right_pct']:.1f} %"
                                    for b, v in s["depth_direction"].items()),
            "Depth order by the pair's true depth gap (mm): " + ", ".join(
                f"{k}: {v['order_pct']:.1f} % of {v['pairs']}" for k, v in s["depth_order_by_gap_mm"].items()),
            *([] if "aligned" not in m else [
                f"With `mug infer --align {m['aligned']['steps']}` (each mesh pulled onto its 2D joints), own joints: "
                + "; ".join(f"{r} PA-MPJPE {a['pa_mpjpe_mm']:.1f} ({a['pa_mpjpe_median_mm']:.1f}), MPJPE "
                            f"{a['mpjpe_mm']:.1f}, PCK@150 {a['pck150_pct']:.1f} %, root depth "
                            f"{a['root_depth_err_pct']:.1f} % ({a['root_depth_err_median_pct']:.1f} %), order "
                            f"{a['depth_order_pct']:.1f} %" for r in ROUTES if (a := m["aligned"][r]))]),
            "Root depth, signed, median (ours - truth) / truth (negative: placed too near): " + ", ".join(
            f"{r} {m[r][m[r]['own']]['root_depth_bias_median_pct']:+.1f} %" for r in ROUTES if m[r][m[r]["own"]])]
    return lines
