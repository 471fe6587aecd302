"""Training bodies against real people: bone lengths of the synthetic scenes' Anny bodies (their rig joint centres,
what mocap-style 2D marks) beside those of MuPoTS-3D's ground truth (docs/accuracy.md). Needs the train extra.

    python benchmarks/bench_bodies.py [--bodies 600] [--mupots DIR] [--min-age 0]

Prints the median of each bone (mm) for all sampled bodies, for adults (morphological age >= 18) and for the real
set, and the ratio of ours to the real one. The sampler is train/data.py's (BodyMaker, SHAPE_MIN_AGE)."""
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-age", type=float, default=None, help="default: train/data.py's SHAPE_MIN_AGE")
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


if __name__ == "__main__":
    main()
