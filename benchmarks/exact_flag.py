"""What feature (j), "the 2D is exact", does on the held-out synthetic scenes: each set read with (j) off and on.

    .venv/bin/python benchmarks/exact_flag.py [--model mugcli/models/mug.onnx] [--scenes 200]

The held-out scenes of `mug eval --scenes N` (the same seed; with and without simulated detector errors), each read
by the network twice: (j) off for every person, then on (mugcli/graph/features.py EXACT_CHANNEL), all else as
`mug eval` reads it (train/evaluate.py evaluate_synthetic). Clean scenes with (j) on and noisy ones with it off are
what `mug eval` reports; the other two rows say what telling the network the wrong thing costs. Needs the train extra.
"""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from mugcli.body import DEFAULT_ASSETS, load_body_assets
from mugcli.graph.features import EXACT_CHANNEL
from mugcli.runtime import DEFAULT_MODEL, MugSession
from mugcli.train import data as D
from mugcli.train.config import TrainConfig
from mugcli.train.evaluate import evaluate_synthetic
from mugcli.train.loop import heldout_scenes, pose_sampler


def with_exact(scene, on: bool):
    g = scene.graph
    jf, mf = g.joint_features.copy(), g.mesh_features.copy()
    jf[..., EXACT_CHANNEL] = mf[..., EXACT_CHANNEL] = float(on)
    return replace(scene, graph=replace(g, joint_features=jf, mesh_features=mf))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--scenes", type=int, default=200)
    args = ap.parse_args()
    assets = load_body_assets(DEFAULT_ASSETS)
    net = MugSession(args.model)
    if not net.reads_exact:
        raise SystemExit(f"{args.model} does not read feature (j)")
    cfg = TrainConfig()
    cfg.scene.whole_pose = net.whole_pose
    maker = D.BodyMaker(assets, pose_sampler(cfg))
    print("| held-out 2D | (j) | persons | MPJPE | PA-MPJPE | root depth err (median) | depth order |")
    print("|---|---|---|---|---|---|---|")
    for noise in (False, True):
        held = heldout_scenes(maker, assets, cfg.scene, args.scenes, noise=noise, keep_full=True)
        for on in (False, True):
            r = evaluate_synthetic(net, [with_exact(h, on) for h in held], assets)
            a = r["all"]
            print(f"| {'detector errors' if noise else 'clean'} | {'on' if on else 'off'} | {a['persons']:.0f} | "
                  f"{a['mpjpe_mm']:.1f} | {a['pa_mpjpe_mm']:.1f} | {a['root_depth_err_pct']:.2f} % "
                  f"({a['root_depth_err_median_pct']:.2f} %) | {r['depth_order_pct']:.1f} % |", flush=True)


if __name__ == "__main__":
    main()
