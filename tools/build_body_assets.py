"""Build mugcli/models/body_assets.npz from the Anny body model: everything inference needs of the body.

    pip install torch==2.13.0 && pip install -e .[train]
    python tools/build_body_assets.py [--out mugcli/models/body_assets.npz] [--coarse 431]
    python tools/build_body_assets.py --joint-centres mugcli/models/joint_centres.npz   # that file only

Writes, in the camera frame convention of mugcli.body (OpenCV axes, metres, root-relative):
full faces, the coarse mesh (a subset of the full vertices, by pymeshlab quadric decimation), the
sparse coarse->full upsampling matrix U, the 19-joint regressors (full and coarse), the 11 template
bodies of the node features and each coarse vertex's two nearest joints. Prints the upsampling
error measured on posed, shaped bodies. The first Anny build takes ~1 minute (cache in ANNY_CACHE_DIR).

--joint-centres writes the other layouts' joints as vertex regressors (joints.py "Each layout's own joints"): the
joint centres of the mocap-style layouts (joints.CENTRE_NAMES: points of Anny's rig, CENTRE_BONES below, fitted as
non-negative vertex weights summing to 1 over posed, shaped bodies) and the surface keypoints of body25 / halpe26
beyond our 19 (joints.SURFACE_EXTRA_NAMES: Anny's COCO-WholeBody foot regressor, the head top). A file of its own,
so that the body assets (and the sha256 every network records of them) stay as they are.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mugcli.body import ANNY_TO_CAM, body_assets_npz  # noqa: E402
from mugcli.constants import NUM_TEMPLATES  # noqa: E402
from mugcli.joints import (  # noqa: E402
    CENTRE_NAMES,
    COCO17_NAMES,
    JOINT_INDEX,
    NUM_JOINTS,
    ROOT,
    SURFACE_EXTRA_NAMES,
)
from mugcli.outputs import write_atomic  # noqa: E402

TEMPLATE_SEED = 20240611  # the 10 sampled template bodies are fixed by this seed


def body_component(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces of the largest connected piece (the skin; eyes, teeth and tongue are separate pieces)."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    comps = trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(faces)))
    return faces[np.sort(max(comps, key=len))]


def decimate(vertices: np.ndarray, body_faces: np.ndarray, target_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation that keeps original vertices. Returns (coarse_index (Vc,), coarse_faces (Fc, 3))."""
    import pymeshlab
    from scipy.spatial import cKDTree

    used = np.unique(body_faces)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices.astype(np.float64), body_faces.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(2 * target_vertices - 4), optimalplacement=False, preservetopology=True,
        preservenormal=True, qualitythr=0.5, planarquadric=True, autoclean=True)
    cm = ms.current_mesh()
    dist, j = cKDTree(vertices[used]).query(cm.vertex_matrix())
    keep = used[j]
    if dist.max() > 1e-9 or len(np.unique(keep)) != len(keep):
        raise RuntimeError("decimated vertices are not a subset of the full mesh; check pymeshlab options")
    return keep.astype(np.int64), cm.face_matrix().astype(np.int64)


def upsampling_matrix(vertices: np.ndarray, coarse_index: np.ndarray, coarse_faces: np.ndarray):
    """U (V, Vc) CSR: each full vertex as barycentric weights of its closest coarse triangle (rest pose)."""
    import scipy.sparse as sp
    import trimesh

    coarse = trimesh.Trimesh(vertices[coarse_index], coarse_faces, process=False)
    closest, _, tri = trimesh.proximity.closest_point(coarse, vertices)
    bary = trimesh.triangles.points_to_barycentric(coarse.triangles[tri], closest)
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(1, keepdims=True)
    rows = np.repeat(np.arange(len(vertices)), 3)
    u = sp.csr_matrix((bary.reshape(-1), (rows, coarse_faces[tri].reshape(-1))),
                      shape=(len(vertices), len(coarse_index)))
    u.sum_duplicates()
    return u


# joints.CENTRE_NAMES as weighted sums of Anny bone heads (the rig's joint centres, `bone_poses[..., :3, 3]`); None:
# the head top, the mean of the rest mesh's vertices within HEAD_TOP_RADIUS_M of its highest point. The MPI "head"
# and H36M "neck/nose" both lie about the head bone's head (between the jaw joint and the eyes).
CENTRE_BONES: dict[str, dict[str, float] | None] = {
    "pelvis": {"upperleg01.L": 0.5, "upperleg01.R": 0.5},
    **{f"{side}_{joint}": {f"{bone}.{side[0].upper()}": 1.0} for side in ("left", "right")
       for joint, bone in (("hip", "upperleg01"), ("knee", "lowerleg01"), ("ankle", "foot"),
                           ("shoulder", "upperarm01"), ("elbow", "lowerarm01"), ("wrist", "wrist"))},
    "spine": {"spine02": 0.5, "spine01": 0.5}, "thorax": {"neck01": 1.0}, "upper_neck": {"neck03": 1.0},
    "h36m_neck_nose": {"head": 1.0}, "head": {"head": 1.0}, "head_top": None,
}
HEAD_TOP_RADIUS_M = 0.015
CENTRE_CANDIDATES = 300  # vertices (nearest to the joint on the rest body) each centre's weights are fitted over
POSE_SIGMA_RAD = 0.15  # per-axis rotation of every bone of the fitting bodies (random poses, a little beyond real ones)


def build_joint_centres(model, out: Path, bodies: int = 384) -> None:
    """Fit and write joint_centres.npz (module docstring): centre_names, centre_regressor (K, V) float32, surface_names,
    surface_regressor (S, V) float32; prints each centre's fit error on other bodies."""
    import torch
    from anny.shape_distribution import SimpleShapeDistribution
    from scipy.optimize import nnls
    from scipy.spatial.transform import Rotation

    def bodies_and_heads(n, seed):
        torch.manual_seed(seed)
        _, pheno = SimpleShapeDistribution(model).sample(n)
        rng = np.random.default_rng(seed)
        pose = np.tile(np.eye(4, dtype=np.float32), (n, model.bone_count, 1, 1))
        rotvec = rng.normal(0.0, POSE_SIGMA_RAD, (n * (model.bone_count - 1), 3))
        pose[:, 1:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix().reshape(n, model.bone_count - 1, 3, 3)
        o = model(pose_parameters=torch.as_tensor(pose), phenotype_kwargs=pheno)
        return o["vertices"].numpy().astype(np.float64), o["bone_poses"][..., :3, 3].numpy().astype(np.float64)

    rest = model()
    rest_v = rest["vertices"][0].numpy().astype(np.float64)
    rest_h = rest["bone_poses"][0, :, :3, 3].numpy().astype(np.float64)
    v, heads = bodies_and_heads(bodies, 1)
    vt, heads_t = bodies_and_heads(64, 2)
    labels = list(model.bone_labels)
    w = np.zeros((len(CENTRE_NAMES), len(rest_v)))
    for k, name in enumerate(CENTRE_NAMES):
        bones = CENTRE_BONES[name]
        if bones is None:
            top = rest_v[:, 2].max()
            near = np.flatnonzero((rest_v[:, 2] > top - HEAD_TOP_RADIUS_M)
                                  & (np.linalg.norm(rest_v[:, :2] - rest_v[np.argmax(rest_v[:, 2]), :2], axis=1)
                                     < HEAD_TOP_RADIUS_M * 3))
            w[k, near] = 1.0 / len(near)
            continue
        mix = np.zeros(len(labels))
        for b, f in bones.items():
            mix[labels.index(b)] = f
        target, target_t, at = heads.transpose(0, 2, 1) @ mix, heads_t.transpose(0, 2, 1) @ mix, rest_h.T @ mix
        cand = np.argsort(np.linalg.norm(rest_v - at, axis=1))[:CENTRE_CANDIDATES]
        a = v[:, cand].transpose(0, 2, 1).reshape(-1, len(cand))  # (bodies * 3, candidates)
        a = np.vstack([a, 100.0 * np.ones((1, len(cand)))])  # the sum-to-1 row, weighted
        wk, _ = nnls(a, np.concatenate([target.reshape(-1), [100.0]]), maxiter=5000)
        w[k, cand] = wk / wk.sum()
        err = np.linalg.norm(np.einsum("v,bvd->bd", w[k], vt) - target_t, axis=1) * 1000
        print(f"  {name:16s} {np.count_nonzero(wk):3d} vertices, fit error on other bodies: mean {err.mean():.1f} mm, "
              f"max {err.max():.1f} mm")
    import anny

    foot = [n for n in SURFACE_EXTRA_NAMES if n != "halpe_head"]
    reg = anny.KeypointsRegressor.coco(model, labels=foot).regression_weights.numpy().astype(np.float64)
    surface = np.vstack([reg, w[CENTRE_NAMES.index("head_top")][None]])  # halpe's head: the head top
    import io

    from mugcli.outputs import write_atomic

    buf = io.BytesIO()
    np.savez_compressed(buf, centre_names=np.array(CENTRE_NAMES), centre_regressor=w.astype(np.float32),
                        surface_names=np.array(SURFACE_EXTRA_NAMES), surface_regressor=surface.astype(np.float32))
    write_atomic(out, buf.getvalue())
    print(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("mugcli/models/body_assets.npz"))
    ap.add_argument("--coarse", type=int, default=431, help="coarse mesh vertices (the paper: 431)")
    ap.add_argument("--eval-bodies", type=int, default=256, help="posed bodies to measure the upsampling error on")
    ap.add_argument("--joint-centres", type=Path, default=None, metavar="NPZ",
                    help="write only the layouts' joint regressors to NPZ (module docstring)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "anny"))
    import anny
    import torch
    from anny.shape_distribution import SimpleShapeDistribution

    torch.set_grad_enabled(False)
    t0 = time.time()
    model = anny.Anny().to(torch.float32)
    print(f"Anny built in {time.time() - t0:.1f} s")
    if args.joint_centres is not None:
        build_joint_centres(model, args.joint_centres)
        return
    faces = model.get_triangular_faces().numpy().astype(np.int64)
    rest = model()["vertices"][0].numpy().astype(np.float64)

    coarse_index, coarse_faces = decimate(rest, body_component(rest, faces), args.coarse)
    print(f"coarse mesh: {len(coarse_index)} vertices, {len(coarse_faces)} triangles")
    u = upsampling_matrix(rest, coarse_index, coarse_faces)

    reg = anny.KeypointsRegressor.coco(model, labels=list(COCO17_NAMES)).regression_weights.numpy().astype(np.float64)
    w19 = np.zeros((NUM_JOINTS, len(rest)))
    w19[:17] = reg
    w19[ROOT] = 0.5 * (reg[JOINT_INDEX["left_hip"]] + reg[JOINT_INDEX["right_hip"]])
    w19[JOINT_INDEX["neck"]] = 0.5 * (reg[JOINT_INDEX["left_shoulder"]] + reg[JOINT_INDEX["right_shoulder"]])
    w19_coarse = np.asarray(u.T @ w19.T).T  # joints of the upsampled coarse mesh: J U

    # Templates: the default body and 10 fixed bodies of the shape distribution, rest pose,
    # camera axes (facing the camera), root-relative.
    torch.manual_seed(TEMPLATE_SEED)
    _, pheno = SimpleShapeDistribution(model).sample(NUM_TEMPLATES - 1)
    verts = [rest]
    for i in range(NUM_TEMPLATES - 1):
        verts.append(model(phenotype_kwargs={k: v[i:i + 1] for k, v in pheno.items()})["vertices"][0].numpy())
    verts = np.stack(verts) @ ANNY_TO_CAM.T  # (11, V, 3)
    joints = np.einsum("jv,tvd->tjd", w19, verts)
    verts = verts - joints[:, ROOT:ROOT + 1]
    joints = joints - joints[:, ROOT:ROOT + 1]
    tmpl_coarse = verts[:, coarse_index]

    # Each coarse vertex's two nearest joints (default body), for joint->mesh edges and mesh features.
    d = np.linalg.norm(tmpl_coarse[0][:, None] - joints[0][None], axis=-1)
    nearest = np.argsort(d, axis=1)[:, :2]

    # Upsampling error on posed, shaped bodies (what the network's coarse output goes through).
    errors = measure_upsampling(model, u, coarse_index, args.eval_bodies)
    print(f"upsampling error on {args.eval_bodies} posed bodies: mean {errors.mean():.1f} mm, "
          f"95th percentile {np.percentile(errors, 95):.1f} mm, max {errors.max():.1f} mm")

    write_atomic(args.out, body_assets_npz(
        faces=faces, coarse_index=coarse_index, coarse_faces=coarse_faces, upsample=u, regressor=w19,
        regressor_coarse=w19_coarse, template_vertices=tmpl_coarse, template_joints=joints, nearest_joints=nearest,
        rest_vertices=verts[0], upsample_error_mm=np.array([errors.mean(), np.percentile(errors, 95)])))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")


def measure_upsampling(model, u, coarse_index, n: int) -> np.ndarray:
    """Per-vertex error (mm) of U @ coarse vs the full mesh over n random shapes and poses."""
    import torch
    from anny.shape_distribution import SimpleShapeDistribution
    from scipy.spatial.transform import Rotation

    torch.manual_seed(0)
    _, pheno = SimpleShapeDistribution(model).sample(n)
    rng = np.random.default_rng(0)
    # Random per-bone rotations (0.3 rad per axis) on every bone but the root: harder than real poses.
    pose = np.tile(np.eye(4, dtype=np.float32), (n, model.bone_count, 1, 1))
    rotvec = rng.normal(0.0, 0.3, (n * (model.bone_count - 1), 3))
    pose[:, 1:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix().reshape(n, model.bone_count - 1, 3, 3)
    pose = torch.as_tensor(pose)
    v = model(pose_parameters=pose, phenotype_kwargs=pheno)["vertices"].numpy().astype(np.float64)
    rec = np.stack([u @ vi[coarse_index] for vi in v])
    return np.linalg.norm(rec - v, axis=-1).reshape(-1) * 1000.0


if __name__ == "__main__":
    main()
