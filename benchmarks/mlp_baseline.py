"""Diagnostic: a plain per-person MLP lifter (Martinez et al. 2017 style) on the same synthetic scenes as MUG.

It sees one person at a time (standardised 2D pose, where the person is in the 1000-px frame, its 2D size,
which joints are present) and regresses the 19 root-relative joints in camera axes. Compared with the shipped
network's `mug eval` joints (regressed from its mesh) on the same held-out scenes, it tells whether the
joints' error comes from the data (both plateau alike) or from the network (the MLP does much better).

    python benchmarks/mlp_baseline.py --people 300000 --minutes 8
    python benchmarks/mlp_baseline.py --inputs frame ray   # the same data, two lifters, one per input form

--inputs ray: the 2D joints as rays of a virtual camera turned to look down the person's root ray (normalised
image coordinates there; the camera's intrinsics undo the perspective of where the person stands), plus that
ray's direction; the lifter predicts the joints in the virtual camera's axes, rotated back for the scores.
Measured 2026-12-16, `--people 100000 --minutes 4 --scenes 200 --inputs frame ray` (≈ 1,050 steps each, 2 cores):
frame / ray, clean: PA-MPJPE 72.6 / 74.0 mm, MPJPE 120.8 / 119.2, orientation median 10.1 / 8.9°; noisy: PA-MPJPE
88.8 / 91.0, MPJPE 148.4 / 148.7, orientation 14.0 / 13.3°. With `--minutes 8` (≈ 2,250 steps each): clean
PA-MPJPE 65.9 / 63.9, MPJPE 106.0 / 100.7, orientation 9.0 / 7.7°; noisy PA-MPJPE 82.2 / 81.6, MPJPE 136.1 / 132.6,
orientation 12.8 / 11.7°: the ray form is ahead on every figure once both have trained a little longer (the
shipped lifter had ≈ 40,000 steps).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn as nn

from mugcli.body import DEFAULT_ASSETS, load_body_assets
from mugcli.constants import FRAME_PX
from mugcli.graph.features import ray_features, ray_rotations, to_frame
from mugcli.joints import NUM_JOINTS
from mugcli.metrics import pa_mpjpe, rotation_error_deg
from mugcli.train import data as D
from mugcli.train.config import TrainConfig
from mugcli.train.loop import heldout_scenes, pose_sampler


def person_inputs(scenes, inputs: str = "frame") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inputs, (N, 3J) targets and (N, 3, 3) camera -> lifter axes rotations of every person of the scenes."""
    xs, ys, rs = [], [], []
    for s in scenes:
        g = s.graph
        if inputs == "ray":
            cam = s.camera
            r = ray_rotations(g.xy_px[:, 0], cam)
            uv, _ = ray_features(g.xy_px, cam)  # (N, J, 2) in the virtual camera
            std = np.sqrt((uv ** 2).mean((1, 2)))
            xs.append(np.concatenate([(uv / np.maximum(std, 1e-6)[:, None, None]).reshape(len(uv), -1),
                                      r[:, 2], np.log(std + 1e-6)[:, None], g.present.astype(np.float32)], 1))
            ys.append((s.joints @ np.swapaxes(r, 1, 2)).reshape(len(uv), -1))
            rs.append(r)
            continue
        frame = to_frame(g.xy_px, s.camera.width, s.camera.height) / (FRAME_PX / 2) - 1.0  # (N, J, 2) in [-1, 1]
        mean = frame.mean(1)
        std = np.sqrt(((frame - mean[:, None]) ** 2).mean((1, 2)))
        standard = (frame - mean[:, None]) / np.maximum(std, 1e-4)[:, None, None]
        xs.append(np.concatenate([standard.reshape(len(frame), -1), mean, np.log(std + 1e-4)[:, None],
                                  g.present.astype(np.float32)], 1))
        ys.append(s.joints.reshape(len(frame), -1))
        rs.append(np.broadcast_to(np.eye(3), (len(frame), 3, 3)))
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32), np.concatenate(rs)


class Lifter(nn.Module):
    def __init__(self, din: int, dout: int, width: int = 1024, blocks: int = 2, dropout: float = 0.1):
        super().__init__()
        self.inp = nn.Sequential(nn.Linear(din, width), nn.BatchNorm1d(width), nn.ReLU())

        def block():
            return nn.Sequential(nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(width, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout))

        self.blocks = nn.ModuleList([block() for _ in range(blocks)])
        self.out = nn.Linear(width, dout)

    def forward(self, x):
        h = self.inp(x)
        for b in self.blocks:
            h = h + b(h)
        return self.out(h)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--people", type=int, default=300_000)
    ap.add_argument("--minutes", type=float, default=8.0)
    ap.add_argument("--scenes", type=int, default=400, help="held-out scenes (as mug eval)")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--inputs", nargs="+", choices=("frame", "ray"), default=["frame"])
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    cfg = TrainConfig()
    assets = load_body_assets(DEFAULT_ASSETS)
    maker = D.BodyMaker(assets, pose_sampler(cfg))
    rng = np.random.default_rng(args.seed)
    t0 = time.time()
    pool = maker.make(rng, 8192)
    scenes, n = [], 0
    while n < args.people:
        noisy = rng.random() < cfg.noise_frac
        scenes += D.make_scenes(rng, cfg.scene, pool, assets, 200, noise=noisy)
        n = sum(s.graph.num_people for s in scenes)
    print(f"{n} training people from {len(pool.coarse)} bodies in {time.time() - t0:.0f} s")
    held = {noise: heldout_scenes(maker, assets, cfg.scene, args.scenes, noise=noise) for noise in (False, True)}
    for form in args.inputs:
        torch.manual_seed(args.seed)
        train_and_score(form, scenes, held, args.minutes)


def train_and_score(form: str, scenes, held, minutes: float) -> None:
    x, y, _ = person_inputs(scenes, form)
    x_tr, y_tr = torch.as_tensor(x), torch.as_tensor(y)
    model = Lifter(x_tr.shape[1], y_tr.shape[1])
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    t1, step = time.time(), 0
    budget = minutes * 60
    while time.time() - t1 < budget:
        idx = torch.randint(len(x_tr), (1024,))
        for g in opt.param_groups:
            g["lr"] = 1e-3 if time.time() - t1 < 0.75 * budget else 1e-4
        loss = (model(x_tr[idx]) - y_tr[idx]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 500 == 0:
            print(f"step {step} loss {float(loss):.4f} m ({time.time() - t1:.0f} s)")
    model.eval()
    for noise in (False, True):
        x, y, r = person_inputs(held[noise], form)
        with torch.no_grad():
            pred = model(torch.as_tensor(x)).numpy().reshape(-1, NUM_JOINTS, 3) @ r  # back to camera axes
        gt = y.reshape(-1, NUM_JOINTS, 3) @ r
        print(f"inputs {form}, {'noisy' if noise else 'clean'}: {len(x)} people, "
              f"PA-MPJPE {pa_mpjpe(pred, gt).mean():.1f} mm, "
              f"MPJPE {np.linalg.norm(pred - gt, axis=-1).mean() * 1000:.1f} mm, "
              f"orientation median {np.median(rotation_error_deg(pred, gt)):.1f} deg")
    print(f"{step} steps of 1024 people")


if __name__ == "__main__":
    main()
