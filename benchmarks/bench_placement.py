"""Do the meshes line up with the people? Reprojection of the seen joints on the shared photos, before/after placement.

    python benchmarks/bench_placement.py [--data ../shared/data/images] [--place 0 1] [--json-out f.json]
        [--extra PHOTO ...] [--previews DIR --preview-of NAME ...]

Every photo of the data folder through the default 2D stage (up to 128 people) and the reconstruction, once with the
network's placement (camera.place_roots only: --place 0) and once with align.place (the root and body scale solved
against the seen joints: --place 1, the default of mug infer). Per person: the distance between the mesh joints'
projections and the 2D joints it was made from, over the joints scored >= 0.3 ("seen"), in units of the person's 2D
size (the diagonal of the seen joints' extent); the person's error is the mean over its seen joints. Printed per
group: median, 90th percentile, max, and how many people are over 10 % and 15 %; and the ratio of the placed root
depth to the network's (median, p10, p90) with the pairs of people whose depth order it flips.

Groups, from the seen 2D joints (in this order, the first that fits): "seated" (a thigh seen and closer to
horizontal than 40 degrees in the image, or listed in SEATED); "whole" (an ankle seen); "cut at the knees" (a knee,
no ankle); "cut at the thighs" (a hip, no knee, the frame's bottom more than 0.3 torso below the hips); "cut at the
waist" (a hip, no knee); "cut at the chest" (no hip). "crowd": every person of a photo where 5 or more were found
(a second grouping across the others). --extra adds photos without ground truth (the 2D stage's joints are the
reference either way). --previews writes, per --preview-of photo (a stem: 10112, 103319, astronaut), the meshes over
it before (left) and after (right) the placement, the inferred parts lighter, as DIR/placement_<stem>.jpg.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mugcli.camera import make_camera, project_points  # noqa: E402
from mugcli.images import read_image  # noqa: E402
from mugcli.joints import JOINT_INDEX  # noqa: E402
from mugcli.pipeline import Reconstructor  # noqa: E402
from mugcli.stage2d import Stage2D  # noqa: E402

SEEN = 0.3
# The seated people of the shared photos (checked by eye), by the pixel of their nose (the 2D stage's, +-60 px)
SEATED_PEOPLE = {"aic/fa436c914fe4a8ec1ec5474af4d3820b84d17561": [(219, 246), (545, 339), (438, 104)],
                 "aic/054d9ce9201beffc76e5ff2169d2af2f027002ca": [(592, 266)],
                 "mpii/052475643": [(512, 138), (351, 131)], "mpii/005808361": [(936, 173), (481, 163)]}
SIT_DEG = 60  # a mesh sits when a thigh is at least this far from straight down (the body's down: pelvis - neck)
CROWD = 5
J = JOINT_INDEX
GROUPS = ("whole", "cut at the knees", "cut at the thighs", "cut at the waist", "cut at the chest", "seated",
          "crowd", "all")


def group_of(xy: np.ndarray, score: np.ndarray, height: int) -> str:
    seen = score >= SEEN
    for s in ("left", "right"):
        h, k = J[f"{s}_hip"], J[f"{s}_knee"]
        if seen[h] and seen[k]:
            d = xy[k] - xy[h]
            if abs(d[1]) < np.tan(np.radians(40)) * abs(d[0]):
                return "seated"
    if seen[[J["left_ankle"], J["right_ankle"]]].any():
        return "whole"
    if seen[[J["left_knee"], J["right_knee"]]].any():
        return "cut at the knees"
    hips = [J["left_hip"], J["right_hip"]]
    if seen[hips].any():
        sh = [J["left_shoulder"], J["right_shoulder"]]
        hip_y = xy[hips][seen[hips]][:, 1].mean()
        torso = hip_y - xy[sh][seen[sh]][:, 1].mean() if seen[sh].any() else 0.3 * height
        return "cut at the thighs" if height - hip_y > 0.3 * abs(torso) else "cut at the waist"
    return "cut at the chest"


def person_errors(res) -> list[float]:
    out = []
    for p in res.people:
        seen = p.score >= SEEN
        if seen.sum() < 2:
            out.append(np.nan)
            continue
        uv = p.xy[seen].astype(np.float64)
        size = max(np.linalg.norm(uv.max(0) - uv.min(0)), 1.0)
        d = np.linalg.norm(project_points(p.joints[seen], res.camera) - uv, axis=-1)
        out.append(float(d.mean() / size))
    return out


def thigh_deg(joints: np.ndarray) -> float:
    """The larger angle of the two thighs from the body's down (pelvis - neck), degrees."""
    down = joints[J["pelvis"]] - joints[J["neck"]]
    out = []
    for s in ("left", "right"):
        t = joints[J[f"{s}_knee"]] - joints[J[f"{s}_hip"]]
        out.append(np.degrees(np.arccos(np.clip(t @ down / np.linalg.norm(t) / np.linalg.norm(down), -1, 1))))
    return float(max(out))


def seated_report(rec, kps) -> None:
    print(f"\nSeated people ({sum(len(v) for v in SEATED_PEOPLE.values())} listed): thigh angle from the body's down "
          f"(deg; sitting >= {SIT_DEG}), with align.sit off / on")
    print("| photo | person | knees seen | legs hidden in frame | off | on |")
    print("|---|---|---|---|---|---|")
    sits = [0, 0]
    for path, (kp, w, h) in kps.items():
        key = f"{path.parent.name}/{path.stem}"
        for nose in SEATED_PEOPLE.get(key, []):
            d = np.linalg.norm(kp.xy[:, J["nose"]] - np.asarray(nose, np.float32), axis=-1)
            if not len(d) or d.min() > 60:
                print(f"| {key[:16]} | not found at {nose} | | | | |")
                continue
            n = int(np.argmin(d))
            angles = []
            for on in (False, True):
                rec.sit = on
                res = rec.reconstruct(path.stem, kp, make_camera(w, h))
                angles.append(thigh_deg(res.people[n].joints))
            knees = int((kp.score[n, [J["left_knee"], J["right_knee"]]] >= SEEN).sum())
            sits = [a + (b >= SIT_DEG) for a, b in zip(sits, angles)]
            print(f"| {key[:16]} | {n} | {knees} | {res.people[n].seated} | {angles[0]:.0f} | {angles[1]:.0f} |")
    rec.sit = True
    print(f"sitting: {sits[0]} (off), {sits[1]} (on)")


def summary(errs: list[float]) -> str:
    e = np.array([x for x in errs if np.isfinite(x)])
    if not len(e):
        return "| - | - | - | - | - | 0 |"
    return (f"| {100 * np.median(e):.1f} % | {100 * np.percentile(e, 90):.1f} % | {100 * e.max():.1f} % | "
            f"{int((e > 0.10).sum())} | {int((e > 0.15).sum())} | {len(e)} |")


def write_previews(rec, kps, photos, folder: Path, stems: list[str]) -> None:
    import cv2

    from mugcli.render import draw_meshes, inferred_faces, preview_size

    folder.mkdir(parents=True, exist_ok=True)
    for path, (kp, w, h) in kps.items():
        if path.stem not in stems:
            continue
        pics = []
        for place in (False, True):
            rec.place = place
            res = rec.reconstruct(path.stem, kp, make_camera(w, h))
            sw, sh = preview_size(w, h, 640)
            small = cv2.resize(photos[path], (sw, sh), interpolation=cv2.INTER_AREA)
            pic = draw_meshes(small, [p.vertices for p in res.people], rec.assets.faces, res.camera,
                              inferred=inferred_faces(res, rec.assets.faces))
            cv2.putText(pic, "placed" if place else "network", (8, 8 + int(0.05 * sh)), cv2.FONT_HERSHEY_SIMPLEX,
                        sh / 600, (255, 255, 255), max(1, sh // 300), cv2.LINE_AA)
            pics.append(pic)
        cv2.imwrite(str(folder / f"placement_{path.stem}.jpg"), cv2.hconcat(pics), [cv2.IMWRITE_JPEG_QUALITY, 85])
    rec.place = True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "images")
    ap.add_argument("--place", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--json-out", type=Path)
    ap.add_argument("--extra", type=Path, nargs="*", default=[])
    ap.add_argument("--previews", type=Path)
    ap.add_argument("--preview-of", nargs="*", default=[])
    args = ap.parse_args()
    images = sorted(p for p in args.data.rglob("*.jpg")) + list(args.extra)
    front = Stage2D(max_people=128)
    kps, photos = {}, {}
    for path in images:
        img = read_image(path)
        kps[path] = (front(img), img.shape[1], img.shape[0])
        photos[path] = img
    rec = Reconstructor()
    if args.previews:
        write_previews(rec, kps, photos, args.previews, args.preview_of)
    seated_report(rec, kps)
    report, roots = {}, {}
    for place in args.place:
        rec.place = bool(place)
        t0 = time.time()
        rows = []
        for path, (kp, w, h) in kps.items():
            res = rec.reconstruct(path.stem, kp, make_camera(w, h))
            errs = person_errors(res)
            crowd = len(res.people) >= CROWD or path.parent.name in ("crowdpose", "ochuman")
            for p, e in zip(res.people, errs):
                rows.append({"image": f"{path.parent.name}/{path.stem}", "group": group_of(p.xy, p.score, h),
                             "crowd": crowd, "err": e, "depth": float(p.root[2]), "scale": p.scale})
        roots[place] = rows
        report[place] = rows
        print(f"place={place}: {len(rows)} people on {len(kps)} photos ({time.time() - t0:.1f} s)")
    print("\nReprojection of the seen joints (score >= 0.3), mean per person, % of its 2D size")
    print("| group | placement | median | p90 | max | > 10 % | > 15 % | people |")
    print("|---|---|---|---|---|---|---|---|")
    for g in GROUPS:
        for place, rows in report.items():
            sel = [r["err"] for r in rows if g == "all" or r["group"] == g or (g == "crowd" and r["crowd"])]
            print(f"| {g} | {'align.place' if place else 'network'} " + summary(sel))
    if 0 in report and 1 in report:
        a, b = report[0], report[1]
        ratio = np.array([y["depth"] / x["depth"] for x, y in zip(a, b)])
        scale = np.array([y["scale"] for y in b])
        flips = pairs = 0
        for img in {r["image"] for r in a}:
            idx = [i for i, r in enumerate(a) if r["image"] == img]
            for i in idx:
                for k in idx:
                    if i < k:
                        pairs += 1
                        flips += (a[i]["depth"] - a[k]["depth"]) * (b[i]["depth"] - b[k]["depth"]) < 0
        print(f"\nplaced depth / network depth: median {np.median(ratio):.3f}, p10 {np.percentile(ratio, 10):.3f}, "
              f"p90 {np.percentile(ratio, 90):.3f}, max {ratio.max():.3f}, min {ratio.min():.3f}; body scale median "
              f"{np.median(scale):.3f} (p10 {np.percentile(scale, 10):.3f}, p90 {np.percentile(scale, 90):.3f}); "
              f"depth order flipped in {flips} of {pairs} pairs")
        worst = sorted(range(len(b)), key=lambda i: -(b[i]["err"] if np.isfinite(b[i]["err"]) else -1))[:8]
        print("worst after: " + ", ".join(f"{b[i]['image']}#{i} {b[i]['group']} {100 * b[i]['err']:.1f} %"
                                          for i in worst))
    if args.json_out:
        args.json_out.write_text(json.dumps({str(k): v for k, v in report.items()}, indent=1))


if __name__ == "__main__":
    main()
