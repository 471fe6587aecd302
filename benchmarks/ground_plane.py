"""Would one ground plane under everyone's feet order people in depth better than the network? (issue 28)

MuPoTS-3D's odd sequences from their ground-truth 2D (`mug eval --real-only`'s people, eval_mupots.py), the h36m17
route. Each frame's people are scaled about the camera centre (their projections unchanged) so that their mid-ankles
lie on one plane: its normal the mean "up" of the people (mid-ankle -> mid-shoulder or mid-hip -> mid-shoulder of
the network's joints, or, as an oracle, of the ground truth's), the scales' geometric mean kept at 1 (the network's
overall size kept); `--weight w` applies s**w. Prints root depth error and depth order for each variant, and how
far the ground truth's own mid-ankles lie from such a plane (per sequence), and how well the feet alone order
pairs (feet_cue: the lower ankle in the image nearer). Evaluation only.

    python benchmarks/ground_plane.py [--model mugcli/models/mug.onnx] [--every 5]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mugcli.body import load_body_assets
from mugcli.runtime import MugSession
from mugcli.train import eval_mupots as E
from mugcli.train.evaluate import DEFAULT_ASSETS

MUPOTS = Path(__file__).resolve().parents[2] / "shared" / "data" / "real3d" / "mupots"
IX = {n: i for i, n in enumerate(E.LIMBS)}


def mid(j: np.ndarray, side: str) -> np.ndarray:
    return (j[:, IX["left_" + side]] + j[:, IX["right_" + side]]) / 2


def scores(pred: np.ndarray, gt: np.ndarray, frames: list[list[int]]) -> str:
    zp, zg = mid(pred, "hip")[:, 2], mid(gt, "hip")[:, 2]
    rel = np.abs(zp - zg) / zg
    pairs = [(a, b) for ks in frames for i, a in enumerate(ks) for b in ks[i + 1:]]
    order = np.mean([(zp[a] - zp[b]) * (zg[a] - zg[b]) > 0 for a, b in pairs])
    return f"root depth {100 * rel.mean():.2f} % (median {100 * np.median(rel):.2f} %), order {100 * order:.2f} %"


def on_one_ground(pred: np.ndarray, up_from: np.ndarray, frames: list[list[int]], base: str, weight: float):
    out = pred.copy()
    for ks in frames:
        if len(ks) < 2:
            continue
        up = mid(up_from[ks], "shoulder") - mid(up_from[ks], base)
        n = (up / np.linalg.norm(up, axis=1, keepdims=True)).mean(0)
        h = -(mid(pred[ks], "ankle") @ (n / np.linalg.norm(n)))  # the camera's height above each person's ankles
        if np.all(h > 0):
            out[ks] = pred[ks] * ((np.exp(np.log(h).mean()) / h) ** weight)[:, None, None]
    return out


def feet_cue(pred: np.ndarray, gt: np.ndarray, frames: list[list[int]], occ: np.ndarray | None = None) -> None:
    """Pairs ordered by their feet: the person whose lower ankle lies lower in the image is the nearer (a camera
    above the ground, both standing on it). The ankles' image heights are the ground truth's own (y / z of its 3D
    joints, which project to its 2D): the cue at its best. By the pair's true depth gap, against the network; then
    the network's order with the feet's wherever the network puts the pair closer than t mm. occ: (N, 12) the ground
    truth's occlusion flags: also who hides whom (the one whose occluded joints lie inside the other's 2D box is
    behind), the network deciding where the flags tie."""
    zp, zg = mid(pred, "hip")[:, 2], mid(gt, "hip")[:, 2]
    low = np.maximum(gt[:, IX["left_ankle"], 1] / gt[:, IX["left_ankle"], 2],
                     gt[:, IX["right_ankle"], 1] / gt[:, IX["right_ankle"], 2])
    pairs = np.array([(a, b) for ks in frames for i, a in enumerate(ks) for b in ks[i + 1:]])
    a, b = pairs[:, 0], pairs[:, 1]
    truth, net, feet = zg[a] < zg[b], zp[a] < zp[b], low[a] > low[b]
    gap, pgap = np.abs(zg[a] - zg[b]), np.abs(zp[a] - zp[b])
    buckets = [(0, 250), (250, 500), (500, np.inf)]
    print("depth order of pairs by their true gap (mm): the network / the feet (the ground truth's ankles) / both, "
          "the feet where the network's gap < t")
    for t in (0, 100, 200, 400):
        both = np.where(pgap < t, feet, net)
        cells = [f"{lo}-{hi}: {100 * np.mean(both[(gap >= lo) & (gap < hi)] == truth[(gap >= lo) & (gap < hi)]):.1f} %"
                 for lo, hi in buckets]
        print(f"  t = {t} mm{' (the network alone)' if t == 0 else ''}: all {100 * np.mean(both == truth):.1f} % of "
              f"{len(pairs)}; " + ", ".join(cells))
    cells = [f"{lo}-{hi}: {100 * np.mean(feet[(gap >= lo) & (gap < hi)] == truth[(gap >= lo) & (gap < hi)]):.1f} % "
             f"of {int(((gap >= lo) & (gap < hi)).sum())}" for lo, hi in buckets]
    print(f"  the feet alone: all {100 * np.mean(feet == truth):.1f} %; " + ", ".join(cells))
    if occ is None:
        return
    # who hides whom: a's occluded joints inside b's 2D box (of its limb joints) against b's inside a's
    uv = gt[..., :2] / gt[..., 2:]
    lo2, hi2 = uv.min(1), uv.max(1)

    def hidden_by(p, q):
        inside = ((uv[p] > lo2[q][:, None]) & (uv[p] < hi2[q][:, None])).all(-1)
        return (occ[p] & inside).sum(1)

    ha, hb = hidden_by(a, b), hidden_by(b, a)
    decided = ha != hb
    hides = hb > ha  # b has more joints hidden behind a's body: a is nearer
    for name, sel in (("under 250 mm apart", gap < 250), ("all", np.ones_like(gap, bool))):
        d = sel & decided
        both = np.where(decided, hides, net)
        print(f"  who hides whom (the ground truth's occlusion flags), {name}: decides "
              f"{100 * d.sum() / sel.sum():.0f} % of {int(sel.sum())} pairs, right on "
              f"{100 * np.mean(hides[d] == truth[d]):.1f} % of those; with the "
              f"network's order elsewhere {100 * np.mean(both[sel] == truth[sel]):.1f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--every", type=int, default=E.EVERY_DEFAULT)
    args = ap.parse_args()
    d = E.load(MUPOTS)
    if d is None:
        raise SystemExit(f"{MUPOTS}: MuPoTS-3D absent")
    assets = load_body_assets(DEFAULT_ASSETS)
    net = MugSession(args.model, DEFAULT_ASSETS) if args.model else MugSession()
    keep = d["valid"] & (d["frame"] % args.every == 0)
    by_frame: dict = {}
    for i in np.flatnonzero(keep):
        by_frame.setdefault((int(d["seq"][i]), int(d["frame"][i])), []).append(i)
    rows = E._route_rows(net, d, by_frame, assets, 0, True)["h36m17"]
    pred, gt = np.stack([r["centre"] for r in rows]), np.stack([r["gt"] for r in rows])
    frames: dict = {}
    for k, r in enumerate(rows):
        frames.setdefault(r["frame_key"], []).append(k)
    frames = list(frames.values())
    print(f"{len(rows)} people, h36m17 route (rig joint centres), told exact")
    print(f"network: {scores(pred, gt, frames)}")
    for weight in (0.5, 1.0):
        for base in ("hip", "ankle"):
            print(f"one ground, up from mid-{base}, weight {weight}: "
                  f"{scores(on_one_ground(pred, pred, frames, base, weight), gt, frames)}")
    oracle = on_one_ground(pred, gt, frames, "ankle", 1.0)
    print(f"one ground, the ground truth's up (oracle): {scores(oracle, gt, frames)}")
    feet_cue(pred, gt, frames, np.stack([np.asarray(r["occ"], bool) for r in rows]))
    print("the ground truth's mid-ankles off one plane (normal: their mean up), per frame max - min, median:")
    seq = np.array([r["seq"] for r in rows])
    for s in sorted(set(seq)):
        spread, height = [], []
        for ks in frames:
            if seq[ks[0]] != s or len(ks) < 2:
                continue
            g = gt[ks]
            n = (mid(g, "shoulder") - mid(g, "ankle")).mean(0)
            h = -(mid(g, "ankle") @ (n / np.linalg.norm(n)))
            spread.append(h.max() - h.min())
            height.append(h.mean())
        print(f"  TS{s}: {np.median(spread):.0f} mm (camera {np.median(height):.0f} mm above the ankles)")


if __name__ == "__main__":
    main()
