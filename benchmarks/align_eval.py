"""The alignment step (mugcli/align.py) on and off: accuracy and reprojection, synthetic held-out and Human3.6M.

    python benchmarks/align_eval.py [--model mugcli/models/mug.onnx] [--scenes 100] [--steps 0 5]

Runs mug eval's own routes (train/evaluate.py: evaluate_synthetic on the held-out scenes of train/loop.py, clean
and with simulated detector errors; evaluate_h36m on the four real frames, from their GT 2D and from the photos)
once per --steps value (0 = no alignment) and prints PA-MPJPE, MPJPE and the reprojection error against the 2D
input (% of the person's height), one row per route and number of steps.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mugcli.body import DEFAULT_ASSETS, load_body_assets  # noqa: E402
from mugcli.runtime import DEFAULT_MODEL, MugSession  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--steps", type=int, nargs="+", default=[0, 5])
    ap.add_argument("--real", type=Path, default=REPO.parent / "shared" / "data" / "real3d" / "h36m")
    args = ap.parse_args()
    from mugcli.stage2d import Stage2D
    from mugcli.train import data as D
    from mugcli.train.config import TrainConfig
    from mugcli.train.evaluate import evaluate_h36m, evaluate_synthetic
    from mugcli.train.loop import heldout_scenes, pose_sampler

    t0 = time.time()
    assets = load_body_assets(DEFAULT_ASSETS)
    net = MugSession(args.model, DEFAULT_ASSETS)
    cfg = TrainConfig()
    cfg.scene.whole_pose = net.whole_pose
    maker = D.BodyMaker(assets, pose_sampler(cfg))
    held = {noise: heldout_scenes(maker, assets, cfg.scene, args.scenes, noise=noise, keep_full=True)
            for noise in (False, True)}
    front = Stage2D()
    print(f"{args.model}: {args.scenes} held-out scenes; PA-MPJPE / MPJPE mm (Human3.6M: limb joints, mid-hip "
          "aligned), reprojection vs the 2D input in % of height (mean)")
    print("| route | steps | PA-MPJPE | MPJPE | reprojection |")
    print("|---|---|---|---|---|")
    for steps in args.steps:
        for noise in (False, True):
            r = evaluate_synthetic(net, held[noise], assets, align_steps=steps)["all"]
            print(f"| synthetic, {'detector noise' if noise else 'clean'} | {steps} | {r['pa_mpjpe_mm']:.1f} | "
                  f"{r['mpjpe_mm']:.1f} | {r['reproj_pct_mean']:.1f} % |")
        h = evaluate_h36m(net, args.real, assets, front, align_steps=steps)
        if h is None:
            continue
        for key, label in (("gt", "Human3.6M, GT 2D"), ("gt_h36m17", "Human3.6M, GT 2D h36m17 (no face)"),
                           ("photo", "Human3.6M, photos")):
            v = h["variants"].get(key)
            if v:
                print(f"| {label} | {steps} | {v['limb_pa_mpjpe_mm']:.1f} | {v['limb_mpjpe_mm']:.1f} | "
                      f"{v['reproj_pct_mean']:.1f} % |")
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
