"""Build mugcli/models/rig_assets.npz from the Anny body model: the rig that mugcli.rig fits and the GLB/BVH carry.

    pip install torch==2.13.0 && pip install -e .[train]
    python tools/build_rig_assets.py [--out mugcli/models/rig_assets.npz] [--shapes 12] [--samples 4000]

Writes, in Anny's frame (Z up, metres): the 104 bones (names, parents, reference orientations), the top-4 skin
weights of each vertex (renormalised), and a shape basis: the first --shapes principal components (of the rest
vertices) of the bodies of anny's SimpleShapeDistribution, as rest vertices, bone heads and bone-orientation
matrices that are linear in the shape (they are in Anny's blendshape coefficients), plus the map from the shape to
Anny's blendshape coefficients. Checks that mugcli.rig's numpy forward kinematics reproduces anny's posed mesh
(random pose and shape) and prints the basis's error on held-out bodies.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mugcli.outputs import write_atomic  # noqa: E402

SEED = 20261219


def blendshape_coeffs(model, pheno: dict):
    import torch

    p = torch.stack([pheno[k] for k in model.phenotype_labels], 1).to(model.dtype)
    z = torch.zeros(len(p), 0, dtype=model.dtype)
    return model._get_phenotype_blendshape_coefficients(p, z, z)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("mugcli/models/rig_assets.npz"))
    ap.add_argument("--shapes", type=int, default=12, help="principal components of the shape basis")
    ap.add_argument("--samples", type=int, default=4000, help="bodies sampled for the principal components")
    args = ap.parse_args()
    os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "anny"))
    import anny
    import torch
    from anny.models.rigged_model import RiggedModelWithLinearBlendShapes
    from anny.shape_distribution import SimpleShapeDistribution

    torch.set_grad_enabled(False)
    model = anny.Anny().to(torch.float64)
    assert model.bone_orientation == "cached" and model.pose_parameterization == "local-ref"
    assert model.rest_orientation_refiner is None and not model.root_identity_orientation
    V, B = model.template_vertices.shape[0], model.bone_count
    Bv = model.blendshapes.reshape(len(model.blendshapes), -1).numpy()          # (A, 3V)

    torch.manual_seed(SEED)
    _, pheno = SimpleShapeDistribution(model).sample(args.samples + 200)
    beta = blendshape_coeffs(model, pheno).numpy()                             # (N, A)
    train, held = beta[:args.samples], beta[args.samples:]
    mean = train.mean(0)
    Y = train - mean
    # principal components of the vertices Y Bv, computed in the coefficient space with the metric G = Bv Bv^T
    G = Bv @ Bv.T
    ev, E = np.linalg.eigh(G)
    ev = np.maximum(ev, ev.max() * 1e-12)
    Gh, Gih = (E * np.sqrt(ev)) @ E.T, (E / np.sqrt(ev)) @ E.T
    sig, Fv = np.linalg.eigh(Gh @ (Y.T @ Y / len(Y)) @ Gh)
    order = np.argsort(sig)[::-1]
    sig, Fv = sig[order], Fv[:, order]
    K = args.shapes
    C = (Gih @ Fv[:, :K]).T * np.sqrt(sig[:K])[:, None]                          # (K, A): beta = mean + z C
    rms = np.sqrt(np.maximum(np.cumsum(sig[::-1])[::-1], 0) / V) * 1000
    print("vertex RMS left after k components (mm, training bodies):",
          ", ".join(f"{k}: {rms[k]:.2f}" for k in (4, 8, 10, 12, 16, 20, 30)))
    zh = np.linalg.lstsq(C.T, (held - mean).T, rcond=None)[0].T  # least-squares in beta: a rough held-out check
    err = np.linalg.norm(((held - mean - zh @ C) @ Bv).reshape(len(held), V, 3), axis=-1)
    print(f"held-out bodies, basis of {K}: mean vertex error {err.mean() * 1000:.2f} mm, max {err.max() * 1000:.1f}")

    def lin(template, blend, c):
        return template + np.tensordot(c, blend, 1)

    tv, bs = model.template_vertices.numpy(), model.blendshapes.numpy()
    th, hb = model.template_bone_heads.numpy(), model.bone_heads_blendshapes.numpy()
    tm, mb = model.bone_template_orientation_matrices.numpy(), model.bone_orientation_blendshapes.numpy()
    arrays = dict(
        bone_names=np.array(model.bone_labels), parents=np.array(model.bone_parents, np.int16),
        reference=model.reference_bone_orientations.numpy().astype(np.float32),
        vertices_mean=lin(tv, bs, mean).astype(np.float32),
        vertices_basis=np.tensordot(C, bs, 1).astype(np.float32),
        heads_mean=lin(th, hb, mean).astype(np.float32), heads_basis=np.tensordot(C, hb, 1).astype(np.float32),
        orient_mean=lin(tm, mb, mean).astype(np.float32), orient_basis=np.tensordot(C, mb, 1).astype(np.float32),
        beta_mean=mean.astype(np.float32), beta_basis=C.astype(np.float32),
        anny_version=np.array(anny.__version__))
    w, i = model.vertex_bone_weights.numpy(), model.vertex_bone_indices.numpy()
    order = np.argsort(-w, 1)[:, :4]
    w4 = np.take_along_axis(w, order, 1)
    i4 = np.take_along_axis(i, order, 1)
    i4[w4 <= 0] = 0
    w4 = (w4 / w4.sum(1, keepdims=True)).astype(np.float32)
    w4[:, 0] += 1.0 - w4.sum(1)   # rows sum to 1 in float32 (the glTF validator checks)
    arrays.update(skin_indices=i4.astype(np.uint8), skin_weights=w4)
    print(f"skin weights: mass beyond the top 4, mean {np.sort(w, 1)[:, :-4].sum(1).mean():.4f}, "
          f"max {np.sort(w, 1)[:, :-4].sum(1).max():.3f}")

    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_atomic(args.out, buf.getvalue())
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")

    # check: mugcli.rig's forward kinematics against anny, random pose and shape
    from mugcli import rig as R

    R.load_rig_assets.cache_clear()
    ra = R.load_rig_assets(args.out)
    rng = np.random.default_rng(0)
    z = rng.normal(0, 1, K)
    rot = R.rotvec_to_matrix(rng.normal(0, 0.3, (B, 3)))
    tr = rng.normal(0, 1, 3)
    params = R.BodyParams(rot, tr, z)
    pose = torch.eye(4, dtype=torch.float64).repeat(1, B, 1, 1)
    pose[0, :, :3, :3] = torch.as_tensor(rot)
    pose[0, 0, :3, 3] = torch.as_tensor(tr)
    t0 = time.time()
    beta = torch.as_tensor(params.anny_blendshape_coeffs(ra))[None]
    ref = RiggedModelWithLinearBlendShapes.forward(model, pose, beta)["vertices"][0].numpy()
    ours = R.posed_vertices(ra, params)
    d = np.linalg.norm(ours - ref, axis=1) * 1000
    print(f"numpy rig vs anny (top-4 weights, float32 assets): mean {d.mean():.3f} mm, max {d.max():.2f} mm "
          f"({time.time() - t0:.2f} s)")


if __name__ == "__main__":
    main()
