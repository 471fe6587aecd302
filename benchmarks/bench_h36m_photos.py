"""MUG on the four real Human3.6M photos through a 2D stage: per frame, the matched person's mean 2D joint error
against the ground-truth 2D (px) and MUG's limb MPJPE / PA-MPJPE (mm) from the photo and from the GT 2D.

    .venv/bin/python benchmarks/bench_h36m_photos.py [--stage bottom-up|top-down] [--model mugcli/models/mug.onnx]
        [--data ../shared/data/real3d/h36m]

The same numbers as the Human3.6M rows of `mug eval` (train/evaluate.py evaluate_h36m), without its synthetic
held-out sets: seconds instead of minutes, for comparing the 2D stages (bottom-up: MoveNet MultiPose, the default;
top-down: detector + BlazePose). Four frames: a difference of a few mm is within what one frame can swing.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mugcli.body import DEFAULT_ASSETS, load_body_assets  # noqa: E402
from mugcli.constants import STAGES  # noqa: E402
from mugcli.runtime import DEFAULT_MODEL, MugNet  # noqa: E402
from mugcli.stage2d import Stage2D  # noqa: E402
from mugcli.train.evaluate import evaluate_h36m  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "real3d" / "h36m")
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--stage", choices=STAGES, help="the 2D stage, as mug infer --stage (default: bottom-up)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    npz = args.data / "test_h36m_body3d.npz"
    if not npz.is_file():
        print(f"no data at {args.data}")
        return 1
    front = Stage2D(threads=args.threads, stage=args.stage)
    report = evaluate_h36m(MugNet(args.model, DEFAULT_ASSETS), args.data, load_body_assets(DEFAULT_ASSETS), front)
    print(f"2D stage: {front.stage}; model {args.model}")
    print(f"{'frame':16s} {'2D err px':>9s} {'photo MPJPE':>11s} {'photo PA':>8s} {'GT-2D MPJPE':>11s} "
          f"{'GT-2D PA':>8s}")
    errs = []
    for name, f in report["frames"].items():
        errs.append(f.get("photo_2d_err_px", np.nan))
        print(f"{name:16s} {errs[-1]:9.1f} {f.get('photo_limb_mpjpe_mm', np.nan):11.1f} "
              f"{f.get('photo_limb_pa_mpjpe_mm', np.nan):8.1f} {f['limb_mpjpe_mm']:11.1f} {f['limb_pa_mpjpe_mm']:8.1f}")
    m = report["mean"]
    print(f"{'mean':16s} {np.nanmean(errs):9.1f} {m.get('photo_limb_mpjpe_mm', np.nan):11.1f} "
          f"{m.get('photo_limb_pa_mpjpe_mm', np.nan):8.1f} {m['limb_mpjpe_mm']:11.1f} {m['limb_pa_mpjpe_mm']:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
