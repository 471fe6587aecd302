"""Render a grid of Anny bodies from a pose bank (or from sample_poses) to a PNG, to look at poses.

    python tools/render_poses.py --bank cache/pose_bank.npz --out /tmp/poses_all.png --per-family 6
    python tools/render_poses.py --bank cache/pose_bank.npz --family sit-chair --n 24 --out /tmp/poses_sit.png
    python tools/render_poses.py --bank cache/pose_bank.npz --sampled --n 24 --out /tmp/poses_sampled.png

Orthographic painter's algorithm with OpenCV (triangles sorted by depth, Lambert shading); each body is drawn from
the front-left (30 deg yaw) and, with --side, also from its left side. Lowest vertex on the ground line.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("ANNY_CACHE_DIR", str(Path(__file__).resolve().parents[2] / "cache" / "anny"))


def posed_vertices(rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Anny default body in the given local-ref rotations: vertices (n, V, 3) metres, triangles (F, 3)."""
    import anny
    import torch
    torch.set_num_threads(1)
    with torch.no_grad():
        model = anny.Anny().to(torch.float32)
        P = torch.eye(4).repeat(len(rotations), len(model.bone_labels), 1, 1)
        P[:, :, :3, :3] = torch.as_tensor(rotations, dtype=torch.float32)
        verts = torch.cat([model(pose_parameters=P[i:i + 16])["vertices"] for i in range(0, len(P), 16)])
        faces = model.get_triangular_faces().numpy()
    return verts.numpy(), faces


def render_body(V: np.ndarray, F: np.ndarray, yaw_deg: float, size: int = 220) -> np.ndarray:
    a = np.radians(yaw_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    P = V @ Rz.T
    P[:, 2] -= P[:, 2].min()
    scale = (size - 20) / 2.2                       # 2.2 m tall canvas
    x = size / 2 + P[:, 0] * scale
    y = size - 10 - P[:, 2] * scale
    depth = P[:, 1]                                 # camera looks along +Y (sees the front, which faces -Y)
    tri = F[np.argsort(-depth[F].mean(1))]          # far first
    n = np.cross(P[tri[:, 1]] - P[tri[:, 0]], P[tri[:, 2]] - P[tri[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    shade = np.clip(np.abs(n @ np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])), 0.15, 1.0)
    img = np.full((size, size, 3), 255, np.uint8)
    cv2.line(img, (0, size - 10), (size, size - 10), (180, 180, 180), 1)
    pts = np.stack([x, y], 1)[tri].astype(np.int32)
    for k in range(len(tri)):
        c = int(60 + 180 * shade[k])
        cv2.fillConvexPoly(img, pts[k], (c, int(c * 0.85), int(c * 0.7)), lineType=cv2.LINE_8)
    return img


def grid(images: list[np.ndarray], labels: list[str], cols: int) -> np.ndarray:
    h, w = images[0].shape[:2]
    rows = (len(images) + cols - 1) // cols
    out = np.full((rows * h, cols * w, 3), 255, np.uint8)
    for k, (im, lab) in enumerate(zip(images, labels, strict=True)):
        r, c = divmod(k, cols)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = im
        cv2.putText(out, lab[:30], (c * w + 3, r * h + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 160), 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bank", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--family", action="append", help="only these families (repeatable)")
    ap.add_argument("--per-family", type=int, default=0, help="this many random poses of every family")
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--sampled", action="store_true", help="draw with sample_poses instead of from the bank")
    ap.add_argument("--side", action="store_true", help="add a side view of each body")
    ap.add_argument("--size", type=int, default=220)
    ap.add_argument("--cols", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from mugcli.train.poses import load_pose_bank, sample_poses
    bank = load_pose_bank(args.bank)
    rng = np.random.default_rng(args.seed)
    fam = bank["family"]
    if args.sampled:
        rots, labels = sample_poses(bank, rng, args.n), ["sampled"] * args.n
    else:
        names = args.family or sorted(set(fam))
        idx = []
        for name in names:
            members = np.flatnonzero(fam == name)
            k = args.per_family or args.n
            idx += list(rng.choice(members, size=min(k, len(members)), replace=False))
        rots, labels = bank["rotations"][idx], [str(fam[i]) for i in idx]
    V, F = posed_vertices(rots)
    images, names = [], []
    for v, lab in zip(V, labels, strict=True):
        images.append(render_body(v, F, 30, args.size))
        names.append(lab)
        if args.side:
            images.append(render_body(v, F, 90, args.size))
            names.append("")
    cv2.imwrite(str(args.out), grid(images, names, args.cols))
    print(f"wrote {args.out} ({len(labels)} bodies)")


if __name__ == "__main__":
    main()
