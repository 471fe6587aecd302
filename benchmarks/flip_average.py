"""Lead for a later change: does averaging the person lifter over the pose and its mirror image help?

Mirror: x -> -x in the frame and the standardised pose, left/right joints swapped; the prediction is mirrored back
(joints by joints.FLIP_INDEX, coarse vertices by the nearest vertex of the mirrored rest template: the coarse mesh is
not exactly symmetric, so this map is approximate). Prints PA-MPJPE / MPJPE (joints regressed from the mesh) of the
lifter alone, plain and averaged, on mug eval's 400 held-out scenes.

    python benchmarks/flip_average.py models/mug.pt
"""
from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.spatial import cKDTree

from mugcli.body import DEFAULT_ASSETS, load_body_assets
from mugcli.joints import FLIP_INDEX
from mugcli.metrics import mpjpe, pa_mpjpe
from mugcli.train import data as D
from mugcli.train.config import TrainConfig
from mugcli.train.loop import heldout_scenes, load_model, pose_sampler
from mugcli.train.person import person_arrays


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("--scenes", type=int, default=400)
    args = ap.parse_args()
    assets = load_body_assets(DEFAULT_ASSETS)
    cfg = TrainConfig()
    lifter = load_model(args.checkpoint, assets)[0].person.eval()
    rest = assets.template_vertices[0]
    dist, vflip = cKDTree(rest).query(rest * [-1, 1, 1])
    print(f"vertex mirror map: mean {dist.mean() * 1000:.1f} mm, max {dist.max() * 1000:.1f} mm off")
    flip, sign = list(FLIP_INDEX), torch.tensor([-1.0, 1.0, 1.0])
    maker = D.BodyMaker(assets, pose_sampler(cfg))
    for noise in (False, True):
        x, joints, _ = person_arrays(heldout_scenes(maker, assets, cfg.scene, args.scenes, noise=noise))
        x = torch.as_tensor(x)
        xf = x[:, flip].clone()
        xf[..., 0] *= -1  # frame x
        xf[..., 2] *= -1  # standardised x
        with torch.no_grad():
            v, vf = lifter(x)[1], lifter(xf)[1][:, vflip] * sign
        for name, verts in (("plain", v), ("mirror-averaged", (v + vf) / 2)):
            pred = np.einsum("jv,nvd->njd", assets.regressor_coarse, verts.numpy())
            print(f"{'noisy' if noise else 'clean'} {name}: PA-MPJPE {pa_mpjpe(pred, joints).mean():.1f} mm, "
                  f"MPJPE {mpjpe(pred, joints).mean():.1f} mm")


if __name__ == "__main__":
    main()
