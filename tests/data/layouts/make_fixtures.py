"""Write the layout fixtures (run once, from the repository root): python tests/data/layouts/make_fixtures.py

Source: the two people of OCHuman image 000817.jpg (annotation ids 2 and 3) in
../shared/data/images/ochuman/test_ochuman.json, COCO-17 ground truth. Rules (also in tests/test_layouts.py):
  * x, y rounded to 0.01 px; confidence = visibility / 2 (2 visible -> 1.0, 1 occluded -> 0.5, 0 absent -> 0.0),
    an absent joint is written [0, 0, 0].
  * Joints COCO lacks are made from the real ones; each gets the smallest confidence of the joints it is made
    from and is absent where any of them is. mid-hips M_h, mid-shoulders M_s:
    pelvis, mid_hip, halpe_hip = M_h; thorax, body25_neck, halpe_neck = M_s; spine = (M_h + M_s) / 2;
    h36m_neck_nose, upper_neck, head (mpi17) = (M_s + nose) / 2; head_top, halpe_head = nose + 0.5 (nose - M_s);
    with the shin s = ankle - knee: heel = ankle + 0.1 s, small toe = ankle + 0.2 s, big toe = ankle + 0.25 s.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mugcli.joints import COCO17_NAMES, LAYOUTS

SOURCE = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "images" / "ochuman" / "test_ochuman.json"
ANNOTATION_IDS = (2, 3)
OUT = Path(__file__).resolve().parent


def _mix(joints: dict, terms: list[tuple[float, str]]) -> list[float]:
    """Sum of weight * joint over terms -> [x, y, c]; absent if any term is."""
    rows = [joints[n] for _, n in terms]
    if any(r[2] <= 0 for r in rows):
        return [0.0, 0.0, 0.0]
    xy = sum(w * np.asarray(r[:2]) for (w, _), r in zip(terms, rows))
    return [round(float(xy[0]), 2), round(float(xy[1]), 2), min(r[2] for r in rows)]


def synthesise(joints: dict) -> dict:
    """COCO-17 rows by name -> rows for every name any layout uses."""
    out = dict(joints)
    j = dict(joints)
    j["mh"] = _mix(j, [(0.5, "left_hip"), (0.5, "right_hip")])
    j["ms"] = _mix(j, [(0.5, "left_shoulder"), (0.5, "right_shoulder")])
    for name in ("pelvis", "mid_hip", "halpe_hip"):
        out[name] = j["mh"]
    for name in ("thorax", "body25_neck", "halpe_neck"):
        out[name] = j["ms"]
    out["neck"] = j["ms"]
    out["spine"] = _mix(j, [(0.5, "mh"), (0.5, "ms")])
    for name in ("h36m_neck_nose", "upper_neck", "head"):
        out[name] = _mix(j, [(0.5, "ms"), (0.5, "nose")])
    for name in ("head_top", "halpe_head"):
        out[name] = _mix(j, [(1.5, "nose"), (-0.5, "ms")])
    for side in ("left", "right"):
        ankle, knee = f"{side}_ankle", f"{side}_knee"
        for name, w in (("heel", 0.1), ("small_toe", 0.2), ("big_toe", 0.25)):
            out[f"{side}_{name}"] = _mix(j, [(1.0 + w, ankle), (-w, knee)])
    return out


def main() -> None:
    data = json.loads(SOURCE.read_text(encoding="utf-8"))
    people = []
    for ann in sorted((a for a in data["annotations"] if a["id"] in ANNOTATION_IDS), key=lambda a: a["id"]):
        kp = np.asarray(ann["keypoints"], float).reshape(17, 3)
        joints = {
            n: [round(float(x), 2), round(float(y), 2), v / 2] if v > 0 else [0.0, 0.0, 0.0]
            for n, (x, y, v) in zip(COCO17_NAMES, kp)
        }
        people.append(synthesise(joints))
    for layout, names in LAYOUTS.items():
        rows = [[p[n] for n in names] for p in people]
        text = "[\n" + ",\n".join(
            "  [\n" + ",\n".join(f"    {json.dumps(r)}" for r in person) + "\n  ]" for person in rows
        ) + "\n]\n"
        (OUT / f"{layout}.json").write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
