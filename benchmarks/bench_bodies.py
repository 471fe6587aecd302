"""Training bodies against real people: bone lengths of the synthetic scenes' Anny bodies (their rig joint centres,
what mocap-style 2D marks) beside those of MuPoTS-3D's ground truth (docs/accuracy.md). Needs the train extra.

    python benchmarks/bench_bodies.py [--bodies 600] [--mupots DIR] [--min-age 0] [--poses 4000]

Prints the median of each bone (mm) for all sampled bodies, for adults (morphological age >= 18) and for the real
set, and the ratio of ours to the real one. The sampler is train/data.py's (BodyMaker, SHAPE_MIN_AGE).

--poses N: the pose prior against real poses, in 3D. N training poses (train/data.py's pose_bank_sampler on the
bank cache/pose_bank.npz, as training draws them) and every 5th valid MuPoTS person are each described by the
directions of their 8 limb bones (upper arms, forearms, thighs, shins) in the body's own frame (x: right hip to
left hip, y: mid-hip to mid-shoulder made orthogonal to x), so that neither the camera, the facing nor the joint
definitions (bone lengths) count; for each real pose the nearest training pose gives a distance, the mean angle
between corresponding bones (degrees). The same for 1,000 more training poses drawn apart (how near a pose the prior
does produce lies) gives the yardstick. Printed: the median and 90th percentile of each, per MuPoTS sequence, and
the bones that differ most at the nearest pose, and the share of people with a hip or a knee bent under 120 degrees
in each (eval_mupots.joint_angle)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def anny_bones(n: int, seed: int, min_age: float) -> tuple[dict, np.ndarray]:
    import torch

    from mugcli.body import load_body_assets
    from mugcli.train.data import BodyMaker, rest_pose_sampler
    from mugcli.train.eval_mupots import bone_lengths

    maker = BodyMaker(load_body_assets(), lambda rng, b: rest_pose_sampler(rng, b, sigma=0.0), min_age=min_age)
    torch.manual_seed(seed)
    pool, ages = maker.make(np.random.default_rng(seed), n, with_ages=True)
    return bone_lengths(pool.centres.astype(np.float64) * 1000.0), ages


def mupots_bones(folder: Path) -> dict | None:
    from mugcli.joints import MPI17_NAMES
    from mugcli.train.eval_mupots import LIMBS, bone_lengths, load

    d = load(folder)
    if d is None:
        return None
    keep = d["valid"]
    return bone_lengths(d["j3d"][keep][:, [MPI17_NAMES.index(n) for n in LIMBS]].astype(np.float64))


LIMB_BONES = (("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow"), ("left_elbow", "left_wrist"),
              ("right_elbow", "right_wrist"), ("left_hip", "left_knee"), ("right_hip", "right_knee"),
              ("left_knee", "left_ankle"), ("right_knee", "right_ankle"))


def bone_directions(j: np.ndarray) -> np.ndarray:
    """(N, 12, 3) limb joints (eval_mupots.LIMBS order) -> (N, 8, 3) unit bone directions in the body's frame."""
    from mugcli.train.eval_mupots import LIMBS

    at = {n: i for i, n in enumerate(LIMBS)}
    hip = 0.5 * (j[:, at["left_hip"]] + j[:, at["right_hip"]])
    sho = 0.5 * (j[:, at["left_shoulder"]] + j[:, at["right_shoulder"]])
    x = j[:, at["left_hip"]] - j[:, at["right_hip"]]
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = sho - hip
    y -= (y * x).sum(-1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    frame = np.stack([x, y, np.cross(x, y)], 1)  # (N, 3, 3) rows: the body's axes
    d = np.stack([j[:, at[b]] - j[:, at[a]] for a, b in LIMB_BONES], 1)
    d = np.einsum("nij,nbj->nbi", frame, d)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def nearest_angles(query: np.ndarray, ref: np.ndarray, chunk: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """For each (8, 3) query pose the nearest ref pose (chord distance of the stacked directions): (Q,) mean angle
    over the bones, degrees, and (Q, 8) each bone's angle."""
    r = ref.reshape(len(ref), -1)
    mean, per = [], []
    for s in range(0, len(query), chunk):
        q = query[s:s + chunk]
        best = np.argmax(q.reshape(len(q), -1) @ r.T, 1)  # max sum of cosines = min chord distance
        ang = np.degrees(np.arccos(np.clip((q * ref[best]).sum(-1), -1, 1)))
        mean.append(ang.mean(1))
        per.append(ang)
    return np.concatenate(mean), np.concatenate(per)


def pose_prior(n: int, folder: Path, seed: int) -> None:
    import torch

    from mugcli.body import load_body_assets
    from mugcli.joints import MPI17_NAMES
    from mugcli.train.config import DEFAULT_POSE_BANK
    from mugcli.train.data import BodyMaker, pose_bank_sampler
    from mugcli.train.eval_mupots import FLEXED_DEG, LIMBS, joint_angle, load

    d = load(folder)
    if d is None:
        raise SystemExit(f"{folder}: no MuPoTS file")
    bank = Path(__file__).resolve().parents[1] / DEFAULT_POSE_BANK
    maker = BodyMaker(load_body_assets(), pose_bank_sampler(bank))
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    train_j = maker.make(rng, n).centres.astype(np.float64)
    train = bone_directions(train_j)
    apart = bone_directions(maker.make(rng, 1000).centres.astype(np.float64))
    keep = np.flatnonzero(d["valid"])[::5]
    real_j = d["j3d"][keep][:, [MPI17_NAMES.index(x) for x in LIMBS]].astype(np.float64)
    real = bone_directions(real_j)
    for what, (a, b, c) in (("hip flexed", ("shoulder", "hip", "knee")), ("knee bent", ("hip", "knee", "ankle"))):
        share = [100 * (joint_angle(j, a, b, c) < FLEXED_DEG).mean() for j in (train_j, real_j)]
        print(f"{what} (under {FLEXED_DEG:.0f} degrees): training poses {share[0]:.0f} %, MuPoTS {share[1]:.0f} %")
    base, _ = nearest_angles(apart, train)
    got, per = nearest_angles(real, train)
    print(f"nearest training pose of {n}: mean bone angle, degrees (median / 90th percentile)")
    print(f"  training poses drawn apart (1000): {np.median(base):.1f} / {np.percentile(base, 90):.1f}")
    print(f"  MuPoTS persons ({len(real)}):       {np.median(got):.1f} / {np.percentile(got, 90):.1f}")
    seqs = d["seq"][keep]
    print("  per sequence (median): " + ", ".join(f"TS{s} {np.median(got[seqs == s]):.1f}" for s in np.unique(seqs)))
    names = [f"{a.split('_')[0][0]}.{a.split('_', 1)[1]}-{b.split('_', 1)[1]}" for a, b in LIMB_BONES]
    print("  per bone at the nearest pose (median): " + ", ".join(f"{nm} {v:.0f}" for nm, v in
                                                                  zip(names, np.median(per, 0))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-age", type=float, default=None, help="default: train/data.py's SHAPE_MIN_AGE")
    ap.add_argument("--poses", type=int, default=0, help="also the pose prior against MuPoTS (see above)")
    ap.add_argument("--mupots", type=Path,
                    default=Path(__file__).resolve().parents[2] / "shared/data/real3d/mupots")
    a = ap.parse_args()
    from mugcli.train.data import SHAPE_MIN_AGE

    ours, ages = anny_bones(a.bodies, a.seed, SHAPE_MIN_AGE if a.min_age is None else a.min_age)
    real = mupots_bones(a.mupots)
    adult = ages >= 18
    print(f"{a.bodies} Anny bodies (morphological age {ages.min():.0f}..{ages.max():.0f}, {adult.mean():.0%} adults)")
    print(f"{'bone':15s} {'all':>6s} {'adults':>7s} {'MuPoTS':>7s} {'all/real':>9s} {'adult/real':>10s}")
    for b, v in ours.items():
        r = float(np.median(real[b])) if real is not None else float("nan")
        m, ma = float(np.median(v)), float(np.median(v[adult])) if adult.any() else float("nan")
        print(f"{b:15s} {m:6.0f} {ma:7.0f} {r:7.0f} {m / r:9.2f} {ma / r:10.2f}")
    if a.poses:
        pose_prior(a.poses, a.mupots, a.seed)


if __name__ == "__main__":
    main()
