"""Ablations on a small budget: the same short training per variant, each evaluated on the held-out noisy
synthetic scenes (built with the variant's own graph rule).

    python benchmarks/ablation.py --study inter --minutes 15 --hidden 96 --out runs/ablation
    python benchmarks/ablation.py --study depth --init checkpoints/mug.pt --steps 150 --out runs/ablation_depth
    python benchmarks/ablation.py --study scene --init checkpoints/mug.pt --minutes 10 --out runs/ablation_scene

Studies: "inter" is the paper's inter-human edge ablation (no inter-human edges, root-to-root only, root +
epsilon edges with epsilon = 100 / 200 / 300 px); "depth" compares the paper's depth head and loss (linear
D~, L1 on D~, relative-depth weight 20) with ours (D~ scaled by the person's 2D size, L1 on log D~, weight 1);
"scene" trains the scene depth module (model.py SceneDepth, train/depth.py, --minutes of its stage, the rest of
the --init network frozen) with people attending to their whole scene or each only to itself.
Prints one row per variant: depth order, root depth error, PA-MPJPE, MPJPE. Meant for a GPU or a quiet CPU;
each variant trains from the same seed (and --init weights) for the same steps or wall time.
"""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from mugcli.constants import EPSILON_PX

STUDIES = {  # "inter": epsilon 100 / 300 px around the default EPSILON_PX (200 px, the paper's best)
    "inter": {"none": {"inter": "none", "epsilon_px": 0.0}, "root": {"inter": "root", "epsilon_px": 0.0},
              "eps100": {"epsilon_px": 100.0}, f"eps{EPSILON_PX:.0f}": {"epsilon_px": EPSILON_PX},
              "eps300": {"epsilon_px": 300.0}},
    "depth": {"paper": {"depth_head": "direct", "depth_space": "measure", "rel_depth": 20.0},
              "ours": {"depth_head": "scaled", "depth_space": "log", "rel_depth": 1.0}},
    "scene": {"scene": {"scene_mode": "scene"}, "self": {"scene_mode": "self"}},
}
SCENE_KEYS = ("inter", "epsilon_px")
WEIGHT_KEYS = ("rel_depth",)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", choices=list(STUDIES), default="inter")
    ap.add_argument("--minutes", type=float, default=15.0, help="training wall time per variant")
    ap.add_argument("--steps", type=int, default=100000, help="training steps per variant (whichever comes first)")
    ap.add_argument("--hidden", type=int, default=96)
    ap.add_argument("--init", type=Path, help="start every variant from these weights (a .pt checkpoint)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: all cores)")
    ap.add_argument("--scenes", type=int, default=300, help="held-out scenes per variant")
    ap.add_argument("--out", type=Path, default=Path("runs/ablation"))
    ap.add_argument("--only", nargs="*", help="variants to run (default: all of the study)")
    ap.add_argument("--depth-buffer", type=int, default=8000, help="scenes in the scene study's buffer")
    args = ap.parse_args()

    from mugcli.body import load_body_assets
    from mugcli.export import json_bytes
    from mugcli.outputs import write_atomic
    from mugcli.runtime import MugSession
    from mugcli.train import data as D
    from mugcli.train.config import TrainConfig
    from mugcli.train.evaluate import evaluate_synthetic
    from mugcli.train.export import export_checkpoint
    from mugcli.train.loop import heldout_scenes, pose_sampler
    from mugcli.train.loop import main as train

    assets = load_body_assets()
    variants = STUDIES[args.study]
    rows = {}
    for name in args.only or list(variants):
        v = variants[name]
        scene = D.SceneConfig(**{k: v[k] for k in SCENE_KEYS if k in v})
        cfg = TrainConfig(out=args.out / name, hidden=args.hidden, minutes=args.minutes, max_steps=args.steps,
                          init=args.init, lr=args.lr, scene=scene, eval_every=10**9, threads=args.threads,
                          **{k: v[k] for k in ("depth_head", "depth_space", "scene_mode") if k in v})
        if args.study == "scene":  # the scene depth stage alone, for --minutes
            cfg = dataclasses.replace(cfg, max_steps=0, minutes=0.0, depth_minutes=args.minutes,
                                      depth_buffer=args.depth_buffer)
        cfg.weights.update({k: v[k] for k in WEIGHT_KEYS if k in v})
        train(cfg)
        onnx = args.out / name / "model.onnx"
        export_checkpoint(args.out / name / "ckpt.pt", onnx, weights="float16")  # as its published rows
        maker = D.BodyMaker(assets, pose_sampler(cfg))
        held = heldout_scenes(maker, assets, scene, args.scenes, noise=True)
        rows[name] = evaluate_synthetic(MugSession(onnx), held, assets)
        rows[name]["variant"] = v
        rows[name]["train"] = {"steps": args.steps, "minutes": args.minutes, "hidden": args.hidden,
                               "init": str(args.init), "scene": dataclasses.asdict(scene)}
        write_atomic(args.out / f"{args.study}.json", json_bytes(rows))
    print(f"| {args.study} variant | depth order | root depth err (median) | children's | PA-MPJPE | MPJPE |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        a, small = r["all"], r["small_bodies"]
        print(f"| {name} | {r['depth_order_pct']:.1f} % | {a['root_depth_err_pct']:.1f} % "
              f"({a['root_depth_err_median_pct']:.1f} %) | {small.get('root_depth_err_pct', float('nan')):.1f} % | "
              f"{a['pa_mpjpe_mm']:.1f} mm | {a['mpjpe_mm']:.1f} mm |")


if __name__ == "__main__":
    main()
