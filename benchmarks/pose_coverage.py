"""Pose coverage: how far each real Human3.6M frame is from the nearest training pose.

    python benchmarks/pose_coverage.py --bank cache/pose_bank.npz

Distance: PA-MPJPE (mm) on the 12 limb joints (shoulders, elbows, wrists, hips, knees, ankles): the training
skeleton is translated, rotated and scaled by least squares (similarity Procrustes) onto the real one, so the
mid-hip alignment is implied. Training joints are Anny's COCO-17 keypoints (anny.KeypointsRegressor.coco) on the
default body. Rows add the pose sources one by one; mirror images are always included, since the sampler mirrors;
the last row is what training actually draws (sample_poses alone). The four frames are for evaluation only (never
training); Human3.6M's joint definitions differ from COCO's (hips ~0.27 m vs ~0.18 m apart, shoulders lower and
narrower), which alone leaves a floor of several centimetres.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("ANNY_CACHE_DIR", str(REPO.parent / "cache" / "anny"))

COCO17 = ["nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
          "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
          "left_knee", "right_knee", "left_ankle", "right_ankle"]
LIMBS = ["left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow", "right_wrist",
         "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle"]
# the same joints in Human3.6M's 17-joint order (shared/data/PROVENANCE.md)
H36M_LIMBS = [11, 12, 13, 14, 15, 16, 4, 5, 6, 1, 2, 3]
MIRROR = [LIMBS.index(n.replace("left", "RIGHT").replace("right", "left").replace("RIGHT", "right")) for n in LIMBS]


def coco_limb_joints(rotations: np.ndarray, batch: int = 256) -> np.ndarray:
    """(M, 12, 3) metres: COCO limb keypoints of Anny's default body in the given local-ref rotations."""
    import anny
    import torch
    torch.set_num_threads(1)
    with torch.no_grad():
        model = anny.Anny().to(torch.float32)
        reg = anny.KeypointsRegressor.coco(model, labels=COCO17)
        W = reg.regression_weights[[COCO17.index(n) for n in LIMBS]]          # (12, V)
        out = []
        for i in range(0, len(rotations), batch):
            R = torch.as_tensor(rotations[i:i + batch], dtype=torch.float32)
            P = torch.eye(4).repeat(len(R), R.shape[1], 1, 1)
            P[:, :, :3, :3] = R
            out.append(torch.einsum("kv,bvd->bkd", W, model(pose_parameters=P)["vertices"]).numpy())
    return np.concatenate(out)


def mirror_joints(X: np.ndarray) -> np.ndarray:
    return X[:, MIRROR] * np.array([-1.0, 1.0, 1.0])


def pa_mpjpe_mm(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X (M, 12, 3) candidates, Y (12, 3) target: PA-MPJPE (M,) in mm (similarity Procrustes: translation,
    rotation and scale fitted by least squares)."""
    X = X - X.mean(1, keepdims=True)
    Y = Y - Y.mean(0)
    H = np.einsum("mki,kj->mij", X, Y)                       # sum_k x_k y_k^T
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    S[:, 2] *= d
    Vt[:, 2] *= d[:, None]
    R = np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)         # rotation taking X onto Y
    scale = S.sum(1) / np.einsum("mki,mki->m", X, X)
    Xa = scale[:, None, None] * np.einsum("mij,mkj->mki", R, X)
    return 1000 * np.linalg.norm(Xa - Y, axis=-1).mean(1)


def h36m_on_anny(S: np.ndarray) -> np.ndarray:
    """The real frames themselves retargeted onto Anny (local-ref rotations (4, 104, 3, 3)) with the mocap direction
    solver; limbs match exactly, so their PA-MPJPE is the floor set by joint definitions and body proportions.
    S: (4, 17, 3) Human3.6M joints (camera frame; the solver needs no particular axes)."""
    from mugcli.train.bvh import solve_world_deltas, world_to_local
    from mugcli.train.poses import load_rig
    rig = load_rig()
    j = {n: S[:, i] for i, n in enumerate(["pelvis", "hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l",
                                           "spine", "thorax", "nose", "head_top", "shoulder_l", "elbow_l", "wrist_l",
                                           "shoulder_r", "elbow_r", "wrist_r"])}

    def unit(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)
    lateral, up = unit(j["shoulder_l"] - j["shoulder_r"]), unit(j["thorax"] - j["pelvis"])
    forward = unit(np.cross(lateral, up))
    kp = {k: j[k] for k in ("hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r", "shoulder_l", "shoulder_r",
                            "elbow_l", "elbow_r", "wrist_l", "wrist_r")}
    for s in "lr":                                   # points Human3.6M lacks, placed where they would be
        kp["toe_" + s] = j["ankle_" + s] + 0.13 * forward - 0.04 * up
        kp["hand_" + s] = j["wrist_" + s] + 0.08 * unit(j["wrist_" + s] - j["elbow_" + s])
        kp["clav_" + s] = j["thorax"] + 0.15 * (j["shoulder_" + s] - j["thorax"])
        kp["eye_" + s] = j["nose"] + (0.03 if s == "l" else -0.03) * lateral
    kp.update(spine=j["spine"], chest=j["spine"], neck=j["thorax"], head=j["nose"] - 0.08 * forward)
    return world_to_local(rig, solve_world_deltas(rig, kp, rig.keypoints())).astype(np.float32)


def main() -> None:
    from mugcli.train.poses import load_pose_bank, sample_poses
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bank", type=Path, default=REPO / "cache" / "pose_bank.npz")
    ap.add_argument("--h36m", type=Path, default=REPO.parent / "shared/data/real3d/h36m/test_h36m_body3d.npz")
    ap.add_argument("--samples", type=int, default=20000, help="poses drawn with sample_poses for the last row")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.time()
    h36m = np.load(args.h36m)
    frames = [str(n).split("/")[1].split(".")[0] for n in h36m["imgname"]]
    real = h36m["S"][:, H36M_LIMBS, :3]
    bank = load_pose_bank(args.bank)
    fam = bank["family"]
    X = coco_limb_joints(bank["rotations"])
    X = np.concatenate([X, mirror_joints(X)])
    fam2 = np.concatenate([fam, fam])
    cmu = np.char.startswith(fam2, "mocap-")
    bvh = cmu | (fam2 == "makehuman")
    samples = coco_limb_joints(sample_poses(bank, np.random.default_rng(args.seed), args.samples))
    rows = [("(a) CMU mocap, mirrored", X[cmu], fam2[cmu]),
            ("(a) + MakeHuman poses", X[bvh], fam2[bvh]),
            ("(a) + (b) procedural families", X, fam2),
            (f"(a)+(b) + (c) {args.samples} sampled", np.concatenate([X, samples]),
             np.concatenate([fam2, np.full(len(samples), "sampled")])),
            (f"sample_poses alone ({args.samples})", samples, np.full(len(samples), "sampled"))]
    n_cmu, n_mh = int(cmu.sum() // 2), int((fam == "makehuman").sum())
    print(f"bank {args.bank}: {n_cmu} CMU frames, {n_mh} MakeHuman, {len(fam) - n_cmu - n_mh} procedural "
          f"(x2 mirrored); {args.samples} sampled; PA-MPJPE mm, 12 limb joints")
    print(f"| poses | {' | '.join(frames)} | mean |")
    print("|---" * (len(frames) + 2) + "|")
    nearest = []
    floor = coco_limb_joints(h36m_on_anny(h36m["S"][..., :3]))
    vals = np.array([pa_mpjpe_mm(floor[i:i + 1], y)[0] for i, y in enumerate(real)])
    print("| floor: the frame itself retargeted onto Anny | " + " | ".join(f"{v:.0f}" for v in vals)
          + f" | {vals.mean():.0f} |")
    for name, cand, labels in rows:
        d = np.stack([pa_mpjpe_mm(cand, y) for y in real])   # (4, M)
        best = d.argmin(1)
        vals = d[np.arange(len(real)), best]
        nearest.append(labels[best])
        print(f"| {name} | " + " | ".join(f"{v:.0f}" for v in vals) + f" | {vals.mean():.0f} |")
    print("nearest pose's family, last two rows:")
    for f, a, b in zip(frames, nearest[2], nearest[3], strict=True):
        print(f"  {f}: {a} / {b}")
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
