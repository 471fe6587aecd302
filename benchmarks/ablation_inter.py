"""The paper's inter-human edge ablation on a small budget: the same short training with no inter-human
edges, root-to-root edges only, and root + epsilon edges (epsilon = 100 / 200 / 300 px), each evaluated on
the held-out noisy synthetic scenes built with its own graph rule.

    python benchmarks/ablation_inter.py --minutes 15 --hidden 96 --out runs/ablation

Prints one row per variant: depth order, root depth error, PA-MPJPE. Meant for a GPU or a quiet CPU;
each variant trains from the same seed for the same wall time (or --steps).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

VARIANTS = {"none": ("none", 0.0), "root": ("root", 0.0), "eps100": ("full", 100.0), "eps200": ("full", 200.0),
            "eps300": ("full", 300.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=15.0, help="training wall time per variant")
    ap.add_argument("--steps", type=int, default=100000, help="training steps per variant (whichever comes first)")
    ap.add_argument("--hidden", type=int, default=96)
    ap.add_argument("--scenes", type=int, default=300, help="held-out scenes per variant")
    ap.add_argument("--out", type=Path, default=Path("runs/ablation"))
    ap.add_argument("--only", nargs="*", default=list(VARIANTS))
    args = ap.parse_args()

    from mugcli.app import export_checkpoint
    from mugcli.body import load_body_assets
    from mugcli.runtime import MugNet
    from mugcli.train import data as D
    from mugcli.train.evaluate import evaluate_synthetic
    from mugcli.train.loop import TrainConfig, heldout_scenes, pose_sampler
    from mugcli.train.loop import main as train

    assets = load_body_assets()
    rows = {}
    for name in args.only:
        inter, eps = VARIANTS[name]
        scene = D.SceneConfig(inter=inter, epsilon_px=eps)
        cfg = TrainConfig(out=args.out / name, hidden=args.hidden, minutes=args.minutes, max_steps=args.steps,
                          scene=scene, eval_every=10**9)
        train(cfg)
        onnx = args.out / name / "model.onnx"
        export_checkpoint(args.out / name / "ckpt.pt", onnx)
        maker = D.BodyMaker(assets, pose_sampler(cfg))
        held = heldout_scenes(maker, assets, scene, args.scenes, noise=True)
        rows[name] = evaluate_synthetic(MugNet(onnx), held, assets)
        rows[name]["config"] = dataclasses.asdict(scene)
        (args.out / "ablation.json").write_text(json.dumps(rows, indent=1))
    print("| inter-human edges | depth order | root depth err | PA-MPJPE | MPJPE |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        a = r["all"]
        print(f"| {name} | {r['depth_order_pct']:.1f} % | {a['root_depth_err_pct']:.1f} % | "
              f"{a['pa_mpjpe_mm']:.1f} mm | "
              f"{a['mpjpe_mm']:.1f} mm |")


if __name__ == "__main__":
    main()
