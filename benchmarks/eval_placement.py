"""mug eval's routes (train/evaluate.py) with the network's placement and with align.place, one after the other.

    python benchmarks/eval_placement.py [--scenes 100] [--json-out f.json]

"network": mug eval as shipped (camera.place_roots). "align.place": the same routes with each person's root and
body scale then solved against its given 2D joints (align.place, what mug infer does by default): evaluate._predict
is replaced for the run by one that adds that step. Prints mug eval's report for each (PA-MPJPE, MPJPE, root depth
error, depth order, reprojection, the cut groups).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mugcli.runtime import DEFAULT_MODEL  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--real", type=Path, default=REPO.parent / "shared" / "data" / "real3d" / "h36m")
    ap.add_argument("--json-out", type=Path)
    ap.add_argument("--prior-depth", type=float, help="align.PLACE_PRIOR_DEPTH for this run")
    ap.add_argument("--prior-scale", type=float, help="align.PLACE_PRIOR_SCALE for this run")
    ap.add_argument("--only-placed", action="store_true", help="skip the shipped route (measured before)")
    args = ap.parse_args()
    from mugcli import align as A

    A.PLACE_PRIOR_DEPTH = args.prior_depth if args.prior_depth is not None else A.PLACE_PRIOR_DEPTH
    A.PLACE_PRIOR_SCALE = args.prior_scale if args.prior_scale is not None else A.PLACE_PRIOR_SCALE
    import dataclasses

    from mugcli.train import evaluate as ev

    shipped = ev._predict

    def placed(net, graph, camera, assets, align_steps=0):
        out, root, joints = shipped(net, graph, camera, assets, 0)
        root, scale = A.place(joints, root, graph.xy_px, graph.present.astype(np.float32), camera)
        out = dataclasses.replace(out, vertices=out.vertices * scale[:, None, None].astype(out.vertices.dtype))
        return out, root, joints * scale[:, None, None]

    reports = {}
    routes = (("network", shipped), ("align.place", placed))
    for name, fn in routes[1:] if args.only_placed else routes:
        ev._predict = fn
        reports[name] = ev.run(DEFAULT_MODEL, args.scenes, args.real)
        print(f"## {name}\n{ev.format_report(reports[name])}\n", flush=True)
    ev._predict = shipped
    if args.json_out:
        args.json_out.write_text(json.dumps(reports, indent=1, default=float))


if __name__ == "__main__":
    main()
