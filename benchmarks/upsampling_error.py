"""Error of the coarse -> full upsampling (mugcli/models/body_assets.npz) on realistic posed, shaped bodies.

    python benchmarks/upsampling_error.py [--bodies 512] [--pose-bank cache/pose_bank.npz]

Bodies: Anny shapes from SimpleShapeDistribution, poses from the training pose bank (mocap, MakeHuman,
procedural). Error: distance between U @ (full vertices at the coarse indices) and the full mesh, mm.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=512)
    ap.add_argument("--pose-bank", type=Path, default=Path("cache/pose_bank.npz"))
    args = ap.parse_args()
    import torch
    from anny.shape_distribution import SimpleShapeDistribution

    from mugcli.body import load_body_assets
    from mugcli.train import data as D

    assets = load_body_assets()
    maker = D.BodyMaker(assets, D.pose_bank_sampler(args.pose_bank))
    rng = np.random.default_rng(0)
    errs = []
    with torch.no_grad():
        for s in range(0, args.bodies, 128):
            b = min(128, args.bodies - s)
            torch.manual_seed(s)
            _, pheno = SimpleShapeDistribution(maker.model).sample(b)
            pose = torch.eye(4).repeat(b, 104, 1, 1)
            pose[:, :, :3, :3] = torch.as_tensor(maker.pose_sampler(rng, b))
            v = maker.model(pose_parameters=pose, phenotype_kwargs=pheno)["vertices"].numpy()
            rec = assets.upsample(v[:, assets.coarse_index])
            errs.append(np.linalg.norm(rec - v, axis=-1).reshape(-1) * 1000)
    e = np.concatenate(errs)
    print(f"{args.bodies} bodies: upsampling error mean {e.mean():.1f} mm, median {np.median(e):.1f} mm, "
          f"95th percentile {np.percentile(e, 95):.1f} mm, 99th {np.percentile(e, 99):.1f} mm")


if __name__ == "__main__":
    main()
