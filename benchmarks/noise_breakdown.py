"""What each kind of simulated detector error costs the shipped network, on mug eval's held-out scenes.

    python benchmarks/noise_breakdown.py [--model mugcli/models/mug.onnx] [--scenes 400]

Rows: clean 2D; each kind of train/data.py DETECTOR_ERRORS alone; all of them (mug eval's "detector noise"
row). The same 3D scenes and the same random draws in every row (simulate_detector draws them whichever
errors it makes). Columns as mug eval: PA-MPJPE and MPJPE (mm, 19 joints), MPVPE (mm), root depth error.
"""
from __future__ import annotations

import argparse
from functools import partial

from mugcli.body import DEFAULT_ASSETS, load_body_assets
from mugcli.runtime import DEFAULT_MODEL, MugNet
from mugcli.train import data as D
from mugcli.train.config import TrainConfig
from mugcli.train.evaluate import evaluate_synthetic
from mugcli.train.loop import heldout_scenes, pose_sampler


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(DEFAULT_MODEL))
    ap.add_argument("--scenes", type=int, default=400)
    args = ap.parse_args()
    assets = load_body_assets(DEFAULT_ASSETS)
    net = MugNet(args.model, DEFAULT_ASSETS)
    cfg = TrainConfig()
    cfg.scene.whole_pose = net.whole_pose
    maker = D.BodyMaker(assets, pose_sampler(cfg))
    original = D.simulate_detector
    rows = [("clean 2D", None)] + [(k, frozenset({k})) for k in sorted(D.DETECTOR_ERRORS)] + [
        ("all (mug eval)", D.DETECTOR_ERRORS)]
    print(f"{'2D errors':16s} {'PA-MPJPE':>9s} {'MPJPE':>7s} {'MPVPE':>7s} {'depth %':>8s} {'order %':>8s}")
    try:
        for name, errors in rows:
            D.simulate_detector = partial(original, errors=errors or frozenset())
            held = heldout_scenes(maker, assets, cfg.scene, args.scenes, noise=errors is not None, keep_full=True)
            r = evaluate_synthetic(net, held, assets)
            a = r["all"]
            print(f"{name:16s} {a['pa_mpjpe_mm']:9.1f} {a['mpjpe_mm']:7.1f} {a['mpvpe_mm']:7.1f} "
                  f"{a['root_depth_err_pct']:8.1f} {r['depth_order_pct']:8.1f}", flush=True)
    finally:
        D.simulate_detector = original


if __name__ == "__main__":
    main()
