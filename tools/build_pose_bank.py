"""Build the training pose bank: mocap retargeted onto Anny plus procedural pose families.

    python tools/build_pose_bank.py --mocap ../shared/data/mocap --out cache/pose_bank.npz

--mocap is any folder of BVH files (searched recursively): the shared CMU Daz / iClone conversions and MakeHuman
poses, or a user's own download with one of those bone-name sets. The bank holds mocap-derived data: keep it out
of git (cache/ is ignored).
"""
from __future__ import annotations

import argparse
import collections
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("ANNY_CACHE_DIR", str(Path(__file__).resolve().parents[2] / "cache" / "anny"))


def main() -> None:
    from mugcli.errors import MugError
    from mugcli.train import require_torch
    from mugcli.train.pose_families import FAMILIES
    from mugcli.train.poses import DEDUP_RADIUS_M, build_pose_bank, save_pose_bank

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mocap", type=Path, required=True, help="folder of .bvh files (recursive)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--per-family", type=int, default=1000, help="procedural poses drawn per family")
    ap.add_argument("--families", default="", help=f"comma-separated subset of: {','.join(FAMILIES)}")
    ap.add_argument("--dedup-cm", type=float, default=DEDUP_RADIUS_M * 100,
                    help="drop a mocap frame whose joints are all within this of a kept frame")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    t0 = time.time()
    families = tuple(f for f in args.families.split(",") if f) or None
    n_procedural = args.per_family * len(families or FAMILIES)
    try:
        require_torch("building the pose bank")  # Anny runs on torch
        import torch

        torch.set_num_threads(1)
        bank = build_pose_bank(args.mocap, np.random.default_rng(args.seed), n_procedural, families=families,
                               radius_m=args.dedup_cm / 100)
        save_pose_bank(bank, args.out)
    except MugError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(1)
    counts = collections.Counter(bank["family"].tolist())
    for name, k in sorted(counts.items()):
        print(f"  {name:20s} {k:6d}")
    size = args.out.stat().st_size / 1e6
    print(f"wrote {args.out}: {len(bank['family'])} poses, {size:.1f} MB, {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
