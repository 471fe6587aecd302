"""The rig on real photos (issue 26): fit errors, Khronos validator, Blender import and BVH read-back, per person.

    python benchmarks/rig_photos.py [--data ../shared/data/images] [--blender] [--json-out FILE]

For every photo (recursive): the pipeline as `mug infer --rig` runs it; per person the fit's mean vertex distance to
the predicted mesh and mean joint distance (mm), the fit time; rig.glb through the Khronos validator (errors,
warnings; needs node + npm gltf-validator) and, with --blender, through Blender's glTF importer (armatures, posed
vertices against the predicted mesh); each person's BVH read back by bvhio (markers against joints_3d_cam, mm);
the rig writers' time per person. Prints medians; the machine may be shared (load average printed).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import mugcli  # noqa: E402
from mugcli.body import load_body_assets  # noqa: E402
from mugcli.joints import JOINT_NAMES  # noqa: E402
from mugcli.rig_export import rig_files  # noqa: E402
from tests.rig_helpers import blender_vertices, validate_glb  # noqa: E402

CAM_TO_GL = np.diag([1.0, -1.0, -1.0])
GL_TO_BLENDER = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "images")
    ap.add_argument("--blender", action="store_true", help="also import every rig.glb in Blender (~5 s each)")
    ap.add_argument("--json-out", type=Path)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    faces = load_body_assets().faces
    rows, photos = [], []
    for path in sorted(p for p in args.data.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png")):
        t = time.perf_counter()
        mugcli.reconstruct(path)  # the pipeline alone, to take its time out of the fit's
        t_plain = time.perf_counter() - t
        t = time.perf_counter()
        scene = mugcli.reconstruct(path, rig=True)
        t_fit = (time.perf_counter() - t - t_plain) / max(len(scene.people), 1)
        if not scene.people:
            continue
        rig_files(scene, faces)
        t = time.perf_counter()
        files = rig_files(scene, faces)
        t_write = (time.perf_counter() - t) / len(scene.people)
        report = validate_glb(files["rig.glb"])
        photo = {"photo": str(path.relative_to(args.data)), "people": len(scene.people),
                 "glb_bytes": len(files["rig.glb"]), "write_ms_per_person": 1000 * t_write,
                 "fit_ms_per_person": 1000 * t_fit,
                 "validator": None if report is None else [report["errors"], report["warnings"]]}
        blender = None
        if args.blender:
            with tempfile.TemporaryDirectory() as d:
                glb = Path(d) / "rig.glb"
                glb.write_bytes(files["rig.glb"])
                blender = blender_vertices(glb, Path(d))
            photo["armatures"] = len(blender["armatures"])
        with tempfile.TemporaryDirectory() as d:
            import bvhio

            for i, p in enumerate(scene.people):
                bm = p.body
                f = Path(d) / f"p{i}.bvh"
                f.write_bytes(files[f"person_{i:02d}.bvh"])
                root = bvhio.readAsHierarchy(str(f))
                root.loadPose(0)
                got = np.array([list(root.filter(f"mug_{n}")[0].PositionWorld) for n in JOINT_NAMES])
                row = {"photo": photo["photo"], "person": i, "vertex_mm": bm.vertex_error_mm,
                       "joint_mm": bm.joint_error_mm,
                       "bvh_marker_mm": float(np.linalg.norm(got - p.joints @ CAM_TO_GL.T, axis=1).max() * 1000)}
                if blender is not None:
                    v = np.array(blender["meshes"][f"person_{i:02d}_mesh"]["vertices"])
                    d_b = np.linalg.norm(v - p.vertices @ CAM_TO_GL.T @ GL_TO_BLENDER.T, axis=1) * 1000
                    row["blender_mean_mm"], row["blender_max_mm"] = float(d_b.mean()), float(d_b.max())
                rows.append(row)
        photos.append(photo)
        print(json.dumps(photo))
    ve = [r["vertex_mm"] for r in rows]
    je = [r["joint_mm"] for r in rows]
    print(f"\n{len(photos)} photos, {len(rows)} people")
    print(f"fit: vertex mean distance median {np.median(ve):.1f} mm (90th pct {np.percentile(ve, 90):.1f}, max "
          f"{max(ve):.1f}); joints median {np.median(je):.1f} mm (90th {np.percentile(je, 90):.1f}, max {max(je):.1f})")
    print(f"fit time median {np.median([p['fit_ms_per_person'] for p in photos]):.0f} ms/person; rig writers median "
          f"{np.median([p['write_ms_per_person'] for p in photos]):.1f} ms/person; rig.glb "
          f"{np.median([p['glb_bytes'] / p['people'] for p in photos]) / 2 ** 20:.2f} MiB/person")
    vals = [p["validator"] for p in photos]
    print("validator [errors, warnings] per file:", "not installed" if None in vals else
          f"all {vals[0]}" if all(v == vals[0] for v in vals) else vals)
    print(f"BVH markers vs joints_3d_cam (bvhio): max {max(r['bvh_marker_mm'] for r in rows):.2f} mm")
    if args.blender:
        print(f"Blender: armatures {sum(p['armatures'] for p in photos)} for {len(rows)} people; posed vertices vs "
              f"ours: mean of means {np.mean([r['blender_mean_mm'] for r in rows]):.2f} mm, max "
              f"{max(r['blender_max_mm'] for r in rows):.2f} mm")
    print(f"load average at end: {os.getloadavg()}")
    if args.json_out:
        args.json_out.write_text(json.dumps({"photos": photos, "people": rows}, indent=1))


if __name__ == "__main__":
    main()
