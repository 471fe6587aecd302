"""2D-stage accuracy and speed on the real photos with ground truth in ../shared/data/images.

    .venv/bin/python benchmarks/bench_2d.py [--stage bottom-up|top-down] [--data ../shared/data/images] [--threads 2]

Per folder and in total: person recall (a GT person is found when a predicted person box overlaps its
GT box with IoU >= 0.5, one-to-one, greedy by IoU), false positives (predicted people matching no GT
person), PCK@0.2 over all GT people (a visible GT joint is correct when the matched person's joint is
within 0.2 x max(GT box width, height), as mmpose's PCKAccuracy with bbox normalisation; joints of
missed people count as wrong), and ms per image (the whole 2D stage, after one warm-up call).
Then the time of the whole 2D stage on a 640 x 480 image with 4 people (OCHuman 003799 letterboxed).

Each dataset's joints are mapped to COCO-17 (only the joints COCO has are scored):
CrowdPose 14 (COCO order shoulders..ankles, + head, neck), AI Challenger 14 (right/left shoulder..ankle,
head top, neck), MPII / MHP 16 (ankles..hips, pelvis, thorax, neck, head top, wrists..shoulders), OCHuman 17.
MPII has no boxes: its GT box is the joints' extent grown by 15 % of its size on each side.
Caveat: these samples annotate only some of the people in a photo (MPII here: one per image), so a correct
detection of an unannotated person counts as a false positive. Checked by eye (2026-12-13, default settings,
each false positive's crop and the whole photo with GT and predicted boxes): all 7 false positives were real
people without annotation (3 footballers in ochuman/003799, 2 pedestrians in ochuman/000817, a seated man in
mpii/052475643, a man in a high-visibility vest in the background of aic/ff945ae2...). UNANNOTATED lists
them (boxes: those predictions, rounded to 10 px; on 2026-12-16 the bottom-up stage's too, which adds the wheelchair
curler with his back to the camera in mpii/005808361); the "FP*" columns leave out predictions that overlap one of
them with IoU >= 0.5, like COCO's ignore regions. Both are printed: the plain figures are the issue's.
The sample is small (28 people): one person more or less moves recall by 3.6 points.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mugcli.constants import STAGES  # noqa: E402
from mugcli.images import read_image  # noqa: E402
from mugcli.multipose import MultiPoseEstimator  # noqa: E402
from mugcli.stage2d import Stage2D  # noqa: E402

# COCO-17 index of each dataset joint, -1 when COCO has no such joint.
TO_COCO = {
    "crowdpose": [5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, -1, -1],
    "aic": [6, 8, 10, 5, 7, 9, 12, 14, 16, 11, 13, 15, -1, -1],
    "mpii": [16, 14, 12, 11, 13, 15, -1, -1, -1, -1, 10, 8, 6, 5, 7, 9],
    "mhp": [16, 14, 12, 11, 13, 15, -1, -1, -1, -1, 10, 8, 6, 5, 7, 9],
    "ochuman": list(range(17)),
}
# Real people the annotations leave out (see the module docstring): (folder, file name) -> boxes xyxy px.
UNANNOTATED = {
    ("aic", "ff945ae2e729f24eea992814639d59b3bdec8bd8.jpg"): [[420, 120, 540, 380]],
    ("mpii", "052475643.jpg"): [[360, 100, 600, 460]],
    ("mpii", "005808361.jpg"): [[290, 70, 740, 720]],
    ("ochuman", "003799.jpg"): [[390, 150, 840, 670], [560, 170, 840, 600], [70, 160, 260, 620]],
    ("ochuman", "000817.jpg"): [[440, 170, 660, 940], [0, 220, 210, 800]],
}
PCK_THRESHOLD = 0.2
MATCH_IOU = 0.5


def to_coco(kps: np.ndarray, mapping: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(J, 3) dataset joints -> (17, 2) COCO xy and (17,) visible mask."""
    xy, vis = np.zeros((17, 2)), np.zeros(17, bool)
    for j, c in enumerate(mapping):
        if c >= 0 and kps[j, 2] > 0:
            xy[c], vis[c] = kps[j, :2], True
    return xy, vis


def load_folder(folder: Path) -> list[tuple[Path, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]]:
    """[(image path, [(GT box xyxy, COCO xy (17, 2), visible (17,)), ...]), ...]"""
    name = folder.name
    ann = json.loads(next(folder.glob("*.json")).read_text())
    out = []
    if isinstance(ann, list):  # MPII: one entry per annotated person
        by_image: dict[str, list] = {}
        for a in ann:
            kps = np.concatenate([np.asarray(a["joints"], float), np.asarray(a["joints_vis"], float)[:, None]], 1)
            kps[:, 2] *= (kps[:, 0] > 0) | (kps[:, 1] > 0)
            xy, vis = to_coco(kps, TO_COCO[name])
            pts = kps[kps[:, 2] > 0, :2]
            lo, hi = pts.min(0), pts.max(0)
            pad = 0.15 * (hi - lo)
            by_image.setdefault(a["image"], []).append((np.r_[lo - pad, hi + pad], xy, vis))
        return [(folder / k, v) for k, v in sorted(by_image.items())]
    for img in ann["images"]:
        people = []
        for a in ann["annotations"]:
            if a["image_id"] != img["id"] or a.get("iscrowd", 0):
                continue
            kps = np.asarray(a["keypoints"], float).reshape(-1, 3)
            xy, vis = to_coco(kps, TO_COCO[name])
            x, y, w, h = a["bbox"]
            people.append((np.array([x, y, x + w, y + h], float), xy, vis))
        out.append((folder / img["file_name"], people))
    return out


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    area = lambda z: (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])  # noqa: E731
    return inter / np.maximum(area(a)[:, None] + area(b)[None, :] - inter, 1e-9)


def evaluate(gts, pred_boxes: np.ndarray, pred_xy: np.ndarray, ignore=()) -> tuple[int, int, int, int, int]:
    """-> (GT found, false positives, correct joints, visible GT joints, false positives on an unannotated
    person of `ignore` (boxes)) for one image."""
    gt_boxes = np.array([g[0] for g in gts]).reshape(-1, 4)
    match = {}
    if len(gt_boxes) and len(pred_boxes):
        iou = iou_matrix(gt_boxes, pred_boxes)
        for flat in np.argsort(-iou, axis=None):
            g, p = np.unravel_index(flat, iou.shape)
            if iou[g, p] < MATCH_IOU:
                break
            if g not in match and p not in match.values():
                match[g] = p
    correct = total = 0
    for g, (box, xy, vis) in enumerate(gts):
        total += int(vis.sum())
        if g in match:
            size = max(box[2] - box[0], box[3] - box[1])
            d = np.linalg.norm(pred_xy[match[g], :17] - xy, axis=1)
            correct += int(((d <= PCK_THRESHOLD * size) & vis).sum())
    unmatched = np.array([p for p in range(len(pred_boxes)) if p not in match.values()], int)
    ignored = 0
    if len(ignore) and len(unmatched):
        ignored = int((iou_matrix(pred_boxes[unmatched].reshape(-1, 4), np.asarray(ignore, float)).max(1)
                       >= MATCH_IOU).sum())
    return len(match), len(pred_boxes) - len(match), correct, total, ignored


def four_people_640x480(data: Path) -> np.ndarray:
    img = read_image(data / "ochuman" / "003799.jpg")
    s = min(640 / img.shape[1], 480 / img.shape[0])
    small = cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
    canvas = np.full((480, 640, 3), 114, np.uint8)
    y0, x0 = (480 - small.shape[0]) // 2, (640 - small.shape[1]) // 2
    canvas[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
    return canvas


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "images")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--min-score", type=float, help="person threshold (default: the stage's own, as mug infer)")
    ap.add_argument("--max-people", type=int, default=20)
    ap.add_argument("--no-tiles", action="store_true")
    ap.add_argument("--no-second-pass", action="store_true")
    ap.add_argument("--stage", choices=STAGES, help="the 2D stage, as mug infer --stage (default: bottom-up, or "
                    "top-down with --detector-model / --pose-model)")
    ap.add_argument("--detector-model", type=Path)
    ap.add_argument("--pose-model", type=Path)
    ap.add_argument("--repeat", type=int, default=10, help="timed runs of the 640x480 image")
    ap.add_argument("--refine", action="store_true", help="bottom-up: a second MultiPose call on each person's "
                    "crop (multipose.refine_people, mug infer --refine)")
    ap.add_argument("--mp-tiles", type=int, default=0, help="bottom-up: also an n x n grid of tiles")
    ap.add_argument("--mp-windows", action="store_true", help="bottom-up: wide images through their square windows "
                    "only (before 2026-12-25), not first one call on the whole image (multipose.MULTIPOSE_ONE_CALL)")
    ap.add_argument("--multipose-model", type=Path, help="bottom-up: this MoveNet MultiPose file instead of the "
                    "shipped one (e.g. benchmarks/movenet_int8.py's)")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"no data at {args.data}")
        return 1
    stage = Stage2D(args.detector_model, args.pose_model, min_score=args.min_score, max_people=args.max_people,
                      tiles=not args.no_tiles, second_pass=not args.no_second_pass, threads=args.threads,
                      stage=args.stage, refine=args.refine, multipose_tiles=args.mp_tiles)
    if args.multipose_model is not None and stage.stage == "bottom-up":
        stage.pose = MultiPoseEstimator(args.multipose_model, min_pose_score=stage.pose.min_pose_score,
                                        threads=args.threads, refine=args.refine, tiles=args.mp_tiles)
    if args.mp_windows and hasattr(stage.pose, "one_call"):
        stage.pose.one_call = 0.0
    print(f"{'folder':10s} {'images':>6s} {'GT':>4s} {'found':>5s} {'recall':>7s} {'pred':>5s} {'FP':>4s} "
          f"{'FP/pred':>7s} {'FP*':>4s} {'FP*/pred':>8s} {'PCK@0.2':>8s} {'ms/img':>7s}")
    rows = []
    for folder in sorted(p for p in args.data.iterdir() if p.is_dir() and p.name in TO_COCO):
        stats = np.zeros(7)  # images, GT, found, FP, correct joints, visible joints, FP on unannotated people
        ms = []
        for path, gts in load_folder(folder):
            image = read_image(path)
            stage(image)  # warm-up
            t = time.perf_counter()
            kp = stage(image)
            ms.append((time.perf_counter() - t) * 1e3)
            found, fp, correct, total, ignored = evaluate(gts, kp.box_xyxy, kp.xy,
                                                          UNANNOTATED.get((folder.name, path.name), ()))
            stats += [1, len(gts), found, fp, correct, total, ignored]
        rows.append((folder.name, stats, ms))
    total_stats = sum(r[1] for r in rows)
    all_ms = [m for r in rows for m in r[2]]
    for name, s, ms in rows + [("total", total_stats, all_ms)]:
        n, gt, found, fp, correct, vis, ignored = s
        pred = found + fp
        fp2, pred2 = fp - ignored, pred - ignored
        print(f"{name:10s} {int(n):6d} {int(gt):4d} {int(found):5d} {found / max(gt, 1):7.1%} {int(pred):5d} "
              f"{int(fp):4d} {fp / max(pred, 1):7.1%} {int(fp2):4d} {fp2 / max(pred2, 1):8.1%} "
              f"{correct / max(vis, 1):8.3f} {np.mean(ms):7.1f}")
    image = four_people_640x480(args.data)
    kp = stage(image)
    times, cpu = [], []
    for _ in range(args.repeat):
        t, c = time.perf_counter(), time.process_time()
        stage(image)
        times.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    load = os.getloadavg()[0]
    print(f"640x480, {kp.num_people} people found, {args.threads} threads: median {np.median(times):.1f} ms, "
          f"min {np.min(times):.1f} ms over {args.repeat} runs; CPU time {np.median(cpu):.1f} ms a run; "
          f"load average {load:.1f} on {os.cpu_count()} cores (other work inflates the wall time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
