"""2D pose coverage: how far each annotated person of the shared photos is from the nearest training pose.

    python benchmarks/pose_coverage_2d.py --bank cache/pose_bank.npz [--data ../shared/data/images]

For every annotated person (bench_2d.load_folder: CrowdPose, OCHuman, MHP, AI Challenger, MPII) with at least 6
visible limb joints (shoulders, elbows, wrists, hips, knees, ankles), each training pose (Anny's COCO limb keypoints,
mirrored images included, as the sampler mirrors) is viewed from VIEWS (yaw every 20 degrees all round, pitch -20,
0, 20, 45 and 70 degrees: the camera below, level, above, high above), projected orthographically, and fitted to
the annotation's visible joints by a 2D similarity (translation, in-plane rotation, scale; least squares). The
person's distance is the best fit's RMS joint error over all poses and views, in units of the person's size (the
diagonal of the visible joints' 2D extent, as the training simulator defines it). Rows add the pose sources one by
one; `--families` names families to report separately (e.g. ones added since the last run) so that "before" is
the bank without them.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_2d import load_folder  # noqa: E402
from pose_coverage import LIMBS, coco_limb_joints, mirror_joints  # noqa: E402

COCO17 = ["nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
          "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
          "left_knee", "right_knee", "left_ankle", "right_ankle"]
LIMB_COCO = [COCO17.index(n) for n in LIMBS]
YAWS = np.arange(0, 360, 20)
PITCHES = (-20, 0, 20, 45, 70)
MIN_VISIBLE = 6
FOLDERS = ("crowdpose", "ochuman", "mhp", "aic", "mpii")


def views(X: np.ndarray) -> np.ndarray:
    """X (M, 12, 3) Anny frame (x left, y back, z up) -> (M * len(YAWS) * len(PITCHES), 12, 2) image-like
    orthographic projections (u right, v down), float32."""
    out = []
    for pitch in np.radians(PITCHES):
        for yaw in np.radians(YAWS):
            cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
            Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
            Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])  # tilt the body towards / away from the camera
            P = np.einsum("ij,mkj->mki", Rx @ Rz, X)
            out.append(np.stack([-P[..., 0], -P[..., 2]], -1).astype(np.float32))  # x left -> u right, z up -> v down
    return np.concatenate(out)


def fit_rms(C: np.ndarray, y: np.ndarray, vis: np.ndarray, chunk: int = 400_000) -> np.ndarray:
    """C (M, 12, 2) candidates, y (12, 2) target, vis (12,) bool -> (M,) RMS error over the visible joints after the
    best 2D similarity of each candidate onto y (closed form: a = sum x.y, b = sum x cross y, s R = (a, b)/|x|^2)."""
    yv = (y[vis] - y[vis].mean(0)).astype(np.float32)
    yy = float((yv ** 2).sum())
    k = int(vis.sum())
    out = np.empty(len(C), np.float32)
    for i in range(0, len(C), chunk):
        x = C[i:i + chunk][:, vis]
        x = x - x.mean(1, keepdims=True)
        a = np.einsum("mkd,kd->m", x, yv)
        b = (x[..., 0] * yv[:, 1] - x[..., 1] * yv[:, 0]).sum(1)
        xx = np.maximum(np.einsum("mkd,mkd->m", x, x), 1e-12)
        out[i:i + chunk] = np.sqrt(np.maximum(yy - (a * a + b * b) / xx, 0) / k)
    return out


def annotated_people(data: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """[(label, limb xy (12, 2) px, visible (12,) bool)] of every annotated person with enough visible limbs."""
    people = []
    for name in FOLDERS:
        if not (data / name).is_dir():
            continue
        for path, gts in load_folder(data / name):
            for i, (_, xy, vis) in enumerate(gts):
                v = np.asarray(vis)[LIMB_COCO] > 0
                if v.sum() >= MIN_VISIBLE:
                    people.append((f"{name}/{path.stem}#{i}", np.asarray(xy, float)[LIMB_COCO], v))
    return people


def limb_joints(bank_path: Path, rotations: np.ndarray) -> np.ndarray:
    """coco_limb_joints of the bank, cached beside it (keyed by the bank's size and mtime): minutes to compute."""
    st = bank_path.stat()
    cache = bank_path.with_name(f"{bank_path.stem}.limbs-{st.st_size}-{int(st.st_mtime)}.npy")
    if cache.exists():
        return np.load(cache)
    X = coco_limb_joints(rotations)
    np.save(cache, X)
    return X


def main() -> None:
    from mugcli.train.poses import load_pose_bank
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bank", type=Path, default=REPO / "cache" / "pose_bank.npz")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "images")
    ap.add_argument("--families", default="", help="comma-separated families reported as 'added' (the last row)")
    ap.add_argument("--worst", type=int, default=8, help="list this many least-covered people")
    args = ap.parse_args()
    t0 = time.time()
    people = annotated_people(args.data)
    bank = load_pose_bank(args.bank)
    fam = bank["family"]
    X = limb_joints(args.bank, bank["rotations"])
    X, fam = np.concatenate([X, mirror_joints(X)]), np.concatenate([fam, fam])
    added = np.isin(fam, [f for f in args.families.split(",") if f])
    C = views(X)
    cand_fam = np.tile(fam, len(YAWS) * len(PITCHES))
    d = []
    for _, y, v in people:
        ext = y[v].max(0) - y[v].min(0)
        d.append(fit_rms(C, y, v) / np.hypot(*ext))
    d = np.stack(d)                                                       # (people, candidates)
    cmu = np.char.startswith(cand_fam, "mocap-")
    old = ~np.tile(added, len(YAWS) * len(PITCHES))
    rows = [("CMU mocap, mirrored", cmu), ("+ MakeHuman poses", cmu | (cand_fam == "makehuman"))]
    if added.any():
        rows += [("+ procedural families (before)", old), (f"+ added: {args.families}", np.ones_like(old))]
    else:
        rows += [("+ procedural families", np.ones_like(old))]
    print(f"bank {args.bank}: {len(fam) // 2} poses (x2 mirrored) x {len(YAWS) * len(PITCHES)} views; "
          f"{len(people)} annotated people with >= {MIN_VISIBLE} visible limb joints; RMS error / person size")
    print("| poses | median | p90 | max | people > 0.10 |")
    print("|---|---|---|---|---|")
    best_rows = []
    for name, mask in rows:
        best = np.where(mask[None], d, np.inf).min(1)
        best_rows.append(np.where(mask[None], d, np.inf).argmin(1))
        print(f"| {name} | {np.median(best):.3f} | {np.percentile(best, 90):.3f} | {best.max():.3f} | "
              f"{int((best > 0.10).sum())} |")
    last = d[np.arange(len(people)), best_rows[-1]]
    print(f"least covered (all sources): person, distance, nearest family{' (before -> after)' * int(added.any())}")
    for i in np.argsort(-last)[:args.worst]:
        before = best_rows[-2][i]
        extra = f"   before {d[i, before]:.3f} {cand_fam[before]}" if added.any() else ""
        print(f"  {people[i][0]:45s} {last[i]:.3f} {cand_fam[best_rows[-1][i]]}{extra}")
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
