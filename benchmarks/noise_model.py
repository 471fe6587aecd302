"""Real 2D-stage errors next to the simulated detector errors of training (train/data.py simulate_detector).

    .venv/bin/python benchmarks/noise_model.py [--data ../shared/data/images] [--draws 200] [--stage top-down]

Runs the 2D stage (stage2d.Stage2D, bundled models, --stage as mug infer's) on the annotated photos of
bench_2d.py, matches people to the ground truth as that script does, and prints for the visible GT joints of the
matched people, with errors divided by the person's size as the simulator defines it (the diagonal of the joints'
2D extent): median and 90th-percentile error, the share of outliers (error > 0.1 x size), the share of joints
reported missing (score < 0.1), the share of people better explained left/right mirrored, and the mean score of
good (< 0.05 x size) and bad (> 0.1 x size) joints. Then the same figures for simulate_detector applied `--draws`
times to the same GT joints (missing joints and people truncated at the border are not simulated there).
Then, real next to simulated, the error percentiles (p50, p75, p90, p95, in units of the person's size) by joint
group (face, arms, legs), by place (a joint within 0.1 x size of the image border or past it: "border", else
"inside") and by crowding (another GT person's box overlaps the person's: "crowded", else "alone").
--model picks the simulator's noise model(s) (data.simulate_detector: "v1", the held-out set's, or "fitted", the
training scenes').
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_2d import MATCH_IOU, TO_COCO, iou_matrix, load_folder  # noqa: E402

from mugcli.constants import STAGES  # noqa: E402
from mugcli.images import read_image  # noqa: E402
from mugcli.joints import FLIP_INDEX  # noqa: E402
from mugcli.stage2d import Stage2D  # noqa: E402
from mugcli.train.data import NOISE_MODELS, simulate_detector  # noqa: E402

GOOD, OUTLIER, MISSING = 0.05, 0.1, 0.1
GROUPS = {"face": slice(0, 5), "arms": slice(5, 11), "legs": slice(11, 17)}  # COCO order
BORDER = 0.1  # a joint this close to the image border (x person size) or past it counts as "border"
PERCENTILES = (50, 75, 90, 95)


def match(gt_boxes: np.ndarray, pred_boxes: np.ndarray) -> dict[int, int]:
    out: dict[int, int] = {}
    if not len(gt_boxes) or not len(pred_boxes):
        return out
    iou = iou_matrix(gt_boxes, pred_boxes)
    for flat in np.argsort(-iou, axis=None):
        g, p = np.unravel_index(flat, iou.shape)
        if iou[g, p] < MATCH_IOU:
            break
        if g not in out and p not in out.values():
            out[int(g)] = int(p)
    return out


def person_size(xy: np.ndarray, vis: np.ndarray) -> float:
    pts = xy[vis]
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def stats(people) -> dict[str, float]:
    """people: [(GT xy (17, 2), visible (17,), predicted xy (17, 2), score (17,))] -> the figures."""
    err, score, mirrored = [], [], []
    flip = list(FLIP_INDEX[:17])
    for xy, vis, pxy, ps in people:
        s = person_size(xy, vis)
        e = np.linalg.norm(pxy - xy, axis=1) / s
        ef = np.linalg.norm(pxy[flip] - xy, axis=1) / s
        err.append(e[vis])
        score.append(ps[vis])
        mirrored.append(np.median(ef[vis]) < 0.5 * np.median(e[vis]))
    e, sc = np.concatenate(err), np.concatenate(score)
    return {"people": len(people), "joints": len(e), "median": np.median(e), "p90": np.percentile(e, 90),
            "outliers": np.mean(e > OUTLIER), "missing": np.mean(sc < MISSING), "mirrored": np.mean(mirrored),
            "score good": sc[e < GOOD].mean(), "score bad": sc[e > OUTLIER].mean() if (e > OUTLIER).any() else 0.0}


def context(xy: np.ndarray, vis: np.ndarray, box: np.ndarray, others: np.ndarray, wh) -> tuple:
    """Per joint (17,): near or past the image border; the person: crowded (another box overlaps its box)."""
    s = person_size(xy, vis)
    w, h = wh
    d = np.minimum.reduce([xy[:, 0], xy[:, 1], w - xy[:, 0], h - xy[:, 1]])
    ix = np.clip(np.minimum(box[2], others[:, 2]) - np.maximum(box[0], others[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], others[:, 3]) - np.maximum(box[1], others[:, 1]), 0, None)
    return d < BORDER * s, bool((ix * iy > 0).any()) if len(others) else False


def split_table(people, ctx) -> dict[str, np.ndarray]:
    """{subset: joint errors / size}: all, face, arms, legs, border, inside, crowded, alone (visible joints)."""
    parts: dict[str, list] = {k: [] for k in ("all", *GROUPS, "border", "inside", "crowded", "alone")}
    for (xy, vis, pxy, _), (near, crowded) in zip(people, ctx, strict=True):
        e = np.linalg.norm(pxy - xy, axis=1) / person_size(xy, vis)
        parts["all"].append(e[vis])
        for g, sl in GROUPS.items():
            parts[g].append(e[sl][vis[sl]])
        parts["border"].append(e[vis & near])
        parts["inside"].append(e[vis & ~near])
        parts["crowded" if crowded else "alone"].append(e[vis])
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}


def print_split(rows) -> None:
    """rows: [(name, split_table)] -> one line per subset, percentiles of each row side by side."""
    head = " ".join(f"{name[:16]:>{6 * len(PERCENTILES) + 6}s}" for name, _ in rows)
    print(f"\n{'':8s} {head}")
    print(f"{'':8s} " + " ".join(f"{'n':>5s} " + " ".join(f"p{q:<4d}" for q in PERCENTILES) for _ in rows))
    for key in rows[0][1]:
        cells = []
        for _, t in rows:
            e = t[key]
            cells.append(f"{len(e):5d} " + " ".join(f"{np.percentile(e, q):5.3f}" if len(e) else "    -"
                                                    for q in PERCENTILES))
        print(f"{key:8s} " + " ".join(cells))


def border_rows(xy, vis, pxy, pscore, wh, annotated) -> np.ndarray:
    """(k, 3): per annotated COCO joint of one matched person, its distance to the image border (x the long side),
    its score, and whether it was right (visible ground truth within OUTLIER x the person's size)."""
    j = np.unique(annotated[annotated >= 0])
    d = np.minimum(pxy[j], np.array(wh) - 1 - pxy[j]).min(1) / max(wh)
    good = (vis[j] > 0) & (np.linalg.norm(pxy[j] - xy[j], axis=1) < OUTLIER * person_size(xy, vis))
    return np.stack([d, pscore[j], good], 1)


def print_border(rows: np.ndarray) -> None:
    print("joints of matched people, by distance to the image border (x long side) and score: count, share right")
    print("| border | score | joints | right |")
    print("|---|---|---|---|")
    for lo, hi in ((-1, 0.02), (0.02, 0.04), (0.04, 2)):
        for slo, shi in ((MISSING, 0.2), (0.2, 0.3), (0.3, 0.5), (0.5, 1.01)):
            m = (rows[:, 0] >= lo) & (rows[:, 0] < hi) & (rows[:, 1] >= slo) & (rows[:, 1] < shi)
            if m.any():
                print(f"| {max(lo, 0):.2f}-{min(hi, 1):.2f} | {slo:.1f}-{min(shi, 1):.1f} | {int(m.sum())} | "
                      f"{rows[m, 2].mean():.2f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "images")
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--level", type=float, nargs="+", default=[1.0], help="simulator strengths to compare")
    ap.add_argument("--model", nargs="+", choices=NOISE_MODELS, default=list(NOISE_MODELS),
                    help="simulator noise models to compare")
    ap.add_argument("--stage", choices=STAGES, help="the 2D stage, as mug infer --stage (default: bottom-up)")
    ap.add_argument("--border", action="store_true",
                    help="instead: the stage's joints near the image border (before stage2d.drop_border_guesses), "
                         "by distance to the border and score, and how many had visible ground truth nearby")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"no data at {args.data}")
        return 1
    stage = Stage2D(stage=args.stage, border_guesses=args.border)
    real, real_ctx, gt_people, border = [], [], [], []
    for folder in sorted(p for p in args.data.iterdir() if p.is_dir() and p.name in TO_COCO):
        for path, gts in load_folder(folder):
            img = read_image(path)
            kp = stage(img)
            wh = (img.shape[1], img.shape[0])
            boxes = np.array([g[0] for g in gts]).reshape(-1, 4)
            ctx = [context(xy, vis, boxes[g], np.delete(boxes, g, 0), wh) if vis.sum() >= 4 else None
                   for g, (_, xy, vis) in enumerate(gts)]
            for g, p in match(boxes, kp.box_xyxy).items():
                _, xy, vis = gts[g]
                if vis.sum() >= 4:
                    real.append((xy, vis, kp.xy[p, :17], kp.score[p, :17]))
                    real_ctx.append(ctx[g])
                    border.append(border_rows(xy, vis, kp.xy[p, :17], kp.score[p, :17], wh,
                                              np.asarray(TO_COCO[folder.name])))
            gt_people.append([(xy, vis, ctx[g]) for g, (_, xy, vis) in enumerate(gts) if vis.sum() >= 4])
    if args.border:
        print_border(np.concatenate(border))
        return 0
    rows = [("real 2D stage", stats(real))]
    splits = [("real 2D stage", split_table(real, real_ctx))]
    for model in args.model:
        for level in args.level:
            rng = np.random.default_rng(0)
            sim, sim_ctx = [], []
            for _ in range(args.draws):
                for people in gt_people:
                    if not people:
                        continue
                    xy = np.stack([p[0] for p in people])
                    size = np.array([person_size(p[0], p[1]) for p in people])
                    nxy, nscore = simulate_detector(rng, xy, size, level=level, model=model)
                    sim += [(p[0], p[1], nxy[i], nscore[i]) for i, p in enumerate(people)]
                    sim_ctx += [p[2] for p in people]
            rows.append((f"{model} {level:g}", stats(sim)))
            splits.append((f"{model} {level:g}", split_table(sim, sim_ctx)))
    keys = list(rows[0][1])
    print(f"{'':14s} " + " ".join(f"{k:>10s}" for k in keys))
    for name, r in rows:
        print(f"{name:14s} " + " ".join(f"{r[k]:10d}" if isinstance(r[k], int) else f"{r[k]:10.3f}" for k in keys))
    print_split(splits)
    return 0


if __name__ == "__main__":
    sys.exit(main())
